"""Bench methods of paper section 3: round trips through the simulator with known parameters.

Each synthetic record is simulated with the library (native solver or the beam's modes) from
a known parameter set, noise with a fixed seed is added, and the identified value must agree
with the truth within 3 of its own standard uncertainties and within a sane relative bound.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator import Simulation, SquareWave
from pyactuator.cli import main
from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify import (
    find_switches,
    identify_coupling,
    identify_damping,
    identify_rc,
    identify_stiffness,
    noise_sigma,
    simulate_release,
)
from pyactuator.io.measurement import Measurement, with_noise
from pyactuator.model.beam import Beam
from pyactuator.model.parameters import load_parameters, preset

PAPER = preset("paper-9375x2000x200")
R_TRUE, C_TRUE, ALPHA_TRUE = 645.0, 2.09e-3, 4.56e-10
SIGMA_I, SIGMA_V = 1e-5, 5e-7          # bench noise: 10 uA, 0.5 um
T = np.arange(0.0, 30.0 + 1e-9, 0.01)  # 30 s at 100 Hz


def square_record(params, seed, cells=10):
    """+/-1.5 V, 0.1 Hz square (the paper's drive) sampled at 100 Hz, with bench noise."""
    sol = Simulation(params, cells=cells).solve(SquareWave(1.5, 0.1), t_s=T, fields=False)
    return with_noise(Measurement.from_solution(sol), SIGMA_I, SIGMA_V, seed=seed)


@pytest.fixture(scope="module")
def paper_record():
    return square_record(PAPER, seed=11)


@pytest.fixture(scope="module")
def leaky_params():
    return PAPER.replace(leakage_resistance_ohm=2e4)


@pytest.fixture(scope="module")
def leaky_record(leaky_params):
    return square_record(leaky_params, seed=12)


def within(est, u, true, rel):
    """|est - true| < 3 u and < rel * |true|."""
    return abs(est - true) < 3 * u and abs(est - true) < rel * abs(true)


# ----------------------------------------------------------------------------- helpers
def test_noise_sigma_of_white_noise_on_a_smooth_signal():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 10, 5000)
    y = np.exp(-t / 1.3) + rng.normal(0, 1e-3, t.size)
    y[::700] += 1.0                        # a few switches / outliers
    assert noise_sigma(y) == pytest.approx(1e-3, rel=0.05)


def test_find_switches_of_the_square_drive(paper_record):
    sw = find_switches(paper_record.t_s, paper_record.voltage_V)
    assert len(sw) == 6
    assert [round(s.after_V - s.before_V, 6) for s in sw] == [1.5, -3.0, 3.0, -3.0, 3.0, -3.0]
    # the switch time is where the sampled voltage crosses mid-jump: within one sample of k * 5 s
    assert all(abs(s.time_s - 5.0 * k) <= 0.01 for k, s in enumerate(sw))


# ----------------------------------------------------------------------------- RC (eq. 3.1)
def test_rc_round_trip(paper_record):
    r = identify_rc(paper_record)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, R_TRUE, 0.01)
    assert within(r.capacitance_F, r.capacitance_uncertainty_F, C_TRUE, 0.01)
    assert within(r.time_constant_s, r.time_constant_uncertainty_s, R_TRUE * C_TRUE, 0.005)
    assert len(r.segments) == 6
    assert r.looks_like_rc and r.returns_to_zero and not r.leakage_detected
    assert r.leakage_resistance_lower_bound_ohm > 1e5
    assert all(s.r_squared > 0.999 for s in r.segments)
    assert all(0.7 < s.residual_to_noise < 1.4 for s in r.segments)


def test_rc_with_leakage_finds_r_cc(leaky_record):
    r = identify_rc(leaky_record)
    assert r.leakage_detected
    assert within(r.leakage_resistance_ohm, r.leakage_resistance_uncertainty_ohm, 2e4, 0.05)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, R_TRUE, 0.01)
    assert within(r.capacitance_F, r.capacitance_uncertainty_F, C_TRUE, 0.01)
    assert r.parameters()["leakage_resistance_ohm"] == r.leakage_resistance_ohm
    forced = identify_rc(leaky_record, leakage=False)
    assert not forced.looks_like_rc          # without the offset the residuals show structure


