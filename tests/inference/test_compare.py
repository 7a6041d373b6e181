"""compare: metrics, noise band regions labelled by drive phase, plot, JSON, CLI; synthetic data."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator import ActuatorModel, PiecewiseLinear, preset
from pyactuator.cli import main
from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.compare import (
    compare,
    drive_phases,
    model_outputs,
    simplified_drive,
)
from pyactuator.inference.fit import Instrument, fit_model
from pyactuator.inference.synthetic import (
    DEFAULT_NOISE,
    OUTSIDE_STRUCTURES,
    make_measurement,
    make_measurements,
    sample_parameters,
    square_drive,
)
from pyactuator.io.measurement import Measurement, read_measurement
from pyactuator.plotting import save_figure
from pyactuator.plotting.compare import comparison_plot

PAPER = preset("paper-9375x2000x200")
BASE = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]
SHORT = dict(duration_s=20.0, sample_rate_Hz=50.0)


@pytest.fixture(scope="module")
def control():
    return make_measurement(PAPER, None, seed=11, **SHORT)


@pytest.fixture(scope="module")
def control_truth(control):
    """The control's own truth (its scattered R, C, alpha) as the model."""
    f = {k: float(control.meta[f"true_{k}"]) for k in BASE}
    return ActuatorModel(PAPER.replace(**f))


@pytest.fixture(scope="module")
def leaky():
    return make_measurement(PAPER, "leakage", seed=12, **SHORT)


# ----------------------------------------------------------------------------- synthetic generator
def test_square_drive_rest_then_square():
    t, V = square_drive(1.5, 0.1, 30.0, 100.0, 2.0)
    assert t.size == 3001 and t[1] - t[0] == pytest.approx(0.01)
    assert np.all(V[t < 2.0 - 1e-9] == 0.0)
    assert V[np.searchsorted(t, 2.01)] == 1.5                    # +A first
    assert V[np.searchsorted(t, 7.01)] == -1.5 and V[np.searchsorted(t, 12.01)] == 1.5
    assert set(np.unique(V)) == {-1.5, 0.0, 1.5}


def test_make_measurement_scatter_noise_and_metadata(control):
    m = control
    assert m.t_s.size == 1001 and m.current_A is not None and m.tip_displacement_m is not None
    # the truth is scattered around the nominal parameters and recorded
    for k in BASE:
        true = float(m.meta[f"true_{k}"])
        assert true != PAPER.flat()[k] and abs(math.log(true / PAPER.flat()[k])) < 4 * 0.05
    assert m.meta["hidden_effect"] == "none"
    # measured-style noise at the requested level (estimated from the data alone)
    from pyactuator.inference.identify import noise_sigma

    assert noise_sigma(m.current_A) == pytest.approx(DEFAULT_NOISE["current_A"], rel=0.15)
    assert noise_sigma(m.tip_displacement_m) == pytest.approx(DEFAULT_NOISE["tip_displacement_m"], rel=0.15)
    # same seed, same record; other seed, other sample
    again = make_measurement(PAPER, None, seed=11, **SHORT)
    assert np.array_equal(again.current_A, m.current_A)
    other = make_measurement(PAPER, None, seed=12, **SHORT)
    assert other.meta["true_capacitance_F"] != m.meta["true_capacitance_F"]


def test_make_measurement_hidden_effect_values_and_errors():
    p, vals = sample_parameters(PAPER, "leakage", scatter=0.0)
    assert vals == {"leakage_resistance_ohm": pytest.approx(20 * 645.0)}
    assert p.effects["leakage"]["leakage_resistance_ohm"] == pytest.approx(12900.0)
    _, vals = sample_parameters(PAPER, "strain_lag", {"strain_lag_time_s": 0.8})
    assert vals == {"strain_lag_time_s": 0.8}
    _, vals = sample_parameters(PAPER, "displacement_drift")
    assert vals == OUTSIDE_STRUCTURES["displacement_drift"]
    with pytest.raises(ParameterError, match="unknown; allowed"):
        sample_parameters(PAPER, "no_such_effect")
    with pytest.raises(ParameterError, match="unknown key"):
        sample_parameters(PAPER, "leakage", {"sheet_resistance_ohm_sq": 3.0})
    with pytest.raises(ParameterError, match="unknown key"):
        make_measurement(PAPER, None, noise={"voltage_V": 1e-3}, **SHORT)
    with pytest.raises(ParameterError, match="rest_s"):
        square_drive(1.0, 0.1, 10.0, 50.0, 12.0)


def test_make_measurements_same_sample_independent_noise():
    ms = make_measurements(PAPER, (0.5, 1.5), seed=3, duration_s=8.0, sample_rate_Hz=25.0, rest_s=1.0)
    assert [m.meta["amplitude_V"] for m in ms] == ["0.5", "1.5"]
    assert ms[0].meta["true_capacitance_F"] == ms[1].meta["true_capacitance_F"]
    # noise independent between the files: the residual of the exact rescaled record is uncorrelated
    r = ms[1].current_A - 3.0 * ms[0].current_A
    assert np.std(r) > 2.5 * DEFAULT_NOISE["current_A"]


