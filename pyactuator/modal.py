"""Exact time stepping of diagonal (modal) linear systems with piecewise-linear input.

For ``dz/dt = lam * z + x(t)`` with ``x`` linear on [t_n, t_{n+1}], the exact step is

    z_{n+1} = p z_n + h [ (phi1 - phi2) x_n + phi2 x_{n+1} ],   p = exp(lam h),
    phi1 = (e^s - 1) / s,  phi2 = (e^s - 1 - s) / s^2,  s = lam h,

(first-order hold).  It is exact for every stiff or oscillatory mode and any step.  Runs
of equal steps are filtered with :func:`scipy.signal.lfilter` (C speed); irregular steps
use a vectorised loop.  Modes are processed in chunks so that memory stays bounded.

:func:`diagonalise_cascade` turns a block lower-triangular system whose diagonal blocks
are already diagonal (electrical modes -> optional lag -> mechanical modes) into one
diagonal system, by solving the Sylvester equations elementwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["phi_functions", "step_coefficients", "ModalSystem", "diagonalise_cascade", "Block"]

_LFILTER_MIN_RUN = 24


def phi_functions(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """phi1(s) = (e^s - 1)/s and phi2(s) = (e^s - 1 - s)/s^2, accurate for small |s|."""
    s = np.asarray(s, dtype=complex)
    small = np.abs(s) < 1e-3
    ss = np.where(small, 1.0, s)
    em1 = np.expm1(ss)
    phi1 = np.where(small, 1 + s / 2 + s * s / 6 + s**3 / 24, em1 / ss)
    phi2 = np.where(small, 0.5 + s / 6 + s * s / 24 + s**3 / 120, (em1 - ss) / (ss * ss))
    return phi1, phi2


def step_coefficients(lam: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, g0, g1) of the exact first-order-hold step of length ``h`` for eigenvalues ``lam``."""
    s = lam * h
    phi1, phi2 = phi_functions(s)
    return np.exp(s), h * (phi1 - phi2), h * phi2


@dataclass(frozen=True)
class Block:
    """One diagonal block: eigenvalues, direct input matrix (n x m), couplings from earlier blocks.

    ``couplings[j]`` is the matrix (n x n_j) that feeds block j's modal state into this one.
    """

    lam: np.ndarray
    B: np.ndarray
    couplings: dict


@dataclass
class ModalSystem:
    """``dw/dt = lam w + B u(t)``, with ``z = T w`` the stacked block coordinates.

    ``offsets[k]`` is where block k's coordinates start in z.
    """

    lam: np.ndarray
    B: np.ndarray
    T: np.ndarray
    offsets: list[int]

    def readout(self, block: int, R: np.ndarray) -> np.ndarray:
        """Output matrix over w for a readout ``R`` (rows over block ``block``'s coordinates)."""
        a = self.offsets[block]
        b = a + R.shape[1]
        return R @ self.T[a:b, :]

    def simulate(self, t: np.ndarray, u: np.ndarray, C: np.ndarray, chunk: int = 96) -> np.ndarray:
        """Outputs ``Re(C w(t))`` (n_out x n_t) from rest, for input samples ``u`` (m x n_t).

        ``u`` is linear between the samples (first-order hold); the result is exact for such
        input.  ``t[0]`` is the start; the state there is zero.
        """
        t = np.asarray(t, dtype=float)
        u = np.atleast_2d(np.asarray(u))
        n_t = t.size
        out = np.zeros((C.shape[0], n_t))
        if n_t < 2 or self.lam.size == 0:
            return out
        h = np.diff(t)
        # classes of equal step (relative 1e-9) and runs of consecutive equal classes
        key = np.round(h / h.max() * 1e9).astype(np.int64)
        classes, inv = np.unique(key, return_inverse=True)
        h_class = np.array([h[inv == c][0] for c in range(classes.size)])
        change = np.flatnonzero(np.diff(inv)) + 1
        run_starts = np.r_[0, change]
        run_ends = np.r_[change, inv.size]
        for a in range(0, self.lam.size, chunk):
            sl = slice(a, min(a + chunk, self.lam.size))
            lam = self.lam[sl]
            X = self.B[sl] @ u                              # (nc, n_t) modal input samples
            coeffs = [step_coefficients(lam, hc) for hc in h_class]
            Z = np.zeros((lam.size, n_t), dtype=complex)
            z = np.zeros(lam.size, dtype=complex)
            for rs, re in zip(run_starts, run_ends):
                p, g0, g1 = coeffs[inv[rs]]
                if re - rs >= _LFILTER_MIN_RUN:
                    _filter_run(Z, X, rs, re, p, g0, g1, z)
                else:
                    for n in range(rs, re):
                        z = p * z + g0 * X[:, n] + g1 * X[:, n + 1]
                        Z[:, n + 1] = z
                z = Z[:, re].copy()
            out += np.real(C[:, sl] @ Z)
        return out


