"""Fast non-linear path (circuit alone by collocation, one cell when cells are identical,
exact modal beam) against the full integration of the physical state vector."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import preset
from pyactuator.model.waveforms import PiecewiseLinear
from pyactuator.solvers import FIT_NONLINEAR_OPTIONS
from pyactuator.solvers.native import time_grid
from pyactuator.solvers.nonlinear import NonlinearSolver, node_lumping

NAMES = ["current_A", "tip_displacement_m"]


def square_drive(amplitude_V: float, half_period_s: float, duration_s: float, ramp_s: float = 1e-6):
    """A measured-style square drive: PiecewiseLinear plateaus joined by ``ramp_s`` ramps."""
    t, v, level = [0.0], [0.0], amplitude_V
    for k in range(1, int(duration_s / half_period_s) + 1):
        s = k * half_period_s - 0.5 * half_period_s
        t += [s - ramp_s, s]
        v += [v[-1], level]
        level = -level
    return PiecewiseLinear(np.r_[t, duration_s + 1.0], np.r_[v, v[-1]])


def peak_errors(a: dict, b: dict) -> dict:
    """Largest deviation of each output as a fraction of the reference's peak."""
    return {n: float(np.max(np.abs(a[n] - b[n])) / np.max(np.abs(b[n]))) for n in NAMES}


_REFERENCES: dict = {}


def _full_integration(sheet: float) -> dict:
    """The full state vector (circuit + beam) at rtol 1e-10 on the 6 s square drive, once per
    sheet resistance (shared by the tests that compare against it)."""
    if sheet not in _REFERENCES:
        params = preset("paper-9375x2000x200").with_effect_parameters("nonlinear_capacitance", beta_1_V2=0.3)
        disc = ActuatorModel(params.replace(sheet_resistance_ohm_sq=sheet), ["nonlinear_capacitance"]).discretise(10)
        wave, t = square_drive(1.5, 2.0, 6.0), time_grid(6.0, 1e-2)
        _REFERENCES[sheet] = NonlinearSolver(disc, mechanics="ivp", rtol=1e-10).response(wave, t, NAMES)
    return _REFERENCES[sheet]


@pytest.fixture
def beta_params(paper):
    return paper.with_effect_parameters("nonlinear_capacitance", beta_1_V2=0.3)


def test_identical_cells_are_integrated_as_one(beta_params):
    solver = NonlinearSolver(ActuatorModel(beta_params, ["nonlinear_capacitance"]).discretise(10))
    assert solver.circuit.B.size == 1 and solver.lump.shape == (10, 1)
    assert np.array_equal(node_lumping(solver.electrical), np.zeros(10, dtype=int))


def test_sheet_resistance_keeps_every_cell(beta_params):
    p = beta_params.replace(sheet_resistance_ohm_sq=20.0)
    solver = NonlinearSolver(ActuatorModel(p, ["nonlinear_capacitance"]).discretise(10))
    assert solver.circuit is solver.electrical                     # no one-cell shortcut
    assert np.array_equal(solver.lump, np.eye(10))
    assert len(set(node_lumping(solver.electrical).tolist())) == 10


@pytest.mark.parametrize("sheet", [0.0, 20.0], ids=["identical_cells", "sheet_resistance"])
def test_fast_path_matches_the_full_integration(beta_params, sheet):
    """Fit options (rtol 1e-6) vs the full state vector (circuit + beam) at rtol 1e-10: <= 1e-6 of the peak."""
    disc = ActuatorModel(beta_params.replace(sheet_resistance_ohm_sq=sheet), ["nonlinear_capacitance"]).discretise(10)
    wave, t = square_drive(1.5, 2.0, 6.0), time_grid(6.0, 1e-2)
    ref = _full_integration(sheet)
    fast = NonlinearSolver(disc, **FIT_NONLINEAR_OPTIONS)
    out = fast.response(wave, t, NAMES)
    assert fast.last_stats["lumped_states"] == (1 if sheet == 0 else 10)
    assert fast.last_stats.get("plateaus", 0) == (4 if sheet == 0 else 0)     # closed form on one node
    assert max(peak_errors(out, ref).values()) < 1e-6