def test_outside_structures_change_only_their_channel():
    base = make_measurement(PAPER, None, seed=5, **SHORT)
    drift = make_measurement(PAPER, "displacement_drift", seed=5, **SHORT)
    dist = make_measurement(PAPER, "current_disturbance", seed=5, **SHORT)
    assert np.array_equal(drift.current_A, base.current_A)
    d = drift.tip_displacement_m - base.tip_displacement_m
    assert d[-1] == pytest.approx(OUTSIDE_STRUCTURES["displacement_drift"]["drift_m"]
                                  * (1 - math.exp(-20.0 / OUTSIDE_STRUCTURES["displacement_drift"]["drift_time_s"])))
    assert np.array_equal(dist.tip_displacement_m, base.tip_displacement_m)
    assert np.max(np.abs(dist.current_A - base.current_A)) == pytest.approx(25e-6, rel=0.01)


# ----------------------------------------------------------------------------- drive helpers
def test_simplified_drive_is_the_same_function():
    t, V = square_drive(1.5, 0.1, 30.0, 100.0, 2.0)
    w = simplified_drive(t, V)
    assert w.time_s.size < 30                    # only the samples around the switches
    tq = np.linspace(0, 30, 20011)
    assert np.array_equal(w(tq), PiecewiseLinear(t, V)(tq))
    # a curved drive keeps every sample except where it is straight (the sine's inflection at t = 0.5)
    ts = np.linspace(0, 1, 101)
    vs = np.sin(2 * np.pi * ts)
    ws = simplified_drive(ts, vs)
    assert ws.time_s.size == 100 and 0.5 not in ws.time_s
    assert np.allclose(ws(tq / 30), PiecewiseLinear(ts, vs)(tq / 30), rtol=0, atol=1e-14)


def test_drive_phases_rest_after_switch_plateau(control):
    ph = drive_phases(control.t_s, control.voltage_V, control.current_A)
    t = control.t_s
    assert ph.half_period_s == pytest.approx(5.0)
    tau = float(control.meta["true_through_resistance_ohm"]) * float(control.meta["true_capacitance_F"])
    assert ph.decay_time_s == pytest.approx(tau, rel=0.1)            # 1/e of the switch-aligned current
    assert ph.after_switch_s == pytest.approx(min(3 * ph.decay_time_s, 2.5))
    assert ph.label(int(np.searchsorted(t, 1.0))) == "rest"
    assert ph.label(int(np.searchsorted(t, 2.5))) == "after switch"
    assert ph.label(int(np.searchsorted(t, 6.5))) == "plateau"
    assert ph.label(int(np.searchsorted(t, 7.3))) == "after switch"
    # an explicit window
    ph2 = drive_phases(t, control.voltage_V, None, after_switch_s=0.5)
    assert ph2.label(int(np.searchsorted(t, 2.8))) == "plateau"
    # a drive that ends at 0 V: after its window, rest again
    V = np.where(t < 12.0, control.voltage_V, 0.0)
    ph3 = drive_phases(t, V, None, after_switch_s=1.0)
    assert ph3.label(int(np.searchsorted(t, 12.5))) == "after switch"
    assert ph3.label(int(np.searchsorted(t, 15.0))) == "rest"


# ----------------------------------------------------------------------------- compare
def test_compare_with_the_truth_stays_in_the_noise_band(control, control_truth):
    cmp = compare(control, control_truth, cells=10)
    assert set(cmp.channels) == {"current_A", "tip_displacement_m"}
    for c, cc in cmp.channels.items():
        rng = float(np.nanmax(control.channels()[c]) - np.nanmin(control.channels()[c]))
        # the residual is the noise: RMSE ~ sigma, NRMSE ~ sigma / range
        assert cc.rmse == pytest.approx(cc.noise_sigma, rel=0.15)
        assert cc.nrmse == pytest.approx(cc.noise_sigma / rng, rel=0.15)
        assert cc.max_abs_error < 5 * cc.noise_sigma
        assert cc.regions == []
    assert cmp.nrmse.keys() == {"current", "tip_displacement"}
    assert "within the noise band" in cmp.summary()


def test_compare_finds_the_leakage_plateau_regions(leaky):
    fit = fit_model(leaky, ActuatorModel(PAPER), BASE)
    cmp = compare(leaky, fit.model)
    cur = cmp.channels["current_A"]
    assert cur.regions, "the leakage plateau must leave the noise band"
    phases = {r.phase for r in cur.regions}
    assert "plateau" in phases
    big = max(cur.regions, key=lambda r: r.z)
    assert big.z > 20 and big.samples >= cmp.files[0].window
    # model - data < 0 where the data keep a leakage current in the direction of the drive level
    for r in cur.regions:
        if r.phase == "plateau":
            lvl = np.sign(np.median(leaky.voltage_V[(leaky.t_s >= r.start_s) & (leaky.t_s <= r.end_s)]))
            assert np.sign(r.mean_residual) == -lvl
    assert cur.max_abs_error > 10 * cur.noise_sigma
    assert cur.phase_of_max in ("after switch", "plateau")
    assert cur.time_of_max_s > 2.0                      # never in the rest before the drive
    text = cmp.summary()
    assert "region(s) beyond the noise band" in text and "plateau" in text
    d = cmp.to_dict()
    json.dumps(d)
    assert d["channels"]["current"]["regions"][0]["phase"] in ("after switch", "plateau", "rest")
    assert d["files"][0]["smoothing_samples"] == cmp.files[0].window


