"""Noise models (pyactuator.inference.noise) against closed forms and the independent corpus.

The corpus records (tests/independent/records, made by a simulator that shares no code with
pyactuator) carry AR(1) noise whose phi and marginal sigma are in their manifest: the
estimate from the data between switches must recover them within 4 standard errors.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from pyactuator.inference.noise import ARNoise, estimate_noise, fit_ar, ljung_box
from pyactuator.io.measurement import read_measurement

RECORDS = Path(__file__).resolve().parents[1] / "independent" / "records"


def ar1(n: int, phi: float, sigma: float, seed: int) -> np.ndarray:
    """A stationary AR(1) series of marginal standard deviation sigma."""
    rng = np.random.default_rng(seed)
    e = np.empty(n)
    e[0] = rng.normal(0.0, sigma)
    w = rng.normal(0.0, sigma * math.sqrt(1 - phi * phi), n)
    for k in range(1, n):
        e[k] = phi * e[k - 1] + w[k]
    return e


def test_autocovariance_and_long_run_sigma_match_the_ar1_closed_forms():
    phi, sw = 0.6, 2.0
    m = ARNoise((phi,), sw)
    g0 = sw**2 / (1 - phi**2)
    assert m.autocovariance(3) == pytest.approx(g0 * phi ** np.arange(4), rel=1e-12)
    assert m.long_run_sigma == pytest.approx(sw / (1 - phi), rel=1e-12)
    w = 7
    var_mean = g0 / w * (1 + 2 * sum((1 - k / w) * phi**k for k in range(1, w)))
    assert m.mean_sd(w) == pytest.approx(math.sqrt(var_mean), rel=1e-12)


def test_fit_ar_recovers_the_process_and_whitening_leaves_white_noise():
    x = ar1(6000, 0.5, 3.0, seed=1)
    m = fit_ar(x)
    se = math.sqrt((1 - 0.25) / x.size)
    assert m.order == 1 and abs(m.phi[0] - 0.5) < 4 * se
    assert m.sigma == pytest.approx(3.0, rel=0.06)
    z = m.whiten(x)
    assert z.std() == pytest.approx(1.0, rel=0.03)
    assert ljung_box(z) < 45.3                       # chi-square(20) at 0.999
    assert ljung_box(x / x.std()) > 1000             # the raw series is far from white


def test_white_data_give_order_zero():
    assert fit_ar(np.random.default_rng(2).normal(0.0, 1.0, 4000)).order == 0


@pytest.mark.parametrize("case,seed", [("control", 0), ("control", 1), ("leakage", 2), ("strain_lag", 0)])
def test_noise_between_switches_matches_the_independent_truth(case, seed):
    truth = json.loads((RECORDS / "manifest.json").read_text())[case]["records"][f"seed{seed}.csv"]
    noise = truth["instrument"]["noise"]
    m = read_measurement(RECORDS / case / f"seed{seed}.csv")
    steps = m.sampled_drive().steps
    for channel, phi, sigma in (("current_A", noise["phi_current"], noise["sigma_current_A"]),
                                ("tip_displacement_m", noise["phi_tip"], noise["sigma_tip_m"])):
        est = estimate_noise(m.t_s, m.channels()[channel], steps)
        n = est.n
        se_phi = math.sqrt((1 - phi**2) / n)
        se_sigma = math.sqrt((1 + phi**2) / ((1 - phi**2) * 2 * n))
        assert est.order >= 1 and abs(est.phi[0] - phi) < 4 * se_phi, (channel, est.phi, phi)
        assert abs(est.sigma / sigma - 1) < 4 * se_sigma, (channel, est.sigma, sigma)
