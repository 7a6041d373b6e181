"""Measurement noise that is not white: AR(p) models, whitening, and "is this noise?" tests.

A bench's current and displacement noise is coloured (amplifier and sensor filters, DAQ
anti-aliasing): consecutive samples are correlated.  Fitting with a white-noise likelihood
then over-counts the evidence (coloured noise looks like structure) and a residual test
that assumes whiteness never passes.  Here each channel's noise is an autoregressive
process

    e_t = phi_1 e_{t-1} + ... + phi_p e_{t-p} + sigma_w w_t,    w_t ~ N(0, 1) white,

with p chosen by the Bayesian information criterion (:func:`fit_ar`, least squares on the
lagged samples, p <= :data:`MAX_ORDER`).  :meth:`ARNoise.whiten` maps a residual r to
w = L r (the conditional innovations; the first p samples are scaled by the marginal
sigma), so a least-squares fit of the whitened residual is the generalised least squares
fit under this noise, chi^2 = |L r|^2, and -2 ln L = chi^2 + n ln(2 pi sigma_w^2) up to
the first p samples (:meth:`ARNoise.log_det`).

:func:`ljung_box` is the whiteness statistic (Ljung & Box, Biometrika 65 (1978) 297) that
:mod:`pyactuator.inference.diagnose.verdict` uses, with the family-wise false-alarm rate
:data:`VERDICT_ALPHA`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ["ARNoise", "fit_ar", "robust_white_noise", "noise_floor", "NOISE_FLOOR_SOURCE", "estimate_noise",
           "ljung_box", "MAX_ORDER", "LJUNG_BOX_LAGS", "VERDICT_ALPHA", "white_noise", "chi2_dist"]

#: Largest autoregressive order tried.
MAX_ORDER = 8
#: Lags of the Ljung-Box whiteness test.
LJUNG_BOX_LAGS = 20
#: Family-wise false-alarm probability of the "is what is left noise?" verdict.
VERDICT_ALPHA = 0.01
#: Fewest samples an AR(p) estimate accepts (besides n > 10 p).
MIN_SAMPLES = 40


class _Chi2:
    """chi-square survival and distribution functions from scipy.special (importing
    scipy.stats costs about 1 s)."""

    @staticmethod
    def sf(x: float, dof: float) -> float:
        from scipy.special import chdtrc

        return float(chdtrc(dof, x))

    @staticmethod
    def cdf(x: float, dof: float) -> float:
        from scipy.special import chdtr

        return float(chdtr(dof, x))


chi2_dist = _Chi2()


@dataclass(frozen=True, eq=False)
class ARNoise:
    """An AR(p) noise model: coefficients ``phi`` (length p), innovation sigma ``sigma_w``
    [channel unit], estimated from ``n`` samples (``source``: "rest segment", "residual",
    "given")."""

    phi: tuple[float, ...]
    sigma_w: float
    n: int = 0
    source: str = "given"
    #: Relative standard error of the estimated innovation variance (NaN: sqrt(2 / n) for an
    #: estimate from n samples, 0 for given noise): :attr:`variance_uncertainty`.
    variance_rel_sd: float = math.nan
    #: Heteroscedastic noise: sigma multiplied by ``scale[t]`` at each (finite) sample t,
    #: the process being scale x (stationary AR); None: the same sigma everywhere.
    scale: np.ndarray | None = None
    #: Sample positions (among the finite samples) that follow a gap in the time stamps
    #: (dropped samples, NaN): the recursion starts again there, as at the first sample
    #: (the correlation across a gap is not used).  None: no gaps.
    breaks: np.ndarray | None = None
    #: Covariance (p x p) of the estimated ``phi``; None: the large-sample covariance of a
    #: time-domain estimate from ``n`` samples (:attr:`phi_covariance`).
    phi_cov: np.ndarray | None = None

    @property
    def phi_covariance(self) -> np.ndarray:
        """Covariance (p x p) of ``phi``: the stated one, else sigma_w^2 Gamma_p^-1 / n (the
        large-sample covariance of Yule-Walker or least squares on n samples, Gamma_p the
        p x p autocovariance matrix); zero for given noise."""
        p = self.order
        if self.phi_cov is not None:
            return np.asarray(self.phi_cov, dtype=float)
        if p == 0 or self.source == "given" or self.n <= p:
            return np.zeros((p, p))
        g = self.autocovariance(p)
        gamma = g[np.abs(np.subtract.outer(np.arange(p), np.arange(p)))]
        return self.sigma_w**2 * np.linalg.inv(gamma) / self.n

    @property
    def variance_uncertainty(self) -> float:
        """Relative standard error of sigma_w^2: the stated one, else sqrt(2 / n) of the
        samples it was estimated from (0 when given or at the noise floor)."""
        if math.isfinite(self.variance_rel_sd):
            return float(self.variance_rel_sd)
        if self.source in ("given",) or self.source.startswith("noise floor") or self.n <= 0:
            return 0.0
        return math.sqrt(2.0 / self.n)

    @property
    def order(self) -> int:
        """p, the autoregressive order (0 = white)."""
        return len(self.phi)

    @cached_property
    def sigma(self) -> float:
        """Marginal (stationary) standard deviation of the noise [channel unit]."""
        return float(math.sqrt(self.autocovariance(0)[0]))

    def autocovariance(self, lags: int) -> np.ndarray:
        """gamma_0 .. gamma_lags of the stationary process: the Yule-Walker equations
        gamma_k = sum_i phi_i gamma_|k-i| + delta_k0 sigma_w^2 solved for gamma_0 .. gamma_p,
        then the recursion for higher lags."""
        p = self.order
        if p == 0:
            return np.r_[self.sigma_w**2, np.zeros(lags)]
        A = np.eye(p + 1)
        for k in range(p + 1):
            for i, ph in enumerate(self.phi, start=1):
                A[k, abs(k - i)] -= ph
        g = np.zeros(max(lags, p) + 1)
        g[: p + 1] = np.linalg.solve(A, np.r_[self.sigma_w**2, np.zeros(p)])
        phi = np.asarray(self.phi)
        for k in range(p + 1, lags + 1):
            g[k] = phi @ g[k - 1: k - p - 1: -1] if k - p - 1 >= 0 else phi @ g[k - 1:: -1][:p]
        return g[: lags + 1]

    @property
    def long_run_sigma(self) -> float:
        """sqrt of the long-run variance sigma_w^2 / (1 - sum phi)^2: the sigma that sets the
        uncertainty of a mean over many samples, mean +/- long_run_sigma / sqrt(m)."""
        return float(self.sigma_w / abs(1.0 - sum(self.phi))) if self.order else self.sigma_w

    def mean_sd(self, w: int) -> float:
        """Standard deviation of the mean of ``w`` consecutive samples."""
        g = self.autocovariance(max(int(w) - 1, 0))
        k = np.arange(1, int(w))
        var = (w * g[0] + 2.0 * float(np.sum((w - k) * g[1:]))) / w**2
        return float(math.sqrt(max(var, 0.0)))

    def whiten(self, r: np.ndarray) -> np.ndarray:
        """Innovations of ``r`` (along axis 0; first divided by :attr:`scale` when the noise is
        heteroscedastic) divided by sigma_w; the first p samples are divided by the marginal
        sigma.  Linear in r, so it applies to Jacobian columns."""
        r = np.asarray(r, dtype=float)
        if self.scale is not None:
            if self.scale.shape[0] != r.shape[0]:
                raise ValueError(f"heteroscedastic noise of {self.scale.shape[0]} samples applied to {r.shape[0]}")
            r = r / (self.scale if r.ndim == 1 else self.scale[:, None])
        p = self.order
        out = np.empty_like(r)
        out[:p] = r[:p] / self.sigma
        e = r[p:].copy()
        for k, ph in enumerate(self.phi, start=1):
            e -= ph * r[p - k: r.shape[0] - k]
        out[p:] = e / self.sigma_w
        if self.breaks is not None and p:      # the recursion restarts after each gap
            b = np.asarray(self.breaks, dtype=np.int64)
            idx = (b[:, None] + np.arange(p)[None, :]).ravel()
            idx = idx[idx < r.shape[0]]
            out[idx] = r[idx] / self.sigma
        return out

    def log_det(self, n: int) -> float:
        """ln det(2 pi Sigma) of n samples under this model (exact for p = 0; the first p
        samples use the marginal variance)."""
        p = min(self.order, n)
        out = p * math.log(2 * math.pi * self.sigma**2) + (n - p) * math.log(2 * math.pi * self.sigma_w**2)
        if self.scale is not None:
            out += 2.0 * float(np.sum(np.log(self.scale[:n])))
        if self.breaks is not None and p:
            b = np.asarray(self.breaks, dtype=np.int64)
            restarted = int(np.minimum(p, n - b[b < n]).sum())
            out += restarted * (math.log(self.sigma**2) - math.log(self.sigma_w**2))
        return out

    def to_dict(self) -> dict:
        """JSON-ready description."""
        out = {"model": f"AR({self.order})", "phi": list(self.phi), "sigma_innovation": self.sigma_w,
               "sigma_marginal": self.sigma, "samples": self.n, "source": self.source,
               "variance_relative_uncertainty": self.variance_uncertainty}
        if self.scale is not None:
            out["heteroscedastic"] = {"scale_min": float(np.min(self.scale)), "scale_max": float(np.max(self.scale)),
                                      "meaning": "sigma grows with the signal: sigma_t = sigma x scale_t"}
        return out


def robust_white_noise(y: np.ndarray) -> ARNoise:
    """White noise of the robust second-difference sigma of ``y``
    (:func:`pyactuator.inference.identify.noise_sigma`), floored at 1e-9 of the range so
    that noise-free (simulated) data stay usable."""
    from pyactuator.inference.identify import noise_sigma

    s = noise_sigma(y)
    floor = noise_floor(y)
    return white_noise(max(s, floor) if math.isfinite(s) else floor, "second differences")


#: Relative floor of every noise estimate: 1e-9 of the data's range (solver tolerances and the
#: digits of a CSV), never below 4 float64 epsilons of the data's magnitude.
NOISE_FLOOR_RELATIVE = 1e-9


def noise_floor(y: np.ndarray) -> float:
    """Smallest noise sigma an estimate from ``y`` reports [unit of y]:
    :data:`NOISE_FLOOR_RELATIVE` of its range, at least the round-off of its magnitude
    (4 eps max|y|), at least 1e-30; noise-free (simulated) data then stay usable."""
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y)]
    if not y.size:
        return 1e-30
    span = float(np.max(y) - np.min(y))
    roundoff = 4.0 * float(np.finfo(float).eps) * float(np.max(np.abs(y)))
    return max(NOISE_FLOOR_RELATIVE * span, roundoff, 1e-30)


def white_noise(sigma: float, source: str = "given") -> ARNoise:
    """White noise of standard deviation ``sigma`` (an AR(0) model)."""
    return ARNoise((), float(sigma), 0, source)


def _ar_least_squares(x: np.ndarray, p: int) -> tuple[np.ndarray, float, int]:
    """(phi, innovation variance, samples used) of an AR(p) fitted by least squares."""
    if p == 0:
        return np.zeros(0), float(x @ x / x.size), x.size
    X = np.column_stack([x[p - k: x.size - k] for k in range(1, p + 1)])
    y = x[p:]
    phi, *_ = np.linalg.lstsq(X, y, rcond=None)
    e = y - X @ phi
    return phi, float(e @ e / e.size), e.size


def fit_ar(x: np.ndarray, max_order: int = MAX_ORDER, source: str = "residual",
           demean: bool = True) -> ARNoise:
    """AR(p) model of the samples ``x`` (uniformly sampled; NaN samples are dropped, which
    joins the pieces), p in 0 .. ``max_order`` chosen by BIC (n ln s2 + p ln n).

    Raises ValueError when fewer than :data:`MIN_SAMPLES` finite samples are given.
    """
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < MIN_SAMPLES:
        raise ValueError(f"{x.size} samples: too few for a noise model (at least {MIN_SAMPLES})")
    if demean:
        x = x - x.mean()
    top = int(min(max_order, x.size // 10))
    best = None
    for p in range(top + 1):
        # every order is compared on the same samples (the last n - top)
        phi, s2, n = _ar_least_squares(x, p)
        if p < top:
            e = x[top:] - (np.column_stack([x[top - k: x.size - k] for k in range(1, p + 1)]) @ phi if p else 0.0)
            s2_common, n_common = float(e @ e / e.size), e.size
        else:
            s2_common, n_common = s2, n
        bic = n_common * math.log(max(s2_common, 1e-300)) + p * math.log(n_common)
        if best is None or bic < best[0]:
            best = (bic, phi, s2)
    _, phi, s2 = best
    if phi.size and np.max(np.abs(np.roots(np.r_[1.0, -phi]))) >= 0.999:
        phi, s2, _ = _ar_least_squares(x, 0)          # non-stationary estimate: fall back to white
    return ARNoise(tuple(float(v) for v in phi), float(math.sqrt(s2)), int(x.size), source)


def whiteness_q(z: np.ndarray, noise: "ARNoise | None" = None, lags: int = LJUNG_BOX_LAGS) -> float:
    """Ljung-Box Q of the whitened residual ``z`` that allows for the estimated noise model:
    ``rho' (D + J S J')^-1 rho`` over lags 1 .. ``lags``, chi-square with ``lags`` degrees
    of freedom when the residual is noise.

    ``D = diag((n - k) / (n (n + 2)))`` is Ljung-Box's variance of the sample
    autocorrelations ``rho_k`` of white noise; whitening with an estimate phi + delta of the
    AR coefficients adds ``rho_j = -sum_k psi_(j-k) delta_k`` (psi the MA weights of
    1 / phi(B); Box and Pierce, 1970), so with ``delta ~ N(0, S)`` (``S`` =
    ``noise.phi_covariance``) the autocorrelations have covariance ``D + J S J'``,
    ``J_jk = -psi_(j-k)``.  Without a noise model or for white noise this is
    :func:`ljung_box`."""
    p = 0 if noise is None else noise.order
    if p == 0:
        return ljung_box(z, lags)
    rho = _autocorrelations(z, lags)
    if rho is None or not rho.any():
        return math.nan if rho is None else 0.0
    S = noise.phi_covariance
    if not np.all(np.isfinite(S)):
        S = np.zeros((p, p))
    n = z.size
    k = np.arange(1, lags + 1)
    psi = np.zeros(lags)
    psi[0] = 1.0
    for m in range(1, lags):
        psi[m] = sum(noise.phi[i] * psi[m - 1 - i] for i in range(min(p, m)))
    lag_diff = k[:, None] - np.arange(1, p + 1)[None, :]
    J = -np.where(lag_diff >= 0, psi[np.clip(lag_diff, 0, lags - 1)], 0.0)
    C = np.diag((n - k) / (n * (n + 2.0))) + J @ S @ J.T
    return float(rho @ np.linalg.solve(C, rho))


def ljung_box(z: np.ndarray, lags: int = LJUNG_BOX_LAGS) -> float:
    """Ljung-Box Q = n (n + 2) sum_k rho_k^2 / (n - k) of ``z`` over lags 1 .. ``lags``
    (rho without mean removal: an offset left in a whitened residual counts as structure)."""
    rho = _autocorrelations(z, lags)
    if rho is None:
        return math.nan
    n = np.asarray(z).size
    return float(n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1))))


def _autocorrelations(z: np.ndarray, lags: int) -> np.ndarray | None:
    """rho_1 .. rho_lags of ``z`` without mean removal (zeros for an all-zero ``z``), None when
    ``z`` has no more than lags + 1 samples."""
    z = np.asarray(z, dtype=float)
    if z.size <= lags + 1:
        return None
    d = float(z @ z)
    if d == 0:
        return np.zeros(lags)
    return np.array([float(z[k:] @ z[:-k]) / d for k in range(1, lags + 1)])



#: Time constants [s] of the smooth basis that describes a response between two switches.
SMOOTH_TIME_CONSTANTS_S = np.geomspace(0.02, 30.0, 16)
#: Samples skipped after each switch (fast transients: sheet resistance, beam ringing).
SKIP_AFTER_SWITCH = 4


def _smooth_fit_residual(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(residual, orthonormal basis U of the smooth functions) of y on [1, t, exp(-t / tau_j)]
    by least squares: the residual is (I - U U^T) y."""
    tt = t - t[0]
    cols = [np.ones_like(tt), tt / max(tt[-1], 1e-12)]
    cols += [np.exp(-tt / tau) for tau in SMOOTH_TIME_CONSTANTS_S if tau < 20 * max(tt[-1], 1e-12)]
    X = np.column_stack(cols)
    U, S, _ = np.linalg.svd(X, full_matrices=False)
    U = U[:, S > 1e-10 * S[0]]
    return y - U @ (U.T @ y), U


