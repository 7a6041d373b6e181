"""Whole-record implicit integration of a small non-linear circuit under a sampled smooth drive.

A sine, a triangle or a measured drive read linearly between its samples has a kink at
every sample: a step-by-step integrator (scipy's Radau, or one collocation run per
interval) then takes a Python-level step per sample and costs seconds per evaluation.
Here the whole trajectory is one Newton problem, solved in compiled code:

* the trapezoidal rule on the knots t_0 .. t_N (every sample and kink; the drive is linear
  between them), x_{k+1} - x_k - h_k/2 (f_k + f_{k+1}) = 0 for k = 0 .. N-1, with f the
  circuit's right-hand side (:class:`~pyactuator.solvers.nonlinear.ElectricalSystem`);
* Newton's method on all x_1 .. x_N at once: the Jacobian is block lower bidiagonal
  (blocks I - h_k/2 J_{k+1} and -(I + h_k/2 J_k)), solved as the linear recurrence it is
  (:class:`_BlockNewton`: every diagonal block inverted at once, O(N n^3), then a blocked
  scan, O(N n^2) per solve) and kept while the iterations contract by 4 or more (chord
  iterations: solves only); the next call on the same grid and drive (a fit's next
  evaluation) starts from the last states and factors, and from zero states (the fine grid:
  from the coarse solution) with fresh factors when Newton's method fails from there (the
  last call's parameters were far from these);
* one Richardson step: the grid with every interval halved, and
  x = x_{h/2} + (x_{h/2} - x_h) / 3 on the knots, which cancels the rule's h^2 error term
  (error O(h^4)); |x_{h/2} - x_h| / 3 estimates the error of x_{h/2}, and the result is
  refused (None) when that estimate exceeds :data:`MAX_TRAPEZOID_ERROR` of the state's
  scale: the caller then integrates step by step.

The dense output is the cubic Hermite interpolant of x and f on the knots (error
h^4 x''''/384, far below the tolerance for intervals much shorter than the circuit's time
constants).
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["integrate_trajectory", "MAX_TRAPEZOID_ERROR"]

#: Largest error estimate of the halved-grid trapezoidal solution, relative to the state's
#: scale, for which one Richardson step is trusted (h^2 term dominant).
MAX_TRAPEZOID_ERROR = 1e-3
#: Newton iterations at most per grid.
MAX_NEWTON = 25


def _jacobians(system, X: np.ndarray, V: np.ndarray) -> np.ndarray:
    """d rhs / dx at every column of X: (N, n, n)."""
    A = system.A
    if not system.K:
        return np.broadcast_to(A, (X.shape[1],) + A.shape)
    acc = system.Pc[:, -1:]
    dacc = system.K * system.Pc[:, -1:]
    for k in range(system.K - 2, -1, -1):
        acc = system.Pc[:, k:k + 1] + X * acc
        dacc = (k + 1) * system.Pc[:, k:k + 1] + X * dacc
    C = system.C_s[:, None] + X * acc
    dC = dacc
    g = A @ X + system.B[:, None] * V[None, :]
    ratio = (system.C_s[:, None] / C).T                     # (N, n)
    J = ratio[:, :, None] * A[None, :, :]
    idx = np.arange(A.shape[0])
    J[:, idx, idx] -= (g * system.C_s[:, None] * dC / C**2).T
    return J


class _BlockNewton:
    """The block lower-bidiagonal Newton matrix of one grid, solved block by block.

    Row k of the Newton system is D_k dx_(k+1) + S_k dx_k = R_k with D_k = I - h_k/2 J_(k+1)
    and S_k = -(I + h_k/2 J_k), dx_0 = 0.  So dx_(k+1) = M_k dx_k + c_k, M_k = -D_k^-1 S_k
    (the trapezoidal rule's own step matrix, spectral radius <= 1 for a stable J),
    c_k = D_k^-1 R_k: a linear recurrence.  :meth:`factor` inverts every D_k at once
    (batched LAPACK) and forms M_k and, in blocks of ~sqrt(N) steps, the running products
    of M within each block; :meth:`solve` steps every block from zero at once, carries the
    block-end states across the blocks, and adds (running product) x (carry): the same
    recursion reordered, 2 sqrt(N) batched products instead of N small ones, and no
    banded LU (whose pivoting fills 5n - 2 diagonals and makes each solve memory-bound).
    """

    def __init__(self, steps: int, n: int):
        self.N1, self.n = steps, n
        self.L = max(1, int(math.sqrt(steps)))
        self.nb = -(-steps // self.L)
        self.pad = self.nb * self.L - steps

    def factor(self, J: np.ndarray, h: np.ndarray):
        """(D^-1, M by block, running products by block) at the Jacobians ``J`` (N+1, n, n)
        and steps ``h``, or None when a D_k is singular."""
        eye = np.eye(self.n)
        D = eye[None] - 0.5 * h[:, None, None] * J[1:]
        try:
            Dinv = np.linalg.inv(D)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(Dinv)):
            return None
        M = Dinv @ (eye[None] + 0.5 * h[:, None, None] * J[:-1])
        if self.pad:
            M = np.concatenate([M, np.broadcast_to(eye, (self.pad, self.n, self.n))])
        Mb = M.reshape(self.nb, self.L, self.n, self.n)
        P = np.empty_like(Mb)
        P[:, 0] = Mb[:, 0]
        for j in range(1, self.L):
            P[:, j] = Mb[:, j] @ P[:, j - 1]
        return Dinv, Mb, P

    def solve(self, factors, rhs: np.ndarray) -> np.ndarray:
        """The Newton step for the residual ``rhs`` (flat, time-major)."""
        Dinv, Mb, P = factors
        n, L, nb = self.n, self.L, self.nb
        c = (Dinv @ rhs.reshape(self.N1, n, 1))[:, :, 0]
        if self.pad:
            c = np.concatenate([c, np.zeros((self.pad, n))])
        cb = c.reshape(nb, L, n)
        F = np.empty_like(cb)
        F[:, 0] = cb[:, 0]
        for j in range(1, L):                 # every block from zero at its start
            F[:, j] = (Mb[:, j] @ F[:, j - 1, :, None])[:, :, 0] + cb[:, j]
        carry = np.zeros((nb, n))
        for b in range(1, nb):                # the state entering each block
            carry[b] = F[b - 1, -1] + P[b - 1, -1] @ carry[b - 1]
        y = F + (P @ carry[:, None, :, None])[..., 0]
        return y.reshape(-1, n)[: self.N1].reshape(-1)


@functools.lru_cache(maxsize=16)
def _newton_plan(steps: int, n: int) -> _BlockNewton:
    """The block plan of a grid of ``steps`` intervals and ``n`` states (cached: every
    evaluation of a fit integrates on the same grids)."""
    return _BlockNewton(steps, n)


def _trapezoid(system, t: np.ndarray, V: np.ndarray, x0: np.ndarray, guess: np.ndarray,
               scale: np.ndarray, rtol: float, stats: dict, factors=None):
    """(states (n, N+1) on the grid t by the trapezoidal rule, the factors last used), or
    None: Newton from ``guess``, the matrix factorised again only when an iteration
    contracts by less than 4 (chord iterations otherwise); ``factors`` of an earlier,
    nearby system may start the chord iterations (they are replaced as soon as they
    contract slowly; the converged states satisfy the same rule either way)."""
    h = np.diff(t)
    n = x0.size
    X = guess.copy()
    X[:, 0] = x0
    newton = _newton_plan(h.size, n)
    last = math.inf
    for _ in range(MAX_NEWTON):
        F = system.rhs_many(X, V)
        R = X[:, 1:] - X[:, :-1] - 0.5 * h[None, :] * (F[:, 1:] + F[:, :-1])
        if factors is None:
            factors = newton.factor(_jacobians(system, X, V), h)
            stats["factorisations"] = stats.get("factorisations", 0) + 1
            if factors is None:
                return None
        dx = newton.solve(factors, R.T.reshape(-1)).reshape(-1, n).T
        X[:, 1:] -= dx
        stats["newton_iterations"] = stats.get("newton_iterations", 0) + 1
        if not np.all(np.isfinite(X)):
            return None
        size = float(np.max(np.abs(dx) / scale[:, None]))
        if size <= 1e-3 * rtol:
            return X, factors
        if size > 0.25 * last:
            factors = None                     # slow contraction: a fresh Jacobian
        last = size
    return None


#: The last trajectory's grids, states and factors, keyed by the grid and drive: a fit's
#: next evaluation (a Jacobian column: the same system with one parameter moved by 1e-6)
#: starts from them and usually needs one or two chord iterations and no factorisation.
_LAST: dict = {}


def _warm_start(key: tuple):
    """(coarse guess, coarse factors, fine guess, fine factors) of the last trajectory on
    this grid and drive, or Nones."""
    last = _LAST.get("entry")
    if last is None or last[0] != key:
        return None, None, None, None
    return last[1:]


def integrate_trajectory(system, t: np.ndarray, V: np.ndarray, x0: np.ndarray, rtol: float,
                         atol: np.ndarray):
    """(dense output, stats) of ``system`` from ``x0`` over the knots ``t`` with the drive
    ``V`` there (linear between), by the module docstring's scheme; None when the error
    estimate or Newton's method refuses."""
    from scipy.interpolate import CubicHermiteSpline

    t = np.asarray(t, dtype=float)
    V = np.asarray(V, dtype=float)
    n = x0.size
    Vmax = max(float(np.max(np.abs(V))), 1e-12)
    scale = np.maximum(np.full(n, Vmax), np.asarray(atol, dtype=float) / max(rtol, 1e-300))
    stats: dict = {"trajectory_grids": 2}
    key = (n, t.size, float(t[0]), float(t[-1]), float(np.sum(t)), float(np.sum(V)), float(V[0]), float(V[-1]))
    g_coarse, f_coarse, g_fine, f_fine = _warm_start(key)
    coarse = _trapezoid(system, t, V, x0, np.zeros((n, t.size)) if g_coarse is None else g_coarse, scale, rtol,
                        stats, f_coarse)
    if coarse is None and g_coarse is not None:      # the last states were too far: start cold
        stats["cold_restarts"] = stats.get("cold_restarts", 0) + 1
        coarse = _trapezoid(system, t, V, x0, np.zeros((n, t.size)), scale, rtol, stats)
        g_fine = f_fine = None
    if coarse is None:
        return None
    coarse, f_coarse = coarse
    tf = np.empty(2 * t.size - 1)
    tf[0::2], tf[1::2] = t, 0.5 * (t[:-1] + t[1:])
    Vf = np.empty_like(tf)
    Vf[0::2], Vf[1::2] = V, 0.5 * (V[:-1] + V[1:])
    fine = None if g_fine is None else _trapezoid(system, tf, Vf, x0, g_fine, scale, rtol, stats, f_fine)
    if fine is None:
        if g_fine is not None:
            stats["cold_restarts"] = stats.get("cold_restarts", 0) + 1
        guess = np.empty((n, tf.size))
        guess[:, 0::2], guess[:, 1::2] = coarse, 0.5 * (coarse[:, :-1] + coarse[:, 1:])
        fine = _trapezoid(system, tf, Vf, x0, guess, scale, rtol, stats)
    if fine is None:
        return None
    fine, f_fine = fine
    _LAST["entry"] = (key, coarse, f_coarse, fine, f_fine)
    err = np.abs(fine[:, 0::2] - coarse) / 3.0
    stats["trapezoid_error"] = float(np.max(err / scale[:, None]))
    if stats["trapezoid_error"] > MAX_TRAPEZOID_ERROR:
        return None
    X = fine[:, 0::2] + (fine[:, 0::2] - coarse) / 3.0
    F = system.rhs_many(X, V)
    spline = CubicHermiteSpline(t, X.T, F.T)
    return (lambda tt: spline(np.asarray(tt, dtype=float)).T), stats
