"""Netlist generation, the PySpice backend and the subprocess backend against plain `ngspice -b`.

N = 10, 100, 1000 cells, the paper's drive (+/-1.5 V, 0.1 Hz), 20 s at a 1 ms output step.
Times are the best of a few repeats; memory is the peak resident set of the process that
ran ngspice (a child process for `ngspice -b`, this process's growth for PySpice).
Prints ratios measured in this one run.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pyactuator.model.circuit import build_circuit
from pyactuator.model.parameters import preset
from pyactuator.model.waveforms import SquareWave
from pyactuator.spice import get_backend
from pyactuator.spice.netlist import transient_deck
from pyactuator.spice.subprocess_backend import SubprocessBackend


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def plain_ngspice(deck: str, vectors: list[str]) -> tuple[float, float]:
    """Wall time and child peak RSS [MB] of `ngspice -b` writing the vectors to a raw file."""
    with tempfile.TemporaryDirectory() as d:
        saves = "".join(f".save {' '.join(vectors[k:k + 100])}\n" for k in range(0, len(vectors), 100))
        text = deck.rstrip().rsplit(".end", 1)[0] + saves + (
            ".control\nset filetype=binary\nrun\nwrite out.raw " + " ".join(vectors) + "\nquit 0\n.endc\n.end\n")
        Path(d, "c.cir").write_text(text)
        t0 = time.perf_counter()
        subprocess.run(["ngspice", "-b", "c.cir"], cwd=d, capture_output=True, check=True)
        wall = time.perf_counter() - t0
    return wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024


def main() -> int:
    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    wave = SquareWave(1.5, 0.1)
    pyspice, sub = get_backend("pyspice"), SubprocessBackend()
    print(f"{'N':>5s} {'netlist':>9s} {'ngspice -b':>11s} {'PySpice':>9s} {'subproc':>9s} "
          f"{'PySpice/plain':>14s} {'subproc/plain':>14s} {'mem plain':>10s} {'mem PySpice':>12s}")
    for n in (10, 100, 1000):
        repeat = 3 if n < 1000 else 1
        ckt = build_circuit(params, n)
        gen = best(lambda: transient_deck(ckt, wave, 20.0, 1e-3), repeat)
        deck = transient_deck(ckt, wave, 20.0, 1e-3)
        vectors = ["i(vdrive)"] + [f"v(c{k})" for k in range(n)]
        plain = min(plain_ngspice(deck, vectors)[0] for _ in range(repeat))
        mem_plain = plain_ngspice(deck, vectors)[1]
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        t_py = best(lambda: pyspice.run(deck, vectors), repeat)
        mem_py = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss0
        t_sub = best(lambda: sub.run(deck, vectors), repeat)
        print(f"{n:5d} {gen * 1e3:7.1f}ms {plain:10.3f}s {t_py:8.3f}s {t_sub:8.3f}s "
              f"{t_py / plain:14.2f} {t_sub / plain:14.2f} {mem_plain:8.0f}MB {mem_py:10.0f}MB", flush=True)
    print("(every run stores only the requested vectors (.save); mem plain: peak RSS of the largest ngspice "
          "child so far; mem PySpice: growth of this process's peak RSS)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