def _filter_run(Z, X, rs, re, p, g0, g1, z0) -> None:
    from scipy.signal import lfilter

    for j in range(p.size):
        drive = g0[j] * X[j, rs:re] + g1[j] * X[j, rs + 1:re + 1]
        Z[j, rs + 1:re + 1] = lfilter([1.0], [1.0, -p[j]], drive, zi=[p[j] * z0[j]])[0]


def diagonalise_cascade(blocks: list[Block], min_gap: float = 1e-9) -> ModalSystem:
    """Diagonalise a cascade of diagonal blocks (block k fed by blocks j < k).

    With w the modes found so far (z_prev = T w) and block k driven by G_k z_prev, the new
    modes are w_k = z_k - Y w with Y_ij = (G_k T)_ij / (lam_w_j - lam_k_i); w_k then obeys
    dw_k/dt = lam_k w_k + (B_k - Y B_w) u.  Eigenvalue pairs closer than ``min_gap``
    (relative) across blocks would make Y singular; they are separated by a relative
    perturbation of that size, which changes the response by the same relative amount.
    """
    lam_w = np.zeros(0, dtype=complex)
    B_w = None
    T = np.zeros((0, 0), dtype=complex)
    offsets: list[int] = []
    for k, blk in enumerate(blocks):
        lam_k = np.asarray(blk.lam, dtype=complex).copy()
        B_k = np.asarray(blk.B, dtype=complex)
        n_k = lam_k.size
        offsets.append(T.shape[0])
        if B_w is None:
            B_w = B_k
            lam_w = lam_k
            T = np.eye(n_k, dtype=complex)
            continue
        G = np.zeros((n_k, T.shape[0]), dtype=complex)
        for j, Gkj in blk.couplings.items():
            a = offsets[j]
            G[:, a:a + Gkj.shape[1]] += Gkj
        GT = G @ T
        diff = lam_w[None, :] - lam_k[:, None]
        scale = np.maximum(np.abs(lam_w[None, :]), np.abs(lam_k[:, None])) + 1e-300
        close = np.abs(diff) < min_gap * scale
        if np.any(close):
            i_idx = np.unique(np.nonzero(close)[0])
            lam_k[i_idx] *= 1 + 10 * min_gap
            diff = lam_w[None, :] - lam_k[:, None]
        Y = GT / diff
        B_new = B_k - Y @ B_w
        n_prev = T.shape[0]
        T_new = np.zeros((n_prev + n_k, lam_w.size + n_k), dtype=complex)
        T_new[:n_prev, :lam_w.size] = T
        T_new[n_prev:, :lam_w.size] = Y
        T_new[n_prev:, lam_w.size:] = np.eye(n_k)
        T = T_new
        lam_w = np.r_[lam_w, lam_k]
        B_w = np.vstack([B_w, B_new])
    return ModalSystem(lam_w, B_w, T, offsets)