def _segments(t: np.ndarray, steps: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges between switches (the rest before the first one included)."""
    edges = np.r_[0, steps, t.size]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        a = a + (SKIP_AFTER_SWITCH if a > 0 else 0)
        if b - a >= 40:
            out.append((int(a), int(b)))
    return out


def estimate_noise(t_s: np.ndarray, y: np.ndarray, steps: np.ndarray, max_order: int = MAX_ORDER) -> ARNoise:
    """The noise of one channel from the data alone, for a drive that switches at ``steps``.

    Between two switches an actuator's response is smooth: a sum of decaying exponentials
    (RC charging, diffusion, strain lag, creep) plus a constant, after a few samples of fast
    transients.  Each segment is fitted by least squares on the basis 1, t and
    exp(-t / tau) for 16 time constants from 20 ms to 30 s (skipping
    :data:`SKIP_AFTER_SWITCH` samples after each switch); what is left is the noise, of
    which an AR(p) model is fitted (:func:`fit_ar`, with the variance scaled by n / (n - k)
    for the k basis functions per segment).  Independent of any actuator model, so a
    model's residual can be judged against it.  Noise-free data (what is left is below
    :func:`noise_floor`) give white noise of the floor (source "noise floor ..."), never a
    failed estimate.  Raises ValueError without enough samples.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    pieces, projectors = [], []
    for a, b in _segments(t, np.asarray(steps, dtype=int)):
        ok = np.isfinite(y[a:b])
        if ok.sum() < 40:
            continue
        r, U = _smooth_fit_residual(t[a:b][ok], y[a:b][ok])
        pieces.append(r)
        projectors.append(U)
    used = sum(p.size for p in pieces)
    if used < MIN_SAMPLES:
        raise ValueError(f"{used} usable samples between the switches: too few for a noise model")
    floor = noise_floor(y)
    rms = math.sqrt(sum(float(p @ p) for p in pieces) / used)
    if not rms > floor:
        return ARNoise((), floor, used, NOISE_FLOOR_SOURCE)
    plain = _fit_ar_pieces(pieces, max_order)
    try:
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            model = _debiased_ar(pieces, projectors, plain.order)
    except (OverflowError, FloatingPointError, ValueError, np.linalg.LinAlgError):
        model = plain                                 # the moment matching diverged: the plain estimate
    if not (math.isfinite(model.sigma_w) and model.sigma >= floor):
        return ARNoise((), floor, used, NOISE_FLOOR_SOURCE)
    return ARNoise(model.phi, model.sigma_w, used, "smooth fit between switches")


