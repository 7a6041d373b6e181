"""Native solver internals: modal system = state equations, solution fields and files."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.waveforms import PiecewiseLinear, SineWave, SquareWave
from pyactuator.solvers.native import NativeSolver, merged_grid, time_grid
from pyactuator.solvers.solution import Solution


def test_modal_eigenvalues_equal_state_space(paper_sheet):
    d = ActuatorModel(paper_sheet).discretise(6)
    A, B, names = d.state_space()
    ev = np.linalg.eigvals(A)
    lam = NativeSolver(d).system.lam
    # pair every modal eigenvalue with the nearest state-space eigenvalue
    dist = np.abs(lam[:, None] - ev[None, :])
    assert np.all(dist.min(axis=1) < 1e-8 * np.abs(lam))
    assert len(lam) == len(ev)


def test_native_matches_direct_integration_of_state_space(paper_sheet):
    """The exact modal stepping equals scipy's expm-based integration of dx/dt = A x + B V."""
    from scipy.linalg import expm

    d = ActuatorModel(paper_sheet).discretise(4)
    A, B, _ = d.state_space()
    t = time_grid(0.05, 1e-4)
    wave = PiecewiseLinear([0.0, 0.01, 0.05], [0.0, 1.0, 1.0])
    # augmented matrix for a piecewise-linear input: exact
    n = A.shape[0]
    x = np.zeros(n)
    tip = [0.0]
    for k in range(t.size - 1):
        h = t[k + 1] - t[k]
        v0, v1 = wave(t[k]), wave(t[k + 1])
        M = np.zeros((n + 2, n + 2))
        M[:n, :n] = A * h
        M[:n, n] = B * h
        M[n, n + 1] = 1.0
        E = expm(M)
        x = E[:n, :n] @ x + E[:n, n] * v0 + E[:n, n + 1] * (v1 - v0)
        tip.append(x[n - 2 * d.beam.cells + d.beam.cells - 1])
    sol = NativeSolver(d).solve(wave, t)
    np.testing.assert_allclose(sol.tip_displacement_m, tip, rtol=0, atol=1e-9 * np.max(np.abs(tip)))


def test_merged_grid_keeps_outputs_and_adds_breakpoints():
    t = time_grid(1.0, 0.1)
    grid, idx = merged_grid(t, np.array([0.05, 0.5, 2.0]))
    np.testing.assert_array_equal(grid[idx], t)
    assert 0.05 in grid and 2.0 not in grid


def test_fields_are_consistent(paper_sheet):
    d = ActuatorModel(paper_sheet).discretise(10)
    sol = NativeSolver(d).solve(SquareWave(1.5, 0.1), time_grid(6.0, 1e-3), fields=True)
    np.testing.assert_allclose(sol.i_A[0], sol.current_A, rtol=1e-10, atol=1e-15)
    # the same readout, evaluated in a different product (rounding: 3e-16 of the peak)
    np.testing.assert_allclose(sol.v_m[-1], sol.tip_displacement_m, rtol=1e-12,
                               atol=1e-14 * np.max(np.abs(sol.tip_displacement_m)))
    assert np.all(np.abs(sol.v_m[0]) == 0.0)
    # quasi-static at t = 4.9 s: M ~ 0, v ~ integral of kappa_a
    k = np.searchsorted(sol.t_s, 4.9)
    assert np.max(np.abs(sol.M_N_m[:, k])) < 1e-3 * sol.bending_stiffness_N_m2 * np.max(np.abs(sol.kappa_1_m[:, k]))
    # current along the electrode decreases away from the clamp (sheet resistance)
    assert np.all(np.diff(np.abs(sol.i_A[:, 10])) < 0)
    assert sol.F_N.shape == (10, sol.t_s.size) and sol.psi_rad.shape == (11, sol.t_s.size)


def test_solution_csv_and_npz_round_trip(tmp_path, paper_sheet):
    d = ActuatorModel(paper_sheet).discretise(5)
    sol = NativeSolver(d).solve(SineWave(1.0, 1.0), time_grid(1.0, 1e-2), fields=True)
    csv = sol.to_csv(tmp_path / "r.csv", displacement_at_m=[0.005])
    lines = csv.read_text().splitlines()
    header = [l for l in lines if not l.startswith("#")][0]
    assert header == "time_s,voltage_V,current_A,tip_displacement_m,displacement_m@0.005"
    body = [l for l in lines if not l.startswith("#")][1:]
    data = np.array([[float(x) for x in l.split(",")] for l in body])
    np.testing.assert_array_equal(data[:, 3], sol.tip_displacement_m)
    np.testing.assert_array_equal(data[:, 4], sol.displacement_at(0.005))
    back = Solution.load(sol.save(tmp_path / "r.npz"))
    for name in ("t_s", "current_A", "v_m", "q_C", "u_V", "i_A", "kappa_1_m", "state_V", "vdot_m_s"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sol, name))
    assert back.meta == sol.meta
    with pytest.raises(Exception, match="outside the beam"):
        sol.displacement_at(1.0)


def test_response_fast_path_equals_solve(paper_sheet):
    s = NativeSolver(ActuatorModel(paper_sheet).discretise(10))
    t = time_grid(20.0, 1e-2)
    w = SquareWave(1.0, 0.1)
    r = s.response(w, t, ["current_A", "tip_displacement_m"])
    sol = s.solve(w, t)
    # same computation, other output stacking: equal to round-off
    np.testing.assert_allclose(r["current_A"][0], sol.current_A, rtol=1e-12, atol=1e-12 * np.abs(sol.current_A).max())
    np.testing.assert_allclose(r["tip_displacement_m"][0], sol.tip_displacement_m, rtol=1e-12,
                               atol=1e-12 * np.abs(sol.tip_displacement_m).max())


def test_single_cell_model_runs(paper):
    sol = NativeSolver(ActuatorModel(paper).discretise(1)).solve(SquareWave(1.5, 0.1), time_grid(5.0, 1e-2))
    # uniform curvature over the whole beam: quasi-static tip = kappa L^2 / 2
    L, h = paper.geometry.length_m, paper.geometry.thickness_m
    q = sol.q_C[0, -1]
    kappa = 2 * paper.coupling.strain_to_charge_m3_C * q / paper.geometry.volume_m3 / h
    # the beam lags the still-rising charge by ~(dq/dt / q) 2 gamma / omega1^2 ~ 2e-5 (dynamic, not an error)
    assert sol.tip_displacement_m[-1] == pytest.approx(kappa * L**2 / 2, rel=1e-4)
    assert sol.v_m.shape == (2, sol.t_s.size)
