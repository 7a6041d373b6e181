"""Synthetic bench records for the bench-method tests (paper section 3), made with the library.

Each record is simulated from a known parameter set (the paper's sample, Table 1) and bench
noise with a fixed seed is added; the tests compare the identified values with that truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator import Simulation, SquareWave
from pyactuator.inference.identify import simulate_release
from pyactuator.io.measurement import Measurement, with_noise
from pyactuator.model.parameters import preset

SIGMA_I, SIGMA_V = 1e-5, 5e-7           # bench noise: 10 uA, 0.5 um
T = np.arange(0.0, 30.0 + 1e-9, 0.01)   # 30 s at 100 Hz


@pytest.fixture(scope="session")
def truth():
    """The paper's 9375 x 2000 x 200 um sample (Table 1): the parameters every record is made from."""
    return preset("paper-9375x2000x200")


@pytest.fixture(scope="session")
def square_record():
    """Factory: +/-1.5 V square sampled at 100 Hz for 30 s (or at ``t_s``), with 10 uA / 0.5 um noise."""
    def make(params, seed, frequency_Hz=0.1, t_s=T):
        sol = Simulation(params, cells=10).solve(SquareWave(1.5, frequency_Hz), t_s=t_s, fields=False)
        return with_noise(Measurement.from_solution(sol), SIGMA_I, SIGMA_V, seed=seed)
    return make


@pytest.fixture(scope="session")
def paper_record(truth, square_record):
    """The paper's drive, +/-1.5 V at 0.1 Hz, on the paper's sample."""
    return square_record(truth, seed=11)


@pytest.fixture(scope="session")
def leaky_params(truth):
    """The paper's sample with a 20 kohm leakage resistance across the electrodes."""
    return truth.replace(leakage_resistance_ohm=2e4)


@pytest.fixture(scope="session")
def leaky_record(leaky_params, square_record):
    """The paper's drive on the leaky sample (the current settles to V / R_cc)."""
    return square_record(leaky_params, seed=12)


@pytest.fixture(scope="session")
def flexure_ramp(truth):
    """Factory: a 10-point flexure ramp to 100 um (FemtoTools) with 0.2 uN noise; (k [N/m], x [m], F [N])."""
    def make(seed, curvature=0.0):
        g = truth.geometry
        k = 3 * truth.mechanical.young_modulus_Pa * g.second_moment_m4 / g.length_m**3
        x = np.arange(1, 11) * 10e-6
        F = k * x * (1 + curvature * x / x.max()) + np.random.default_rng(seed).normal(0, 0.2e-6, x.size)
        return k, x, F
    return make


@pytest.fixture(scope="session")
def decay(truth):
    """Laser record at 10 kHz of the beam released from a 100 uN tip load (~100 um), 0.5 um noise."""
    return with_noise(simulate_release(truth, np.arange(0.0, 0.06, 1e-4), tip_force_N=1e-4), 0.0, SIGMA_V, seed=5)


@pytest.fixture(scope="session")
def within():
    """Check ``within(estimate, u, true, rel)``: |estimate - true| < 3 u and < rel |true|."""
    def check(estimate, u, true, rel):
        return abs(estimate - true) < 3 * u and abs(estimate - true) < rel * abs(true)
    return check
