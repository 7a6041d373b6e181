"""Fitting impedance spectra, alone and jointly with time records, on independent data.

Data: tests/independent/impedance_closed_form.py (finite RC transmission line with leakage and
contact resistance, per-area units, proportional complex noise; shares no code with
pyactuator) and tests/independent/records (the independent time-record corpus).  Recovery is
judged against the fit's own standard uncertainties (|error| < 4 sigma); the numbers achieved
are in each test's docstring.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from pyactuator import ActuatorModel
from pyactuator.errors import FitError, MeasurementError, ParameterError
from pyactuator.inference.fit import fit_model
from pyactuator.io.impedance import ImpedanceRecord, read_impedance
from pyactuator.io.measurement import read_measurement
from pyactuator.model.parameters import load_parameters, preset

INDEPENDENT = Path(__file__).resolve().parents[1] / "independent"
sys.path.insert(0, str(INDEPENDENT))

import generator as corpus  # noqa: E402 -- tests/independent is not a package
import impedance_closed_form as icf  # noqa: E402

TLINE = INDEPENDENT / "impedance" / "tline_sheet_leak_contact.csv"
TLINE_FREE = ["sheet_resistance_ohm_sq", "capacitance_F", "contact_resistance_ohm", "leakage_resistance_ohm"]


def truth_of(rec: ImpedanceRecord, keys) -> dict:
    return {k: float(rec.meta[f"truth.whole.{k}"]) for k in keys}


def z_scores(res, truth: dict) -> dict:
    return {k: (res.values[k] - truth[k]) / res.uncertainties[k] for k in truth}


# ----------------------------------------------------------------------------- the generator itself
def test_closed_form_against_its_limits_and_the_other_independent_ladder():
    """Low-frequency limit R_c + R_s/3 + R_t + 1/(j w C) to 1e-9; the 240-cell ladder of
    tests/independent/generator.py (cell-centred, error O((gamma dx)^2): 5e-7 at low, 3.2e-5 at high
    frequency) to 3e-4 relative; without sheet resistance the lumped network to 1e-12."""
    s = icf.sample_from_whole(9.375e-3, 2e-3, 60.0, 2.09e-3, sheet_resistance_ohm_sq=100.0,
                              contact_resistance_ohm=15.0)
    f = np.array([1e-7])
    low = 15.0 + 2 * 100.0 * 9.375 / 2 / 3 + 60.0 + 1 / (2j * np.pi * f * 2.09e-3)
    np.testing.assert_allclose(icf.impedance_ohm(s, f), low, rtol=1e-9)
    leaky = icf.CASES["tline_sheet_leak_contact"][0]
    truth = dict(corpus.NOMINAL, cells=240, effects={}, **leaky.whole_sample())
    fs = np.logspace(-3, 2, 11)
    with threadpool_limits(1):                  # 240 x 240 solves: BLAS threads only slow them down
        ladder = corpus.ladder_impedance(corpus.build_ladder(truth), 2 * np.pi * fs)
    closed = icf.impedance_ohm(leaky, fs)
    assert np.max(np.abs(ladder / closed - 1)) < 3e-4          # achieved 3.2e-5
    rt = icf.CASES["rc_leak_contact"][0].whole_sample()
    w = 2 * np.pi * fs
    branch = rt["through_resistance_ohm"] + 1 / (1j * w * rt["capacitance_F"])
    lumped = rt["contact_resistance_ohm"] + 1 / (1 / rt["leakage_resistance_ohm"] + 1 / branch)
    np.testing.assert_allclose(icf.impedance_ohm(icf.CASES["rc_leak_contact"][0], fs), lumped, rtol=1e-12)


# ----------------------------------------------------------------------------- impedance alone
@pytest.fixture(scope="module")
def tline_fit():
    rec = read_impedance(TLINE)
    start = preset("paper-9375x2000x200").replace(through_resistance_ohm=60.0, sheet_resistance_ohm_sq=50.0,
                                                  leakage_resistance_ohm=2000.0, contact_resistance_ohm=5.0,
                                                  capacitance_F=3e-3)
    return rec, fit_model(rec, ActuatorModel(start), TLINE_FREE, cells=40)


def test_fit_recovers_the_transmission_line_within_its_uncertainties(tline_fit):
    """Stored spectrum (0.5 % noise, 41 points, 1 mHz-100 Hz), N = 40: errors of +1.8, +1.6,
    -2.2, -0.1 sigma (sheet, C, contact, leakage; 12 noise seeds: mean z^2 1.16, 1.18 for sheet
    and contact); the ladder's own bias at N = 40 (noise-free data) is below 0.5 sigma.  The
    noise estimated from the residual, 0.00481, is the generator's 0.005 within 4 %."""
    rec, res = tline_fit
    assert res.success and set(res.nrmse) == {"impedance"}
    z = z_scores(res, truth_of(rec, TLINE_FREE))
    assert all(abs(v) < 4 for v in z.values()), z
    noise = res.impedance[0].noise["impedance_ohm"]
    assert noise.source == "residual" and abs(noise.relative / 0.005 - 1) < 0.3
    assert res.chi2_reduced == pytest.approx(1.0, rel=0.05)     # the re-estimated noise makes it 1
    assert res.n_residuals == 2 * rec.size and res.impedance[0].relative_rms[
        "impedance_ohm"] == pytest.approx(math.sqrt(2) * noise.relative, rel=0.3)


