"""Instrument nuisances (offsets, sub-sample switch instant) recovered on independent records.

Records from tests/independent (another simulator: 240-cell ladder, Hermite beam, exact
integration, switches between samples, AR(1) noise, offsets, sensor lag): fitting R, C and
alpha from the nominal parameters must give the truth of the manifest, and the instrument
block the offsets and the switch instant, each within 4 of its standard uncertainties.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pyactuator.inference.fit import Instrument, fit_model
from pyactuator.io.measurement import read_measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import load_parameters

RECORDS = Path(__file__).resolve().parents[2] / "independent" / "records"
FREE = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]


@pytest.fixture(scope="module")
def control_fit():
    truth = json.loads((RECORDS / "manifest.json").read_text())["control"]["records"]["seed0.csv"]
    m = read_measurement(RECORDS / "control" / "seed0.csv")
    p = load_parameters(RECORDS / "control" / "params.toml")
    return truth, m, p, fit_model(m, ActuatorModel(p), FREE)


def test_physics_recovered_from_an_independent_record(control_fit):
    truth, _, _, fit = control_fit
    t = truth["truth"]
    for name in FREE:
        assert abs(fit.values[name] - t[name]) < 4 * fit.uncertainties[name], (name, fit.values[name], t[name])
    assert fit.chi2_reduced == pytest.approx(1.0, abs=0.1)


def test_instrument_nuisances_recovered(control_fit):
    truth, _, _, fit = control_fit
    inst, true = fit.instrument[0], truth["instrument"]
    assert inst.drive_hold == "auto"
    assert abs(inst.offsets["current_A"] - true["current_offset_A"]) < 4 * inst.offset_uncertainties["current_A"]
    assert (abs(inst.offsets["tip_displacement_m"] - true["displacement_offset_m"])
            < 4 * inst.offset_uncertainties["tip_displacement_m"] + 0.1e-6)   # + the 0-2 ms sensor lag's bias
    assert abs(inst.drive_delay_s - true["drive_delay_s"]) < 4 * inst.drive_delay_uncertainty_s
    d = fit.to_dict()["instrument"][str(RECORDS / "control" / "seed0.csv")]
    assert set(d) >= {"current_offset_A", "displacement_offset_m", "drive_delay_s", "sensor_time_s"}


def test_without_the_instrument_model_the_fit_is_biased(control_fit):
    truth, m, p, fit = control_fit
    raw = fit_model(m, ActuatorModel(p), FREE, instrument=Instrument.none(), drive_hold="linear")
    assert raw.chi2_reduced > 1.5 * fit.chi2_reduced           # the sensor zero and the timing are not absorbed
    alpha = "strain_to_charge_m3_C"
    bias = abs(raw.values[alpha] - truth["truth"][alpha]) / raw.uncertainties[alpha]
    assert bias > 4


def test_sensor_lag_is_applied_to_the_displacement_only(control_fit):
    _, m, p, fit = control_fit
    fixed = {"drive_delay_s": fit.instrument[0].drive_delay_s}
    lagged = fit_model(m, ActuatorModel(fit.params), [], instrument=Instrument(False, sensor_time_s=0.005, fixed=fixed))
    plain = fit_model(m, ActuatorModel(fit.params), [], instrument=Instrument(False, fixed=fixed))
    assert np.allclose(lagged.model_outputs[0]["current_A"], plain.model_outputs[0]["current_A"], rtol=0, atol=1e-12)
    assert not np.allclose(lagged.model_outputs[0]["tip_displacement_m"], plain.model_outputs[0]["tip_displacement_m"])
    assert lagged.instrument[0].sensor_time_s == 0.005


@pytest.mark.parametrize("grid", ["uniform", "dropped", "jittered"])
def test_first_order_lag_of_a_ramp_equals_its_closed_form(grid):
    """tau dy_s/dt = y - y_s from rest with y = t: y_s = t - tau (1 - exp(-t/tau)), exactly
    for the first-order hold on any grid: lfilter (uniform), the filled grid (3 % of the
    samples dropped) and the blocked scan (jittered); two rows at once (axis -1)."""
    from pyactuator.inference.fit.instrument import first_order_lag

    rng = np.random.default_rng(0)
    t = np.arange(0, 20001) * 1e-3
    if grid == "dropped":
        t = t[np.r_[True, rng.random(t.size - 2) > 0.03, True]]
    elif grid == "jittered":
        t = np.r_[0.0, np.sort(t[1:] + rng.uniform(-0.3e-3, 0.3e-3, t.size - 1))]
    tau = 3e-3
    y = np.vstack([t, -2.0 * t])
    closed = t - tau * (-np.expm1(-t / tau))
    out = first_order_lag(t, y, tau)
    # measured 3.6e-16 of the peak on every grid (about one ulp of the peak)
    assert np.max(np.abs(out[0] - closed)) < 4e-15 * t[-1]
    assert np.max(np.abs(out[1] + 2.0 * closed)) < 8e-15 * t[-1]
