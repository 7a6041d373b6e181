"""Beam mesh independent of the cell count (issue 12 item 2): native solver with the old beam
(M = N segments) against the default beam mesh (M = min(N, BEAM_SEGMENTS) = 208) and M = 100.

The paper's case (+/-1.5 V square, 0.1 Hz, 20 s, 1 ms output step; sheet resistance 20 ohm/sq),
N = 1000 and 3000 cells, outputs clamp current and tip displacement (what a fit needs), default
truncation.  Each time is the best of REPEAT calls of discretise + NativeSolver + response (a new
discretisation every call: nothing cached), the meshes interleaved in one run; wall time and
the process's CPU time (less sensitive to other processes on a shared machine).  Printed next to
it: the tip difference from the M = N run (fraction of the tip's peak) and the current's (the
circuit does not see the beam, so 0), and the beam's first three natural frequencies' error
against the continuous Euler-Bernoulli cantilever.
"""

from __future__ import annotations

import time

import numpy as np

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.beam import BEAM_SEGMENTS
from pyactuator.model.parameters import preset
from pyactuator.model.timoshenko import euler_bernoulli_cantilever_frequencies_Hz
from pyactuator.model.waveforms import SquareWave
from pyactuator.solvers.native import NativeSolver, time_grid

REPEAT = 5
NAMES = ["current_A", "tip_displacement_m"]


def run(model, cells: int, segments: int, wave, t) -> tuple[float, float, dict, np.ndarray]:
    """(wall s, CPU s, outputs, first three beam frequencies [Hz]) of one discretise + construct + respond."""
    t0, c0 = time.perf_counter(), time.process_time()
    disc = model.discretise(cells, beam_segments=segments)
    out = NativeSolver(disc).response(wave, t, NAMES)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return dt, dc, out, disc.beam.natural_frequencies_Hz(3)


def main() -> None:
    p = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    model = ActuatorModel(p)
    wave, t = SquareWave(1.5, 0.1), time_grid(20.0, 1e-3)
    exact = euler_bernoulli_cantilever_frequencies_Hz(p.geometry, p.mechanical, 3)
    print(f"paper case, 20 s at 1 ms, current + tip; best of {REPEAT}; default BEAM_SEGMENTS = {BEAM_SEGMENTS}")
    print(f"{'N':>5} {'M':>5} {'wall [s]':>9} {'vs M=N':>7} {'cpu [s]':>8} {'vs M=N':>7} {'tip diff':>9} "
          f"{'current diff':>12} "
          f"{'f1..f3 error vs Euler-Bernoulli':>34}")
    for cells in (1000, 3000):
        meshes = [cells, BEAM_SEGMENTS, 100]
        best = {m: float("inf") for m in meshes}
        cpu = dict(best)
        outs, freqs = {}, {}
        for _ in range(REPEAT):
            for m in meshes:
                dt, dc, outs[m], freqs[m] = run(model, cells, m, wave, t)
                best[m], cpu[m] = min(best[m], dt), min(cpu[m], dc)
        ref = outs[cells]
        for m in meshes:
            tip = np.max(np.abs(outs[m]["tip_displacement_m"] - ref["tip_displacement_m"]))
            tip /= np.max(np.abs(ref["tip_displacement_m"]))
            cur = np.max(np.abs(outs[m]["current_A"] - ref["current_A"])) / np.max(np.abs(ref["current_A"]))
            ferr = ", ".join(f"{e:.1e}" for e in np.abs(freqs[m] / exact - 1))
            print(f"{cells:>5} {m:>5} {best[m]:>9.3f} {best[cells] / best[m]:>6.2f}x {cpu[m]:>8.3f} "
                  f"{cpu[cells] / cpu[m]:>6.2f}x {tip:>9.1e} {cur:>12.1e} "
                  f"{ferr:>34}", flush=True)


if __name__ == "__main__":
    main()