def test_rc_flags_a_distributed_line():
    r = identify_rc(square_record(PAPER.replace(sheet_resistance_ohm_sq=200.0), seed=13))
    assert not r.looks_like_rc
    assert any("does not look like single-RC" in n for n in r.notes)


def test_rc_and_coupling_skip_missing_samples(paper_record):
    m = Measurement(paper_record.t_s, paper_record.voltage_V, paper_record.current_A.copy(),
                    paper_record.tip_displacement_m.copy())
    rng = np.random.default_rng(0)
    m.current_A[rng.choice(T.size, 300, replace=False)] = np.nan
    m.current_A[1] = np.nan                              # the first sample after the first switch
    m.tip_displacement_m[rng.choice(T.size, 300, replace=False)] = np.nan
    r = identify_rc(m)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, R_TRUE, 0.01)
    assert within(r.capacitance_F, r.capacitance_uncertainty_F, C_TRUE, 0.01)
    assert sum(s.samples for s in r.segments) < T.size - 300
    c = identify_coupling(m, PAPER)
    assert within(c.alpha_m3_C, c.alpha_uncertainty_m3_C, ALPHA_TRUE, 0.01)


def test_rc_says_when_the_half_period_is_too_short():
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    sol = Simulation(PAPER).solve(SquareWave(1.5, 1.0), t_s=t, fields=False)     # half period 0.5 s << RC
    r = identify_rc(with_noise(Measurement.from_solution(sol), SIGMA_I, SIGMA_V, seed=14))
    assert not r.returns_to_zero and any("has not decayed" in n for n in r.notes)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, R_TRUE, 0.01)


def test_rc_needs_switches_and_current(paper_record):
    flat = Measurement(paper_record.t_s, np.full(T.size, 1.5), paper_record.current_A)
    with pytest.raises(MeasurementError, match="no voltage switch"):
        identify_rc(flat)
    with pytest.raises(MeasurementError, match="current column"):
        identify_rc(Measurement(paper_record.t_s, paper_record.voltage_V))
    with pytest.raises(ParameterError, match="leakage"):
        identify_rc(paper_record, leakage="maybe")


def test_rc_result_is_json_ready_and_plots(paper_record, tmp_path):
    r = identify_rc(paper_record)
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["method"] == "rc" and d["leakage_resistance_ohm"] is None   # inf -> null
    assert d["parameters"]["capacitance_F"] == pytest.approx(r.capacitance_F)
    assert len(d["segments"]) == 6 and "resistance_ohm" in d["segments"][0]
    assert "R   =" in r.summary() and "ohm" in r.summary()
    r.plot(tmp_path / "rc.png")
    assert (tmp_path / "rc.png").stat().st_size > 20_000


# ----------------------------------------------------------------------------- coupling (eqs. 3.2-3.3)
@pytest.mark.parametrize("strain", ["arc", "linear"])
def test_coupling_round_trip(paper_record, strain):
    c = identify_coupling(paper_record, PAPER, strain=strain)
    assert within(c.alpha_m3_C, c.alpha_uncertainty_m3_C, ALPHA_TRUE, 0.01)
    assert len(c.swings) == 5
    assert all(abs(s.alpha_m3_C / ALPHA_TRUE - 1) < 0.01 for s in c.swings)
    assert c.alpha_regression_m3_C == pytest.approx(ALPHA_TRUE, rel=0.01)


