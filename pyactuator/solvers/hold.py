"""Exact response of a diagonal (modal) linear system to a piecewise-cubic Hermite input.

For ``dz/dt = lam z + x(t)`` with ``x`` the cubic Hermite interpolant of its values and
slopes at the grid points (``x_n``, ``x'_n``), the exact step over ``h = t_{n+1} - t_n`` is

    z_{n+1} = p z_n + h (w00 x_n + w01 x_{n+1}) + h^2 (w10 x'_n + w11 x'_{n+1}),
    p = e^s,  s = lam h,  I_k = int_0^1 e^{s (1 - tau)} tau^k dtau = k! phi_{k+1}(s),
    w00 = I0 - 3 I2 + 2 I3,  w10 = I1 - 2 I2 + I3,  w01 = 3 I2 - 2 I3,  w11 = I3 - I2

(the Hermite basis 1 - 3 tau^2 + 2 tau^3, tau - 2 tau^2 + tau^3, 3 tau^2 - 2 tau^3,
tau^3 - tau^2 integrated against the mode's kernel).  It is exact for every stiff or
oscillatory mode and any step, like the first-order hold of :mod:`pyactuator.solvers.modal`,
but the input it assumes between samples errs by ``h^4 max|x''''| / 384`` instead of
``h^2 max|x''| / 8``: a charge sampled at a 10 ms record step with the paper's RC = 1.35 s
is held to ~1e-11 of its amplitude instead of ~7e-6, so the non-linear solver
(:mod:`pyactuator.solvers.nonlinear`) feeds the beam on the record's own grid plus the few
points a fast transient needs, not on a grid ten times finer (issue 12 item 3).

The phi functions come from their Taylor series for ``|s| < PHI_SERIES_RADIUS`` and from the
recurrence ``phi_{k+1} = (phi_k - 1/k!) / s`` otherwise (relative error a few eps).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from pyactuator.solvers.modal import _affine_scan, _re_matmul

__all__ = ["phi_table", "hermite_weights", "hermite_response", "hermite_midpoint"]

#: Below this |s| the phi functions are summed from their series (PHI_SERIES_TERMS terms).
PHI_SERIES_RADIUS = 1.0
PHI_SERIES_TERMS = 20
#: Steps equal to this relative precision share their coefficients.
STEP_CLASS_RTOL = 1e-12


def phi_table(s: np.ndarray, k_max: int = 4) -> np.ndarray:
    """phi_0(s) .. phi_{k_max}(s) (k_max + 1, *s.shape), complex;
    phi_k(s) = int_0^1 e^{(1 - tau) s} tau^(k-1) / (k-1)! dtau, phi_0 = e^s."""
    s = np.asarray(s, dtype=complex)
    out = np.empty((k_max + 1,) + s.shape, dtype=complex)
    out[0] = np.exp(s)
    small = np.abs(s) < PHI_SERIES_RADIUS
    big = ~small
    sb = np.where(big, s, 1.0)
    for k in range(1, k_max + 1):
        out[k] = (out[k - 1] - 1.0 / math.factorial(k - 1)) / sb
    if small.any():
        ss = s[small][None, :]
        coef = _series_coefficients(k_max)                       # (terms, k_max): 1 / (j + k)!
        acc = np.broadcast_to(coef[-1][:, None], (k_max, ss.size)).astype(complex)
        for j in range(PHI_SERIES_TERMS - 2, -1, -1):           # Horner, every k at once
            acc = acc * ss + coef[j][:, None]
        out[1:, small] = acc
    return out


@functools.lru_cache(maxsize=None)
def _series_coefficients(k_max: int) -> np.ndarray:
    """(PHI_SERIES_TERMS, k_max) table of 1 / (j + k)!, j = 0 .., k = 1 .. k_max."""
    return np.array([[1.0 / math.factorial(j + k) for k in range(1, k_max + 1)] for j in range(PHI_SERIES_TERMS)])


def hermite_weights(s: np.ndarray) -> tuple[np.ndarray, ...]:
    """(p, w00, w10, w01, w11) of the exact cubic-Hermite step for ``s = lam h`` (see module)."""
    phi = phi_table(s, 4)
    I0, I1, I2, I3 = phi[1], phi[2], 2.0 * phi[3], 6.0 * phi[4]
    return phi[0], I0 - 3.0 * I2 + 2.0 * I3, I1 - 2.0 * I2 + I3, 3.0 * I2 - 2.0 * I3, I3 - I2


def hermite_midpoint(x: np.ndarray, dx: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The Hermite interpolant of values ``x`` and slopes ``dx`` (..., n) on ``t`` (n) [s] at
    the midpoints of the intervals (..., n - 1): (x_n + x_{n+1}) / 2 + h (x'_n - x'_{n+1}) / 8."""
    h = np.diff(t)
    return 0.5 * (x[..., :-1] + x[..., 1:]) + 0.125 * h * (dx[..., :-1] - dx[..., 1:])


