"""Linear maps of the power bookkeeping (pyactuator.analysis.power_model): derivatives from the state
equations, refusals of what it does not describe."""

from __future__ import annotations

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.analysis.power import analyse, simulate_for_energy
from pyactuator.analysis.power_model import PowerModel
from pyactuator.errors import ParameterError, SimulationError
from pyactuator.solvers.native import NativeSolver, time_grid


def test_stored_power_is_analytic_not_differenced(paper_sheet):
    """P_st = C w dw/dt with dw/dt from the state equations: its integral is the stored energy."""
    sol, an = simulate_for_energy(paper_sheet, pa.SquareWave(1.5, 0.5), 3.0, 1e-3, cells=4)
    disc = sol.disc
    A, B, _ = disc.state_space()
    pm = PowerModel(disc)
    X = pm.states(sol)
    xdot = A @ X + np.outer(B, sol.voltage_V)
    ns = len(disc.mna.state_nodes)
    P = np.sum(disc.mna.C_s[:, None] * X[:ns] * xdot[:ns], axis=0)
    np.testing.assert_allclose(an.electrical.stored_W, P, atol=1e-12 * np.max(np.abs(P)))
    F = pm.fields(np.vstack([X, sol.voltage_V]))
    rows = np.max(np.abs(xdot), axis=1, keepdims=True)
    assert np.all(np.abs(F["xdot"] - xdot) <= 1e-9 * rows)


def test_refusals(paper, paper_sheet):
    with pytest.raises(SimulationError, match="linear"):
        PowerModel(pa.ActuatorModel(paper, ("nonlinear_capacitance",)).discretise(3))
    with pytest.raises(ParameterError, match="Euler-Bernoulli"):
        PowerModel(pa.ActuatorModel(paper, ("timoshenko",)).discretise(3))
    with pytest.raises(ParameterError, match="port"):
        PowerModel(pa.ActuatorModel(paper).discretise(3), "gy")
    disc = pa.ActuatorModel(paper_sheet).discretise(3)
    sol = NativeSolver(disc).solve(pa.SquareWave(1.5, 0.5), time_grid(1.0, 1e-2), fields=False)
    with pytest.raises(ParameterError, match="fields"):
        analyse(sol)
    with pytest.raises(ParameterError, match="integration"):
        analyse(sol, integration="simpson")