def test_coupling_strain_is_a_fraction(paper_record):
    c = identify_coupling(paper_record, PAPER)
    s = c.swings[0]
    g = PAPER.geometry
    # eq. 3.3 without the factor 100: a 320 um swing of a 9.375 mm beam is a strain of ~7e-4
    assert abs(s.strain) == pytest.approx(g.thickness_m * abs(s.tip_displacement_m) / g.length_m**2, rel=0.01)
    assert 1e-4 < abs(s.strain) < 1e-2


def test_coupling_subtracts_the_leakage_current(leaky_params, leaky_record):
    c = identify_coupling(leaky_record, leaky_params)
    assert within(c.alpha_m3_C, c.alpha_uncertainty_m3_C, ALPHA_TRUE, 0.01)
    ignoring = identify_coupling(leaky_record, leaky_params, leakage_resistance_ohm=math.inf)
    assert abs(ignoring.alpha_m3_C - ALPHA_TRUE) > 3 * ignoring.alpha_uncertainty_m3_C


def test_coupling_needs_displacement_and_plots(paper_record, tmp_path):
    with pytest.raises(MeasurementError, match="tip_displacement_m"):
        identify_coupling(Measurement(paper_record.t_s, paper_record.voltage_V, paper_record.current_A), PAPER)
    c = identify_coupling(paper_record, PAPER.geometry)
    assert json.loads(json.dumps(c.to_dict(), allow_nan=False))["method"] == "coupling"
    c.plot(tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 20_000


# ----------------------------------------------------------------------------- stiffness (eqs. 3.4-3.5)
def flexure_ramp(seed, curvature=0.0):
    g = PAPER.geometry
    k = 3 * PAPER.mechanical.young_modulus_Pa * g.second_moment_m4 / g.length_m**3
    x = np.arange(1, 11) * 10e-6          # 100 um in 10 um steps (FemtoTools ramp)
    F = k * x * (1 + curvature * x / x.max()) + np.random.default_rng(seed).normal(0, 0.2e-6, x.size)
    return k, x, F


def test_stiffness_round_trip():
    k, x, F = flexure_ramp(seed=1)
    r = identify_stiffness(F, x, PAPER)
    assert within(r.stiffness_N_m, r.stiffness_uncertainty_N_m, k, 0.02)
    assert within(r.young_modulus_Pa, r.young_modulus_uncertainty_Pa, 2e8, 0.02)
    assert r.linear and r.r_squared > 0.999 and abs(r.intercept_N) < 3 * r.intercept_uncertainty_N
    # E = 4 k L^3 / (w h^3) is 3 E I / L^3 solved for E
    g = PAPER.geometry
    assert r.young_modulus_Pa == pytest.approx(r.stiffness_N_m * g.length_m**3 / (3 * g.second_moment_m4), rel=1e-12)


def test_stiffness_linearity_check_and_geometry_uncertainty():
    k, x, F = flexure_ramp(seed=2, curvature=0.3)
    r = identify_stiffness(F, x, PAPER)
    assert not r.linear and abs(r.curvature_t) > 3
    k, x, F = flexure_ramp(seed=1)
    plain = identify_stiffness(F, x, PAPER)
    geo = identify_stiffness(F, x, PAPER, geometry_uncertainty_m=(0.0, 0.0, 5e-6))
    rel = math.hypot(plain.young_modulus_uncertainty_Pa / plain.young_modulus_Pa, 3 * 5e-6 / 2e-4)
    assert geo.young_modulus_uncertainty_Pa / geo.young_modulus_Pa == pytest.approx(rel, rel=1e-9)
    half = identify_stiffness(F, x, PAPER, load_position_m=PAPER.geometry.length_m / 2)
    assert half.young_modulus_Pa == pytest.approx(plain.young_modulus_Pa / 8, rel=1e-12)
    with pytest.raises(ParameterError, match="load_position_m"):
        identify_stiffness(F, x, PAPER, load_position_m=1.0)
    with pytest.raises(MeasurementError, match="at least 3"):
        identify_stiffness(F[:2], x[:2], PAPER)


def test_stiffness_from_csv(tmp_path):
    from pyactuator.io.measurement import read_force_displacement

    k, x, F = flexure_ramp(seed=3)
    p = tmp_path / "fd.csv"
    p.write_text("displacement_um,force_uN\n" + "".join(f"{a * 1e6!r},{b * 1e6!r}\n" for a, b in zip(x.tolist(), F.tolist())))
    r = identify_stiffness(read_force_displacement(p), geometry=PAPER)
    assert within(r.young_modulus_Pa, r.young_modulus_uncertainty_Pa, 2e8, 0.02)
    assert r.source == str(p)
    assert json.loads(json.dumps(r.to_dict(), allow_nan=False))["parameters"]["young_modulus_Pa"] > 0
    r.plot(tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 10_000


# ----------------------------------------------------------------------------- damping (eqs. 3.6-3.7)
@pytest.fixture(scope="module")
def decay():
    """Laser record at 10 kHz of the beam released from a 100 uN tip load (~100 um), 0.5 um noise."""
    return with_noise(simulate_release(PAPER, np.arange(0.0, 0.06, 1e-4), tip_force_N=1e-4), 0.0, SIGMA_V, seed=5)


def test_simulated_release_starts_at_the_static_deflection():
    m = simulate_release(PAPER, np.arange(0.0, 0.05, 1e-4), tip_force_N=1e-4)
    g = PAPER.geometry
    static = 1e-4 * g.length_m**3 / (3 * PAPER.mechanical.young_modulus_Pa * g.second_moment_m4)
    assert m.tip_displacement_m[0] == pytest.approx(static, rel=0.02)      # FD beam vs F L^3 / 3 E I
    assert abs(m.tip_displacement_m[-1]) < 1e-3 * static


def test_damping_round_trip(decay):
    gamma = Beam(PAPER.geometry, PAPER.mechanical, 10).decay_rate_1_s       # xi / (2 rho A) = 296.9 1/s
    d = identify_damping(decay, PAPER)
    assert d.method == "cosine"
    assert within(d.gamma_1_s, d.gamma_uncertainty_1_s, gamma, 0.02)
    assert within(d.damping_N_s_m2, d.damping_uncertainty_N_s_m2, 0.38, 0.02)
    assert within(d.gamma_peaks_1_s, d.gamma_peaks_uncertainty_1_s, gamma, 0.05)
    assert d.peak_times_s.size >= 3
    # pseudo period of the first mode; the higher modes (2.5 % of the tip amplitude) bias it by < 1 %
    omega1 = Beam(PAPER.geometry, PAPER.mechanical, 10).modes[0][0]
    assert d.pseudo_period_s == pytest.approx(2 * math.pi / math.sqrt(omega1**2 - gamma**2), rel=0.01)
    assert 0.3 < d.damping_ratio < 0.45
    peaks = identify_damping(decay, PAPER, method="peaks")
    assert peaks.gamma_1_s == d.gamma_peaks_1_s


def test_damping_of_an_exact_damped_cosine_is_exact():
    t = np.arange(0, 0.2, 2e-4)
    v = 2e-5 * np.exp(-40.0 * t) * np.cos(2 * np.pi * 50 * t + 0.3) + 1e-6
    d = identify_damping((t, v))
    assert d.gamma_1_s == pytest.approx(40.0, rel=1e-6)
    assert d.pseudo_period_s == pytest.approx(0.02, rel=1e-6)
    assert d.peak_times_s.size > 8                       # many peaks when lightly damped
    assert d.gamma_peaks_1_s == pytest.approx(40.0, rel=1e-5)
    assert math.isnan(d.damping_N_s_m2)                 # no parameter set: no xi


def test_damping_errors_and_outputs(decay, tmp_path):
    t = np.arange(0, 0.05, 1e-4)
    overdamped = 1e-5 * np.exp(-t / 0.01) + np.random.default_rng(0).normal(0, 5e-8, t.size)
    with pytest.raises(MeasurementError, match="fewer than 2 peaks"):
        identify_damping((t, overdamped))
    with pytest.raises(MeasurementError, match="tip_displacement_m"):
        identify_damping(Measurement(t, np.zeros(t.size)))
    with pytest.raises(ParameterError, match="method"):
        identify_damping(decay, method="hilbert")
    d = identify_damping(decay, PAPER)
    dd = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert dd["method"] == "damping" and dd["estimator"] == "cosine"
    assert dd["parameters"]["damping_N_s_m2"] == pytest.approx(d.damping_N_s_m2)
    assert len(dd["peak_times_s"]) == d.peak_times_s.size
    assert "xi" in d.summary()
    d.plot(tmp_path / "d.png")
    assert (tmp_path / "d.png").stat().st_size > 20_000


# ----------------------------------------------------------------------------- CLI
def test_cli_identify_rc_and_coupling(paper_record, tmp_path, capsys):
    csv = tmp_path / "sq.csv"
    paper_record.to_csv(csv)
    out_json, toml = tmp_path / "rc.json", tmp_path / "rc.toml"
    assert main(["identify", "rc", str(csv), "--json", str(out_json), "--plot", str(tmp_path / "rc.png"),
                 "--preset", "paper-9375x2000x200", "--out", str(toml)]) == 0
    d = json.loads(out_json.read_text())
    assert abs(d["resistance_ohm"] - R_TRUE) < 3 * d["resistance_uncertainty_ohm"]
    assert load_parameters(toml).electrochemical.capacitance_F == pytest.approx(d["capacitance_F"])
    assert "R   =" in capsys.readouterr().out
    cj = tmp_path / "c.json"
    assert main(["identify", "coupling", str(csv), "--preset", "paper-9375x2000x200", "--json", str(cj)]) == 0
    assert json.loads(cj.read_text())["alpha_m3_C"] == pytest.approx(ALPHA_TRUE, rel=0.01)


def test_cli_identify_stiffness_and_damping(decay, tmp_path):
    k, x, F = flexure_ramp(seed=4)
    fd = tmp_path / "fd.csv"
    fd.write_text("displacement_m,force_N\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(x.tolist(), F.tolist())))
    sj = tmp_path / "s.json"
    assert main(["identify", "stiffness", str(fd), "--params", str(_paper_toml(tmp_path)), "--json", str(sj)]) == 0
    assert json.loads(sj.read_text())["young_modulus_Pa"] == pytest.approx(2e8, rel=0.02)
    dc = tmp_path / "decay.csv"
    decay.to_csv(dc)
    dj = tmp_path / "d.json"
    assert main(["identify", "damping", str(dc), "--preset", "paper-9375x2000x200", "--json", str(dj),
                 "--plot", str(tmp_path / "d.png")]) == 0
    assert json.loads(dj.read_text())["damping_N_s_m2"] == pytest.approx(0.38, rel=0.02)


def _paper_toml(tmp_path):
    p = tmp_path / "paper.toml"
    p.write_text(PAPER.to_toml())
    return p


def test_cli_identify_input_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,voltage_V,current_nA\n0,0,0\n1,1,1\n2,1,1\n")
    assert main(["identify", "rc", str(bad)]) == 2
    assert "current_nA" in capsys.readouterr().err
    assert main(["identify", "rc", str(tmp_path / "missing.csv")]) == 2
    with pytest.raises(SystemExit) as exc:         # geometry is required for coupling
        main(["identify", "coupling", str(bad)])
    assert exc.value.code == 2
    good = tmp_path / "g.csv"
    square_record(PAPER, seed=1).to_csv(good)
    assert main(["identify", "rc", str(good), "--out", str(tmp_path / "x.toml")]) == 2   # --out needs params


@pytest.mark.parametrize("method", ["rc", "coupling", "stiffness", "damping"])
def test_cli_identify_help(method, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["identify", method, "--help"])
    assert exc.value.code == 0
    assert f"usage: pyactuator identify {method}" in capsys.readouterr().out