#: ``source`` of a noise model at :func:`noise_floor` (the data are noise-free to that level).
NOISE_FLOOR_SOURCE = "noise floor (the data are noise-free to 1e-9 of their range)"


def _lag_products(pieces: list[np.ndarray], lags: int) -> np.ndarray:
    """Sum over pieces of sum_t r_t r_{t+h}, h = 0 .. lags."""
    return np.array([sum(float(p[h:] @ p[: p.size - h]) for p in pieces) for h in range(lags + 1)])


def _debiased_ar(pieces: list[np.ndarray], bases: list[np.ndarray], order: int) -> ARNoise:
    """AR(order) whose *expected* residual lag products, after the smooth fit's projection
    M = I - U U^T of each piece (E[r r^T] = M Sigma M), equal the observed ones (lags 0 .. order).

    Removing a smooth fit takes away some of the noise's low-frequency power, so the plain
    estimate is biased low (about -0.05 in phi and -3 % in sigma for AR(1), phi = 0.45,
    500-sample pieces); this moment-matching removes that bias.  With U of k << n columns
    the expected lag-h sums need only Sigma U (n x k), never an n x n product.  The order + 1
    equations in order + 1 unknowns are solved by Newton's method with Broyden updates of a
    forward-difference Jacobian (:func:`_broyden_root`; scipy's Levenberg-Marquardt when it
    does not converge)."""
    observed = _lag_products(pieces, order)
    expected = _ProjectedLagProducts(bases, order)
    start = _fit_ar_pieces(pieces, order)
    theta0 = np.r_[np.asarray(start.phi, dtype=float), math.log(start.sigma_w)]
    scale = observed[0]

    def equations(th):
        return (expected(th) - observed) / scale

    theta = _broyden_root(equations, theta0)
    if theta is None:
        from scipy.optimize import least_squares

        theta = least_squares(equations, theta0, method="lm", xtol=1e-10).x
    phi = tuple(float(v) for v in theta[:-1])
    if phi and np.max(np.abs(np.roots(np.r_[1.0, -np.asarray(phi)]))) >= 0.999:
        return start
    return ARNoise(phi, float(math.exp(theta[-1])), sum(p.size for p in pieces), "debiased")


