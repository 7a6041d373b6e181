"""Whole-record Newton integration of the non-linear circuit under a sampled smooth drive
(pyactuator.solvers.trajectory), against references that are not it:

* the full physical state vector (circuit + beam) integrated by scipy's Radau at rtol 1e-10
  (``mechanics="ivp"``), on a 100 Hz sampled sine (a kink at every sample);
* with beta = 0, the linear modal solver (exact for a piecewise-linear drive);
* its own convergence: the trapezoidal rule with one Richardson step is O(h^4).

Achieved when written (solver rtol 1e-8): 3.0e-9 / 6.4e-9 of the peak (current / tip)
against Radau with identical cells, 3.3e-9 / 7.4e-9 with 20 ohm/sq (10 node classes):
tolerance 8e-8; beta = 0 against the linear solver at the fits' rtol 1e-6: 7.8e-12 /
2.1e-10, tolerance 2e-9; observed orders 4.05 and 5.09.
"""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import preset
from pyactuator.model.waveforms import PiecewiseLinear
from pyactuator.solvers import FIT_NONLINEAR_OPTIONS
from pyactuator.solvers.native import NativeSolver
from pyactuator.solvers.nonlinear import NonlinearSolver
from pyactuator.solvers.trajectory import integrate_trajectory

NAMES = ["current_A", "tip_displacement_m"]


def sampled_sine(rate_Hz: float, duration_s: float = 8.0):
    t = np.arange(int(duration_s * rate_Hz) + 1) / rate_Hz
    v = 1.5 * np.sin(2 * np.pi * 0.25 * t) * (t > 0.5)
    return PiecewiseLinear(t, v), t


def peak_errors(a: dict, b: dict) -> dict:
    return {n: float(np.max(np.abs(a[n] - b[n])) / np.max(np.abs(b[n]))) for n in NAMES}


def _model(beta: float, sheet: float = 0.0):
    p = preset("paper-9375x2000x200").with_effect_parameters("nonlinear_capacitance", beta_1_V2=beta)
    return ActuatorModel(p.replace(sheet_resistance_ohm_sq=sheet), ["nonlinear_capacitance"]).discretise(10)


@pytest.mark.parametrize("sheet", [0.0, 20.0])
def test_sampled_sine_against_the_full_state_integration(sheet):
    disc = _model(0.3, sheet)
    wave, t = sampled_sine(100.0)
    ref = NonlinearSolver(disc, mechanics="ivp", rtol=1e-10).response(wave, t, NAMES)
    fast = NonlinearSolver(disc, rtol=1e-8)
    out = fast.response(wave, t, NAMES)
    assert "newton_iterations" in fast.last_stats             # the trajectory path ran
    err = peak_errors(out, ref)
    assert max(err.values()) < 8e-8, err


def test_without_the_non_linearity_it_is_the_linear_solver():
    disc = _model(0.0)
    wave, t = sampled_sine(100.0)
    lin = NativeSolver(ActuatorModel(preset("paper-9375x2000x200")).discretise(10)).response(wave, t, NAMES)
    out = NonlinearSolver(disc, method="ivp", **FIT_NONLINEAR_OPTIONS).response(wave, t, NAMES)
    err = peak_errors(out, lin)
    assert max(err.values()) < 2e-9, err