def test_compare_plot_and_outputs_reuse(leaky, tmp_path):
    fit = fit_model(leaky, ActuatorModel(PAPER), BASE)
    outs = model_outputs(leaky, fit.model, drive_hold="linear")
    a = compare(leaky, fit.model, outputs=outs)
    b = compare(leaky, fit.model, instrument=Instrument.none(), drive_hold="linear")
    assert a.channels["current_A"].rmse == b.channels["current_A"].rmse
    # the fit's own outputs (with its offsets and drive delay) give the numbers of a compare
    # that fits the same nuisances at the fit's physics
    c = compare(leaky, fit.model, outputs=[dict(o) for o in fit.model_outputs])
    d = compare(leaky, fit.model)
    assert c.channels["current_A"].rmse == pytest.approx(d.channels["current_A"].rmse, rel=1e-6)
    path = tmp_path / "cmp.png"
    save_figure(comparison_plot(a).flat[0].figure, path)
    assert path.stat().st_size > 20_000


def test_compare_multi_file_pools_channels(tmp_path):
    ms = make_measurements(PAPER, (0.5, 1.5), seed=4, duration_s=10.0, sample_rate_Hz=25.0)
    cmp = compare(ms, ActuatorModel(PAPER))
    assert len(cmp.files) == 2
    pooled = cmp.channels["current_A"]
    assert pooled.samples == sum(f.channels["current_A"].samples for f in cmp.files)
    assert pooled.max_abs_error == max(f.channels["current_A"].max_abs_error for f in cmp.files)
    save_figure(comparison_plot(cmp).flat[0].figure, tmp_path / "two.png")
    assert (tmp_path / "two.png").exists()


def test_compare_without_current_and_errors(control):
    m = Measurement(control.t_s, control.voltage_V, None, control.tip_displacement_m, {}, {}, [], "disp.csv")
    cmp = compare(m, ActuatorModel(PAPER))
    assert list(cmp.channels) == ["tip_displacement_m"]
    # the phases' decay time comes from the model's current
    assert math.isfinite(cmp.files[0].phases.decay_time_s)
    with pytest.raises(ParameterError, match="no measurement"):
        compare([], ActuatorModel(PAPER))
    with pytest.raises(ParameterError, match="band_sigma"):
        compare(control, ActuatorModel(PAPER), band_sigma=0.0)
    bad = Measurement(control.t_s, control.voltage_V, control.current_A, None, {0.5: control.tip_displacement_m})
    with pytest.raises(MeasurementError, match="outside the beam"):
        compare(bad, ActuatorModel(PAPER))


# ----------------------------------------------------------------------------- CLI
def test_cli_compare_writes_json_and_plot(leaky, tmp_path, capsys):
    data = tmp_path / "leaky.csv"
    leaky.to_csv(data)
    out_json, out_png = tmp_path / "c.json", tmp_path / "c.png"
    code = main(["compare", str(data), "--preset", "paper-9375x2000x200", "--json", str(out_json),
                 "--plot", str(out_png)])
    assert code == 0
    text = capsys.readouterr().out
    assert "NRMSE" in text and "beyond the noise band" in text
    d = json.loads(out_json.read_text())
    assert d["nrmse"]["current"] > 0 and d["channels"]["current"]["regions"]
    assert out_png.stat().st_size > 20_000
    # the same file read back is what was compared
    assert read_measurement(data).t_s.size == leaky.t_s.size


def test_cli_compare_with_add_effect(leaky, tmp_path, capsys):
    data = tmp_path / "leaky.csv"
    leaky.to_csv(data)
    R = float(leaky.meta["hidden_leakage_resistance_ohm"])
    truth = [f"--set=through_resistance_ohm={leaky.meta['true_through_resistance_ohm']}",
             f"--set=capacitance_F={leaky.meta['true_capacitance_F']}",
             f"--set=strain_to_charge_m3_C={leaky.meta['true_strain_to_charge_m3_C']}",
             f"--set=leakage_resistance_ohm={R}"]
    out_json = tmp_path / "c.json"
    assert main(["compare", str(data), "--preset", "paper-9375x2000x200", *truth, "--add", "leakage",
                 "--json", str(out_json)]) == 0
    d = json.loads(out_json.read_text())
    assert d["model"]["effects"] == ["leakage"]
    assert d["channels"]["current"]["regions"] == []           # the true model: noise only


def test_cli_compare_bad_input(tmp_path, capsys):
    assert main(["compare", str(tmp_path / "missing.csv"), "--preset", "paper-9375x2000x200"]) == 2
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["compare", "--help"])
