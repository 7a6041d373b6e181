"""The verdict's drive-power test (a RESET-type misspecification test) on residuals made here.

White and AR(1) noise (seeded numpy draws, whitened by their true model) give a statistic
distributed as chi-square with 3 degrees of freedom; a residual that follows the cube of
the drive, at a tenth of the noise per sample, is found.  Reference values measured when
written are in each docstring.
"""

import numpy as np
from scipy.signal import lfilter

from pyactuator.inference.diagnose.verdict import drive_power_statistic
from pyactuator.inference.noise import ARNoise, chi2_dist


def _drive(n=3000):
    t = np.arange(n) / 100.0
    return 1.4 * np.sin(2 * np.pi * 0.1 * t) + 0.3 * np.sign(np.sin(2 * np.pi * 0.033 * t))


def test_noise_gives_chi_square_3():
    """200 AR(1) records (phi 0.5), whitened by their model: mean 3.0 +/- 0.17 expected
    (measured 2.99), 5 % tail 4-16 records expected (measured 9)."""
    v = _drive()
    noise = ARNoise((0.5,), 1.0, 3000)
    stats = []
    for s in range(200):
        e = np.random.default_rng(s).standard_normal(v.size)
        x = lfilter([1.0], [1.0, -0.5], e)
        p, k = drive_power_statistic(noise.whiten(x), v, noise)
        assert k == 3
        stats.append(p)
    assert abs(np.mean(stats) - 3.0) < 0.5
    tail = sum(chi2_dist.sf(p, 3) < 0.05 for p in stats)
    assert 2 <= tail <= 20, tail


def test_a_residual_following_the_cube_of_the_drive_is_found():
    """0.1 sigma x (v / max v)^3 on white noise, one record: measured 11.7 (3.7 without it);
    ten times that amplitude: measured 725."""
    v = _drive()
    noise = ARNoise((), 1.0, 3000)
    e = np.random.default_rng(7).standard_normal(v.size)
    cube = (v / np.max(np.abs(v))) ** 3
    weak, _ = drive_power_statistic(e + 0.1 * cube, v, noise)
    strong, _ = drive_power_statistic(e + 1.0 * cube, v, noise)
    assert weak > 8.0 and strong > 300.0, (weak, strong)
    base, _ = drive_power_statistic(e, v, noise)
    assert base < weak
