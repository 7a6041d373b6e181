"""The diagnosis on drives other than a square wave, bench nuisances, budgets and the
evidence-based selection (issue "Diagnosis for any experiment").

Records: tests/independent/bench_records (made by tests/independent/bench_corpus.py, a
simulator that shares no code with pyactuator: DAC-staircase drives, AR(1) noise,
offsets, mains pick-up, zero drift, jitter, dropped samples, heteroscedastic noise; its
README says how), and, for the three-amplitude non-linear case of the issue (a budget
question, not an accuracy one), pyactuator's own synthetic records.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from pyactuator import preset
from pyactuator.inference.diagnose import DRIFT_CANDIDATE, diagnose
from pyactuator.inference.synthetic import make_measurements
from pyactuator.io.measurement import read_measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import load_parameters

RECORDS = Path(__file__).resolve().parents[2] / "independent" / "bench_records"
MANIFEST = json.loads((RECORDS / "manifest.json").read_text())
BASE = ("through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C")


def _diagnose(case: str, **kw):
    m = read_measurement(str(RECORDS / case / "seed0.csv"))
    d = diagnose(m, ActuatorModel(load_parameters(str(RECORDS / case / "params.toml"))), workers=1, **kw)
    return d, MANIFEST[case]["records"]["seed0.csv"]


def _base_within_band(d, truth):
    for k in BASE:
        v, u, t = d.chosen.values[k], d.chosen.uncertainties[k], truth[k]
        assert abs(v - t) <= max(5 * u, 0.02 * t), (k, v, u, t)


@pytest.mark.parametrize("case", ["sine-control", "triangle-control", "steps-control"])
def test_controls_of_other_drives_are_explained_with_nothing_added(case):
    d, meta = _diagnose(case)
    assert d.added_effects == [] and d.missing_effect is None
    assert d.residual_explained, [t.describe() for t in d.residual_test]
    _base_within_band(d, meta["truth"])
    for n in d.noise[0].values():            # the noise from the data alone, not from a residual
        assert n.source.startswith("high-difference spectrum")


def test_mains_pick_up_on_a_sine_record_is_named_as_instrument():
    d, meta = _diagnose("sine-control")
    mains = meta["instrument"]["mains"]
    terms = d.chosen.instrument[0].terms["current_A"]
    amp = math.hypot(*terms["values"][:2])
    assert terms["labels"][0] == f"sin@{mains['frequency_Hz']:.6g}Hz" or abs(
        float(terms["labels"][0][4:-2]) - mains["frequency_Hz"]) < 0.01
    assert abs(amp - mains["amplitude_A"]) < 5 * max(terms["uncertainties"][:2])
    assert any("line" in n for n in d.notes)


@pytest.mark.slow
def test_two_effects_on_a_multisine_are_both_found():
    d, meta = _diagnose("multisine-surface_resistance+ion_diffusion")
    assert sorted(d.added_effects) == ["ion_diffusion", "surface_resistance"]
    assert d.residual_explained
    _base_within_band(d, meta["truth"])
    for step in d.steps[1:]:
        assert step.added or step.instrument or step.dropped


def test_outside_effect_is_not_explained_and_says_where():
    d, _ = _diagnose("sine-resistance_drift")
    assert not d.residual_explained
    assert d.features or any("structure" in t.describe() for t in d.residual_test)


def test_every_candidate_has_the_reason_of_the_rule_that_decided():
    d, _ = _diagnose("sine-control")
    for step in d.steps:
        for c in step.candidates:
            assert c.reason.startswith(("taken", "left", "significant, but")) or c.status == "not visible"
            assert c.significant == c.reason.startswith(("taken", "significant, but"))
    obj = d.to_dict()
    assert {"reason", "budget_hit"} <= set(obj["candidates"][0])
    assert {"step_cap", "search_complete", "last_step_shift_sigma"} <= set(obj)


@pytest.mark.slow
def test_three_amplitudes_with_non_linear_capacitance_are_not_lost_to_a_budget():
    """The issue's case: three square records at 0.5, 1 and 2 V, beta = 0.25 1/V^2; the
    non-linear candidate reached the truth but was discarded for hitting its budget."""
    params = preset("paper-9375x2000x200")
    meas = make_measurements(params, (0.5, 1.0, 2.0), hidden_effect="nonlinear_capacitance", seed=3,
                             effect_values={"beta_1_V2": 0.25}, duration_s=20.0, sample_rate_Hz=50.0)
    d = diagnose(meas, ActuatorModel(params), workers=1)
    assert d.added_effects[0] == "nonlinear_capacitance"
    beta = d.chosen.values["nonlinear_capacitance.beta_1_V2"]
    assert abs(beta - 0.25) < 5 * d.chosen.uncertainties["nonlinear_capacitance.beta_1_V2"] + 0.01
    hard = diagnose(meas, ActuatorModel(params), effects=["nonlinear_capacitance"], steps=1, max_nfev=25,
                    workers=1)
    cand = hard.candidates[0]
    assert cand.budget_hit and "budget" in " ".join(cand.notes)


def test_drift_is_weighed_as_an_instrument_candidate_not_physics():
    d, _ = _diagnose("sine-control")
    names = [c.effect for st in d.steps for c in st.candidates]
    assert DRIFT_CANDIDATE not in d.added_effects
    assert all(not n.endswith("(instrument)") for n in d.added_effects)
    assert len(names) > 0
