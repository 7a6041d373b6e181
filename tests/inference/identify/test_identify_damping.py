"""Decay rate and damping from a free decay (paper eqs. 3.6-3.7); the synthetic release record."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify import identify_damping, simulate_release
from pyactuator.inference.identify.damping import damped_cosine
from pyactuator.io.measurement import Measurement
from pyactuator.model.beam import Beam


def test_simulated_release_starts_at_the_static_deflection(truth):
    m = simulate_release(truth, np.arange(0.0, 0.05, 1e-4), tip_force_N=1e-4)
    g = truth.geometry
    static = 1e-4 * g.length_m**3 / (3 * truth.mechanical.young_modulus_Pa * g.second_moment_m4)
    assert m.tip_displacement_m[0] == pytest.approx(static, rel=0.02)      # FD beam vs F L^3 / 3 E I
    assert abs(m.tip_displacement_m[-1]) < 1e-3 * static
    assert m.voltage_V is None and m.current_A is None


def test_damping_round_trip(decay, truth, within):
    beam = Beam(truth.geometry, truth.mechanical, 10)
    gamma = beam.decay_rate_1_s                                             # xi / (2 rho A) = 296.9 1/s
    d = identify_damping(decay, truth)
    assert d.method == "cosine"
    assert within(d.gamma_1_s, d.gamma_uncertainty_1_s, gamma, 0.02)
    assert within(d.damping_N_s_m2, d.damping_uncertainty_N_s_m2, truth.mechanical.damping_N_s_m2, 0.02)
    assert within(d.gamma_peaks_1_s, d.gamma_peaks_uncertainty_1_s, gamma, 0.05)
    assert d.peak_times_s.size >= 3
    # pseudo period of the first mode; the higher modes (2.5 % of the tip amplitude) bias it by < 1 %
    omega1 = beam.modes[0][0]
    assert d.pseudo_period_s == pytest.approx(2 * math.pi / math.sqrt(omega1**2 - gamma**2), rel=0.01)
    assert 0.3 < d.damping_ratio < 0.45
    peaks = identify_damping(decay, truth, method="peaks")
    assert peaks.gamma_1_s == d.gamma_peaks_1_s


def test_damping_of_an_exact_damped_cosine_is_exact():
    t = np.arange(0, 0.2, 2e-4)
    v = damped_cosine(t, 2e-5, 40.0, 2 * np.pi * 50, 0.3, 1e-6, 0.0)
    d = identify_damping((t, v))
    assert d.gamma_1_s == pytest.approx(40.0, rel=1e-6)
    assert d.pseudo_period_s == pytest.approx(0.02, rel=1e-6)
    assert d.peak_times_s.size > 8                       # many peaks when lightly damped
    assert d.gamma_peaks_1_s == pytest.approx(40.0, rel=1e-5)
    assert math.isnan(d.damping_N_s_m2)                 # no parameter set: no xi
    # the fitted curve, its baseline and its envelope are the record's
    assert np.allclose(d.model_m(t), v, rtol=0, atol=1e-12)
    assert np.allclose(d.baseline_m(t), 1e-6, rtol=1e-6)
    assert d.envelope_m(np.array([0.0, 0.1])) == pytest.approx([2e-5, 2e-5 * math.exp(-4.0)], rel=1e-5)


def test_damping_errors_and_outputs(decay, truth):
    t = np.arange(0, 0.05, 1e-4)
    overdamped = 1e-5 * np.exp(-t / 0.01) + np.random.default_rng(0).normal(0, 5e-8, t.size)
    with pytest.raises(MeasurementError, match="fewer than 2 peaks"):
        identify_damping((t, overdamped))
    with pytest.raises(MeasurementError, match="tip_displacement_m"):
        identify_damping(Measurement(t, np.zeros(t.size)))
    with pytest.raises(ParameterError, match="method"):
        identify_damping(decay, method="hilbert")
    with pytest.raises(ParameterError, match="start_s"):
        identify_damping(decay, start_s=1.0)
    with pytest.raises(MeasurementError, match="at least 20"):
        identify_damping((t[:10], overdamped[:10]))
    d = identify_damping(decay, truth)
    dd = json.loads(json.dumps(d.to_dict(), allow_nan=False))
    assert dd["method"] == "damping" and dd["estimator"] == "cosine"
    assert dd["parameters"]["damping_N_s_m2"] == pytest.approx(d.damping_N_s_m2)
    assert len(dd["peak_times_s"]) == d.peak_times_s.size
    assert "decay_m" not in dd and "cosine_parameters" not in dd
    assert "xi" in d.summary()
