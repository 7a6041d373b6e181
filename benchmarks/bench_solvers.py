"""Native solver vs co-simulation vs a straightforward scipy solve_ivp (BDF) of the same equations.

The paper's case (+/-1.5 V, 0.1 Hz, 20 s, 1 ms output step; sheet resistance 20 ohm/sq) for
N = 10, 100, 1000. Times are the best of 3 calls (1 when a call takes over 1 s). Native times include building the
solver (eigendecompositions); "native
outputs" computes only what a fit needs (clamp current, tip displacement). solve_ivp
integrates dx/dt = A x + B V(t) (``Discretisation.state_space``) piecewise between the drive's
breakpoints with the constant Jacobian A, rtol 1e-6. BDF has to resolve the beam's lightly
damped high modes (up to ~1e5 rad/s), so it is slow: it is timed on the first IVP_WINDOW_S of
the drive (the initial charging transient), against the native solver on the same window, and
skipped for N >= 100 (it takes longer than the rest of the benchmark together). Peak memory
is measured with tracemalloc (numpy allocations) for the native outputs-only run.
"""

from __future__ import annotations

import sys
import time
import tracemalloc

import numpy as np

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import preset
from pyactuator.model.waveforms import SquareWave
from pyactuator.solvers.cosim import CoSimulation
from pyactuator.solvers.native import NativeSolver, time_grid


def solve_ivp_reference(disc, wave, t):
    from scipy.integrate import solve_ivp

    A, B, _ = disc.state_space()
    x = np.zeros(A.shape[0])
    bps = np.unique(np.r_[wave.breakpoints(t[-1]), t[-1]])
    out = np.zeros((A.shape[0], t.size))
    for a, b in zip(bps[:-1], bps[1:]):
        sel = (t >= a) & (t <= b)
        r = solve_ivp(lambda s, y: A @ y + B * wave(s), (a, b), x, method="BDF", jac=A,
                      t_eval=t[sel], rtol=1e-6, atol=1e-12)
        if sel.any():
            out[:, sel] = r.y
        x = r.y[:, -1] if r.t[-1] == b else solve_ivp(lambda s, y: A @ y + B * wave(s), (a, b), x,
                                                        method="BDF", jac=A, rtol=1e-6, atol=1e-12).y[:, -1]
    return out


IVP_WINDOW_S = 0.2


def timed(fn, repeat: int = 3):
    """Best wall time of ``repeat`` calls (one call when it takes more than a second) and the result."""
    best, r = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = fn()
        best = min(best, time.perf_counter() - t0)
        if best > 1.0:
            break
    return best, r


def main() -> int:
    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    wave = SquareWave(1.5, 0.1)
    t = time_grid(20.0, 1e-3)
    print(f"{'N':>5s} {'native':>9s} {'native outputs':>15s} {'cosim':>8s} {'ivp 0.2 s':>10s} "
          f"{'cosim/native':>13s} {'ivp/native':>11s} {'us per N*step':>14s} {'peak MB':>8s}")
    per = []
    NativeSolver(ActuatorModel(params).discretise(10)).response(wave, t, ["current_A"])  # warm up imports
    for n in (10, 100, 1000):
        disc = ActuatorModel(params).discretise(n)
        t_native, _ = timed(lambda: NativeSolver(disc).solve(wave, t, fields=n <= 100))
        t_out, _ = timed(lambda: NativeSolver(disc).response(wave, t, ["current_A", "tip_displacement_m"]))
        tracemalloc.start()  # separate run: tracing slows allocation
        NativeSolver(disc).response(wave, t, ["current_A", "tip_displacement_m"])
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        t_cosim, _ = timed(lambda: CoSimulation(disc).solve(wave, t, fields=False))
        tw = time_grid(IVP_WINDOW_S, 1e-3)
        solver = NativeSolver(disc)
        t_nat_w = timed(lambda: solver.response(wave, tw, ["current_A", "tip_displacement_m"]))[0]
        t_ivp = timed(lambda: solve_ivp_reference(disc, wave, tw))[0] if n <= 10 else float("nan")
        us = t_out / (n * t.size) * 1e6
        per.append(us)
        print(f"{n:5d} {t_native:8.3f}s {t_out:14.3f}s {t_cosim:7.2f}s {t_ivp:9.2f}s "
              f"{t_cosim / t_out:13.1f} {t_ivp / t_nat_w:11.0f} {us:14.4f} {peak:8.1f}", flush=True)
    print("cosim/native uses the native outputs-only time (what fits call); ivp/native compares both on the "
          f"first {IVP_WINDOW_S} s; us per N*step should not grow with N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