class _ProjectedLagProducts:
    """Expected lag-h sums (h = 0 .. order) of the projected residuals M r, M = I - U U^T per
    piece, for the AR parameters theta = (phi, ln sigma_w): sum over pieces of the lag-h
    diagonal sums of Sigma - U (Sigma U)^T - Sigma U U^T + U (U^T Sigma U) U^T.

    Sigma U is a symmetric Toeplitz product, done by FFT on the circulant embedding; the
    bases' transforms are computed once (they do not depend on theta)."""

    def __init__(self, bases: list[np.ndarray], order: int):
        from scipy.fft import next_fast_len, rfft

        self.order = order
        self.n_max = max(u.shape[0] for u in bases)
        self.items = []
        for U in bases:
            n = U.shape[0]
            size = next_fast_len(2 * n - 1, real=True)
            self.items.append((U, n, size, rfft(U, n=size, axis=0)))

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        from scipy.fft import irfft, rfft

        noise = ARNoise(tuple(theta[:-1]), float(math.exp(min(theta[-1], 700.0))))
        g = noise.autocovariance(self.n_max)
        out = np.zeros(self.order + 1)
        for U, n, size, FU in self.items:
            c = np.zeros(size)
            c[:n] = g[:n]
            c[size - n + 1:] = g[n - 1:0:-1]
            SU = irfft(rfft(c)[:, None] * FU, n=size, axis=0)[:n]        # Sigma U
            UB = U @ (U.T @ SU)
            for h in range(self.order + 1):
                out[h] += ((n - h) * g[h] - np.sum(U[: n - h] * SU[h:]) - np.sum(SU[: n - h] * U[h:])
                           + np.sum(UB[: n - h] * U[h:]))
        return out


