"""Full-model least-squares fit: recovery within uncertainty, warnings, stopping, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator import ActuatorModel, PiecewiseLinear, Simulation, SquareWave
from pyactuator.cli import main
from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.fit import fit_model
from pyactuator.io.measurement import Measurement, with_noise
from pyactuator.model.effects import Effect, EffectParameter
from pyactuator.model.parameters import load_parameters, preset
from pyactuator.solvers.native import NativeSolver

PAPER = preset("paper-9375x2000x200")
FREE = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]
TRUE = {"through_resistance_ohm": 645.0, "capacitance_F": 2.09e-3, "strain_to_charge_m3_C": 4.56e-10}
SIGMA_I, SIGMA_V = 1e-5, 5e-7
T = np.arange(0.0, 30.0 + 1e-9, 0.01)          # 30 s at 100 Hz, 3001 samples


def record(params, seed, cells=10, t=T, amplitude=1.5, frequency=0.1, displacement_at=()):
    """Synthetic bench record: the sampled square drive (linear between samples, as the fit reads a
    measured drive), simulated with the native solver, plus noise with a fixed seed."""
    wave = PiecewiseLinear(t, SquareWave(amplitude, frequency)(t))
    sol = Simulation(params, cells=cells).solve(wave, t_s=t, fields=bool(displacement_at))
    return with_noise(Measurement.from_solution(sol, displacement_at), SIGMA_I, SIGMA_V, seed=seed)


START = ActuatorModel(PAPER.replace(through_resistance_ohm=900.0, capacitance_F=1.5e-3, strain_to_charge_m3_C=7e-10))


@pytest.fixture(scope="module")
def data():
    return record(PAPER, seed=21)


@pytest.fixture(scope="module")
def fitted(data):
    return fit_model(data, START, FREE)


def assert_recovered(res, rel):
    for name in FREE:
        v, u = res.values[name], res.uncertainties[name]
        assert abs(v - TRUE[name]) < 3 * u, (name, v, u)
        assert abs(v / TRUE[name] - 1) < rel, (name, v)


# ----------------------------------------------------------------------------- recovery
def test_fit_recovers_r_c_alpha_within_uncertainty(fitted):
    res = fitted
    assert res.status == "converged" and res.success
    assert_recovered(res, rel=0.005)
    assert 0.9 < res.chi2_reduced < 1.1                 # residuals at the noise level
    assert set(res.nrmse) == {"current", "tip_displacement"}
    assert res.nrmse["current"] < 0.005 and res.nrmse["tip_displacement"] < 0.005
    assert res.noise_sigma[0]["current_A"] == pytest.approx(SIGMA_I, rel=0.1)
    assert res.noise_sigma[0]["tip_displacement_m"] == pytest.approx(SIGMA_V, rel=0.1)
    assert not res.warnings and not res.at_bound
    assert res.nfev < 60
    assert res.correlation.shape == (3, 3) and np.allclose(np.diag(res.correlation), 1.0)
    assert np.all(np.abs(res.correlation) <= 1.0 + 1e-12)
    assert res.params.electrochemical.capacitance_F == res.values["capacitance_F"]


def test_fit_of_n40_data_without_sheet_resistance(data):
    d40 = record(PAPER, seed=22, cells=40)
    res = fit_model(d40, START, FREE, cells=10)
    assert res.success
    assert_recovered(res, rel=0.005)


def test_sampled_square_wave_systematic_is_small():
    """Data from the true square wave (switching at a sample instant) read back through the
    piecewise-linear drive: the documented drive-sampling systematic is below dt / (R C)."""
    sol = Simulation(PAPER).solve(SquareWave(1.5, 0.1), t_s=T, fields=False)
    m = with_noise(Measurement.from_solution(sol), SIGMA_I, SIGMA_V, seed=23)
    res = fit_model(m, START, FREE)
    bound = 0.01 / (645.0 * 2.09e-3)            # dt / (R C) = 0.74 %
    for name in FREE:
        assert abs(res.values[name] / TRUE[name] - 1) < bound


def test_joint_fit_of_two_records_with_missing_samples():
    a = record(PAPER, seed=24, t=np.arange(0, 20.0 + 1e-9, 0.02))
    b = record(PAPER, seed=25, t=np.arange(0, 40.0 + 1e-9, 0.04), amplitude=0.56, frequency=0.05)
    a.current_A[100:140] = np.nan
    b.tip_displacement_m[::7] = np.nan
    res = fit_model([a, b], START, FREE)
    assert res.success
    assert_recovered(res, rel=0.01)
    n = sum(int(np.isfinite(getattr(m, c)).sum()) for m in (a, b) for c in ("current_A", "tip_displacement_m"))
    assert res.n_residuals == n
    assert np.isnan(res.residuals[0]["current_A"][120]) and np.isfinite(res.residuals[0]["current_A"][10])


def test_fit_with_a_displacement_column(data):
    m = record(PAPER, seed=26, t=np.arange(0, 20.0 + 1e-9, 0.02), displacement_at=[0.005])
    start = ActuatorModel(PAPER.replace(strain_to_charge_m3_C=7e-10))
    res = fit_model(m, start, ["strain_to_charge_m3_C"], channels=["displacement_m@0.005"])
    assert list(res.nrmse) == ["displacement@0.005"]
    assert abs(res.values["strain_to_charge_m3_C"] - 4.56e-10) < 3 * res.uncertainties["strain_to_charge_m3_C"]


def test_alpha_scales_every_displacement_exactly():
    """The exact Jacobian column of alpha relies on this property of the linear model."""
    t = np.arange(0, 5.0, 0.01)
    w = PiecewiseLinear(t, SquareWave(1.5, 0.2)(t))
    names = ["current_A", "tip_displacement_m", "v_m"]
    base = NativeSolver(ActuatorModel(PAPER).discretise(10)).response(w, t, names)
    more = NativeSolver(ActuatorModel(PAPER.replace(strain_to_charge_m3_C=1.37 * 4.56e-10)).discretise(10)).response(
        w, t, names)
    assert np.allclose(more["tip_displacement_m"], 1.37 * base["tip_displacement_m"], rtol=1e-10, atol=1e-18)
    assert np.allclose(more["v_m"], 1.37 * base["v_m"], rtol=1e-10, atol=1e-18)
    assert np.array_equal(more["current_A"], base["current_A"])


def test_explicit_weights_scale_chi2(data, fitted):
    res = fit_model(data, START, FREE, weights={"current_A": 2 * SIGMA_I, "tip_displacement_m": 2 * SIGMA_V})
    assert res.noise_sigma[0] == {"current_A": 2 * SIGMA_I, "tip_displacement_m": 2 * SIGMA_V}
    assert res.chi2_reduced == pytest.approx(fitted.chi2_reduced / 4, rel=0.05)
    # the covariance is scaled by the reduced chi^2: uncertainties do not depend on the sigma scale
    for n in FREE:
        assert res.uncertainties[n] == pytest.approx(fitted.uncertainties[n], rel=0.05)
    with pytest.raises(ParameterError, match="noise sigma"):
        fit_model(data, START, FREE, weights={"current_A": 0.0})


class ExtraCapacitance(Effect):
    """Test-only effect: a non-straining capacitance in parallel with each cell's C_eq."""

    name = "test_extra_capacitance"
    parameters = (EffectParameter("capacitance_F", 2e-4, 1e-9, 1e-1, "whole-sample extra capacitance [F]"),)

    def modify_circuit(self, circuit, params):
        c = self.values(params)["capacitance_F"]
        for k in range(circuit.cells):
            circuit.add_capacitor(f"Cx{k}", f"c{k}", c / circuit.cells, cell=k, strain=False)


