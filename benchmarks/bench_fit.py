"""Benchmark of the full-model fit: R, C and alpha from a 30 s record at 100 Hz.

Target (issue 5): under 2 s on the 2-core machine.  The record is the paper's sample under
+/-1.5 V at 0.1 Hz, simulated with the native solver (N = 10) and sampled at 100 Hz (3001
samples of current and tip displacement, 10 uA and 0.5 um of noise); the fit starts 40 %
off in R, 30 % in C and 50 % in alpha.  Imports and the first-call set-up are excluded by a
warm-up fit; each timed fit is reported with its model evaluations.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np


def make_record(seed: int = 0):
    import pyactuator as pa
    from pyactuator.io.measurement import Measurement, with_noise

    truth = pa.preset("paper-9375x2000x200")
    t = np.arange(0.0, 30.0 + 1e-9, 0.01)
    drive = pa.PiecewiseLinear(t, pa.SquareWave(1.5, 0.1)(t))
    sol = pa.Simulation(truth, cells=10).solve(drive, t_s=t, fields=False)
    return truth, with_noise(Measurement.from_solution(sol), current_A=1e-5, displacement_m=5e-7, seed=seed)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5, help="timed fits (default 5)")
    args = p.parse_args(argv)

    import pyactuator as pa
    from pyactuator.inference.fit import fit_model

    free = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]
    truth, meas = make_record()
    start = pa.ActuatorModel(truth.replace(through_resistance_ohm=645.0 * 1.4, capacitance_F=2.09e-3 * 0.7,
                                           strain_to_charge_m3_C=4.56e-10 * 1.5))
    fit_model(meas, start, free, max_nfev=5)                      # warm-up: imports, first calls
    times, res = [], None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = fit_model(meas, start, free)
        times.append(time.perf_counter() - t0)
    flat = truth.flat()
    print(f"fit of R, C, alpha to {meas.t_s.size} samples x 2 channels (N = 10): "
          f"median {statistics.median(times):.3f} s, best {min(times):.3f} s over {args.repeat} fits; "
          f"{res.nfev} model evaluations ({res.njev} Jacobians), {1e3 * min(times) / res.nfev:.1f} ms per evaluation; "
          f"status {res.status}; target < 2 s: {'met' if statistics.median(times) < 2.0 else 'MISSED'}")
    for n in free:
        print(f"  {n:24s} true {flat[n]:.6g}  fitted {res.values[n]:.6g} +/- {res.uncertainties[n]:.2g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