def test_given_noise_is_used_as_stated(tline_fit):
    """impedance_noise = 0.005 (the generator's): reduced chi^2 0.93 (1 +/- 0.16 expected);
    the parameters are those of the estimated-noise fit (weights differ by a constant)."""
    rec, first = tline_fit
    start = first.model.params
    res = fit_model(rec, ActuatorModel(start), TLINE_FREE, cells=40, impedance_noise=0.005)
    assert res.impedance[0].noise["impedance_ohm"].source == "given"
    assert 0.5 < res.chi2_reduced < 1.6
    for k in TLINE_FREE:
        assert res.values[k] == pytest.approx(first.values[k], rel=1e-5)
    assert res.to_dict()["impedance"][str(TLINE)]["noise"]["impedance_ohm"]["model"] == "proportional complex"


# ----------------------------------------------------------------------------- joint with a time record
def test_joint_fit_of_spectrum_and_time_record():
    """A leakage record of the independent corpus (31 s, 100 Hz, AR(1) noise, offsets, drive
    delay) with a closed-form spectrum of the same truth (0.5 % noise): one problem, both
    blocks; errors within 4 sigma (achieved -0.71, +0.46, +0.25, -0.50 sigma for R_t, C, R_cc,
    alpha) and the joint uncertainty of C (2.9e-6 F) below the time record's alone (4.3e-6 F;
    the spectrum alone: 6.4e-6 F)."""
    man = json.loads((INDEPENDENT / "records" / "manifest.json").read_text())
    tr = man["leakage"]["records"]["seed0.csv"]["truth"]
    s = icf.sample_from_whole(tr["length_m"], tr["width_m"], tr["through_resistance_ohm"], tr["capacitance_F"],
                              leakage_resistance_ohm=tr["leakage_resistance_ohm"])
    f = icf.log_frequencies(1e-3, 1e3, 6)
    spectrum = ImpedanceRecord(f, icf.with_noise(icf.impedance_ohm(s, f), 0.005, 7), source="Z")
    meas = read_measurement(INDEPENDENT / "records" / "leakage" / "seed0.csv")
    start = load_parameters(INDEPENDENT / "records" / "leakage" / "params.toml").replace(leakage_resistance_ohm=5000.0)
    free = ["through_resistance_ohm", "capacitance_F", "leakage_resistance_ohm", "strain_to_charge_m3_C"]
    joint = fit_model([spectrum, meas], ActuatorModel(start), free, cells=10)
    assert joint.success and {"current", "tip_displacement", "impedance"} <= set(joint.nrmse)
    assert joint.n_residuals == 2 * f.size + sum(int(np.isfinite(v).sum()) for v in meas.channels().values())
    z = {k: (joint.values[k] - tr[k]) / joint.uncertainties[k] for k in free}
    assert all(abs(v) < 4 for v in z.values()), z
    alone = fit_model(meas, ActuatorModel(start), free, cells=10)
    assert joint.uncertainties["capacitance_F"] < alone.uncertainties["capacitance_F"]


# ----------------------------------------------------------------------------- errors
def test_impedance_fit_errors():
    f = np.logspace(-2, 2, 9)
    rec = ImpedanceRecord(f, 100 + 1 / (2j * np.pi * f * 1e-3), source="z.csv")
    model = ActuatorModel(preset("paper-9375x2000x200"), ["nonlinear_capacitance"])
    with pytest.raises(FitError, match="impedance records need a linear model; non-linear effect"):
        fit_model(rec, model, ["capacitance_F"])
    with pytest.raises(ParameterError, match=r"impedance_noise = -1.0 .*relative sigma > 0"):
        fit_model(rec, preset("paper-9375x2000x200"), ["capacitance_F"], impedance_noise=-1.0)
    with pytest.raises(MeasurementError, match=r"z.csv: nothing to fit among the channels tip_per_volt_m_V"):
        fit_model(rec, preset("paper-9375x2000x200"), ["capacitance_F"], channels=["tip_per_volt_m_V"])


