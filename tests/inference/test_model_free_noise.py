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
