"""Segment (closed-form) evaluation of the modal solver against the previous recursion.

``ModalSystem.simulate`` evaluates drives that are linear over many grid points segment by
segment (one closed form per mode, all samples at once).  It must reproduce, to 1e-12 of
each output's peak, what the per-step recursion (lfilter on runs of equal steps) gave
before: a frozen copy of that implementation is kept here (``reference_*``), and a third,
independent computation steps the physical state equations with ``scipy.linalg.expm``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.waveforms import PiecewiseLinear, SineWave, SquareWave
from pyactuator.solvers.modal import ModalSystem, diagonalise_cascade, linear_knots, uniform_fill
from pyactuator.solvers.native import (
    NativeSolver,
    deflection_readout_plan,
    drive_on_grid,
    mechanical_blocks,
    time_grid,
)

NAMES = ["current_A", "tip_displacement_m"]
TOL = 1e-12          # of each output's peak
EFFECTS = [(), ("strain_lag",), ("ion_diffusion",), ("surface_resistance",),
           ("leakage", "strain_lag"), ("contact_resistance", "ion_diffusion"), ("timoshenko",),
           ("large_deflection",)]


# ----------------------------------------------------------------------------------------
# Frozen copy of the previous implementation (pyactuator 2026-05, before the segment path)
def _reference_phi(s):
    s = np.asarray(s, dtype=complex)
    small = np.abs(s) < 1e-3
    ss = np.where(small, 1.0, s)
    em1 = np.expm1(ss)
    phi1 = np.where(small, 1 + s / 2 + s * s / 6 + s**3 / 24, em1 / ss)
    phi2 = np.where(small, 0.5 + s / 6 + s * s / 24 + s**3 / 120, (em1 - ss) / (ss * ss))
    return phi1, phi2


def _reference_coefficients(lam, h):
    s = lam * h
    phi1, phi2 = _reference_phi(s)
    return np.exp(s), h * (phi1 - phi2), h * phi2


def _reference_pairs(lam, B):
    scale = np.abs(lam) + 1e-300
    real = np.abs(lam.imag) <= 1e-12 * scale
    upper = np.flatnonzero(lam.imag > 1e-12 * scale)
    lower = np.flatnonzero(lam.imag < -1e-12 * scale)
    keep, weight = list(np.flatnonzero(real)), [1.0] * int(real.sum())
    ok = upper.size == lower.size
    if ok and upper.size:
        d = np.abs(lam[upper][:, None] - np.conj(lam[lower])[None, :])
        match = lower[np.argmin(d, axis=1)]
        ok = (np.unique(match).size == match.size
              and np.allclose(lam[match], np.conj(lam[upper]), rtol=1e-9, atol=0)
              and np.allclose(B[match], np.conj(B[upper]), rtol=1e-7, atol=1e-300 + 1e-12 * np.abs(B).max()))
    if ok:
        keep += list(upper)
        weight += [2.0] * upper.size
    else:
        keep, weight = list(range(lam.size)), [1.0] * lam.size
    order = np.argsort(keep, kind="stable")
    return np.asarray(keep)[order], np.asarray(weight)[order]


def _reference_filter_run(Z, X, rs, re, p, g0, g1):
    from scipy.signal import lfilter

    shared = X.shape[0] == 1
    for j in range(p.size):
        x = X[0 if shared else j, rs:re + 1]
        zi = [Z[j, rs] - g1[j] * x[0]]
        Z[j, rs:re + 1] = lfilter([g1[j], g0[j]], [1.0, -p[j]], x, zi=zi)[0]


def reference_simulate(system: ModalSystem, t, u, C, chunk: int = 96) -> np.ndarray:
    """``ModalSystem.simulate`` as it was: the exact step over every grid interval."""
    t = np.asarray(t, dtype=float)
    u = np.atleast_2d(np.asarray(u, dtype=float))
    n_t = t.size
    out = np.zeros((C.shape[0], n_t))
    if n_t < 2 or system.lam.size == 0:
        return out
    h = np.diff(t)
    key = np.round(h / h.max() * 1e9).astype(np.int64)
    classes, first, inv = np.unique(key, return_index=True, return_inverse=True)
    h_class = h[first]
    change = np.flatnonzero(np.diff(inv)) + 1
    runs = list(zip(np.r_[0, change], np.r_[change, inv.size]))
    keep, weight = _reference_pairs(system.lam, system.B)
    Cw = C[:, keep] * weight[None, :]
    lam_all, B_all = system.lam[keep], system.B[keep]
    is_real = np.abs(lam_all.imag) <= 1e-12 * (np.abs(lam_all) + 1e-300)
    for group, dtype in ((np.flatnonzero(is_real), float), (np.flatnonzero(~is_real), complex)):
        for a in range(0, group.size, chunk):
            sel = group[a:a + chunk]
            lam = lam_all[sel] if dtype is complex else lam_all[sel].real.astype(complex)
            Bsel = B_all[sel] if dtype is complex else B_all[sel].real
            if u.shape[0] == 1:
                X, gain = u, Bsel[:, 0]
            else:
                X = Bsel.real @ u if dtype is float else (Bsel.real @ u + 1j * (Bsel.imag @ u))
                gain = None
            coeffs = [tuple(c if dtype is complex else c.real for c in _reference_coefficients(lam, hc))
                      for hc in h_class]
            Z = np.zeros((sel.size, n_t), dtype=dtype)
            for rs, re in runs:
                p, g0, g1 = coeffs[inv[rs]]
                if gain is not None:
                    g0, g1 = g0 * gain, g1 * gain
                if re - rs >= 24:
                    _reference_filter_run(Z, X, rs, re, p, g0, g1)
                else:
                    z = Z[:, rs]
                    for n in range(rs, re):
                        z = p * z + g0 * X[:, n] + g1 * X[:, n + 1]
                        Z[:, n + 1] = z
            out += Cw[:, sel].real @ Z.real
            if dtype is complex:
                out -= Cw[:, sel].imag @ Z.imag
    return out


def reference_merged_grid(t_out, breakpoints):
    t_out = np.asarray(t_out, dtype=float)
    bp = np.asarray(breakpoints, dtype=float)
    bp = np.unique(bp[(bp > 0) & (bp < t_out[-1])])
    tol = 1e-9 * t_out[-1]
    j = np.clip(np.searchsorted(t_out, bp), 1, t_out.size - 1)
    near = np.minimum(np.abs(bp - t_out[j - 1]), np.abs(t_out[j] - bp))
    bp = bp[near > tol]
    if bp.size:
        bp = bp[np.r_[True, np.diff(bp) > tol]]
    start = [] if t_out[0] == 0.0 else [0.0]
    if not bp.size:
        grid = np.r_[start, t_out] if start else t_out
        return grid, np.arange(len(start), grid.size)
    grid = np.sort(np.concatenate([start, t_out, bp]))
    return grid, np.searchsorted(grid, t_out)


def reference_response(solver: NativeSolver, wave, t_s, outputs) -> dict:
    """``NativeSolver.response`` as it was."""
    grid, idx = reference_merged_grid(t_s, wave.breakpoints(float(np.max(t_s))))
    V = wave(grid)
    inner, finish = deflection_readout_plan(solver.disc, outputs)
    C, D, slices = solver.output_matrix(inner)
    Y = reference_simulate(solver.system, grid, V[None, :], C)[:, idx] + D[:, None] * V[idx][None, :]
    out = finish({n: Y[s] for n, s in zip(inner, slices)})
    out["voltage_V"] = V[idx]
    return out


# ----------------------------------------------------------------------------------------
def square_drive(amplitude_V=1.5, half_period_s=5.0, duration_s=31.0, ramp_s=1e-6, first_s=1.005):
    """A measured-style drive: 0 V rest, then a square wave whose switches are ``ramp_s``
    ramps starting between output samples."""
    t, v, level = [0.0], [0.0], amplitude_V
    for k in range(int(duration_s / half_period_s) + 1):
        s = first_s + k * half_period_s
        if s >= duration_s:
            break
        t += [s - ramp_s, s]
        v += [v[-1], level]
        level = -level
    return PiecewiseLinear(np.r_[t, duration_s + 1.0], np.r_[v, v[-1]])


def grid_of(kind: str, duration_s: float = 31.0, step_s: float = 1e-2) -> np.ndarray:
    """Output times: ``uniform`` (a record), ``jittered`` (non-uniform, not from 0), ``mixed``
    (two step sizes and a gap)."""
    t = time_grid(duration_s, step_s)
    if kind == "uniform":
        return t
    rng = np.random.default_rng(1)
    if kind == "jittered":
        return np.sort(t[1:] + rng.uniform(-0.4, 0.4, t.size - 1) * step_s)
    fine = np.arange(0.0, 2.0, step_s / 7)
    return np.r_[fine, np.arange(2.0, 12.0, step_s), np.arange(12.5, duration_s, 3 * step_s)]


def peak_errors(a: dict, b: dict, names=NAMES) -> dict:
    return {n: float(np.max(np.abs(np.asarray(a[n]) - np.asarray(b[n]))) / np.max(np.abs(b[n]))) for n in names}


#: (grid, cells, effects) compared: every combination, except N = 40 on non-uniform grids,
#: where the first two effect sets suffice.
RECURSION_CASES = [(grid, cells, effects) for grid in ("uniform", "jittered", "mixed") for cells in (1, 3, 10, 40)
                   for effects in EFFECTS if not (cells == 40 and grid != "uniform" and effects not in EFFECTS[:2])]


@pytest.mark.parametrize("grid, cells, effects", RECURSION_CASES,
                         ids=[f"{g}-{c}-{'+'.join(e) or 'none'}" for g, c, e in RECURSION_CASES])
def test_response_equals_previous_recursion(paper_sheet, effects, cells, grid):
    solver = NativeSolver(ActuatorModel(paper_sheet, list(effects)).discretise(cells))
    wave, t = square_drive(), grid_of(grid)
    out = solver.response(wave, t, NAMES)
    ref = reference_response(solver, wave, t, NAMES)
    errors = peak_errors(out, ref)
    assert max(errors.values()) < TOL, errors
    np.testing.assert_array_equal(out["voltage_V"], ref["voltage_V"])


def test_measured_record_equals_previous_recursion():
    """The issue's case: a stored 31 s record at 100 Hz (breakpoint at every sample)."""
    from pyactuator.io.measurement import read_measurement
    from pyactuator.model.parameters import load_parameters

    root = Path(__file__).parents[1] / "independent" / "records" / "control"
    m = read_measurement(f"{root}/seed0.csv")
    p = load_parameters(f"{root}/params.toml")
    wave = m.sampled_drive("auto").waveform()
    for effects in EFFECTS[:4]:
        solver = NativeSolver(ActuatorModel(p, list(effects)).discretise(10))
        errors = peak_errors(solver.response(wave, m.t_s, NAMES), reference_response(solver, wave, m.t_s, NAMES))
        assert max(errors.values()) < TOL, (effects, errors)