def test_fit_an_effect_parameter():
    eff = ExtraCapacitance()
    truth = ActuatorModel(PAPER.with_effect_parameters(eff.name, capacitance_F=5e-4), (eff,))
    t = np.arange(0, 20.0 + 1e-9, 0.02)
    wave = PiecewiseLinear(t, SquareWave(1.5, 0.1)(t))
    sol = NativeSolver(truth.discretise(10)).solve(wave, t, fields=False)
    m = with_noise(Measurement.from_solution(sol), SIGMA_I, SIGMA_V, seed=27)
    start = ActuatorModel(PAPER, (eff,))                    # effect default 2e-4
    res = fit_model(m, start, [f"{eff.name}.capacitance_F"])
    v, u = res.values[f"{eff.name}.capacitance_F"], res.uncertainties[f"{eff.name}.capacitance_F"]
    assert res.success and abs(v - 5e-4) < 3 * u and abs(v / 5e-4 - 1) < 0.02
    assert res.params.effects[eff.name]["capacitance_F"] == v
    assert res.bounds[f"{eff.name}.capacitance_F"] == (pytest.approx(2e-7), pytest.approx(1e-1))


# ----------------------------------------------------------------------------- warnings and stopping
def test_quasi_static_data_do_not_identify_e_and_xi(data):
    start = ActuatorModel(PAPER.replace(young_modulus_Pa=3e8, damping_N_s_m2=0.6))
    res = fit_model(data, start, ["young_modulus_Pa", "damping_N_s_m2"])
    text = " ".join(res.warnings)
    assert "young_modulus_Pa is not identifiable" in text
    assert "damping_N_s_m2 is not identifiable" in text
    assert res.uncertainties["young_modulus_Pa"] > 0.5 * res.values["young_modulus_Pa"]


