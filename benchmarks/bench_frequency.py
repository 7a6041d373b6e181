"""Frequency response (issue 13 A): native modal solution vs ngspice .ac, 200 frequencies.

The paper's sample with sheet resistance 20 ohm/sq, 1 mHz .. 1 kHz; times include building the
model (discretisation, MNA, eigendecompositions), best of 3 calls (1 when a call takes over 1 s).
``native`` is :func:`pyactuator.solvers.frequency.frequency_response`; ``+ diffusion`` adds
ion diffusion (a second capacitor per cell, twice the electrical states).  ngspice: one
``.ac dec 33`` sweep (199 points), and one ``.ac lin 1 f f`` run per frequency (the path for
grids that are not a whole number of points per decade), subprocess backend.

Measured when written (2-core machine shared with three other jobs, load 5.7): native 1 ms,
9 ms, 1.65 s at N = 10, 100, 1000 (with diffusion 1 ms, 25 ms, 4.4 s); ngspice decade sweep
7 ms and 53 ms, one run per frequency 1.9 s and 7.5 s at N = 10 and 100.  On an idle core
N = 1000 took 1.0 s (0.6 s of it the generalised eigendecomposition).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import preset
from pyactuator.solvers.frequency import frequency_response, log_frequencies


def best(fn, repeat: int = 3) -> float:
    """Best wall time of ``repeat`` calls [s] (one call when it takes over 1 s)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if times[-1] > 1.0:
            break
    return min(times)


def main() -> int:
    p = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    f200 = log_frequencies(1e-3, 1e3, 200)
    f_dec = 1e-3 * 10.0 ** (np.arange(199) / 33)               # 33 points per decade: one .ac dec run
    print(f"{'N':>6s} {'native':>10s} {'+ diffusion':>12s} {'ngspice dec':>12s} {'ngspice per f':>14s}")
    for n in (10, 100, 1000):
        plain, diff = ActuatorModel(p), ActuatorModel(p, ["ion_diffusion"])
        t_nat = best(lambda: frequency_response(plain, f200, n))
        t_diff = best(lambda: frequency_response(diff, f200, n))
        cells = [f"{n:6d}", f"{t_nat:9.3f}s", f"{t_diff:11.3f}s"]
        if n <= 100:
            disc = plain.discretise(n)
            t_dec = best(lambda: frequency_response(disc, f_dec, solver="ngspice"))
            t_per = best(lambda: frequency_response(disc, f200, solver="ngspice"), repeat=1)
            cells += [f"{t_dec:11.3f}s", f"{t_per:13.3f}s"]
        print(" ".join(cells), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
