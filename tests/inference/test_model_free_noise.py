"""The model-free spectral noise estimate (pyactuator.inference.model_free_noise).

Reference data: AR(1) noise made here with scipy.signal.lfilter from seeded normal draws
(a generator independent of the estimator), added to large smooth signals of the kinds a
drive without plateaus gives (sine, triangle, a linear drift) and a 60 Hz mains line.
Tolerances: 4 standard errors of the estimate, the standard error measured over 20 seeds
when the test was written (phi: 0.027 at 3000 samples; marginal sigma: 2.9 %).
"""

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from pyactuator.inference.model_free_noise import mains_bins, spectral_noise


def _ar1(rng, n, phi, sigma):
    e = rng.standard_normal(n) * sigma * math.sqrt(1 - phi**2)
    e[0] /= math.sqrt(1 - phi**2)
    return lfilter([1.0], [1.0, -phi], e)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ar1_under_a_smooth_drive_response_is_recovered(seed):
    rng = np.random.default_rng(seed)
    n, fs, phi, sigma = 3000, 100.0, 0.4, 20e-6
    t = np.arange(n) / fs
    tri = 2e-3 * (4 * np.abs((t * 0.05) % 1 - 0.5) - 1)
    signal = 2e-3 * np.sin(2 * np.pi * 0.1 * t) + tri + 1e-6 * t + 6e-6 * np.sin(2 * np.pi * 60 * t + 0.3)
    est = spectral_noise(signal + _ar1(rng, n, phi, sigma), sample_rate_Hz=fs).noise
    assert est.order == 1
    assert abs(est.phi[0] - phi) < 4 * 0.027
    assert abs(est.sigma / sigma - 1) < 4 * 0.029


def test_whitened_noise_has_unit_variance_within_the_stated_uncertainty():
    """chi^2/n of the noise whitened by its own estimate: within 4 sd of 1, the sd being
    sqrt(2/n + variance_rel_sd^2) (the estimate's own uncertainty added)."""
    rng = np.random.default_rng(7)
    n, fs = 20000, 1000.0
    t = np.arange(n) / fs
    x = _ar1(rng, n, 0.5, 20e-6)
    res = spectral_noise(x + 2e-3 * np.sin(2 * np.pi * 0.1 * t), sample_rate_Hz=fs)
    w = res.noise.whiten(x)
    sd = math.sqrt(2 / n + res.variance_rel_sd**2)
    assert abs(w @ w / n - 1) < 4 * sd


def test_steps_and_nan_samples_are_left_out():
    rng = np.random.default_rng(3)
    n = 4000
    y = _ar1(rng, n, 0.3, 1.0)
    y[1000:] += 500.0                       # a step: 500 sigma
    y[2500:2510] = np.nan
    est = spectral_noise(y, steps=np.array([1000]), sample_rate_Hz=100.0).noise
    assert abs(est.sigma - 1.0) < 4 * 0.03


def test_too_short_a_record_is_refused():
    with pytest.raises(ValueError, match="too few"):
        spectral_noise(np.zeros(50), sample_rate_Hz=100.0)


def test_mains_lines_fold_into_the_sampled_band():
    """60 Hz at 100 Hz sampling appears at 40 Hz (w/pi = 0.8), 50 Hz at Nyquist."""
    f = np.array([0.8, 1.0, 0.5])
    assert mains_bins(f, 100.0, 1e-9).tolist() == [True, True, False]


def _sine_current(n, fs=100.0):
    t = np.arange(n) / fs
    return 1.5e-3 * np.sin(2 * np.pi * 0.2 * t)


def test_noise_that_grows_with_the_current_is_found_and_its_profile_measured():
    """AR(1) noise of sigma 10 uA x sqrt(1 + (i / 1 mA)^2) on a 1.5 mA sine current (3000
    samples, 20 seeds): the variance profile is found in every record (the slope test,
    PROFILE_Z = 3); its scale at the median sample within 10 % of the truth (measured:
    ratios 0.956 .. 1.088 over the seeds, median 0.989)."""
    i = _sine_current(3000)
    truth = np.sqrt(1 + (i / 1e-3) ** 2)
    ratios = []
    for seed in range(20):
        y = i + truth * _ar1(np.random.default_rng(seed), i.size, 0.5, 10e-6)
        est = spectral_noise(y, sample_rate_Hz=100.0).noise
        assert est.scale is not None, seed
        ratios.append(float(np.median(est.scale / truth)))
    assert 0.9 < np.median(ratios) < 1.1, ratios


def test_constant_noise_is_not_taken_for_a_profile():
    """The same records with a constant sigma: a profile in at most 2 of 40 (the slope test is
    one-sided at 3 standard errors, p 0.0013 each if its standard error is right; measured
    0 of 40)."""
    i = _sine_current(3000)
    found = sum(spectral_noise(i + _ar1(np.random.default_rng(100 + s), i.size, 0.5, 10e-6),
                               sample_rate_Hz=100.0).noise.scale is not None for s in range(40))
    assert found <= 2, found


def test_stated_phi_uncertainty_matches_the_scatter_over_seeds():
    """The Whittle covariance of phi (ENBW x inverse Hessian) against the scatter of the
    estimate over 40 seeds of AR(1) phi 0.567 at 3000 samples: measured stated 0.031, scatter
    0.033 here (0.040 over seeds 0-39; at 20 000 samples 0.0118 and 0.0125); asserted within
    a factor 1.6 either way."""
    est, sds = [], []
    for s in range(40):
        r = spectral_noise(_ar1(np.random.default_rng(200 + s), 3000, 0.567, 1.0)).noise
        if r.order == 1:
            est.append(r.phi[0])
            sds.append(math.sqrt(r.phi_covariance[0, 0]))
    assert len(est) >= 36
    ratio = float(np.std(est) / np.median(sds))
    assert 1 / 1.6 < ratio < 1.6, ratio


def test_whiteness_q_allows_for_the_estimated_phi():
    """AR(1) phi 0.567, 3000 samples, whitened by its own spectral estimate, 60 seeds: the
    plain Ljung-Box Q over 20 lags averages 24.9 (a phi 0.03 off leaves a lag-1 correlation
    that 3000 samples see) and rejects at 5 % in 18 % of the records; whiteness_q, with the
    phi covariance in the autocorrelations' covariance, averages 20.6 (chi-square 20: 20)
    and rejects in 6.7 %."""
    from pyactuator.inference.noise import chi2_dist, ljung_box, whiteness_q

    plain, allowed = [], []
    for s in range(60):
        x = _ar1(np.random.default_rng(300 + s), 3000, 0.567, 1.0)
        nz = spectral_noise(x).noise
        w = nz.whiten(x)
        plain.append(ljung_box(w))
        allowed.append(whiteness_q(w, nz))
    reject = np.mean([chi2_dist.sf(q, 20) < 0.05 for q in allowed])
    assert np.mean(allowed) < 22.5 and reject <= 0.13, (np.mean(allowed), reject)
    assert np.mean(plain) > np.mean(allowed) + 2