# ----------------------------------------------------------------------------- command line
def test_fit_and_compare_commands_read_impedance_files(tmp_path, capsys):
    """``fit Z.csv --params P --free ...`` recognises the spectrum by its columns; ``compare``
    reports its NRMSE; plots are Nyquist/Bode with the data as markers."""
    from pyactuator.cli import main

    spectrum = INDEPENDENT / "impedance" / "rc_leak_contact.csv"
    common = ["--preset", "paper-9375x2000x200", "--set", "contact_resistance_ohm=15", "--cells", "2"]
    fitted, js, png = tmp_path / "fitted.toml", tmp_path / "fit.json", tmp_path / "z.png"
    code = main(["fit", str(spectrum), *common, "--free", "through_resistance_ohm,capacitance_F,leakage_resistance_ohm",
                 "--set", "leakage_resistance_ohm=3000", "--z-noise", "0.005", "--quiet", "--out", str(fitted),
                 "--json", str(js), "--plot", str(png)])
    out = capsys.readouterr().out
    assert code == 0 and "impedance spectrum, 37 frequencies" in out and png.stat().st_size > 0
    result = json.loads(js.read_text())
    assert result["nrmse"]["impedance"] < 0.01 and result["measurements"] == []
    assert result["impedance"][str(spectrum)]["noise"]["impedance_ohm"]["relative_sigma"] == 0.005
    assert abs(result["fitted"]["leakage_resistance_ohm"] / 6450.0 - 1) < 0.01
    cmp_json = tmp_path / "cmp.json"
    assert main(["compare", str(spectrum), "--params", str(fitted), "--cells", "2", "--json", str(cmp_json)]) == 0
    assert "impedance_ohm: NRMSE" in capsys.readouterr().out
    nrmse = json.loads(cmp_json.read_text())["impedance"][str(spectrum)]["nrmse"]["impedance_ohm"]
    assert nrmse == pytest.approx(result["nrmse"]["impedance"], rel=1e-6)     # same model, same data
    assert main(["fit", str(spectrum), *common, "--free", "capacitance_F", "--each"]) == 2
    assert "is an impedance spectrum" in capsys.readouterr().err


# ----------------------------------------------------------------------------- diagnosis
def test_spectrum_signatures_of_independent_spectra():
    """Model-free signatures: the 45-degree line of a transmission line (R_sq 100 ohm/sq, R_t
    10 ohm: found 0.56-2.4 Hz with 0.5 % noise), the finite DC limit of a leaky sample, the
    capacitive limit of one RC (C within 1 % of the sample's: 0.2 % achieved)."""
    from pyactuator.inference.diagnose.impedance import spectrum_signatures

    f = icf.log_frequencies(1e-3, 100.0, 8)

    def names(sample):
        rec = ImpedanceRecord(f, icf.with_noise(icf.impedance_ohm(sample, f), 0.005, 2))
        return {s.name: s for s in spectrum_signatures(rec)}

    rc = names(icf.sample_from_whole(9.375e-3, 2e-3, 645.0, 2.09e-3))
    assert set(rc) == {"capacitive_limit"} and rc["capacitive_limit"].value == pytest.approx(2.09e-3, rel=0.01)
    line = names(icf.sample_from_whole(9.375e-3, 2e-3, 10.0, 2.09e-3, sheet_resistance_ohm_sq=100.0))
    assert set(line) == {"nyquist_45_degrees", "capacitive_limit"}
    lo, hi = line["nyquist_45_degrees"].band_Hz
    assert 1 / (2 * np.pi * 937.5 * 2.09e-3) < lo < hi < 1 / (2 * np.pi * 10.0 * 2.09e-3)   # between the corners
    leaky = names(icf.CASES["rc_leak_contact"][0])
    assert set(leaky) == {"dc_limit"} and "finite DC limit" in leaky["dc_limit"].text


