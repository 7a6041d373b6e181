"""Residual features: the evidence is computed once, each effect words the features that point at it.

The features moved from one long function in ``inference/diagnose/features.py`` into the effects'
``residual_features`` hooks (issue 9, item 4).  Their texts and numbers must stay the same:

* ``test_features_are_those_of_the_function_before_the_move`` runs the function as it was
  before the move (``git show f671aa0:pyactuator/inference/diagnose/features.py``, loaded
  under another module name) and the new one on the same fits and compares every field of
  every feature.  It is skipped where the git history is not available (an exported tree).
* ``test_features_name_the_recorded_effects`` always runs: the (feature, effects) lists below
  were recorded with that old function on the same records (same seeds).

The records cover every branch of the built-in features: leakage's end current and its
displacement lead (three amplitudes, so the file is named and the plateaus are compared),
ion diffusion's slow tail with a peak above the model and an early decay bent the other way,
strain lag, an end current that overshoots zero (a current against the drive level added by
hand), large deflection's sub-linear displacement (with the peak-current feature), and the
non-linear capacitance's charge across amplitudes.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pyactuator import preset
from pyactuator.inference.diagnose import diagnose, residual_features
from pyactuator.inference.diagnose.features import FEATURE_ORDER, ResidualEvidence, residual_evidence
from pyactuator.inference.synthetic import make_measurement, make_measurements
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.effects import Effect, register, registry, unregister

REPO = Path(__file__).resolve().parents[3]
#: The last commit with the features hard-coded in residual_features.
BEFORE = "f671aa0"
PAPER = preset("paper-9375x2000x200")
STRONG = PAPER.replace(strain_to_charge_m3_C=PAPER.coupling.strain_to_charge_m3_C * 30)
SHORT = dict(duration_s=20.0, sample_rate_Hz=50.0)
AMPS = (0.5, 1.0, 1.5)


def _against_the_drive(m: Measurement) -> Measurement:
    """A control record with a current of 1 / (20 kohm) against the drive level: the end current overshoots."""
    return Measurement(m.t_s, m.voltage_V, m.current_A - m.voltage_V / 20000.0, m.tip_displacement_m)


#: name -> (records, parameters, candidate effects of the diagnosis giving the fits)
CASES = {
    "leakage_3_amplitudes": (lambda: make_measurements(PAPER, AMPS, hidden_effect="leakage", seed=8, **SHORT),
                             PAPER, ["leakage"]),
    "ion_diffusion": (lambda: make_measurement(PAPER, "ion_diffusion", seed=4, **SHORT), PAPER, []),
    "strain_lag": (lambda: make_measurement(PAPER, "strain_lag", seed=5, **SHORT), PAPER, []),
    "overshoot": (lambda: _against_the_drive(make_measurement(PAPER, None, seed=10, **SHORT)), PAPER, []),
    "large_deflection_3_amplitudes": (
        lambda: make_measurements(STRONG, AMPS, hidden_effect="large_deflection", seed=9, **SHORT), STRONG, []),
    "nonlinear_capacitance_3_amplitudes": (
        lambda: make_measurements(PAPER, AMPS, hidden_effect="nonlinear_capacitance", seed=30, **SHORT), PAPER, []),
}
#: (feature, effects) of the baseline's residual without the outside features (drift, periodic
#: disturbance), recorded with the function of commit BEFORE on these records.
RECORDED = {
    "leakage_3_amplitudes": [("end_current", ["leakage"]),
                             ("early_decay", ["surface_resistance", "contact_resistance"]),
                             ("displacement_lag", ["leakage"])],
    "ion_diffusion": [("slow_tail", ["ion_diffusion"]), ("peak_current", []), ("early_decay", [])],
    "strain_lag": [("peak_current", []), ("early_decay", []), ("displacement_lag", ["strain_lag"])],
    "overshoot": [("end_current", []), ("early_decay", [])],
    "large_deflection_3_amplitudes": [("peak_current", ["contact_resistance", "surface_resistance"]),
                                      ("early_decay", ["surface_resistance", "contact_resistance"]),
                                      ("amplitude_dependence_displacement",
                                       ["large_deflection", "nonlinear_capacitance"])],
    "nonlinear_capacitance_3_amplitudes": [("early_decay", []),
                                           ("amplitude_dependence", ["nonlinear_capacitance"]),
                                           ("amplitude_dependence_displacement", ["nonlinear_capacitance"])],
}


@pytest.fixture(scope="module")
def fitted():
    """name -> (records, baseline fit, chosen fit) of every case."""
    out = {}
    for name, (make, params, candidates) in CASES.items():
        meas = make()
        d = diagnose(meas, ActuatorModel(params), effects=candidates)
        out[name] = (meas, d.baseline, d.chosen)
    return out


def _old_function():
    """residual_features as it was at commit BEFORE, or None without the git history."""
    try:
        text = subprocess.run(["git", "show", f"{BEFORE}:pyactuator/inference/diagnose/features.py"], cwd=REPO,
                              capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    name = "pyactuator_features_before_effect_hooks"
    spec = importlib.util.spec_from_loader(name, loader=None)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        exec(compile(text, f"{BEFORE}:features.py", "exec"), module.__dict__)
    finally:
        sys.modules.pop(name, None)
    # the periodic-disturbance search changed on purpose since (QA B12: the drive's harmonics, which
    # the drive-synchronous removal empties, biased its noise floor low): both sides use today's
    from pyactuator.inference.diagnose import features

    module._periodic_features = features._periodic_features
    return module.residual_features


def _dicts(features):
    return [f.to_dict() for f in features]


def _same(new, old):
    """Feature lists equal: names and effects exactly, values and z to 1e-4 relative.  The
    exponential tail fits got analytic Jacobians after the move (commit 944da78), so the two
    functions stop their iterative fits at different points within curve_fit's tolerance:
    up to 7.2e-6 relative seen (ion_diffusion's slow tail) when this was written; the bit-for-
    bit comparison this test made before failed since that commit."""
    a, b = _dicts(new), _dicts(old)
    assert [(f["name"], f["effects"]) for f in a] == [(f["name"], f["effects"]) for f in b]
    for x, y in zip(a, b):
        for k in ("value", "z"):
            assert x[k] == pytest.approx(y[k], rel=1e-4), (x["name"], k)
    return True


# ---------------------------------------------------------------------------- same as before the move
@pytest.mark.slow
def test_features_are_those_of_the_function_before_the_move(fitted):
    old = _old_function()
    if old is None:
        pytest.skip(f"git history with commit {BEFORE} not available")
    for name, (meas, base, chosen) in fitted.items():
        assert _same(residual_features(meas, base), old(meas, base)), name
        if chosen is not base:          # the outside features on the chosen model: "after adding ..."
            new = residual_features(meas, base, chosen)
            assert _same(new, old(meas, base, chosen)), name
            # the prefix names what the chosen model adds: leakage, or only instrument terms
            prefix = "after adding leakage: " if chosen.model.effect_names else "in the chosen model: "
            assert all(f.text.startswith(prefix) for f in new if f.name == "periodic_disturbance")


def test_features_name_the_recorded_effects(fitted):
    for name, (meas, base, _) in fitted.items():
        feats = residual_features(meas, base, outside=False)
        assert [(f.name, f.effects) for f in feats] == RECORDED[name], name
        for f in feats:
            assert set(f.signatures) == set(f.effects)
            assert np.isfinite(f.value) and abs(f.z) >= 5.0
    leak = residual_features(fitted["leakage_3_amplitudes"][0], fitted["leakage_3_amplitudes"][1], outside=False)
    assert re.search(r"end of half periods \(synthetic leakage [0-9.]+ V\): it decays", leak[0].text)  # file named
    defl = residual_features(*fitted["large_deflection_3_amplitudes"][:2], outside=False)
    assert defl[-1].text.endswith("sub-linear displacement at large amplitude (large_deflection)")


# ---------------------------------------------------------------------------- the evidence
def test_evidence_is_plain_numbers_and_records(fitted):
    meas, base, _ = fitted["nonlinear_capacitance_3_amplitudes"]
    ev = residual_evidence(meas, base)
    assert isinstance(ev, ResidualEvidence)
    assert ev.files == 3 and ev.feature_z == 5.0 and len(ev.long_run_sigma) == 3
    assert len(ev.folds) == 3 and all(f.current_per_V.shape == f.t_s.shape for f in ev.folds)
    assert ev.charge_amplitude.low_V == 0.5 and ev.charge_amplitude.high_V == 1.5
    assert ev.charge_amplitude.change > 0 and ev.charge_amplitude.description.startswith("shape depends on amplitude")
    assert ev.peak.description.startswith("peak current (first sample after each switch)")
    # one file, one amplitude: nothing to compare across amplitudes
    single = residual_evidence(fitted["strain_lag"][0], fitted["strain_lag"][1])
    assert single.charge_amplitude is None and single.displacement_amplitude is None
    assert single.displacement_lag.lag_s > 2 * single.displacement_lag.sample_step_s


def test_each_builtin_effect_words_its_own_features(fitted):
    meas, base, _ = fitted["ion_diffusion"]
    ev = residual_evidence(meas, base)
    reg = registry()
    by_effect = {name: [d["name"] for d in cls().residual_features(ev)] for name, cls in reg.items()}
    assert by_effect["ion_diffusion"] == ["slow_tail"]
    assert all(not v for k, v in by_effect.items() if k != "ion_diffusion")
    assert ev.plateau is None                # a second time constant: no plateau to read


@pytest.fixture
def probe_effects():
    """Two user effects: one reports under a built-in feature's name, one under a new name."""
    @register
    class AlsoSlowTail(Effect):
        """A test effect that claims the slow tail as well (its text is not used: the first one wins)."""

        name = "test_also_slow_tail"

        def residual_features(self, evidence):
            if evidence.slow_tail is None:
                return []
            return [{"name": "slow_tail", "text": "ignored", "value": 0.0, "unit": "s", "z": 99.0}]

    @register
    class Ringing(Effect):
        """A test effect with a feature of its own, listed after the built-in ones."""

        name = "test_ringing"

        def residual_features(self, evidence):
            return [{"name": "ringing", "text": f"{evidence.files} file(s)", "value": 1.0, "unit": "", "z": 6.0}]

    yield
    unregister("test_also_slow_tail")
    unregister("test_ringing")


def test_user_effects_join_features_by_name(fitted, probe_effects):
    meas, base, _ = fitted["ion_diffusion"]
    feats = residual_features(meas, base, outside=False)
    tail = next(f for f in feats if f.name == "slow_tail")
    assert tail.effects == ["ion_diffusion", "test_also_slow_tail"] and "ion_diffusion" in tail.text
    assert [f.name for f in feats] == ["slow_tail", "peak_current", "early_decay", "ringing"]
    assert feats[-1].text == "1 file(s)" and feats[-1].effects == ["test_ringing"]
    assert "ringing" not in FEATURE_ORDER


def test_a_malformed_feature_names_its_effect(fitted):
    @register
    class Broken(Effect):
        """A test effect whose feature lacks its text."""

        name = "test_broken_feature"

        def residual_features(self, evidence):
            return [{"name": "x", "value": 1.0, "unit": "", "z": 1.0}]

    try:
        with pytest.raises(TypeError, match="test_broken_feature.*lacks text"):
            residual_features(*fitted["strain_lag"][:2])
    finally:
        unregister("test_broken_feature")
