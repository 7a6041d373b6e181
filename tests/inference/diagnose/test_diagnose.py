"""diagnose: the hidden effect is named, adding it brings the residual to the noise, nothing is invented.

Synthetic records (:mod:`pyactuator.inference.synthetic`): a sample scattered 5 % around the paper's
9375 um preset, 40 cells (the fits use 10), 5 uA / 0.3 um of white noise, 2 s of rest, then
+/-1.5 V at 0.1 Hz; 20 s at 50 Hz here (the benchmark uses 30 s at 100 Hz).  The fast cases
use the linear candidate effects (each diagnose is about 1 s); the non-linear capacitance
(a three-amplitude case) and the runs with every registered effect are marked slow.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator import ActuatorModel, preset
from pyactuator.cli import main
from pyactuator.errors import ParameterError
from pyactuator.inference.diagnose import (
    DELTA_BIC_THRESHOLD,
    baseline_free,
    diagnose,
    residual_features,
    residual_verdict,
)
from pyactuator.inference.synthetic import (
    OUTSIDE_STRUCTURES,
    make_measurement,
    make_measurements,
)
from pyactuator.io.measurement import Measurement

PAPER = preset("paper-9375x2000x200")
#: A sample whose electrode sheet resistance is known (e.g. measured with a four-point probe):
#: only then is a contact resistance distinguishable from a larger through resistance.
PAPER_SHEET = PAPER.replace(sheet_resistance_ohm_sq=20.0)
SHORT = dict(duration_s=20.0, sample_rate_Hz=50.0)
LINEAR = ["leakage", "surface_resistance", "contact_resistance", "ion_diffusion", "strain_lag", "timoshenko",
          "large_deflection"]
#: the effect parameter whose truth is checked, per hidden effect
KEY = {"leakage": "leakage_resistance_ohm", "surface_resistance": "sheet_resistance_ohm_sq",
       "contact_resistance": "contact_resistance_ohm", "ion_diffusion": "diffusion_time_s",
       "strain_lag": "strain_lag_time_s", "nonlinear_capacitance": "beta_1_V2"}


def _noise_over_range(diag) -> dict[str, float]:
    """Per channel, pooled over files as NRMSE is: RMS of the noise sigmas / the pooled measured range."""
    s2, n, lo, hi = {}, {}, {}, {}
    for m, noise in zip(diag.measurements, diag.noise):
        for c, model in noise.items():
            s = model.sigma
            y = m.channels()[c]
            lab = "current" if c == "current_A" else "tip_displacement"
            k = int(np.isfinite(y).sum())
            s2[lab] = s2.get(lab, 0.0) + k * s * s
            n[lab] = n.get(lab, 0) + k
            lo[lab] = min(lo.get(lab, np.inf), float(np.nanmin(y)))
            hi[lab] = max(hi.get(lab, -np.inf), float(np.nanmax(y)))
    return {k: math.sqrt(s2[k] / n[k]) / (hi[k] - lo[k]) for k in s2}


def _report(name, d):
    """The before/after line the lead reports (visible with pytest -s)."""
    print(f"\n[{name}] diagnosed {d.missing_effect}; explained {d.residual_explained}; NRMSE baseline "
          + ", ".join(f"{k} {v:.3g}" for k, v in d.baseline.nrmse.items()) + " -> "
          + ", ".join(f"{k} {v:.3g}" for k, v in d.chosen.nrmse.items())
          + f"; {d.nfev} evaluations, {d.elapsed_s:.2f} s")


def _assert_residual_at_noise(d):
    """Adding the effect brings the residual down to the noise: tests pass, NRMSE ~ sigma / range."""
    assert d.residual_explained, [t.to_dict() for t in d.residual_test]
    floor = _noise_over_range(d)
    for k, v in d.chosen.nrmse.items():
        # RMS residual within 10 % of the noise sigma (chi^2 / n <= 1.13 is the variance test)
        assert v < 1.1 * floor[k], (k, v, floor[k])
    assert 0.9 < d.chosen.chi2_reduced < 1.1


# ----------------------------------------------------------------------------- the rule
def test_baseline_free_rule():
    m = make_measurement(PAPER, None, seed=1, duration_s=6.0, sample_rate_Hz=20.0)
    assert baseline_free(m, ActuatorModel(PAPER)) == ["through_resistance_ohm", "capacitance_F",
                                                       "strain_to_charge_m3_C"]
    only_i = Measurement(m.t_s, m.voltage_V, m.current_A)
    assert baseline_free(only_i, ActuatorModel(PAPER)) == ["through_resistance_ohm", "capacitance_F"]
    only_v = Measurement(m.t_s, m.voltage_V, None, m.tip_displacement_m)
    # a displacement alone fixes R C and alpha C, not C and alpha apart: C is kept
    assert baseline_free(only_v, ActuatorModel(PAPER)) == ["through_resistance_ohm", "strain_to_charge_m3_C"]
    with pytest.raises(ParameterError, match="nothing to diagnose"):
        baseline_free(Measurement(m.t_s, m.voltage_V), ActuatorModel(PAPER))


# ----------------------------------------------------------------------------- control: invent nothing
@pytest.fixture(scope="module")
def control():
    m = make_measurement(PAPER, None, seed=21, **SHORT)
    return m, diagnose(m, ActuatorModel(PAPER), effects=LINEAR)


def test_control_invents_no_effect(control):
    m, d = control
    _report("control", d)
    assert d.missing_effect is None
    assert not any(c.significant for c in d.candidates)
    assert all(c.delta_bic > DELTA_BIC_THRESHOLD for c in d.candidates)
    assert d.chosen is d.baseline and d.added_effects == []
    _assert_residual_at_noise(d)
    assert d.features == []
    # the baseline recovers the scattered truth
    for k in ("through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"):
        true = float(m.meta[f"true_{k}"])
        assert abs(d.baseline.values[k] - true) < 5 * d.baseline.uncertainties[k], k


def test_mechanical_effects_are_invisible_and_cheap(control):
    _, d = control
    c = {x.effect: x for x in d.candidates}
    tim = c["timoshenko"]
    assert tim.status == "not visible" and not tim.identifiable and not tim.significant
    assert tim.nfev <= 3                                # screened out: no fit
    assert "do not depend on it" in tim.notes[0]
    ld = c["large_deflection"]
    assert not ld.significant and ld.contribution_sigma < 1.0


def test_json_follows_design_section_4(control, tmp_path):
    _, d = control
    obj = json.loads(json.dumps(d.to_dict()))
    assert set(obj) >= {"baseline", "candidates", "missing_effect", "residual_explained"}
    assert set(obj["baseline"]) >= {"fitted", "nrmse", "bic"}
    assert set(obj["baseline"]["nrmse"]) == {"current", "tip_displacement"}
    assert isinstance(obj["baseline"]["bic"], float)
    assert obj["missing_effect"] is None and obj["residual_explained"] is True
    deltas = [c["delta_bic"] for c in obj["candidates"]]
    assert deltas == sorted(deltas)                     # best first
    for c in obj["candidates"]:
        assert set(c) >= {"effect", "fitted", "nrmse", "delta_bic", "significant"}
        assert isinstance(c["significant"], bool) and isinstance(c["fitted"], dict)
        assert set(c["nrmse"]) == {"current", "tip_displacement"}
        # delta_bic is the candidate's BIC minus the baseline's
        assert c["delta_bic"] == pytest.approx(c["bic"] - obj["baseline"]["bic"], abs=1e-6)
    assert {c["effect"] for c in obj["candidates"]} == set(LINEAR)
    assert obj["steps"][0]["added"] is None and len(obj["steps"]) == 1


# ----------------------------------------------------------------------------- hidden effects
HIDDEN = ["leakage", "surface_resistance", "contact_resistance", "ion_diffusion", "strain_lag"]


@pytest.fixture(scope="module", params=HIDDEN)
def hidden(request):
    name = request.param
    params = PAPER_SHEET if name == "contact_resistance" else PAPER
    m = make_measurement(params, name, seed=22, **SHORT)
    return name, m, diagnose(m, ActuatorModel(params), effects=LINEAR)


def test_hidden_effect_is_named_and_explains_the_residual(hidden):
    name, m, d = hidden
    _report(name, d)
    assert d.missing_effect == name
    assert d.candidates[0].effect == name and d.candidates[0].significant
    assert d.added_effects == [name]
    # before: structure beyond the noise; after adding the effect: noise
    assert not all(t.consistent for t in d.baseline_residual_test)
    _assert_residual_at_noise(d)
    for k, v in d.chosen.nrmse.items():
        assert v <= d.baseline.nrmse[k] * 1.001
    assert d.chosen.bic - d.baseline.bic == pytest.approx(d.candidates[0].delta_bic)
    # the hidden value is recovered
    key = f"{name}.{KEY[name]}"
    true = float(m.meta[f"hidden_{KEY[name]}"])
    got, unc = d.chosen.values[key], d.chosen.uncertainties[key]
    assert abs(got - true) < 5 * unc or abs(got / true - 1) < 0.02, (got, unc, true)


def test_hidden_effect_features_point_at_it(hidden):
    name, m, d = hidden
    pointed = {e for f in d.features for e in f.effects}
    if name == "contact_resistance":
        # subtle on a 20 s record (baseline chi^2/n 1.05): the features may stay below 5 sigma, but
        # none may point elsewhere than at a series / distributed resistance
        assert pointed <= {"contact_resistance", "surface_resistance"}, [f.text for f in d.features]
        return
    assert name in pointed, [f.text for f in d.features]
    if name == "leakage":
        f = next(f for f in d.features if f.name == "end_current")
        R_cc = float(m.meta["hidden_leakage_resistance_ohm"])
        # leakage bypasses R_EHM: V / (R_contact + 2 R_e,t + R_cc) (effects.builtin.Leakage)
        flat = PAPER.flat()
        plateau = 1.5 / (flat["contact_resistance_ohm"] + flat["electrode_through_resistance_ohm"] + R_cc)
        assert f.value == pytest.approx(plateau, rel=0.01)
    if name == "strain_lag":
        f = next(f for f in d.features if f.name == "displacement_lag")
        assert f.value == pytest.approx(float(m.meta["hidden_strain_lag_time_s"]), rel=0.25)
    if name == "ion_diffusion":
        assert any(f.name == "slow_tail" for f in d.features)


def test_two_hidden_effects_stepwise(tmp_path):
    m = make_measurement(PAPER, ("leakage", "strain_lag"), seed=23, **SHORT)
    d = diagnose(m, ActuatorModel(PAPER), effects=["leakage", "ion_diffusion", "strain_lag", "surface_resistance"],
                 steps=3)
    _report("leakage+strain_lag", d)
    assert sorted(d.added_effects) == ["leakage", "strain_lag"]
    assert [s.added for s in d.steps] == [None] + d.added_effects
    # the error falls and the BIC drops at every step
    for a, b in zip(d.steps[:-1], d.steps[1:]):
        assert b.bic < a.bic + DELTA_BIC_THRESHOLD
        assert sum(b.nrmse.values()) < sum(a.nrmse.values())
    _assert_residual_at_noise(d)
    obj = d.to_dict()
    assert [s["added"] for s in obj["steps"]] == [None] + d.added_effects
    assert obj["steps"][1]["delta_bic"] < DELTA_BIC_THRESHOLD
    from pyactuator.plotting import save_figure
    from pyactuator.plotting.diagnose import steps_plot

    axes = steps_plot(d)
    fig = axes[0].figure
    fig.canvas.draw()
    box = axes[1].get_window_extent()
    for text in axes[1].texts:                      # every delta-BIC label inside its panel (not clipped)
        ext = text.get_window_extent()
        assert box.x0 <= ext.x0 and ext.x1 <= box.x1 and box.y0 <= ext.y0 and ext.y1 <= box.y1, text.get_text()
    save_figure(fig, tmp_path / "steps.png")
    assert (tmp_path / "steps.png").stat().st_size > 10_000


def test_effect_already_in_the_model_is_fitted_not_a_candidate():
    m = make_measurement(PAPER, "leakage", seed=24, **SHORT)
    model = ActuatorModel(PAPER, ("leakage",))
    d = diagnose(m, model, effects=["leakage", "strain_lag", "ion_diffusion"])
    assert "leakage.leakage_resistance_ohm" in d.free
    assert [c.effect for c in d.candidates] == ["ion_diffusion", "strain_lag"] or \
        {c.effect for c in d.candidates} == {"ion_diffusion", "strain_lag"}
    assert any("already in the model" in n for n in d.notes)
    assert d.missing_effect is None
    _assert_residual_at_noise(d)


# ----------------------------------------------------------------------------- outside the built-ins
@pytest.mark.parametrize("outside", sorted(OUTSIDE_STRUCTURES))
def test_structure_outside_the_candidates_is_not_explained(outside):
    # 30 s: the drift feature compares alike half periods, two of each sign after the first period
    m = make_measurement(PAPER, outside, seed=25, duration_s=30.0, sample_rate_Hz=50.0)
    d = diagnose(m, ActuatorModel(PAPER), effects=LINEAR)
    _report(outside, d)
    # never "explained": either no effect is named, or the named one leaves structure
    assert d.residual_explained is False
    assert not all(t.consistent for t in d.residual_test)
    if outside == "displacement_drift":
        # a creeping sensor zero is instrument: named as a zero drift, no physical effect added;
        # D (1 - exp(-t / tau)) is no polynomial of order <= 2, so structure stays, and the
        # feature says where (displacement, the same trend in both half periods)
        assert d.added_effects == []
        assert any(s.instrument == "zero drift" for s in d.steps)
        assert "tip_displacement_m zero drift" in d.chosen.instrument[0].describe()
        f = next(f for f in d.features if f.name == "displacement_drift")
        assert f.effects == []
    else:
        f = next(f for f in d.features if f.name == "periodic_disturbance")
        assert f.effects == []
        assert f.value == pytest.approx(OUTSIDE_STRUCTURES[outside]["disturbance_frequency_Hz"], rel=0.03)


# ----------------------------------------------------------------------------- pieces
def test_residual_tests_reject_structure_and_accept_noise(control, hidden):
    _, d0 = control
    assert residual_verdict(d0.baseline).explained
    name, m, d = hidden
    bad = residual_verdict(d.baseline)
    assert not bad.explained and bad.structure > 0
    worst = max(bad.channels, key=lambda t: t.ljung_box_q)
    assert worst.p_whiteness < 1e-3 or worst.p_fold < 1e-3


def test_residual_features_on_a_plain_fit(control):
    m, d = control
    assert residual_features(m, d.baseline) == []


def test_progress_reports_each_candidate():
    m = make_measurement(PAPER, None, seed=26, duration_s=8.0, sample_rate_Hz=25.0)
    seen = []
    diagnose(m, ActuatorModel(PAPER), effects="leakage,strain_lag", progress=seen.append)
    stages = [s["stage"] for s in seen]
    assert stages[0] == "baseline" and stages[-1] == "done"
    cands = [s["effect"] for s in seen if s["stage"] == "candidate"]
    assert cands == ["leakage", "strain_lag"]
    assert all(s["nfev"] >= 0 and s["elapsed_s"] >= 0 for s in seen)


def test_bad_arguments():
    m = make_measurement(PAPER, None, seed=27, duration_s=6.0, sample_rate_Hz=20.0)
    with pytest.raises(ParameterError, match="unknown; allowed: all"):
        diagnose(m, ActuatorModel(PAPER), effects=["leakage", "warp_drive"])
    with pytest.raises(ParameterError, match="steps"):
        diagnose(m, ActuatorModel(PAPER), steps=0)


# ----------------------------------------------------------------------------- report and CLI
@pytest.mark.parametrize("hidden", ["leakage"], indirect=True)
def test_html_report_is_self_contained(hidden, tmp_path):
    name, m, d = hidden
    from pyactuator.plotting.report import write_report

    path = write_report(d, tmp_path / "r.html")
    text = path.read_text()
    assert text.startswith("<!DOCTYPE html>")
    assert text.count("data:image/png;base64,") >= 3        # baseline, chosen, steps
    assert "src='http" not in text and "<script" not in text
    assert "Missing effect: <b>leakage</b>" in text
    for c in d.candidates:
        assert f"<td>{c.effect}</td>" in text
    assert "leakage.leakage_resistance_ohm" in text and "&plusmn;" in text


def test_cli_diagnose_json_report_and_progress(tmp_path, capsys):
    m = make_measurement(PAPER, "leakage", seed=28, **SHORT)
    data = tmp_path / "leaky.csv"
    m.to_csv(data)
    out_json, out_html, out_png = tmp_path / "d.json", tmp_path / "d.html", tmp_path / "steps.png"
    code = main(["diagnose", str(data), "--preset", "paper-9375x2000x200", "--effects",
                 "leakage,ion_diffusion,strain_lag", "--json", str(out_json), "--report", str(out_html),
                 "--plot-steps", str(out_png)])
    assert code == 0
    cap = capsys.readouterr()
    assert "missing effect: leakage" in cap.out
    assert "candidate 1/3 leakage" in cap.err and "baseline fit" in cap.err
    obj = json.loads(out_json.read_text())
    assert obj["missing_effect"] == "leakage" and obj["residual_explained"] is True
    assert [c["effect"] for c in obj["candidates"]][0] == "leakage"
    assert out_html.stat().st_size > 50_000 and out_png.exists()


def test_cli_diagnose_bad_input(tmp_path, capsys):
    m = make_measurement(PAPER, None, seed=29, duration_s=6.0, sample_rate_Hz=20.0)
    data = tmp_path / "d.csv"
    m.to_csv(data)
    assert main(["diagnose", str(data), "--preset", "paper-9375x2000x200", "--effects", "nope", "--quiet"]) == 2
    assert "unknown; allowed" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["diagnose", str(data), "--preset", "paper-9375x2000x200", "--steps", "0"])
    with pytest.raises(SystemExit):
        main(["diagnose", "--help"])


# ----------------------------------------------------------------------------- slow: non-linear, every effect
@pytest.mark.slow
def test_nonlinear_capacitance_across_amplitudes():
    ms = make_measurements(PAPER, (0.5, 1.0, 1.5), hidden_effect="nonlinear_capacitance", seed=30, **SHORT)
    d = diagnose(ms, ActuatorModel(PAPER), effects=["leakage", "ion_diffusion", "nonlinear_capacitance"])
    _report("nonlinear_capacitance (3 amplitudes)", d)
    assert d.missing_effect == "nonlinear_capacitance"
    _assert_residual_at_noise(d)
    key = "nonlinear_capacitance.beta_1_V2"
    true = float(ms[0].meta["hidden_beta_1_V2"])
    assert abs(d.chosen.values[key] - true) < 5 * d.chosen.uncertainties[key]
    f = next(f for f in d.features if f.name == "amplitude_dependence")
    assert "nonlinear_capacitance" in f.effects and f.value > 0


@pytest.mark.slow
def test_every_effect_on_the_control_and_on_leakage():
    for hidden, expect in ((None, None), ("leakage", "leakage")):
        m = make_measurement(PAPER, hidden, seed=31, **SHORT)
        d = diagnose(m, ActuatorModel(PAPER))                # effects="all"
        _report(f"all effects, hidden {hidden}", d)
        assert {c.effect for c in d.candidates} >= {"nonlinear_capacitance", "timoshenko", "large_deflection"}
        assert d.missing_effect == expect
        _assert_residual_at_noise(d)
        nl = next(c for c in d.candidates if c.effect == "nonlinear_capacitance")
        # the non-linear fit ran to its end: converged, or stopped by the out-of-reach rule
        # (it could not reach delta BIC 0), never failed or cut by a budget
        assert nl.status in ("converged", "out_of_reach"), nl.status
        if nl.status == "out_of_reach":
            assert nl.delta_bic > 0 and not nl.significant
        if hidden is None:
            assert not nl.significant
            assert abs(nl.fitted["nonlinear_capacitance.beta_1_V2"]) < 5 * nl.uncertainties[
                "nonlinear_capacitance.beta_1_V2"]
        assert math.isfinite(nl.contribution_sigma)
