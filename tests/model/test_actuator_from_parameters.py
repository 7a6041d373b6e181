"""A parameter set's [effects.NAME] tables make those effects active in the Python API as on the
command line (ActuatorModel.from_parameters, Simulation(params)); ActuatorModel(params, effects)
takes its effects only from its argument."""

from __future__ import annotations

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.model.actuator import ActuatorModel


def _with_leakage():
    return pa.preset("paper-9375x2000x200").with_effect_parameters("leakage", leakage_resistance_ohm=4000.0)


def test_tables_are_active_from_parameters_and_in_simulation():
    params = _with_leakage()
    assert ActuatorModel.from_parameters(params).effect_names == ["leakage"]
    assert ActuatorModel(params).effect_names == []
    sim = pa.Simulation(params)
    assert sim.model.effect_names == ["leakage"]
    assert pa.Simulation(params, effects=()).model.effect_names == []
    t = np.linspace(0, 45, 46)
    leaky = sim.solve(pa.SquareWave(1.5, 0.01), t_s=t)
    plain = pa.Simulation(params, effects=()).solve(pa.SquareWave(1.5, 0.01), t_s=t)
    # 45 s (33 RC) into a 50 s half period only the steady current through the leakage, V / R_leak, flows
    assert leaky.current_A[-1] == pytest.approx(1.5 / 4000, rel=1e-9)
    assert abs(plain.current_A[-1]) < 1e-15 * 1.5 / 645 * 1e6