def test_fourth_order_in_the_knot_spacing():
    """The lumped circuit of identical cells (one state) under one piecewise-linear drive (a
    sine sampled every 20 ms) on knots 20, 10 and 5 ms apart: the error against the 1.25 ms
    solution falls by at least 2^3.5 per halving (fourth order)."""
    solver = NonlinearSolver(_model(0.3))
    sys_ = solver.circuit
    errs = []
    fine = None
    tp = np.arange(0.0, 4.0 + 1e-9, 0.04)
    vp = 1.5 * np.sin(2 * np.pi * 0.25 * tp)
    for h in (1.25e-3, 0.04, 0.02, 0.01):
        t = np.arange(0.0, 4.0 + h / 2, h)
        V = np.interp(t, tp, vp)
        dense, _ = integrate_trajectory(sys_, t, V, np.zeros(1), 1e-10, np.full(1, 1e-10))
        tt = np.linspace(0.0, 4.0, 81)
        if fine is None:
            fine = dense(tt)
        else:
            errs.append(float(np.max(np.abs(dense(tt) - fine))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print("errors", errs, "observed orders", orders)
    assert np.all(orders > 3.5), (errs, orders)


@pytest.mark.parametrize("start_beta", [0.3 * (1 + 1e-6), 0.0], ids=["nearby", "far"])
def test_a_warm_start_gives_the_cold_result(start_beta):
    """The trajectory starts from the last one on the same grid and drive (its states and
    factors: a fit's Jacobian columns).  From a nearby system (beta 1e-6 away) and from a
    far one (beta 0), the result equals the cold start's to the Newton tolerance (measured
    4.1e-14 / 9.8e-14 of the peak from the nearby start, 1.1e-16 / 3.4e-16 from the far
    one): the converged states satisfy the same rule."""
    from pyactuator.solvers import trajectory

    wave, t = sampled_sine(100.0)
    trajectory._LAST.clear()
    cold_solver = NonlinearSolver(_model(0.3, 20.0), rtol=1e-8)
    cold = cold_solver.response(wave, t, NAMES)
    assert cold_solver.last_stats.get("factorisations", 0) >= 2
    NonlinearSolver(_model(start_beta, 20.0), rtol=1e-8).response(wave, t, NAMES)
    warm_solver = NonlinearSolver(_model(0.3, 20.0), rtol=1e-8)
    warm = warm_solver.response(wave, t, NAMES)
    assert "newton_iterations" in warm_solver.last_stats
    err = peak_errors(warm, cold)
    assert max(err.values()) < 1e-12, err


def test_a_failing_warm_start_restarts_cold():
    """Newton's method from states far off (the last call's parameters far from these; seen
    in a diagnosis: a sheet resistance of 2000 ohm/sq before 2, every evaluation then fell
    to step-by-step Radau) does not give up: the whole-record integration starts again from
    zero with fresh factors and gives the cold result."""
    from pyactuator.solvers import trajectory

    wave, t = sampled_sine(100.0)
    trajectory._LAST.clear()
    cold = NonlinearSolver(_model(0.3, 20.0), rtol=1e-8).response(wave, t, NAMES)
    assert trajectory._LAST
    key, g_coarse, f_coarse, g_fine, f_fine = trajectory._LAST["entry"]
    # states Newton's method cannot start from (NaN: the iteration fails at once, as it
    # fails after many iterations from states far off)
    trajectory._LAST["entry"] = (key, np.full_like(g_coarse, np.nan), f_coarse, np.full_like(g_fine, np.nan), f_fine)
    solver = NonlinearSolver(_model(0.3, 20.0), rtol=1e-8)
    warm = solver.response(wave, t, NAMES)
    assert solver.last_stats.get("cold_restarts", 0) >= 1, solver.last_stats
    assert "newton_iterations" in solver.last_stats and solver.last_stats.get("steps", 0) == 0
    err = peak_errors(warm, cold)
    assert max(err.values()) < 1e-12, err


@pytest.mark.parametrize("steps", [1, 7, 50, 203])
def test_block_newton_solves_the_assembled_matrix(steps):
    """The block recurrence (trajectory._BlockNewton) against numpy's dense solve of the same
    block lower-bidiagonal matrix, random stable Jacobians (n = 5), steps not a multiple of
    the block length: measured 1.7e-16 .. 3.6e-16 relative to the largest entry of the
    solution."""
    from pyactuator.solvers.trajectory import _BlockNewton

    rng = np.random.default_rng(steps)
    n = 5
    A = rng.standard_normal((steps + 1, n, n))
    J = A - 3.0 * np.eye(n)[None] * (1.0 + np.abs(A).sum(axis=2, keepdims=True))     # diagonally dominant, stable
    h = rng.uniform(0.5e-3, 2e-3, steps) * 100.0
    eye = np.eye(n)
    big = np.zeros((steps * n, steps * n))
    for k in range(steps):
        big[k * n:(k + 1) * n, k * n:(k + 1) * n] = eye - 0.5 * h[k] * J[k + 1]
        if k:
            big[k * n:(k + 1) * n, (k - 1) * n:k * n] = -(eye + 0.5 * h[k] * J[k])
    rhs = rng.standard_normal(steps * n)
    plan = _BlockNewton(steps, n)
    x = plan.solve(plan.factor(J, h), rhs)
    ref = np.linalg.solve(big, rhs)
    assert np.max(np.abs(x - ref)) < 4e-15 * np.max(np.abs(ref))
