"""A channel's noise from the data alone, for any drive: the spectrum of its high differences.

The between-switch estimate (:func:`pyactuator.inference.noise.estimate_noise`) needs
plateaus; a sine, a triangle, a chirp or a measured drive has none, and a noise model taken
from a fit's residual absorbs whatever the model misses.  What every drive leaves is
smoothness at the sampling scale: the response of an actuator varies on the electrical
and strain time constants (>= tens of ms), the noise from one sample to the next.  So:

1. The k-th difference d = Delta^k y (k = :data:`DIFFERENCE_ORDER`) removes any polynomial
   of degree < k and leaves the noise with its spectrum multiplied by |2 sin(w/2)|^(2k).
   Samples within :data:`STEP_GUARD` samples of a drive step, NaN samples and their
   neighbours are left out: the record is cut into the runs that remain.
2. Welch's average of Hann-tapered periodograms of segments of :data:`SEGMENT` samples of d
   (non-overlapping, so the segments are nearly independent): P(w_j), about
   S_d(w_j) Gamma(K, 1/K) for K segments.  A segment whose band power is an outlier
   (a transient the guard missed: an undetected step, a glitch) is left out.
3. Only the band w >= :data:`BAND_START` pi is used (the signal's power, even
   differenced, sits below it), without the bins near mains frequencies (50, 60 Hz and
   harmonics, folded into the sampled band) where a line stands out: pick-up is a line,
   not noise.
4. When the differences' variance grows with the signal level (:func:`variance_profile`:
   noise that grows with the current), they are divided by the fitted profile first,
   and the noise model carries it (:attr:`~pyactuator.inference.noise.ARNoise.scale`).
5. An AR(p) noise, S(w) = sigma_w^2 / |1 - sum phi_l e^{-i l w}|^2, is fitted to P by
   Whittle's likelihood, sum_j [ln S_d(w_j) + P_j / S_d(w_j)], with sigma_w^2 profiled in
   closed form; p in 0 .. :data:`MAX_SPECTRAL_ORDER` by BIC.

The sample index is the time axis: a jittered or slightly irregular clock changes the
smooth signal by (slope x jitter), far below the noise, and the noise itself is a sequence
of samples.  Cost: O(n log SEGMENT).  The relative standard error of the variance,
:attr:`SpectralNoise.variance_rel_sd`, is about sqrt(1.5 / (K M)) for M bins (1.5: the Hann
window's equivalent noise bandwidth in bins); the verdict's variance test adds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pyactuator.inference.noise import ARNoise, noise_floor

__all__ = ["spectral_noise", "SpectralNoise", "mains_bins", "variance_profile", "SPECTRAL_SOURCE", "DIFFERENCE_ORDER",
           "SEGMENT", "BAND_START", "STEP_GUARD", "MAX_SPECTRAL_ORDER", "MAINS_HZ"]

#: Order k of the differences (removes polynomials of degree < k; the noise gains |2 sin(w/2)|^(2k)).
DIFFERENCE_ORDER = 2
#: Samples per Welch segment (fewer when the record is short: at least 32).
SEGMENT = 256
#: Lowest normalised frequency w / pi of the band used.
BAND_START = 0.1
#: Samples left out on each side of a drive step.
STEP_GUARD = 4
#: Largest AR order fitted to the spectrum.
MAX_SPECTRAL_ORDER = 4
#: Mains frequencies whose harmonics (up to :data:`MAINS_HARMONICS`) are left out of the band.
MAINS_HZ = (50.0, 60.0)
MAINS_HARMONICS = 5
#: A mains harmonic's bins are left out when their peak power exceeds this many times the
#: median power of the bins beside them.
LINE_FACTOR = 3.0
#: A segment whose band power exceeds the median by this many of its standard deviations
#: holds a transient, not noise, and is left out.
OUTLIER_SDS = 6.0
#: Bins of the signal level for the heteroscedasticity test, and its one-sided threshold on the
#: slope [standard errors: 3 is p 0.0013 for a normal slope estimate].
PROFILE_BINS = 5
PROFILE_Z = 3.0
#: ``source`` of a spectral estimate.
SPECTRAL_SOURCE = "high-difference spectrum (model-free)"
#: Hann window's equivalent noise bandwidth in bins.
_HANN_ENBW = 1.5


@dataclass(frozen=True)
class SpectralNoise:
    """The AR noise fitted to the spectrum, and how well its variance is known."""

    noise: ARNoise
    variance_rel_sd: float        # relative standard error of the marginal variance
    segments: int
    bins: int


def _usable_runs(y: np.ndarray, steps: np.ndarray, guard: int) -> list[tuple[int, int]]:
    """(first, end) of the runs of finite samples at least ``guard`` samples from any step."""
    ok = np.isfinite(y)
    for s in np.asarray(steps, dtype=int):
        ok[max(s - guard, 0): s + guard] = False
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def variance_profile(y: np.ndarray, d: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
    """Per-sample sigma multiplier sqrt(1 + (level - median y)^2 / y_ref^2) when the noise
    of ``y`` grows with the signal, else None.

    The squared k-th differences ``d`` (``valid`` where no step or NaN touches them) are
    averaged in :data:`PROFILE_BINS` bins of (level - median)^2 at their central sample
    (the level from the samples beside it, :func:`_level_beside`), and
    a + b x fitted to the bin means by weighted least squares (each bin mean's relative
    sd taken as sqrt(6 / count): the differences are correlated over k + 1 samples);
    heteroscedastic when the slope b exceeds :data:`PROFILE_Z` of its standard error
    (one-sided; a test of the slope over all bins, stronger than the top bin against the
    bottom one)."""
    k = y.size - d.size
    level = _level_beside(y)
    x = (level[k // 2: k // 2 + d.size] - np.nanmedian(y)) ** 2
    ok = valid & np.isfinite(x) & np.isfinite(d)
    if ok.sum() < 20 * PROFILE_BINS:
        return None
    q, x = d[ok] ** 2, x[ok]
    edges = np.quantile(x, np.linspace(0.0, 1.0, PROFILE_BINS + 1))
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, PROFILE_BINS - 1)
    counts = np.bincount(idx, minlength=PROFILE_BINS).astype(float)
    if counts.min() < 10:
        return None
    qm = np.bincount(idx, q, PROFILE_BINS) / counts
    xm = np.bincount(idx, x, PROFILE_BINS) / counts
    W = counts / (6.0 * qm**2)
    Aw = np.column_stack([np.ones_like(xm), xm]) * np.sqrt(W)[:, None]
    (a, b), *_ = np.linalg.lstsq(Aw, qm * np.sqrt(W), rcond=None)
    try:
        b_sd = math.sqrt(float(np.linalg.inv(Aw.T @ Aw)[1, 1]))
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not (a > 0 and b > PROFILE_Z * b_sd):
        return None
    return np.sqrt(1.0 + (b / a) * (np.where(np.isfinite(level), level, y) - np.nanmedian(y)) ** 2)


def _level_beside(y: np.ndarray, half: int = 8, gap: int = 3) -> np.ndarray:
    """The signal level at each sample: the mean of the samples 3 .. 8 away on both sides,
    so that a sample's own noise (and its differences') does not enter its level (which
    would make pure noise look heteroscedastic)."""
    y = np.asarray(y, dtype=float)
    z = np.where(np.isfinite(y), y, 0.0)
    c = np.r_[0.0, np.cumsum(z)]
    cnt = np.r_[0, np.cumsum(np.isfinite(y))]
    n = y.size
    i = np.arange(n)

    def window(lo, hi):
        lo, hi = np.clip(lo, 0, n), np.clip(hi, 0, n)
        return c[hi] - c[lo], cnt[hi] - cnt[lo]

    s1, n1 = window(i - half, i - gap + 1)
    s2, n2 = window(i + gap, i + half + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (s1 + s2) / (n1 + n2)


def mains_bins(freqs_norm: np.ndarray, sample_rate_Hz: float, width: float) -> np.ndarray:
    """Mask of the normalised frequencies (w / pi) within ``width`` of a mains harmonic
    folded into [0, 1] (aliasing of a sampled line)."""
    bad = np.zeros(freqs_norm.shape, dtype=bool)
    if not (sample_rate_Hz > 0 and math.isfinite(sample_rate_Hz)):
        return bad
    for f0 in MAINS_HZ:
        for h in range(1, MAINS_HARMONICS + 1):
            f = (h * f0) % sample_rate_Hz
            f = min(f, sample_rate_Hz - f)
            bad |= np.abs(freqs_norm - 2.0 * f / sample_rate_Hz) <= width
    return bad


def _mains_lines_present(P: np.ndarray, f: np.ndarray, sample_rate_Hz: float, m: int) -> np.ndarray:
    """Mask of the bins near each mains harmonic (:func:`mains_bins`, +/- 2.5 bins) whose
    power stands above the median of the bins 3-8 bins away (a line is there); a harmonic
    without a line keeps its bins (short segments would otherwise lose the whole band)."""
    out = np.zeros(P.shape, dtype=bool)
    if not (sample_rate_Hz > 0 and math.isfinite(sample_rate_Hz)):
        return out
    width = 2.5 * 2.0 / m
    for f0 in MAINS_HZ:
        for h in range(1, MAINS_HARMONICS + 1):
            near = mains_bins(f, sample_rate_Hz, width) & (np.abs(f - _folded(h * f0, sample_rate_Hz)) <= width)
            if not near.any():
                continue
            d = np.abs(f - _folded(h * f0, sample_rate_Hz))
            ring = (d > 3 * 2.0 / m) & (d <= 8 * 2.0 / m)
            background = float(np.median(P[ring])) if ring.any() else float(np.median(P))
            if float(np.max(P[near])) > LINE_FACTOR * background:
                out |= near
    return out


def _folded(f: float, fs: float) -> float:
    """Normalised frequency (w / pi) at which a line at f Hz appears when sampled at fs."""
    a = f % fs
    return 2.0 * min(a, fs - a) / fs


def _windowed_difference_gain(w: np.ndarray, win: np.ndarray, k: int) -> np.ndarray:
    """Expected tapered periodogram of the k-th difference of unit white noise at ``w``:
    sum over lags tau of c(tau) r(tau) cos(w tau) / sum win^2, with c(tau) = (-1)^tau
    binom(2k, k + tau) the autocovariance of the differenced noise and r the window's
    lag products (exact; |2 sin(w/2)|^(2k) convolved with the window's kernel)."""
    gain = np.zeros_like(w)
    for tau in range(-k, k + 1):
        c = (-1) ** abs(tau) * math.comb(2 * k, k + tau)
        r = float(win[abs(tau):] @ win[: win.size - abs(tau)])
        gain += c * r * np.cos(w * tau)
    return gain / float(win @ win)


def _whittle(phi: np.ndarray, P: np.ndarray, E: np.ndarray) -> tuple[float, np.ndarray, float]:
    """(objective, gradient, sigma_w^2) of M ln(mean(P g)) - sum ln g, g = |1 - E phi|^2:
    Whittle's -ln L of the band with sigma_w^2 profiled (constants dropped)."""
    A = 1.0 - E @ phi
    g = np.abs(A) ** 2
    dg = -2.0 * np.real(np.conj(A)[:, None] * E)          # d g_j / d phi_l
    Pg = float(P @ g)
    obj = P.size * math.log(max(Pg / P.size, 1e-300)) - float(np.sum(np.log(g)))
    grad = P.size * (P @ dg) / Pg - np.sum(dg / g[:, None], axis=0)
    return obj, grad, Pg / P.size


def _phi_covariance(phi: np.ndarray, P: np.ndarray, E: np.ndarray) -> np.ndarray:
    """Covariance of the Whittle estimate ``phi``: ENBW times the inverse Hessian of the
    profiled objective (:func:`_whittle`, which is -ln L with the band's bins taken as
    independent; a Hann-tapered periodogram has M / ENBW independent bins), the Hessian
    by central differences of the analytic gradient."""
    p = phi.size
    if p == 0:
        return np.zeros((0, 0))
    H = np.empty((p, p))
    for i in range(p):
        d = np.zeros(p)
        d[i] = 1e-5
        H[:, i] = (_whittle(phi + d, P, E)[1] - _whittle(phi - d, P, E)[1]) / 2e-5
    H = 0.5 * (H + H.T)
    try:
        return _HANN_ENBW * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.full((p, p), np.inf)


def _ar_from_pacf(kappa: np.ndarray) -> np.ndarray:
    """AR coefficients of the partial autocorrelations ``kappa`` (|kappa| < 1: stationary) by
    the Durbin-Levinson recursion."""
    phi = np.zeros(0)
    for k in kappa:
        phi = np.r_[phi - k * phi[::-1], k]
    return phi


def _fit_order(u0: np.ndarray, P: np.ndarray, E: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(u, phi, sigma_w^2, objective) of the AR(len(u0)) Whittle fit, from ``u0``.

    Over a partial band the profiled objective cannot tell phi from its reciprocal (same
    spectral shape): the coordinates are u = atanh(partial autocorrelations), which keeps
    every trial stationary; BFGS with the chain rule through the recursion."""
    p = u0.size
    if p == 0:
        obj, _, s2 = _whittle(np.zeros(0), P, E[:, :0])
        return u0, np.zeros(0), s2, obj
    from scipy.optimize import minimize

    Ep = E[:, :p]

    def f(u):
        phi = _ar_from_pacf(np.tanh(u))
        obj, grad, _ = _whittle(phi, P, Ep)
        J = np.empty((p, p))
        for i in range(p):
            du = np.zeros(p)
            du[i] = 1e-7
            J[:, i] = (_ar_from_pacf(np.tanh(u + du)) - phi) / 1e-7
        return obj, J.T @ grad

    res = minimize(f, u0, jac=True, method="BFGS", options={"gtol": 1e-7 * P.size, "maxiter": 100})
    u = np.clip(np.asarray(res.x, dtype=float), -3.0, 3.0)
    phi = _ar_from_pacf(np.tanh(u))
    obj, _, s2 = _whittle(phi, P, Ep)
    return u, phi, s2, obj


def _pieces(runs: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """(first sample, length) of the pieces: each run of usable samples split into equal
    pieces of at most :data:`SEGMENT` samples (runs shorter than 32 are dropped)."""
    out = []
    for a, b in runs:
        n = b - a
        if n < 32:
            continue
        count = -(-n // SEGMENT)
        size = n // count
        out += [(a + i * size, size) for i in range(count)]
    return out


def _piece_spectra(d: np.ndarray, pieces: list[tuple[int, int]], k: int):
    """Per group of pieces of one length: (frequencies w [rad/sample], tapered periodograms
    (pieces x bins), Hann window) of the k-th differences."""
    groups: dict[int, list[int]] = {}
    for a, size in pieces:
        groups.setdefault(size, []).append(a)
    out = []
    for size, starts in groups.items():
        m = size - k
        D = np.vstack([d[a: a + m] for a in starts])
        win = np.hanning(m + 2)[1:-1]
        F = np.fft.rfft((D - D.mean(axis=1, keepdims=True)) * win, axis=1)
        out.append((np.arange(F.shape[1]) * 2.0 * math.pi / m, np.abs(F) ** 2 / float(win @ win), win))
    return out


def _lines_present(spectra, sample_rate_Hz: float) -> list[float]:
    """Normalised frequencies (w / pi) of the mains harmonics that stand out in the mean
    spectrum of the most numerous group of pieces (:func:`_mains_lines_present`)."""
    w, P, win = max(spectra, key=lambda g: g[1].shape[0])
    mask = _mains_lines_present(np.mean(P, axis=0), w / math.pi, sample_rate_Hz, win.size)
    f = w / math.pi
    found = []
    for f0 in MAINS_HZ:
        for h in range(1, MAINS_HARMONICS + 1):
            c = _folded(h * f0, sample_rate_Hz) if sample_rate_Hz > 0 and math.isfinite(sample_rate_Hz) else None
            if c is not None and np.any(mask & (np.abs(f - c) <= 2.5 * 2.0 / win.size)):
                found.append(c)
    return found


def _band_bins(spectra, lines: list[float], k: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per piece: (frequencies in the band, P / differencing gain there), outlier pieces
    (a transient the guard missed) left out (:func:`_ordinary_segments`)."""
    freqs, values, power, bins = [], [], [], []
    for w, P, win in spectra:
        m = win.size
        band = w >= BAND_START * math.pi
        for c in lines:
            band &= np.abs(w / math.pi - c) > 2.5 * 2.0 / m
        if m % 2 == 0:
            band[-1] = False                          # the Nyquist bin of an even piece is real
        if band.sum() < 4:
            continue
        gain = _windowed_difference_gain(w[band], win, k)
        for row in P:
            v = row[band] / gain
            freqs.append(w[band])
            values.append(v)
            power.append(float(np.mean(v)))
            bins.append(v.size)
    if not values:
        return [], []
    power, bins = np.asarray(power), np.asarray(bins)
    med = float(np.median(power))
    keep = power <= med * (1.0 + OUTLIER_SDS * np.sqrt(_HANN_ENBW / bins))
    return [f for f, ok in zip(freqs, keep) if ok], [v for v, ok in zip(values, keep) if ok]


def spectral_noise(y: np.ndarray, steps: np.ndarray = (), sample_rate_Hz: float = math.nan,
                   max_order: int = MAX_SPECTRAL_ORDER) -> SpectralNoise:
    """AR noise of one channel's samples ``y`` from the spectrum of their k-th differences
    (module docstring).  ``steps`` are sample indices of drive steps and kinks (left out with
    a guard), ``sample_rate_Hz`` places the mains lines.  The runs between them are cut into
    pieces of at most :data:`SEGMENT` samples, each with its own periodogram, and Whittle's
    likelihood sums over every piece's band bins.  Raises ValueError with fewer than 4
    ordinary pieces.  Noise-free data give white noise at :func:`noise_floor`."""
    y = np.asarray(y, dtype=float)
    k = DIFFERENCE_ORDER
    runs = _usable_runs(y, np.asarray(steps, dtype=int), STEP_GUARD)
    usable = sum(b - a for a, b in runs)
    d = np.diff(y, n=k)
    valid = np.zeros(d.size, dtype=bool)
    for a, b in runs:
        valid[a: max(b - k, a)] = True
    scale = variance_profile(y, d, valid)
    if scale is not None:
        d = d / scale[k // 2: k // 2 + d.size]
    pieces = _pieces(runs)
    if len(pieces) < 4:
        raise ValueError(f"{usable} usable samples: too few for a spectral noise estimate "
                         "(at least 4 runs of 32 samples away from the drive's steps and kinks)")
    spectra = _piece_spectra(d, pieces, k)
    freqs, values = _band_bins(spectra, _lines_present(spectra, sample_rate_Hz), k)
    if len(values) < 4:
        raise ValueError(f"{usable} usable samples: too few ordinary pieces for a spectral noise estimate")
    wb, Pb = np.concatenate(freqs), np.concatenate(values)
    E = np.exp(-1j * np.outer(wb, np.arange(1, max_order + 1)))
    M = Pb.size
    best, u = None, np.zeros(0)
    for p in range(max_order + 1):
        u, phi, s2, obj = _fit_order(np.r_[u, 0.0][:p], Pb, E)
        bic = 2.0 / _HANN_ENBW * obj + p * math.log(max(M / _HANN_ENBW, 2.0))
        if best is None or bic < best[0] - 1e-9:
            best = (bic, phi, s2)
    _, phi, s2 = best
    phi_cov = _phi_covariance(phi, Pb, E[:, :phi.size])
    rel_sd = math.sqrt(_HANN_ENBW / max(M, 1))
    finite_scale = None if scale is None else scale[np.isfinite(y)]
    noise = ARNoise(tuple(float(v) for v in phi), float(math.sqrt(s2)), int(usable),
                    SPECTRAL_SOURCE + (", heteroscedastic" if scale is not None else ""), rel_sd, finite_scale,
                    phi_cov=phi_cov)
    if not (math.isfinite(noise.sigma_w) and noise.sigma >= noise_floor(y)):
        noise = ARNoise((), noise_floor(y), int(usable), SPECTRAL_SOURCE + " at the noise floor")
    return SpectralNoise(noise, rel_sd, len(values), int(M))