def test_diagnose_command_on_a_leaky_spectrum(tmp_path, capsys):
    """diagnose Z.csv: leakage chosen (delta BIC -5e5), contact resistance not identifiable
    beside a free through resistance without sheet resistance, sheet resistance not either;
    the fitted model reproduces the spectrum (NRMSE 0.0033)."""
    from pyactuator.cli import main

    spectrum = INDEPENDENT / "impedance" / "rc_leak_contact.csv"
    js = tmp_path / "d.json"
    assert main(["diagnose", str(spectrum), "--preset", "paper-9375x2000x200", "--cells", "2", "--steps", "3",
                 "--effects", "leakage,contact_resistance,surface_resistance", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    d = json.loads(js.read_text())
    assert d["chosen_effects"] == ["leakage"] and "finite DC limit" in out
    contact = next(c for c in d["candidates"] if c["effect"] == "contact_resistance")
    assert not contact["significant"] and any("not identifiable" in n for n in contact["notes"])
    assert d["final"]["nrmse"]["impedance"] < 0.01
    assert abs(d["relative_noise"] / 0.005 - 1) < 0.3                 # the generator's noise, from the full model


def test_diagnose_finds_leakage_and_sheet_resistance_in_the_transmission_line():
    """The stored transmission-line spectrum (sheet + leakage + contact): leakage then sheet
    resistance chosen (delta BIC -7e5, -1.6e4); ion diffusion's second branch fits alike at step 2
    (said in the notes, the simpler effect kept); contact resistance is not significant beside the
    free through resistance (delta BIC -1 to -2)."""
    from pyactuator.inference.diagnose.impedance import diagnose_impedance

    d = diagnose_impedance(read_impedance(TLINE), preset("paper-9375x2000x200"), cells=10, steps=3,
                           effects="leakage,surface_resistance,contact_resistance,ion_diffusion")
    assert d.chosen == ["leakage", "surface_resistance"]
    sheet = next(c for c in d.candidates if c.effect == "surface_resistance" and c.significant)
    assert "45-degree" in sheet.signature and d.final.nrmse["impedance"] < 0.01
    assert set(d.to_dict()) >= {"signatures", "candidates", "chosen_effects", "final"}


def test_tip_per_volt_channel_fits_alpha():
    """A spectrum with the tip per volt (made by the model itself, 0.5 % proportional noise on both
    channels: a self-consistency check of the tip channel and its exact alpha column): alpha,
    C and R_t recovered within 4 sigma (achieved +0.58, +0.06, -0.37), each channel with its own
    estimated noise (0.00499 and 0.00459 for 0.005)."""
    from pyactuator.solvers.frequency import frequency_response

    truth = preset("paper-9375x2000x200")
    f = icf.log_frequencies(1e-2, 300.0, 6)
    r = frequency_response(truth, f, cells=4)
    rec = ImpedanceRecord(f, icf.with_noise(r.impedance_ohm, 0.005, 4), icf.with_noise(r.tip_per_volt_m_V, 0.005, 5))
    free = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]
    start = truth.replace(through_resistance_ohm=500.0, capacitance_F=3e-3, strain_to_charge_m3_C=3e-10)
    res = fit_model(rec, start, free, cells=4)
    assert res.success and set(res.nrmse) == {"impedance", "tip_per_volt"}
    flat = truth.flat()
    assert all(abs(res.values[k] - flat[k]) < 4 * res.uncertainties[k] for k in free)
    noise = res.impedance[0].noise
    assert all(abs(noise[c].relative / 0.005 - 1) < 0.35 for c in ("impedance_ohm", "tip_per_volt_m_V"))


def test_residual_plot_draws_the_relative_residual(tline_fit):
    """The residual panel shows 100 (model - data) / |data|, real and imaginary parts, in frequency
    order, with the +/- 2 eps band of the estimated noise."""
    from pyactuator.plotting.impedance_fit import impedance_residual_plot

    rec, res = tline_fit
    fit = res.impedance[0]
    axes = impedance_residual_plot(fit)
    assert len(axes) == 4
    order = np.argsort(rec.frequency_Hz)
    rel = 100 * fit.residual["impedance_ohm"][order] / np.abs(rec.impedance_ohm[order])
    re_line, im_line = axes[-1].get_lines()[:2]
    np.testing.assert_allclose(re_line.get_ydata(), rel.real, rtol=1e-12)
    np.testing.assert_allclose(im_line.get_ydata(), rel.imag, rtol=1e-12)
    band = axes[-1].patches[0]
    assert band.get_y() + band.get_height() == pytest.approx(200 * fit.noise["impedance_ohm"].relative)
    import matplotlib.pyplot as plt

    plt.close(axes[0].figure)
