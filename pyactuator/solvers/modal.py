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


def cmatmul(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B with real BLAS calls only (complex BLAS is ~20x slower on some CPUs here)."""
    if not np.iscomplexobj(A) and not np.iscomplexobj(B):
        return A @ B
    Ar, Ai = A.real, (A.imag if np.iscomplexobj(A) else None)
    Br, Bi = B.real, (B.imag if np.iscomplexobj(B) else None)
    re = Ar @ Br
    im = np.zeros_like(re)
    if Ai is not None and Bi is not None:
        re -= Ai @ Bi
    if Bi is not None:
        im += Ar @ Bi
    if Ai is not None:
        im += Ai @ Br
    return re + 1j * im


@dataclass
class ModalSystem:
    """``dw/dt = lam w + B u(t)``; block k's coordinates are ``z_k = w_k + Y[k] w_{<k}``.

    ``offsets[k]`` is where block k's modes start in w (and its coordinates in z).
    """

    lam: np.ndarray
    B: np.ndarray
    Y: list
    offsets: list[int]

    def readout(self, block: int, R: np.ndarray) -> np.ndarray:
        """Output matrix over w for a readout ``R`` (rows over block ``block``'s coordinates)."""
        a = self.offsets[block]
        n = R.shape[1]
        out = np.zeros((R.shape[0], self.lam.size), dtype=complex)
        if a:
            out[:, :a] = cmatmul(R, self.Y[block])
        out[:, a:a + n] = R
        return out

    @property
    def T(self) -> np.ndarray:
        """The full transform z = T w (dense; for inspection and tests)."""
        n = self.lam.size
        T = np.zeros((n, n), dtype=complex)
        bounds = self.offsets + [n]
        for k in range(len(self.offsets)):
            a, b = bounds[k], bounds[k + 1]
            T[a:b] = self.readout(k, np.eye(b - a))
        return T

    def _pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(kept modes, weight): real modes weight 1; of each conjugate pair keep one, weight 2.

        Valid because the system is real: conjugate modes have conjugate inputs and outputs,
        so their two contributions sum to twice the real part of one.
        """
        if getattr(self, "_pair_cache", None) is not None:
            return self._pair_cache
        lam, B = self.lam, self.B
        scale = np.abs(lam) + 1e-300
        real = np.abs(lam.imag) <= 1e-12 * scale
        upper = np.flatnonzero(lam.imag > 1e-12 * scale)
        lower = np.flatnonzero(lam.imag < -1e-12 * scale)
        keep, weight = list(np.flatnonzero(real)), [1.0] * int(real.sum())
        ok = upper.size == lower.size
        if ok and upper.size:
            d = np.abs(lam[upper][:, None] - np.conj(lam[lower])[None, :])
            match = lower[np.argmin(d, axis=1)]
            ok = (np.unique(match).size == match.size
                  and np.allclose(lam[match], np.conj(lam[upper]), rtol=1e-9, atol=0)
                  and np.allclose(B[match], np.conj(B[upper]), rtol=1e-7, atol=1e-300 + 1e-12 * np.abs(B).max()))
        if ok:
            keep += list(upper)
            weight += [2.0] * upper.size
        else:  # no clean pairing: keep every mode
            keep, weight = list(range(lam.size)), [1.0] * lam.size
        order = np.argsort(keep, kind="stable")
        self._pair_cache = (np.asarray(keep)[order], np.asarray(weight)[order])
        return self._pair_cache

    def simulate(self, t: np.ndarray, u: np.ndarray, C: np.ndarray, chunk: int = 96) -> np.ndarray:
        """Outputs ``Re(C w(t))`` (n_out x n_t) from rest, for input samples ``u`` (m x n_t).

        ``u`` is linear between the samples (first-order hold); the result is exact for such
        input.  ``t[0]`` is the start; the state there is zero.  ``C`` must be the readout of a
        real output (as :meth:`readout` gives), so that conjugate modes can be paired.
        """
        t = np.asarray(t, dtype=float)
        u = np.atleast_2d(np.asarray(u, dtype=float))
        n_t = t.size
        out = np.zeros((C.shape[0], n_t))
        if n_t < 2 or self.lam.size == 0:
            return out
        h = np.diff(t)
        # classes of equal step (relative 1e-9) and runs of consecutive equal classes
        key = np.round(h / h.max() * 1e9).astype(np.int64)
        classes, first, inv = np.unique(key, return_index=True, return_inverse=True)
        h_class = h[first]
        change = np.flatnonzero(np.diff(inv)) + 1
        runs = list(zip(np.r_[0, change], np.r_[change, inv.size]))
        keep, weight = self._pairs()
        Cw = C[:, keep] * weight[None, :]
        lam_all, B_all = self.lam[keep], self.B[keep]
        is_real = np.abs(lam_all.imag) <= 1e-12 * (np.abs(lam_all) + 1e-300)
        for group, dtype in ((np.flatnonzero(is_real), float), (np.flatnonzero(~is_real), complex)):
            for a in range(0, group.size, chunk):
                sel = group[a:a + chunk]
                lam = lam_all[sel] if dtype is complex else lam_all[sel].real.astype(complex)
                Bsel = B_all[sel] if dtype is complex else B_all[sel].real
                single = u.shape[0] == 1
                if single:   # scalar drive: filter u itself with the input gain folded into b
                    X, gain = u, Bsel[:, 0]
                else:        # real matmuls only: complex BLAS is ~20x slower on some CPUs
                    X = Bsel.real @ u if dtype is float else (Bsel.real @ u + 1j * (Bsel.imag @ u))
                    gain = None
                coeffs = [tuple(c if dtype is complex else c.real for c in step_coefficients(lam, hc))
                          for hc in h_class]
                Z = np.zeros((sel.size, n_t), dtype=dtype)
                for rs, re in runs:
                    p, g0, g1 = coeffs[inv[rs]]
                    if gain is not None:
                        g0, g1 = g0 * gain, g1 * gain
                    if re - rs >= _LFILTER_MIN_RUN:
                        _filter_run(Z, X, rs, re, p, g0, g1)
                    else:
                        z = Z[:, rs]
                        for n in range(rs, re):
                            z = p * z + g0 * X[:, n] + g1 * X[:, n + 1]
                            Z[:, n + 1] = z
                out += Cw[:, sel].real @ Z.real
                if dtype is complex:
                    out -= Cw[:, sel].imag @ Z.imag
        return out


def _filter_run(Z, X, rs, re, p, g0, g1) -> None:
    """Z[:, rs+1 .. re] from Z[:, rs] by lfilter: Z_{n+1} = p Z_n + g0 X_n + g1 X_{n+1}.

    ``X`` has one row per mode, or a single row shared by every mode.
    """
    from scipy.signal import lfilter

    shared = X.shape[0] == 1
    for j in range(p.size):
        x = X[0 if shared else j, rs:re + 1]
        zi = [Z[j, rs] - g1[j] * x[0]]
        Z[j, rs:re + 1] = lfilter([g1[j], g0[j]], [1.0, -p[j]], x, zi=zi)[0]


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
    Ys: list[np.ndarray] = []
    offsets: list[int] = []
    sizes: list[int] = []
    for blk in blocks:
        lam_k = np.asarray(blk.lam, dtype=complex).copy()
        B_k = np.asarray(blk.B, dtype=complex)
        n_k = lam_k.size
        off = lam_w.size
        offsets.append(off)
        sizes.append(n_k)
        if B_w is None:
            B_w, lam_w = B_k, lam_k
            Ys.append(np.zeros((n_k, 0), dtype=complex))
            continue
        GT = np.zeros((n_k, off), dtype=complex)      # G_k T: drive of block k over the modes so far
        for j, Gkj in blk.couplings.items():
            oj = offsets[j]
            if oj:
                GT[:, :oj] += cmatmul(Gkj, Ys[j])
            GT[:, oj:oj + sizes[j]] += Gkj
        diff = lam_w[None, :] - lam_k[:, None]
        scale = np.maximum(np.abs(lam_w[None, :]), np.abs(lam_k[:, None])) + 1e-300
        close = np.abs(diff) < min_gap * scale
        if np.any(close):
            i_idx = np.unique(np.nonzero(close)[0])
            lam_k[i_idx] *= 1 + 10 * min_gap
            diff = lam_w[None, :] - lam_k[:, None]
        Y = GT / diff
        Ys.append(Y)
        B_w = np.vstack([B_w, B_k - cmatmul(Y, B_w)])
        lam_w = np.r_[lam_w, lam_k]
    return ModalSystem(lam_w, B_w, Ys, offsets)
