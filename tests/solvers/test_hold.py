"""Exact modal response to a cubic Hermite input (pyactuator.solvers.hold) against quadrature
and a closed form computed here."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.solvers.hold import hermite_midpoint, hermite_response, hermite_weights
from pyactuator.solvers.modal import ModalSystem


@pytest.mark.parametrize("lam", [-0.7, -50.0, -3 + 200j, 1e-9, 0.3])
def test_step_weights_match_quadrature(lam):
    """One step of dz/dt = lam z + x(t), x the cubic through given end values and slopes,
    against scipy.integrate.quad of int_0^h e^{lam (h - s)} x(s) ds (measured <= 3.2e-16)."""
    from scipy.integrate import quad

    rng = np.random.default_rng(1)
    h = 0.01
    x0, x1, d0, d1 = rng.normal(size=4)
    a = [x0, h * d0, -3 * x0 - 2 * h * d0 + 3 * x1 - h * d1, 2 * x0 + h * d0 - 2 * x1 + h * d1]

    def f(s):
        return np.exp(lam * (h - s)) * sum(a[k] * (s / h) ** k for k in range(4))

    ref = quad(lambda s: f(s).real, 0, h, epsabs=0, epsrel=1e-13)[0]
    if np.iscomplexobj(lam):
        ref = ref + 1j * quad(lambda s: f(s).imag, 0, h, epsabs=0, epsrel=1e-13)[0]
    _, w00, w10, w01, w11 = hermite_weights(np.array([lam * h]))
    z = h * (w00 * x0 + w01 * x1) + h * h * (w10 * d0 + w11 * d1)
    assert abs(z[0] - ref) <= 3e-15 * abs(ref)


def test_cubic_input_response_is_exact_on_any_grid():
    """x(t) = t^3 into two real modes and a conjugate pair, on an irregular grid: the Hermite
    hold reproduces a cubic, so the response is the closed form
    6 (e^{lam t} - 1 - lam t - (lam t)^2 / 2 - (lam t)^3 / 6) / lam^4 (measured 4e-16)."""
    lam = np.array([-2.0, -0.5, -1.0 + 3.0j, -1.0 - 3.0j])
    system = ModalSystem(lam, np.ones((4, 1), dtype=complex), [], [])
    t = np.sort(np.r_[0.0, np.random.default_rng(3).uniform(0, 3.0, 40), 3.0])
    C = np.array([[1.0, 2.0, 0.5, 0.5]], dtype=complex)
    y = hermite_response(system, t, t[None, :] ** 3, 3 * t[None, :] ** 2, C)[0]
    s = lam[:, None] * t[None, :]
    exact = 6 * (np.exp(s) - 1 - s - s**2 / 2 - s**3 / 6) / lam[:, None] ** 4
    ref = (C @ exact).real[0]
    assert np.max(np.abs(y - ref)) <= 1e-13 * np.max(np.abs(ref))


def test_midpoint_of_a_cubic_is_exact():
    t = np.array([0.0, 0.3, 1.0])
    x, dx = t**3 - t, 3 * t**2 - 1
    mid = 0.5 * (t[:-1] + t[1:])
    assert np.allclose(hermite_midpoint(x, dx, t), mid**3 - mid, rtol=0, atol=1e-15)