def test_interrupt_returns_the_best_point(data):
    seen = []

    def stop(info):
        seen.append(info["cost"])
        if info["nfev"] >= 6:
            raise KeyboardInterrupt

    res = fit_model(data, START, FREE, progress=stop)
    assert res.status == "interrupted" and not res.success
    assert res.nfev == 6
    assert res.cost == pytest.approx(min(seen))
    assert res.cost < seen[0]                      # better than the start
    assert all(math.isfinite(v) for v in res.values.values())
    assert all(math.isnan(u) for u in res.uncertainties.values())
    assert any("interrupted" in w for w in res.warnings)


def test_interrupt_inside_the_model_evaluation(data, monkeypatch):
    # the metric of the interrupted first pass
    start_cost = fit_model(data, START, FREE, max_nfev=1, noise="white").cost
    calls = {"n": 0}
    original = NativeSolver.response

    def response(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 7:
            raise KeyboardInterrupt
        return original(self, *a, **k)

    monkeypatch.setattr(NativeSolver, "response", response)
    res = fit_model(data, START, FREE)
    assert res.status == "interrupted" and res.nfev == 7 and calls["n"] == 7   # no evaluation after Ctrl-C
    assert res.cost < start_cost and all(math.isfinite(v) for v in res.values.values())


def test_max_nfev_returns_the_best_point(data):
    res = fit_model(data, START, FREE, max_nfev=6)
    assert res.status == "max_nfev" and not res.success
    assert any("not converged" in w for w in res.warnings)
    assert all(math.isfinite(u) for u in res.uncertainties.values())     # at the best point
    # the metric of the interrupted first pass
    start_cost = fit_model(data, START, FREE, max_nfev=1, noise="white").cost
    assert res.cost < start_cost


def test_parameter_at_a_bound_is_flagged(data):
    res = fit_model(data, START, FREE, bounds={"capacitance_F": (1e-3, 1.8e-3)})
    assert res.at_bound == {"capacitance_F": "upper"}
    assert res.values["capacitance_F"] == pytest.approx(1.8e-3)
    assert any("capacitance_F ended at its upper bound" in w for w in res.warnings)


def test_bad_free_parameters(data):
    with pytest.raises(ParameterError, match="did you mean capacitance_F"):
        fit_model(data, START, ["capacitance_f"])
    with pytest.raises(ParameterError, match="effect 'strain_lag' is not in the model"):
        fit_model(data, START, ["strain_lag.strain_lag_time_s"])
    with pytest.raises(ParameterError, match="starts at inf"):
        fit_model(data, START, ["leakage_resistance_ohm"])
    with pytest.raises(ParameterError, match="not free"):
        fit_model(data, START, ["capacitance_F"], bounds={"through_resistance_ohm": (1, 2)})
    with pytest.raises(ParameterError, match="outside its bounds"):
        fit_model(data, START, ["capacitance_F"], bounds={"capacitance_F": (1e-6, 1e-5)})
    shifted = Measurement(data.t_s - 1.0, data.voltage_V, data.current_A)
    with pytest.raises(MeasurementError, match="rest state is at t = 0"):
        fit_model(shifted, START, ["capacitance_F"])


def test_leakage_from_a_finite_start(data):
    leaky = record(PAPER.replace(leakage_resistance_ohm=2e4), seed=28, t=np.arange(0, 20.0 + 1e-9, 0.02))
    start = ActuatorModel(PAPER.replace(leakage_resistance_ohm=1e5))
    res = fit_model(leaky, start, ["leakage_resistance_ohm", "capacitance_F"])
    v, u = res.values["leakage_resistance_ohm"], res.uncertainties["leakage_resistance_ohm"]
    assert abs(v - 2e4) < 3 * u and abs(v / 2e4 - 1) < 0.05


def test_sheet_resistance_from_a_zero_start_with_bounds():
    m = record(PAPER.replace(sheet_resistance_ohm_sq=30.0), seed=29, t=np.arange(0, 20.0 + 1e-9, 0.01))
    res = fit_model(m, PAPER, ["sheet_resistance_ohm_sq", "through_resistance_ohm"],
                    bounds={"sheet_resistance_ohm_sq": (0.0, 200.0)})
    assert res.start["sheet_resistance_ohm_sq"] == 100.0          # moved off the bound it started on
    for name, true in (("sheet_resistance_ohm_sq", 30.0), ("through_resistance_ohm", 645.0)):
        assert abs(res.values[name] - true) < 3 * res.uncertainties[name]
    assert abs(res.values["sheet_resistance_ohm_sq"] / 30.0 - 1) < 0.05


# ----------------------------------------------------------------------------- outputs
def test_result_outputs(fitted, tmp_path):
    d = json.loads(json.dumps(fitted.to_dict(), allow_nan=False))
    assert set(d["fitted"]) == set(FREE) and d["status"] == "converged" and d["success"] is True
    assert d["correlation"]["names"] == FREE and len(d["correlation"]["matrix"]) == 3
    assert set(d["nrmse"]) == {"current", "tip_displacement"} and isinstance(d["bic"], float)
    toml = fitted.save_params(tmp_path / "fitted.toml")
    back = load_parameters(toml)
    assert back.electrochemical.through_resistance_ohm == fitted.values["through_resistance_ohm"]
    assert back.coupling.strain_to_charge_m3_C == fitted.values["strain_to_charge_m3_C"]
    text = fitted.summary()
    assert "converged" in text and "through_resistance_ohm" in text and "NRMSE" in text
    from pyactuator.plotting import save_figure
    from pyactuator.plotting.fit import fit_plot

    save_figure(fit_plot(fitted).flat[0].figure, tmp_path / "fit.png")
    assert (tmp_path / "fit.png").stat().st_size > 30_000


def test_bic_penalises_useless_parameters(data, fitted):
    more = fit_model(data, START, FREE + ["density_kg_m3"])
    assert more.bic - fitted.bic > 0.5 * math.log(more.n_residuals)


# ----------------------------------------------------------------------------- CLI
def test_cli_fit(data, tmp_path, capsys):
    csv = tmp_path / "d.csv"
    data.to_csv(csv)
    out, js, png = tmp_path / "f.toml", tmp_path / "f.json", tmp_path / "f.png"
    code = main(["fit", str(csv), "--preset", "paper-9375x2000x200", "--set", "capacitance_F=3e-3",
                 "--free", ",".join(FREE), "--out", str(out), "--json", str(js), "--plot", str(png)])
    assert code == 0
    d = json.loads(js.read_text())
    assert abs(d["fitted"]["capacitance_F"] - 2.09e-3) < 3 * d["uncertainty"]["capacitance_F"]
    assert load_parameters(out).electrochemical.capacitance_F == d["fitted"]["capacitance_F"]
    captured = capsys.readouterr()
    assert "converged" in captured.out and "fit:" in captured.err      # progress on stderr
    assert main(["simulate", "--params", str(out), "--duration", "1", "--step", "0.01",
                 "--out", str(tmp_path / "s.csv")]) == 0


def test_cli_fit_exit_codes(data, tmp_path, capsys):
    csv = tmp_path / "d.csv"
    data.to_csv(csv)
    js = tmp_path / "nc.json"
    assert main(["fit", str(csv), "--preset", "paper-9375x2000x200", "--free", ",".join(FREE),
                 "--set", "capacitance_F=3e-3", "--max-nfev", "3", "--quiet", "--json", str(js)]) == 1
    assert json.loads(js.read_text())["status"] == "max_nfev"       # best point still written
    assert main(["fit", str(csv), "--preset", "paper-9375x2000x200", "--free", "capacitance_f", "--quiet"]) == 2
    assert "did you mean capacitance_F" in capsys.readouterr().err
    assert main(["fit", str(tmp_path / "none.csv"), "--preset", "paper-9375x2000x200", "--free",
                 "capacitance_F", "--quiet"]) == 2
    assert main(["fit", str(csv), "--preset", "paper-9375x2000x200", "--free", "capacitance_F",
                 "--bounds", "capacitance_F=1e-3", "--quiet"]) == 2