@pytest.mark.parametrize("sheet", [0.0, 20.0], ids=["identical_cells", "sheet_resistance"])
def test_hermite_hold_error_follows_the_tolerance(beta_params, sheet):
    """At rtol 1e-8 the cubic Hermite hold of the charges keeps the tip within 2e-9 of the peak of
    the full integration at rtol 1e-10 (measured 2.0e-10 / 1.4e-10), on a grid of ~1.02 points per
    output time; the linear hold on a 1 ms grid (10 points per output time) stays at 7.6e-8 /
    6.9e-8, its h^2 / (8 tau^2) floor."""
    disc = ActuatorModel(beta_params.replace(sheet_resistance_ohm_sq=sheet), ["nonlinear_capacitance"]).discretise(10)
    wave, t = square_drive(1.5, 2.0, 6.0), time_grid(6.0, 1e-2)
    ref = _full_integration(sheet)
    errors = {}
    for hold in ("hermite", "linear"):
        solver = NonlinearSolver(disc, rtol=1e-8, hold=hold)
        errors[hold] = peak_errors(solver.response(wave, t, NAMES), ref)["tip_displacement_m"]
        if hold == "hermite":
            assert solver.last_stats["grid_points"] < 1.1 * t.size
    assert errors["hermite"] < 2e-9
    assert errors["linear"] > 2e-8          # the floor the Hermite hold removes


@pytest.mark.parametrize("beta, v0, V", [(0.3, -1.2, 1.5), (-0.1, 3.0, -3.0), (-0.05, 4.0, -4.0)])
def test_scalar_plateau_closed_form_matches_an_explicit_integrator(beta, v0, V):
    """One node, C(v) = C_s (1 + beta v^2), a constant drive: the separated closed form against
    scipy's DOP853 at rtol 1e-13 over 5 s = 3.7 RC (measured 5.8e-13 V for beta = 0.3; for the
    strongly falling capacitances of beta = -0.1 at 3 V (C(v_eq) = 0.1 C_s) and -0.05 at 4 V
    the plain Newton iteration used to stop unconverged, 3.5 V off; safeguarded 1.9e-12 and
    4.7e-12 V)."""
    from scipy.integrate import solve_ivp

    from pyactuator.solvers.nonlinear import ElectricalSystem, ScalarPlateau

    Cs, R = 2e-3, 650.0
    system = ElectricalSystem(np.array([[-1 / (R * Cs)]]), np.array([1 / (R * Cs)]), np.array([Cs]),
                              np.array([[0.0, beta * Cs]]), ["c0"])
    t = np.linspace(1.0, 6.0, 501)
    ref = solve_ivp(lambda s, y: system.rhs(s, y, V), (1.0, 6.0), [v0], method="DOP853", rtol=1e-13,
                    atol=1e-15, t_eval=t).y[0]
    assert np.max(np.abs(ScalarPlateau(system, V, 1.0, v0)(t)[0] - ref)) < 5e-11


def test_short_ramp_matches_collocation():
    """A 1 us switching ramp from -1.5 V to 1.5 V on one node with C(v) = C_s (1 + 0.3 v^2): the
    linearised solution against 8-stage collocation at rtol 1e-10: 1.3e-13 V, the second-order
    terms it leaves out (the node moves by 6.8e-7 V over the ramp; the bound is 1e-5 rtol x 1.5 V
    = 1.5e-11 V at rtol 1e-6); a 1 ms
    ramp is refused (h |J| = 7.7e-4 > 1e-5)."""
    from pyactuator.solvers.nonlinear import ElectricalSystem, ShortRamp, collocate, dense_values

    Cs, R = 2e-3, 650.0
    system = ElectricalSystem(np.array([[-1 / (R * Cs)]]), np.array([1 / (R * Cs)]), np.array([Cs]),
                              np.array([[0.0, 0.3 * Cs]]), ["c0"])
    a, b, u = 5.0, 5.0 + 1e-6, np.array([-1.4])

    def V(t):
        return -1.5 + 3.0 * (np.asarray(t) - a) / (b - a)

    ramp = ShortRamp.make(system, V, a, b, u, 1e-6)
    pieces, _, _ = collocate(system, V, a, b, u, 1e-10, np.array([1e-12]), 1e-6)
    t = np.linspace(a, b, 9)
    assert np.max(np.abs(ramp(t) - dense_values(pieces, t))) < 1.5e-12
    assert ShortRamp.make(system, V, a, a + 1e-3, u, 1e-6) is None


def test_one_cell_shortcut_is_exact(beta_params):
    disc = ActuatorModel(beta_params, ["nonlinear_capacitance", "strain_lag"]).discretise(6)
    wave, t = square_drive(1.5, 2.0, 4.0), time_grid(4.0, 1e-2)
    names = NAMES + ["q_C", "u_V"]
    one = NonlinearSolver(disc).response(wave, t, names)
    every = NonlinearSolver(disc, lumping=False).response(wave, t, names)
    for n in names:
        assert np.max(np.abs(one[n] - every[n])) <= 1e-9 * np.max(np.abs(every[n])), n


def test_unknown_hold_is_refused(beta_params):
    from pyactuator.errors import ParameterError

    with pytest.raises(ParameterError, match="hold = 'bogus': unknown; allowed: hermite, linear"):
        NonlinearSolver(ActuatorModel(beta_params, ["nonlinear_capacitance"]).discretise(4), hold="bogus")
