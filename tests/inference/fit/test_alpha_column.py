"""The exact d(residual)/d(ln alpha) column of the fit's Jacobian (no model evaluation) against a
central difference, for a linear model and for the circuit-only non-linearity
nonlinear_capacitance, on an independent record (tests/independent, another simulator)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pyactuator.inference.fit import Instrument, _files
from pyactuator.inference.fit.parameters import resolve_free
from pyactuator.inference.fit.problem import FitProblem
from pyactuator.io.measurement import read_measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import load_parameters
from pyactuator.solvers import FIT_NONLINEAR_OPTIONS

RECORDS = Path(__file__).resolve().parents[2] / "independent" / "records"
FREE = ["capacitance_F", "strain_to_charge_m3_C"]


def _problem(effects: list[str]) -> FitProblem:
    m = read_measurement(RECORDS / "nonlinear_capacitance" / "seed0.csv")
    model = ActuatorModel(load_parameters(RECORDS / "nonlinear_capacitance" / "params.toml"), effects)
    fps = resolve_free(model, FREE, None, None)
    files = _files([m], model, None, [{}], None, None, Instrument(), [])
    return FitProblem(files, model, fps, Instrument(), 6, "centred",
                      {} if model.is_linear else FIT_NONLINEAR_OPTIONS, [])


@pytest.mark.parametrize("effects", [[], ["nonlinear_capacitance"]], ids=["linear", "nonlinear_capacitance"])
def test_alpha_column_is_the_derivative(effects):
    """The central difference of step h = 1e-4 in ln alpha differs from the exact column by its
    own truncation error h^2 / 6 = 1.67e-9 of the column's norm (the displacements are
    proportional to e^{ln alpha}); measured 1.666e-9 (linear) and 1.667e-9 (non-linear), also
    h^2 / 6 at h = 1e-3 (1.6667e-7): the column is exact."""
    problem = _problem(effects)
    i = problem.alpha_index
    assert i is not None
    x = problem.start()
    base = problem.evaluate(x)
    exact = problem.alpha_column(base)
    h = 1e-4
    up, down = x.copy(), x.copy()
    up[i] += h
    down[i] -= h
    numeric = (problem.evaluate(up).residual - problem.evaluate(down).residual) / (2 * h)
    assert np.linalg.norm(exact - numeric) <= 2e-8 * np.linalg.norm(exact)


def test_output_non_linearity_has_no_alpha_column():
    """large_deflection bends the readout non-linearly: the displacement is not proportional to alpha."""
    model = ActuatorModel(load_parameters(RECORDS / "control" / "params.toml"), ["large_deflection"])
    assert not model.displacement_scales_with_alpha
    assert ActuatorModel(model.params, ["nonlinear_capacitance"]).displacement_scales_with_alpha
