"""Strain-to-charge ratio alpha (paper eqs. 3.2-3.3): round trips through the simulator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify import identify_coupling
from pyactuator.inference.identify.coupling import bending_strain
from pyactuator.io.measurement import Measurement


@pytest.mark.parametrize("strain", ["arc", "linear"])
def test_coupling_round_trip(paper_record, truth, within, strain):
    alpha = truth.coupling.strain_to_charge_m3_C
    c = identify_coupling(paper_record, truth, strain=strain)
    assert within(c.alpha_m3_C, c.alpha_uncertainty_m3_C, alpha, 0.01)
    assert len(c.swings) == 5
    assert all(abs(s.alpha_m3_C / alpha - 1) < 0.01 for s in c.swings)
    assert c.alpha_regression_m3_C == pytest.approx(alpha, rel=0.01)


def test_coupling_strain_is_a_fraction(paper_record, truth):
    c = identify_coupling(paper_record, truth)
    s = c.swings[0]
    g = truth.geometry
    # eq. 3.3 without the factor 100: a 320 um swing of a 9.375 mm beam is a strain of ~7e-4
    assert abs(s.strain) == pytest.approx(g.thickness_m * abs(s.tip_displacement_m) / g.length_m**2, rel=0.01)
    assert 1e-4 < abs(s.strain) < 1e-2
    v = 3e-4
    assert bending_strain(v, g) == g.thickness_m * v / (g.length_m**2 + v**2)
    assert bending_strain(v, g, "linear") == g.thickness_m * v / g.length_m**2


def test_coupling_subtracts_the_leakage_current(leaky_params, leaky_record, within):
    alpha = leaky_params.coupling.strain_to_charge_m3_C
    c = identify_coupling(leaky_record, leaky_params)
    assert within(c.alpha_m3_C, c.alpha_uncertainty_m3_C, alpha, 0.01)
    assert any("leakage current" in n for n in c.notes)
    ignoring = identify_coupling(leaky_record, leaky_params, leakage_resistance_ohm=math.inf)
    assert abs(ignoring.alpha_m3_C - alpha) > 3 * ignoring.alpha_uncertainty_m3_C


def test_coupling_needs_displacement_and_a_known_strain(paper_record, truth):
    with pytest.raises(MeasurementError, match="tip_displacement_m"):
        identify_coupling(Measurement(paper_record.t_s, paper_record.voltage_V, paper_record.current_A), truth)
    with pytest.raises(ParameterError, match="strain"):
        identify_coupling(paper_record, truth, strain="percent")


def test_coupling_result_is_json_ready_with_its_series(paper_record, truth):
    c = identify_coupling(paper_record, truth.geometry)
    d = json.loads(json.dumps(c.to_dict(), allow_nan=False))
    assert d["method"] == "coupling" and "series" not in d and len(d["swings"]) == 5
    g = truth.geometry
    assert np.array_equal(c.series["t_s"], paper_record.t_s)
    assert np.array_equal(c.series["strain"], bending_strain(paper_record.tip_displacement_m, g))
    density = paper_record.charge_C() / (g.length_m * g.width_m * g.thickness_m)
    assert np.allclose(c.series["charge_density_C_m3"], density, rtol=1e-12, atol=0)
    assert "alpha =" in c.summary()
