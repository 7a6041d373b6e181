"""Non-linear solver path: reproduces the modal solver, matches ngspice's behavioural capacitor."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator import Simulation, SquareWave, StepWave
from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.actuator import ActuatorModel
from pyactuator.solvers.native import NativeSolver, time_grid
from pyactuator.solvers.nonlinear import NonlinearSolver
from pyactuator.spice.netlist import transient_deck

NAMES = ["current_A", "tip_displacement_m"]


def rel_err(a, b):
    return {n: float(np.max(np.abs(a[n] - b[n])) / np.max(np.abs(b[n]))) for n in NAMES}


@pytest.mark.parametrize("mechanics", ["modal", "ivp"])
@pytest.mark.parametrize("effects", [[], ["strain_lag", "ion_diffusion", "timoshenko", "leakage"]],
                         ids=["base", "lag+diffusion+timoshenko+leakage"])
def test_integration_reproduces_the_modal_solver_without_nonlinear_effects(paper_sheet, effects, mechanics):
    disc = ActuatorModel(paper_sheet, effects=effects).discretise(10)
    wave, t = SquareWave(1.5, 0.1), time_grid(10.0, 1e-3)
    names = NAMES + ["q_C", "v_m", "kappa_1_m", "u_V"]
    ref = NativeSolver(disc).response(wave, t, names)
    ivp = NonlinearSolver(disc, method="ivp", mechanics=mechanics).response(wave, t, names)
    for n in names:
        assert np.max(np.abs(ivp[n] - ref[n])) / np.max(np.abs(ref[n])) < 1e-6, n


def test_beta_zero_is_the_linear_model(paper_sheet):
    p = paper_sheet.with_effect_parameters("nonlinear_capacitance", beta_1_V2=0.0)
    disc = ActuatorModel(p, effects=["nonlinear_capacitance"]).discretise(10)
    assert disc.circuit.is_linear and not disc.model.is_linear
    solver = NonlinearSolver(disc)
    assert solver._modal is None                      # the effect is declared non-linear: integrated
    wave, t = SquareWave(1.5, 0.1), time_grid(6.0, 1e-3)
    ref = NativeSolver(ActuatorModel(paper_sheet).discretise(10)).response(wave, t, NAMES)
    assert max(rel_err(solver.response(wave, t, NAMES), ref).values()) < 1e-6


def test_plateau_charge_grows_faster_than_linearly(paper):
    beta = 0.2
    p = paper.with_effect_parameters("nonlinear_capacitance", beta_1_V2=beta)
    solver = NonlinearSolver(ActuatorModel(p, effects=["nonlinear_capacitance"]).discretise(4))
    C0, t = paper.electrochemical.capacitance_F, np.r_[0.0, np.geomspace(1e-4, 40.0, 3000)]
    charges = []
    for V in (0.5, 1.0, 2.0):
        out = solver.response(StepWave(V), t, ["q_C", "current_A"])
        q = out["q_C"][:, -1].sum()
        assert q == pytest.approx(C0 * (V + beta * V**3 / 3), rel=1e-6)   # Q(V) = C0 (V + beta V^3 / 3)
        from scipy.integrate import trapezoid
        assert trapezoid(out["current_A"][0], t) == pytest.approx(q, rel=1e-5)   # current readout consistent
        charges.append(q / V)
    assert charges[0] < charges[1] < charges[2]


@needs_ngspice
@pytest.mark.parametrize("effects", [["nonlinear_capacitance"],
                                     ["nonlinear_capacitance", "surface_resistance", "strain_lag", "large_deflection"]],
                         ids=["alone", "with_sheet_lag_large_deflection"])
def test_nonlinear_solver_matches_ngspice_behavioural_capacitor(paper, effects):
    from pyactuator.solvers.cosim import CoSimulation

    p = paper.with_effect_parameters("nonlinear_capacitance", beta_1_V2=0.3)
    disc = ActuatorModel(p, effects=effects).discretise(10)
    assert "C='" in transient_deck(disc.circuit, SquareWave(1.5, 0.1), 1.0, 1e-3)
    wave, t = SquareWave(1.5, 0.1), time_grid(6.0, 1e-3)
    a = NonlinearSolver(disc).solve(wave, t)
    b = CoSimulation(disc).solve(wave, t)
    for n in NAMES + ["q_C"]:
        x, y = getattr(a, n), getattr(b, n)
        assert np.max(np.abs(x - y)) / np.max(np.abs(x)) < 1e-5, n


def test_simulation_facade_routes_nonlinear_models(paper):
    sim = Simulation(paper, effects=["nonlinear_capacitance"])
    assert isinstance(sim.solver, NonlinearSolver)
    sol = sim.solve(SquareWave(1.5, 0.5), duration_s=2.0)
    assert sol.solver == "nonlinear-radau" and sol.has_fields
    linear = Simulation(paper).solve(SquareWave(1.5, 0.5), duration_s=2.0)
    assert np.abs(sol.q_C).max() > 1.002 * np.abs(linear.q_C).max()       # default beta = 0.1 1/V^2
    fast = sim.solver.response(SquareWave(1.5, 0.5), sol.t_s, NAMES)
    assert np.allclose(fast["current_A"][0], sol.current_A, rtol=0, atol=1e-12)
    # an output non-linearity alone keeps the exact modal solver
    ld = Simulation(paper, effects=["large_deflection"])
    assert isinstance(ld.solver, NativeSolver)
    assert ld.solve(SquareWave(1.5, 0.5), duration_s=1.0).solver == "native"


def test_capacitance_law_that_turns_negative_is_reported(paper):
    p = paper.with_effect_parameters("nonlinear_capacitance", beta_1_V2=-0.1)
    solver = NonlinearSolver(ActuatorModel(p, effects=["nonlinear_capacitance"]).discretise(4))
    with pytest.raises(SimulationError, match=r"capacitance of node c\d became .* beta_1_V2"):
        solver.response(StepWave(4.0), time_grid(20.0, 1e-2), NAMES)
    with pytest.raises(ParameterError, match="method"):
        NonlinearSolver(solver.disc, method="euler")
    with pytest.raises(ParameterError, match="mechanics"):
        NonlinearSolver(solver.disc, mechanics="rigid")


def test_modal_mechanics_matches_full_integration_with_a_nonlinear_effect(paper_sheet):
    p = paper_sheet.with_effect_parameters("nonlinear_capacitance", beta_1_V2=0.3)
    disc = ActuatorModel(p, effects=["nonlinear_capacitance", "strain_lag"]).discretise(10)
    wave, t = SquareWave(1.5, 0.1), time_grid(6.0, 1e-3)
    modal = NonlinearSolver(disc).response(wave, t, NAMES)
    full = NonlinearSolver(disc, mechanics="ivp").response(wave, t, NAMES)
    assert max(rel_err(modal, full).values()) < 1e-6
