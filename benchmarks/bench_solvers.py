"""Native solver vs co-simulation vs a straightforward scipy solve_ivp (BDF) of the same equations.

The paper's case (+/-1.5 V, 0.1 Hz, 20 s, 1 ms output step; sheet resistance 20 ohm/sq) for
N = 10, 100, 1000, 3000. Times are the best of 3 calls (1 when a call takes over 1 s). Native times include building
the solver (eigendecompositions); "outputs" computes only what a fit needs (clamp current, tip displacement),
with the default truncation (issue 12 item 1: from 64 cells only the modes that matter), "all modes" with
``truncate=False``; the errors of the truncated solver against it and against an accurate all-modes reference
are printed in the same run, and the co-simulation's difference from the native outputs. solve_ivp
integrates dx/dt = A x + B V(t) (``Discretisation.state_space``) piecewise between the drive's
breakpoints with the constant Jacobian A, rtol 1e-6. BDF has to resolve the beam's lightly
damped high modes (up to ~1e5 rad/s), so it is slow: it is timed on the first IVP_WINDOW_S of
the drive (the initial charging transient), against the native solver on the same window, and
skipped for N >= 100 (it takes longer than the rest of the benchmark together). Peak memory
is measured with tracemalloc (numpy allocations) for the native outputs-only run.

``bench_nonlinear_fit`` (issue 12 item 3): the non-linear-capacitance candidate of a
diagnosis as a fit evaluates it (a new solver and ``response(wave, t, [current, tip])`` with
FIT_NONLINEAR_OPTIONS) on a 31 s record at 100 Hz (3101 samples) with a square drive of 6
steps (1 us ramps), N = 10, without and with sheet resistance, next to the linear model's
evaluation on the same drive (interleaved, best of 20); error against the full physical
integration (circuit + beam, mechanics="ivp") at rtol 1e-10, as a fraction of each output's
peak.  History (quiet 2-core machine): scipy Radau on every node 297 ms; the collocated
circuit alone 36 ms (2.1e-8 error without, 2e-7 with sheet resistance); with the Hermite
hold, the plateaus' closed form and the linearised switching ramps (this session) 7.5-8 ms
against the linear evaluation's 1.6-1.7 ms (4.6x), error 1.8e-10.

``bench_fit_response`` (issue 12, linear fits): a new NativeSolver plus one response per
evaluation on the same record-like drive, N = 10, with the segment evaluation of
ModalSystem.simulate against the per-step recursion in the same run (lfilter when measured below,
the blocked recursion since).  Measured
against the previous code (a copy of the package before it, interleaved runs, best of
150 calls each, loaded 2-core machine; the stored control record, N = 10): 4.9 -> 1.6 ms
(3.1x) without effects, 5.5 -> 1.7 ms (3.3x) strain lag, 5.5 -> 1.7 ms (3.2x) ion
diffusion, 4.8 -> 2.3 ms (2.1x) sheet resistance, where 1.2 ms of what remains is the
solver's construction (0.6 ms of it the MNA assembly); outputs within 2e-13 of the peak.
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


def square_drive(amplitude_V: float, half_period_s: float, duration_s: float, ramp_s: float = 1e-6):
    """A measured-style square drive: PiecewiseLinear plateaus joined by ``ramp_s`` ramps [s]."""
    from pyactuator.model.waveforms import PiecewiseLinear

    t, v, level = [0.0], [0.0], amplitude_V
    for k in range(int(duration_s / half_period_s) + 1):
        s = 1.005 + k * half_period_s
        if s >= duration_s:
            break
        t += [s - ramp_s, s]
        v += [v[-1], level]
        level = -level
    return PiecewiseLinear(np.r_[t, duration_s + 1.0], np.r_[v, v[-1]])


def bench_nonlinear_fit() -> None:
    """Time per evaluation of the non-linear-capacitance candidate (solver construction and
    one response, as a fit evaluation does) against the linear model's on the same drive,
    and its error against the full integration (issue 12 item 3 target: within 5x)."""
    from pyactuator.solvers import FIT_NONLINEAR_OPTIONS, make_solver
    from pyactuator.solvers.nonlinear import NonlinearSolver

    wave, t = square_drive(1.5, 5.0, 31.0), time_grid(31.0, 1e-2)
    names = ["current_A", "tip_displacement_m"]
    print(f"\nnon-linear candidate (31 s at 100 Hz, 6 steps, N = 10, FIT_NONLINEAR_OPTIONS): construction + response\n"
          f"{'sheet ohm/sq':>12s} {'non-linear':>11s} {'linear':>8s} {'ratio':>6s} {'lumped states':>14s} "
          f"{'steps':>6s} {'grid':>6s} {'error / peak':>13s}")
    for sheet in (0.0, 20.0):
        p = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=sheet)
        nl_model, lin_model = ActuatorModel(p, ["nonlinear_capacitance"]), ActuatorModel(p)
        best = {"nl": np.inf, "lin": np.inf}
        for _ in range(20):                    # interleaved, best of 20
            for key, model, opts in (("nl", nl_model, FIT_NONLINEAR_OPTIONS), ("lin", lin_model, None)):
                t0 = time.perf_counter()
                solver = make_solver(model, 10, "centred", options=opts)
                out = solver.response(wave, t, names)
                best[key] = min(best[key], time.perf_counter() - t0)
                if key == "nl":
                    st, nl_out = solver.last_stats, out
        ref = NonlinearSolver(nl_model.discretise(10), mechanics="ivp", rtol=1e-10).response(wave, t, names)
        err = max(float(np.max(np.abs(nl_out[n] - ref[n])) / np.max(np.abs(ref[n]))) for n in names)
        print(f"{sheet:12.0f} {best['nl'] * 1e3:9.2f}ms {best['lin'] * 1e3:6.2f}ms {best['nl'] / best['lin']:5.1f}x "
              f"{st['lumped_states']:14d} {st['steps']:6d} {st['grid_points']:6d} {err:13.2e}", flush=True)


FIT_EFFECTS = ((), ("strain_lag",), ("ion_diffusion",), ("surface_resistance",))


def bench_fit_response(repeat: int = 30) -> None:
    """Issue 12, the linear fit evaluation: a new NativeSolver (new parameters) plus one
    ``response(wave, t, [current, tip])`` on a 31 s record at 100 Hz (3101 samples) with a
    square drive of 6 steps (1 us ramps between samples), N = 10 cells.

    Both evaluations of ModalSystem.simulate run in the same process: ``segments`` (the
    default, closed form per linear segment of the drive) and ``recursive`` (the per-step
    lfilter recursion used before).  Times are the best of ``repeat`` calls; the error is the
    segment result against the recursive one, as a fraction of each output's peak.
    """
    from pyactuator.solvers.native import deflection_readout_plan, drive_on_grid

    wave, t = square_drive(1.5, 5.0, 31.0), time_grid(31.0, 1e-2)
    names = ["current_A", "tip_displacement_m"]
    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)

    def evaluate(model, method):
        solver = NativeSolver(model.discretise(10))
        drive = drive_on_grid(wave, t)
        inner, finish = deflection_readout_plan(solver.disc, names)
        C, D, slices = solver.output_matrix(inner)
        Y = solver.system.simulate(drive.grid, drive.V[None, :], C, method=method, knots=drive.knots)
        Y = Y.take(drive.idx, axis=1) + D[:, None] * drive.V.take(drive.idx)
        return finish({n: Y[s] for n, s in zip(inner, slices)})

    def best(fn):
        fn()
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            r = fn()
            times.append(time.perf_counter() - t0)
        return min(times), r

    print(f"\nlinear fit evaluation (31 s at 100 Hz, 6 steps, N = 10): new solver + one response\n"
          f"{'effects':>20s} {'construct':>10s} {'recursive':>10s} {'segments':>10s} {'speed-up':>9s} "
          f"{'error / peak':>13s}")
    for effects in FIT_EFFECTS:
        model = ActuatorModel(params.replace(sheet_resistance_ohm_sq=0.0) if not effects else params, list(effects))
        t_build = best(lambda: NativeSolver(model.discretise(10)))[0]
        t_rec, ref = best(lambda: evaluate(model, "recursive"))
        t_seg, out = best(lambda: evaluate(model, "auto"))
        err = max(float(np.max(np.abs(out[n] - ref[n])) / np.max(np.abs(ref[n]))) for n in names)
        print(f"{'+'.join(effects) or 'none':>20s} {t_build * 1e3:8.2f}ms {t_rec * 1e3:8.2f}ms "
              f"{t_seg * 1e3:8.2f}ms {t_rec / t_seg:8.1f}x {err:13.1e}", flush=True)


def accurate_full_solver(disc) -> NativeSolver:
    """Every mode, the beam's from the dense flexibility eigenproblem ``M^1/2 K^-1 M^1/2``
    (K^-1 by triangular solves of the curvature operator): the reference for the truncated
    solver (the eigenproblem of K itself loses ~cond(K) eps in the lowest modes)."""
    disc.beam.__dict__["modes"] = disc.beam.flexibility_modes()
    return NativeSolver(disc, truncate=False)


def _rel(a: dict, b: dict, names) -> float:
    return max(float(np.max(np.abs(np.asarray(a[n]) - np.asarray(b[n]))) / np.max(np.abs(b[n]))) for n in names)


def main() -> int:
    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    wave = SquareWave(1.5, 0.1)
    t = time_grid(20.0, 1e-3)
    names = ["current_A", "tip_displacement_m"]
    print(f"{'N':>5s} {'native':>9s} {'outputs':>9s} {'all modes':>10s} {'cosim':>8s} {'ivp 0.2 s':>10s} "
          f"{'cosim/nat':>10s} {'ivp/nat':>8s} {'ns/(N*step)':>12s} {'peak MB':>8s} {'modes':>10s} "
          f"{'trunc-full':>11s} {'trunc-ref':>10s} {'full-ref':>9s} {'cosim-nat':>10s}")
    NativeSolver(ActuatorModel(params).discretise(10)).response(wave, t, names)  # warm up imports
    for n in (10, 100, 1000, 3000):
        disc = ActuatorModel(params).discretise(n)
        t_native, _ = timed(lambda: NativeSolver(disc).solve(wave, t, fields=n <= 100))
        t_out, out = timed(lambda: NativeSolver(disc).response(wave, t, names))
        solver = NativeSolver(disc)
        lad, beam = solver.ladder, solver.beam_reduction
        modes = f"{lad.kept + lad.nodes}+{disc.beam.cells if beam is None else beam.omega.size}"
        tracemalloc.start()  # separate run: tracing slows allocation
        NativeSolver(disc).response(wave, t, names)
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        if n <= 1000:
            t_full, full = timed(lambda: NativeSolver(disc, truncate=False).response(wave, t, names), repeat=1)
            e_full = _rel(out, full, names)
            ref = accurate_full_solver(ActuatorModel(params).discretise(n)).response(wave, t, names)
            e_ref, e_full_ref = _rel(out, ref, names), _rel(full, ref, names)
        else:
            t_full = e_full = e_ref = e_full_ref = float("nan")
        t_cosim, cos = timed(lambda: CoSimulation(disc).solve(wave, t, fields=False), repeat=1 if n >= 1000 else 3)
        e_cos = _rel({"current_A": cos.current_A, "tip_displacement_m": cos.tip_displacement_m},
                     {k: np.ravel(v) for k, v in out.items()}, names)
        tw = time_grid(IVP_WINDOW_S, 1e-3)
        t_nat_w = timed(lambda: solver.response(wave, tw, names))[0]
        t_ivp = timed(lambda: solve_ivp_reference(disc, wave, tw))[0] if n <= 10 else float("nan")
        ns = t_out / (n * t.size) * 1e9
        print(f"{n:5d} {t_native:8.3f}s {t_out:8.4f}s {t_full:9.3f}s {t_cosim:7.2f}s {t_ivp:9.2f}s "
              f"{t_cosim / t_out:10.0f} {t_ivp / t_nat_w:8.0f} {ns:12.2f} {peak:8.1f} {modes:>10s} "
              f"{e_full:11.1e} {e_ref:10.1e} {e_full_ref:9.1e} {e_cos:10.1e}", flush=True)
    print("native: solve (fields for N <= 100); outputs: current + tip only (what fits call), construction included;\n"
          "all modes: NativeSolver(truncate=False); cosim/nat and ivp/nat use the outputs time (ivp on the first "
          f"{IVP_WINDOW_S} s, N = 10 only); ns/(N*step) should not grow with N;\n"
          "modes: electrical (kept + cluster nodes) + beam modes stepped; errors are max |difference| / peak over "
          "current and tip: trunc = default solver, full = all modes, ref = all modes with accurately computed "
          "beam modes (dense flexibility eigenproblem)")
    bench_fit_response()
    bench_nonlinear_fit()
    return 0


if __name__ == "__main__":
    sys.exit(main())