def hermite_response(system, t: np.ndarray, u: np.ndarray, du: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Outputs ``Re(C z(t))`` (n_out x n_t) from rest of :class:`~pyactuator.solvers.modal.ModalSystem`
    ``system`` for the input ``u`` (m x n_t) with slopes ``du`` [input units / s], held as the
    cubic Hermite interpolant between the samples; exact for such input.

    ``C`` is the readout of a real output (:meth:`ModalSystem.readout`), so that conjugate
    modes are paired (real arithmetic for the real modes)."""
    t = np.asarray(t, dtype=float)
    u, du = np.atleast_2d(u), np.atleast_2d(du)
    if t.size < 2 or system.lam.size == 0:
        return np.zeros((C.shape[0], t.size))
    keep, weight = system._pairs()
    Cw = C[:, keep] * weight[None, :]
    lam, B = system.lam[keep], system.B[keep]
    h = np.diff(t)
    key = np.round(h / (h.max() * STEP_CLASS_RTOL)).astype(np.int64)
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    inv = inv.ravel()
    out = np.zeros((C.shape[0], t.size))
    is_real = np.abs(lam.imag) <= 1e-12 * (np.abs(lam) + 1e-300)
    for sel, real in ((np.flatnonzero(is_real), True), (np.flatnonzero(~is_real), False)):
        if sel.size == 0:
            continue
        hc = h[first]
        p, w00, w10, w01, w11 = hermite_weights(lam[sel, None] * hc[None, :])
        weights = (hc * w00, hc * w01, hc * hc * w10, hc * hc * w11)    # per class of steps
        if real:
            p, weights = p.real, tuple(w.real for w in weights)
        p = np.take(p, inv, axis=1)
        f = _step_input(weights, inv, B[sel], u, du, real)
        Z = np.zeros((sel.size, t.size), dtype=f.dtype)
        Z[:, 1:] = _affine_scan(p, f)
        out += _re_matmul(Cw[:, sel], Z)
    return out


def _step_input(weights: tuple, inv: np.ndarray, B: np.ndarray, u: np.ndarray, du: np.ndarray,
                real: bool) -> np.ndarray:
    """f_n = h (w00 x_n + w01 x_{n+1}) + h^2 (w10 x'_n + w11 x'_{n+1}) (modes x steps), x = B u;
    ``weights`` are the four h-scaled weights per class of steps, ``inv`` each step's class.
    For one input the real input samples multiply the weights and B comes last."""
    if u.shape[0] == 1 and inv.max() < MATMUL_MAX_CLASSES:
        # sum over classes c of weights[:, c] x (samples where the step is of class c): one product
        classes = int(inv.max()) + 1
        samples = np.zeros((4, classes, inv.size))
        cols = np.arange(inv.size)
        for row, x in enumerate((u[0, :-1], u[0, 1:], du[0, :-1], du[0, 1:])):
            samples[row, inv, cols] = x
        W = np.concatenate(weights, axis=1)                            # (modes, 4 classes)
        g = _product(W, samples.reshape(4 * classes, inv.size))
        return (B.real if real else B)[:, :1] * g
    a00, a01, a10, a11 = (np.take(w, inv, axis=1) for w in weights)
    if u.shape[0] == 1:
        g = a00 * u[0, :-1] + a01 * u[0, 1:] + a10 * du[0, :-1] + a11 * du[0, 1:]
        return (B.real if real else B)[:, :1] * g
    X, dX = _modal_input(B, u, real), _modal_input(B, du, real)
    return a00 * X[:, :-1] + a01 * X[:, 1:] + a10 * dX[:, :-1] + a11 * dX[:, 1:]


#: Up to this many classes of steps the Hermite step input is one matrix product.
MATMUL_MAX_CLASSES = 16


def _product(W: np.ndarray, X: np.ndarray) -> np.ndarray:
    """W @ X for a real X, with real BLAS products when W is complex."""
    if np.iscomplexobj(W):
        return (W.real @ X) + 1j * (W.imag @ X)
    return W @ X


def _modal_input(B: np.ndarray, u: np.ndarray, real: bool) -> np.ndarray:
    """B @ u (modes x n_t) with real arithmetic where it can be (an outer product for one input)."""
    Bk = B.real if real else B
    if u.shape[0] == 1:
        return Bk[:, :1] * u[0][None, :]
    return Bk @ u if real else B.real @ u + 1j * (B.imag @ u)
