"""Netlist generation, the PySpice backend and the subprocess backend against plain `ngspice -b`.

N = 10, 100, 1000 cells, the paper's drive (+/-1.5 V, 0.1 Hz), 20 s at a 1 ms output step.
Times are the best of a few repeats; memory is the peak resident set of the process that
ran ngspice: the whole `ngspice -b` child (same deck, same .save list, data kept in memory and
written once, as a batch run with `.control` does), and for PySpice the growth of this process's
peak during the run (Linux: the peak is reset before it), once returning every vector and once
streamed (a consumer reducing each block of points as ngspice hands it over, as the
co-simulation does).  Prints ratios measured in this one run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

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
    """Wall time and peak RSS [MB] of one `ngspice -b` child writing the vectors to a raw file."""
    with tempfile.TemporaryDirectory() as d:
        saves = "".join(f".save {' '.join(vectors[k:k + 100])}\n" for k in range(0, len(vectors), 100))
        text = deck.rstrip().rsplit(".end", 1)[0] + saves + (
            ".control\nset filetype=binary\nrun\nwrite out.raw " + " ".join(vectors) + "\nquit 0\n.endc\n.end\n")
        Path(d, "c.cir").write_text(text)
        t0 = time.perf_counter()
        child = subprocess.Popen(["ngspice", "-b", "c.cir"], cwd=d, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
        _, status, usage = os.wait4(child.pid, 0)
        child.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        if child.returncode:
            raise RuntimeError(f"ngspice -b failed ({child.returncode})")
    return wall, usage.ru_maxrss / 1024


def _status_mb(key: str) -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(key + ":")) / 1024


def peak_growth(fn) -> float:
    """Growth of this process's peak RSS [MB] while fn() runs (nan where /proc cannot reset it)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return float("nan")
    before = _status_mb("VmRSS")
    fn()
    return _status_mb("VmHWM") - before


class _Reduce:
    """A streaming consumer: keeps 20 weighted sums of the node voltages per point."""

    def __init__(self, n: int):
        self.W = np.ones((20, n))

    def points(self, names, scale, block):
        self.W @ block[:, 1:].T

def main() -> int:
    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    wave = SquareWave(1.5, 0.1)
    pyspice, sub = get_backend("pyspice"), SubprocessBackend()
    print(f"{'N':>5s} {'netlist':>9s} {'ngspice -b':>11s} {'PySpice':>9s} {'streamed':>9s} {'subproc':>9s} "
          f"{'PySpice/plain':>14s} {'subproc/plain':>14s} {'mem plain':>10s} {'mem PySpice':>12s} "
          f"{'mem streamed':>13s}")
    for n in (10, 100, 1000):
        repeat = 3 if n < 1000 else 1
        ckt = build_circuit(params, n)
        gen = best(lambda: transient_deck(ckt, wave, 20.0, 1e-3), repeat)
        deck = transient_deck(ckt, wave, 20.0, 1e-3)
        vectors = ["i(vdrive)"] + [f"v(c{k})" for k in range(n)]
        plain = min(plain_ngspice(deck, vectors)[0] for _ in range(repeat))
        mem_plain = plain_ngspice(deck, vectors)[1]
        mem_py = peak_growth(lambda: pyspice.run(deck, vectors))
        t_py = best(lambda: pyspice.run(deck, vectors), repeat)
        sink = _Reduce(n)
        mem_st = peak_growth(lambda: pyspice.run(deck, vectors, consume=sink))
        t_st = best(lambda: pyspice.run(deck, vectors, consume=sink), repeat)
        t_sub = best(lambda: sub.run(deck, vectors), repeat)
        print(f"{n:5d} {gen * 1e3:7.1f}ms {plain:10.3f}s {t_py:8.3f}s {t_st:8.3f}s {t_sub:8.3f}s "
              f"{t_py / plain:14.2f} {t_sub / plain:14.2f} {mem_plain:8.0f}MB {mem_py:10.0f}MB {mem_st:11.0f}MB",
              flush=True)
    print("(every run stores only the requested vectors (.save); mem plain: peak RSS of the ngspice -b child; "
          "mem PySpice / streamed: growth of this process's peak RSS during one run, all vectors returned / "
          "reduced block by block during the run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