def test_dropped_samples_equal_previous_recursion():
    """The stored record with 3 % of its samples dropped at random (a DAQ that loses samples):
    the recursion runs on the grid filled to its uniform superset (modal.uniform_fill) and
    must give the previous recursion's values at the kept samples (measured 2.5e-15 of the
    peak on a 25 000-sample grid, benchmarks/bench_modal_grid.py)."""
    from pyactuator.io.measurement import read_measurement
    from pyactuator.model.parameters import load_parameters

    root = Path(__file__).parents[1] / "independent" / "records" / "control"
    m = read_measurement(f"{root}/seed0.csv")
    keep = np.random.default_rng(3).random(m.t_s.size) > 0.03
    keep[[0, -1]] = True
    t = m.t_s[keep]
    wave = PiecewiseLinear(t, m.voltage_V[keep])
    assert uniform_fill(t) is not None and uniform_fill(t)[1].size == t.size
    for effects in EFFECTS[:4]:
        solver = NativeSolver(ActuatorModel(load_parameters(f"{root}/params.toml"), list(effects)).discretise(10))
        errors = peak_errors(solver.response(wave, t, NAMES), reference_response(solver, wave, t, NAMES))
        assert max(errors.values()) < TOL, (effects, errors)


def test_uniform_fill_only_fills_dropped_samples():
    t = time_grid(10.0, 1e-2)
    assert uniform_fill(t) is None                            # nothing dropped
    assert uniform_fill(grid_of("jittered")) is None          # steps not multiples of one
    assert uniform_fill(grid_of("mixed")) is None             # filling would add far more samples
    full, idx = uniform_fill(np.delete(t, [5, 6, 400]))
    np.testing.assert_allclose(full, t, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(idx, np.delete(np.arange(t.size), [5, 6, 400]))


@pytest.mark.parametrize("wave", [SquareWave(1.5, 0.1), SquareWave(1.0, 3.0, rise_time_s=0.02),
                                  SineWave(1.0, 0.7)], ids=["square", "fast-ramps", "sine"])
def test_solution_fields_equal_previous_recursion(paper_sheet, wave):
    solver = NativeSolver(ActuatorModel(paper_sheet, ["strain_lag"]).discretise(3))
    t = time_grid(4.0, 2e-3)
    names = ["current_A", "tip_displacement_m", "u_V", "i_A", "q_C", "v_m", "kappa_1_m", "vdot_m_s", "state_V"]
    errors = peak_errors(solver.response(wave, t, names), reference_response(solver, wave, t, names), names)
    assert max(errors.values()) < TOL, errors


# ----------------------------------------------------------------------------------------
def expm_outputs(disc, wave, t_out) -> dict:
    """Independent reference: exact first-order-hold steps of dx/dt = A x + B V with the
    matrix exponential of the augmented matrix, on outputs + breakpoints."""
    from scipy.linalg import expm

    A, B, _ = disc.state_space()
    n = A.shape[0]
    grid, idx = reference_merged_grid(t_out, wave.breakpoints(float(t_out[-1])))
    V = wave(grid)
    cache: dict = {}
    x, X = np.zeros(n), np.zeros((n, grid.size))
    for k in range(grid.size - 1):
        h = grid[k + 1] - grid[k]
        key = round(h, 15)
        if key not in cache:
            M = np.zeros((n + 2, n + 2))
            M[:n, :n], M[:n, n], M[n, n + 1] = A * h, B * h, 1.0
            cache[key] = expm(M)
        E = cache[key]
        x = E[:n, :n] @ x + E[:n, n] * V[k] + E[:n, n + 1] * (V[k + 1] - V[k])
        X[:, k + 1] = x
    layout = disc.state_layout
    R, D = disc.electrical_readouts()["current_A"]
    tip = np.asarray(disc.beam.displacement_operator)[-1] @ X[layout.displacements]
    return {"current_A": (R @ X[layout.electrical] + D[:, None] * V)[0, idx], "tip_displacement_m": tip[idx]}


@pytest.mark.parametrize("effects", [(), ("strain_lag",), ("surface_resistance", "ion_diffusion")],
                         ids=lambda e: "+".join(e) or "none")
@pytest.mark.parametrize("cells", [1, 3])
def test_response_equals_matrix_exponential_stepping(paper_sheet, effects, cells):
    disc = ActuatorModel(paper_sheet, list(effects)).discretise(cells)
    wave, t = square_drive(duration_s=6.0, half_period_s=1.0, first_s=0.3333), grid_of("mixed", 6.0)
    out = NativeSolver(disc).response(wave, t, NAMES)
    # expm stepping is itself accurate to ~1e-10 here (rounding over many steps of stiff modes)
    errors = peak_errors(out, expm_outputs(disc, wave, t))
    assert max(errors.values()) < 1e-8, errors


# ----------------------------------------------------------------------------------------
def scalar_system(lam: np.ndarray, b: np.ndarray) -> ModalSystem:
    return ModalSystem(np.asarray(lam, complex), np.asarray(b, complex)[:, None],
                       [np.zeros((len(lam), 0), complex)], [0])


def test_slow_and_zero_modes_use_the_phi_form():
    """lam = 0 (an integrator), lam ~ 0 and slow oscillations: the split form would cancel."""
    lam = np.array([0.0, -1e-12, -1e-4, -3e-3 + 2e-3j, -3e-3 - 2e-3j, -1.0, -5e3])
    b = np.array([1.0, 2.0, -1.0, 1 + 1j, 1 - 1j, 0.5, 4.0])
    system = scalar_system(lam, b)
    C = np.array([[1.0, 1.0, 1.0, 0.5 - 0.25j, 0.5 + 0.25j, 1.0, 1.0]])
    t = np.r_[0.0, np.sort(np.random.default_rng(3).uniform(0, 20, 400)), 20.0]
    wave = PiecewiseLinear([0.0, 0.5, 0.5 + 1e-6, 7.0, 7.3, 30.0], [0.0, 0.0, 1.0, 1.0, -2.0, -2.0])
    grid, _ = reference_merged_grid(t, wave.breakpoints(20.0))
    V = wave(grid)[None, :]
    out = system.simulate(grid, V, C, method="segments")
    ref = reference_simulate(system, grid, V, C)
    assert np.max(np.abs(out - ref)) < TOL * np.max(np.abs(ref))
    # the integrator alone against its closed form: integral of the drive
    integral = np.r_[0.0, np.cumsum(np.diff(grid) * (V[0, 1:] + V[0, :-1]) / 2)]
    one = system.simulate(grid, V, np.eye(7)[:1].astype(complex), method="segments")[0]
    assert np.max(np.abs(one - integral)) < 1e-13 * np.max(np.abs(integral))


def test_multi_input_chain_equals_previous_recursion(paper_sheet):
    """Co-simulation's beam chain: N charge inputs, piecewise linear with shared knots."""
    disc = ActuatorModel(paper_sheet, ["strain_lag"]).discretise(6)
    blocks, ro = mechanical_blocks(disc, source=None, first=0)
    system = diagonalise_cascade(blocks)
    C = np.vstack([system.readout(ro[n].block, ro[n].R) for n in ("tip_displacement_m", "kappa_1_m")])
    t = np.linspace(0.0, 3.0, 3001)
    q = np.outer(np.linspace(1e-3, 2e-3, 6), np.interp(t, [0, 0.4, 0.4001, 2.0, 2.5, 3.0], [0, 0, 1, 1, -1, -1]))
    out = system.simulate(t, q, C, method="segments")
    ref = reference_simulate(system, t, q, C)
    assert np.max(np.abs(out - ref)) < TOL * np.max(np.abs(ref))


def test_one_segment_per_step_still_exact(paper_sheet):
    """Forced on a sine (every grid point a knot) the segment path equals the recursion."""
    solver = NativeSolver(ActuatorModel(paper_sheet).discretise(4))
    t = time_grid(2.0, 5e-3)
    u = SineWave(1.0, 1.3)(t)[None, :]
    C = solver.output_matrix(NAMES)[0]
    out = solver.system.simulate(t, u, C, method="segments")
    ref = reference_simulate(solver.system, t, u, C)
    assert np.max(np.abs(out - ref)) < TOL * np.max(np.abs(ref))
    assert linear_knots(t, u).size == t.size     # auto picks the recursion here
    np.testing.assert_allclose(solver.system.simulate(t, u, C), ref, rtol=0, atol=TOL * np.max(np.abs(ref)))


def test_equal_eigenvalues_merge_exactly():
    """Identical cells give equal electrical eigenvalues; merged, they respond as before."""
    lam = np.array([-0.7, -0.7, -0.7, -2.0, -2.0])
    system = scalar_system(lam, [1.0, -2.0, 0.5, 3.0, 1.0])
    assert system._segment_modes().lam.size == 2
    t = time_grid(10.0, 0.01)
    u = square_drive(duration_s=10.0, half_period_s=2.0)(t)[None, :]
    C = np.random.default_rng(0).normal(size=(3, 5)).astype(complex)
    ref = reference_simulate(system, t, u, C)
    assert np.max(np.abs(system.simulate(t, u, C) - ref)) < TOL * np.max(np.abs(ref))


def test_linear_knots_find_every_kink_and_bound_the_chords():
    t = np.linspace(0.0, 10.0, 1001)
    corners = ([0.0, 1.234, 1.2341, 5.0, 5.015, 9.0, 10.0], [0.0, 0.0, 2.0, 2.0, -1.0, -1.0, 3.0])
    u = np.interp(t, *corners)
    k = linear_knots(t, u)
    # plateaus and short ramps: a knot next to every corner, few others
    assert k[0] == 0 and k[-1] == t.size - 1 and k.size <= 2 * len(corners[0])
    # a long sampled ramp (slopes equal only to rounding) may get extra knots: never too few
    u[900:] = np.linspace(-1.0, 3.0, 101)
    for u_ in (u, np.interp(t, *corners)):
        k = linear_knots(t, u_)
        for a, b in zip(k[:-1], k[1:]):
            chord = np.interp(t[a:b + 1], [t[a], t[b]], [u_[a], u_[b]])
            assert np.max(np.abs(chord - u_[a:b + 1])) <= 1e-14 * np.max(np.abs(u_)) + 1e-15
    assert linear_knots(t, np.zeros_like(t)).tolist() == [0, t.size - 1]


def test_drive_on_grid_is_reused_and_leaves_the_caller_alone():
    wave, t = square_drive(duration_s=10.0), time_grid(10.0, 0.01)
    first = drive_on_grid(wave, t)
    assert drive_on_grid(wave, t.copy()) is first
    t2 = t.copy()
    t2[5] += 1e-3
    assert drive_on_grid(wave, t2) is not first
    assert drive_on_grid(square_drive(duration_s=10.0), t) is not first     # another object
    assert t.flags.writeable and t2.flags.writeable
    no_breakpoints = SineWave(1.0, 1.0)
    d = drive_on_grid(no_breakpoints, t)
    assert d.grid is not t and t.flags.writeable
