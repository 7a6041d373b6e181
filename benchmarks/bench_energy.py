"""Energy analysis (pyactuator.analysis.power.analyse) against the simulation it analyses.

The paper's case: 9375 um sample, +/-1.5 V square at 0.1 Hz, 20 s, sheet resistance 20 ohm/sq
(assumed), output step 1 ms on a grid that contains the drive's breakpoints.  N = 10 (the
paper) uses the exact integration of the powers (Van Loan's integral, up to 200 states);
N = 100 and N = 1000 the "mixed" rule (corrected trapezoid for the electrical domain, trapezoid
for the beam); N = 1000 with a coarser output step of 10 ms (2005 samples instead of 20005: the
fields of 1000 cells at 20001 samples are 1.6 GB), so its mechanical balance is not closed:
10 ms samples cannot resolve the beam's transients.
"Simulation" is building the native solver (eigendecompositions) plus solving with fields, on a
fresh discretisation;
"analysis" is everything :func:`analyse` does, including the junction check for N <= 50.
Best of 3 after a warm-up (N = 1000: one run).
"""

from __future__ import annotations

import sys
import time

from pyactuator.analysis.integration import energy_time_grid
from pyactuator.analysis.power import analyse
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import preset
from pyactuator.model.waveforms import SquareWave
from pyactuator.solvers.native import NativeSolver

CASES = [(10, 1e-3), (100, 1e-3), (1000, 1e-2)]


def run(cells: int, step_s: float, duration_s: float = 20.0) -> dict:
    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    wave = SquareWave(1.5, 0.1)
    t = energy_time_grid(wave, duration_s, step_s)
    repeats = 3 if cells <= 100 else 1
    t_sim = t_an = float("inf")
    for _ in range(repeats):      # best of `repeats` (the machine is shared)
        disc = ActuatorModel(params).discretise(cells)
        t0 = time.perf_counter()
        sol = NativeSolver(disc).solve(wave, t, fields=True)
        t_sim = min(t_sim, time.perf_counter() - t0)
        t0 = time.perf_counter()
        an = analyse(sol, wave=wave)
        if time.perf_counter() - t0 < t_an:
            t_an, parts = time.perf_counter() - t0, dict(an.timing)
    b = an.balance
    return {"cells": cells, "samples": t.size, "step": step_s, "sim": t_sim, "analysis": t_an, "parts": parts,
            "integration": an.integration, "e": b["electrical"]["relative"], "m": b["mechanical"]["relative"],
            "pointwise": b["pointwise_max_relative"]}


def main() -> int:
    print(__doc__.split("\n\n")[0])
    run(3, 1e-2, 1.0)             # warm-up: imports and first calls
    print(f"{'N':>6s}{'samples':>9s}{'step':>8s}{'simulation':>12s}{'analysis':>10s}{'ratio':>7s}  "
          f"{'integration':12s}{'elec. bal.':>11s}{'mech. bal.':>11s}{'pointwise':>11s}"
          "   analysis: fields / integration / junctions")
    for cells, step in CASES:
        r = run(cells, step)
        p = r["parts"]
        print(f"{r['cells']:6d}{r['samples']:9d}{r['step']:8.0e}{r['sim']:11.3f}s{r['analysis']:9.3f}s"
              f"{r['analysis'] / r['sim']:7.2f}  {r['integration']:12s}"
              f"{r['e']:11.1e}{r['m']:11.1e}{r['pointwise']:11.1e}"
              f"   {p['fields_s']:.3f} / {p['integration_s']:.3f} / {p['junctions_s']:.3f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