def _broyden_root(F, x0: np.ndarray, xtol: float = 1e-10, max_iter: int = 30) -> np.ndarray | None:
    """Root of the square system F(x) = 0 from x0: Newton steps with a forward-difference
    Jacobian at x0 updated by Broyden's rule; None when it does not converge."""
    x = np.asarray(x0, dtype=float).copy()
    f = F(x)
    J = np.empty((f.size, x.size))
    for i in range(x.size):
        h = 1e-7 * max(1.0, abs(x[i]))
        xp = x.copy()
        xp[i] += h
        J[:, i] = (F(xp) - f) / h
    for _ in range(max_iter):
        dx = -np.linalg.solve(J, f)
        x = x + dx
        f_new = F(x)
        if not np.all(np.isfinite(f_new)):
            return None
        J += np.outer(f_new - f - J @ dx, dx) / float(dx @ dx)
        f = f_new
        if np.max(np.abs(dx)) <= xtol * (1.0 + np.max(np.abs(x))):
            return x
    return None


def _fit_ar_pieces(pieces: list[np.ndarray], max_order: int) -> ARNoise:
    """AR(p) fitted to several independent pieces (lagged products never cross a piece), p in
    0 .. ``max_order`` by BIC; every order is judged on the same samples (each piece without
    its first ``max_order`` ones), since ln(sigma^2) of a few samples more or less would
    otherwise outweigh the fit (sigma^2 << 1 in SI units)."""
    total = sum(p.size for p in pieces)
    top = int(min(max_order, min(p.size for p in pieces) // 10))
    Y = np.concatenate([p[top:] for p in pieces])
    lags = np.vstack([np.column_stack([p[top - k: p.size - k] for k in range(1, top + 1)]) if top else
                      np.zeros((p.size - top, 0)) for p in pieces])
    best = None
    for order in range(top + 1):
        X = lags[:, :order]
        phi = np.linalg.lstsq(X, Y, rcond=None)[0] if order else np.zeros(0)
        e = Y - X @ phi if order else Y
        s2 = float(e @ e / e.size)
        bic = e.size * math.log(max(s2, 1e-300)) + order * math.log(total)
        if best is None or bic < best[0] - 1e-9:
            best = (bic, phi, s2)
    _, phi, s2 = best
    return ARNoise(tuple(float(v) for v in phi), float(math.sqrt(s2)), total, "pieces")
