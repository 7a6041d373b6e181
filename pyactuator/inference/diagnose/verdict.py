"""Is what a fit leaves noise?  Tests of the whitened residual, and how much structure is left.

Every test runs on the fit's *whitened* residual (:attr:`FitResult.whitened_residuals`:
the residual passed through the inverse of each channel's AR(p) noise model, estimated
from the data alone), which is white with unit variance when the model is right.  Per
channel, pooled over files:

1. **variance**: chi^2 against a chi-square with n - (the channel's share of the fitted
   parameters) degrees of freedom (only a residual *larger* than the noise fails), its
   excess scaled down by sqrt(1 + u^2 dof / 2) for a noise variance estimated with relative
   uncertainty u (:attr:`~pyactuator.inference.noise.ARNoise.variance_uncertainty`);
2. **whiteness**: the Ljung-Box Q over :data:`~pyactuator.inference.noise.LJUNG_BOX_LAGS`
   lags, summed over files, against a chi-square, with the autocorrelations' covariance
   widened by the uncertainty of the noise model's AR coefficients
   (:func:`~pyactuator.inference.noise.whiteness_q`: an AR coefficient estimated 0.05 off
   leaves a lag-1 correlation of 0.05, which a plain Ljung-Box test on 3000 samples calls
   structure);
3. **drive-synchronous structure** (drives with steps): the residual of each half period
   (between two switches of the same size), multiplied by the sign of its switch, is
   averaged over the half periods; for white unit noise, T = M sum_tau mean_tau^2 over the
   L aligned samples is chi-square with L degrees of freedom.  A missing effect repeats
   with every switch, the noise does not, so this test sees structures well below the
   noise of one sample;
4. **drive-power structure** (any drive; a RESET-type test): the whitened residual
   regressed on the whitened drive powers v, v^2, v^3 at the samples (the offset
   projected out); for noise the captured chi^2 is chi-square with 3 degrees of freedom.
   A residual that follows a power of the drive (a leak or a capacity that changes with
   the voltage, which no listed effect has) shows here whatever the drive's shape.

The family-wise false-alarm probability over all channels and tests is
:data:`~pyactuator.inference.noise.VERDICT_ALPHA` (Bonferroni).  The residual is
*explained* when every test passes.  The *structure* left is the sum over channels and
tests of the statistics' excess over their degrees of freedom (chi^2 - dof, Q - dof,
T - L, P - 3, each clipped at 0): the quantity a missing effect must reduce.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pyactuator.inference.noise import LJUNG_BOX_LAGS, VERDICT_ALPHA, whiteness_q

__all__ = ["ChannelTests", "Verdict", "residual_verdict", "fold_statistic", "drive_power_statistic",
           "where_structure_is"]


#: Tests per channel (variance, whiteness, switch-synchronous, drive powers): the Bonferroni
#: divisor of the family-wise false-alarm rate, with the number of channels.
TESTS_PER_CHANNEL = 4


def per_test_level(alpha: float, channels: int) -> float:
    """Level of each test for a family-wise false-alarm rate ``alpha`` (Bonferroni over
    TESTS_PER_CHANNEL tests of each of ``channels`` channels)."""
    return alpha / max(TESTS_PER_CHANNEL * channels, 1)


@dataclass
class ChannelTests:
    """The three tests of one channel's whitened residual (pooled over files)."""

    channel: str
    samples: int
    chi2_per_sample: float
    variance_dof: float
    p_variance: float
    ljung_box_q: float
    ljung_box_dof: int
    p_whiteness: float
    fold_t: float
    fold_dof: int
    p_fold: float
    consistent: bool
    power_chi2: float = 0.0
    power_dof: int = 0
    p_power: float = 1.0

    @property
    def structure(self) -> float:
        """Excess of the four statistics over their degrees of freedom (>= 0)."""
        chi2 = self.chi2_per_sample * self.samples
        return (max(chi2 - self.variance_dof, 0.0) + max(self.ljung_box_q - self.ljung_box_dof, 0.0)
                + max(self.fold_t - self.fold_dof, 0.0) + max(self.power_chi2 - self.power_dof, 0.0))

    def describe(self) -> str:
        """One line: the statistics and the verdict."""
        fold = (f", switch-synchronous T {self.fold_t:.4g} on {self.fold_dof} (p {self.p_fold:.2g})"
                if self.fold_dof else "")
        fold += (f", drive powers {self.power_chi2:.4g} on {self.power_dof} (p {self.p_power:.2g})"
                 if self.power_dof else "")
        return (f"chi^2/n {self.chi2_per_sample:.4g} (p {self.p_variance:.2g}), Ljung-Box Q {self.ljung_box_q:.4g} "
                f"on {self.ljung_box_dof} (p {self.p_whiteness:.2g}){fold}: "
                + ("noise" if self.consistent else "structure left"))

    def to_dict(self) -> dict:
        """JSON-ready form."""
        d = dict(self.__dict__)
        d["structure"] = self.structure
        return d


@dataclass
class Verdict:
    """All channels' tests, the structure left and whether the residual is noise."""

    channels: list[ChannelTests] = field(default_factory=list)
    alpha: float = VERDICT_ALPHA

    @property
    def explained(self) -> bool:
        """True when every test of every channel passes."""
        return bool(self.channels) and all(c.consistent for c in self.channels)

    @property
    def level(self) -> float:
        """Significance level of each test: :func:`per_test_level` of these channels."""
        return per_test_level(self.alpha, len(self.channels))

    @property
    def structure(self) -> float:
        """Total excess of the test statistics over their degrees of freedom."""
        return float(sum(c.structure for c in self.channels))


def _half_periods(steps: np.ndarray, levels: np.ndarray, n: int) -> list[tuple[int, int, float]]:
    """(first, end, sign) of the segments after each switch whose size is the common one."""
    if steps.size < 2:
        return []
    size = np.abs(levels[steps] - levels[steps - 1])
    ref = float(np.median(size))
    ends = np.r_[steps[1:], n]
    segs = [(int(a), int(b), float(np.sign(levels[a] - levels[a - 1])))
            for a, b, s in zip(steps, ends, size) if abs(s - ref) <= 0.05 * ref]
    if len(segs) < 2:
        return []
    full = float(np.median([b - a for a, b, _ in segs]))
    return [seg for seg in segs if seg[1] - seg[0] >= 0.9 * full]


def fold_statistic(w: np.ndarray, steps: np.ndarray, levels: np.ndarray) -> tuple[float, int]:
    """(T, L): M times the sum over L aligned samples of the squared sign-weighted mean of
    the half periods of ``w`` (chi-square with L degrees of freedom for white unit noise)."""
    segs = _half_periods(np.asarray(steps, dtype=int), np.asarray(levels, dtype=float), w.size)
    if not segs:
        return 0.0, 0
    L = min(b - a for a, b, _ in segs)
    stack = np.vstack([s * w[a: a + L] for a, b, s in segs])
    mean = stack.mean(axis=0)
    return float(len(segs) * np.sum(mean**2)), int(L)


def _channel_tests(channel: str, parts: list[np.ndarray], folds: list[tuple[float, int]], fitted_share: float,
                   level: float, noise_rel_sd: float = 0.0, noises: list | None = None,
                   powers: list[tuple[float, int]] = ()) -> ChannelTests:
    from pyactuator.inference.noise import chi2_dist

    n = sum(p.size for p in parts)
    chi2 = float(sum(p @ p for p in parts))
    dof = max(n - fitted_share, 1.0)
    # the noise variance is itself estimated (relative sd noise_rel_sd): the excess of chi^2
    # is judged against sqrt(2 dof + (dof noise_rel_sd)^2), not sqrt(2 dof)
    widen = math.sqrt(1.0 + noise_rel_sd**2 * dof / 2.0)
    p_var = float(chi2_dist.sf(dof + (chi2 - dof) / widen, dof))
    noises = noises if noises is not None else [None] * len(parts)
    usable = [(p, nz) for p, nz in zip(parts, noises) if p.size > LJUNG_BOX_LAGS + 1]
    q = float(sum(whiteness_q(p, nz) for p, nz in usable))
    q_dof = LJUNG_BOX_LAGS * len(usable)
    p_white = float(chi2_dist.sf(q, q_dof)) if q_dof else 1.0
    t = float(sum(f[0] for f in folds))
    t_dof = int(sum(f[1] for f in folds))
    p_fold = float(chi2_dist.sf(t, t_dof)) if t_dof else 1.0
    pc = float(sum(f[0] for f in powers))
    pc_dof = int(sum(f[1] for f in powers))
    p_power = float(chi2_dist.sf(pc, pc_dof)) if pc_dof else 1.0
    ok = p_var >= level and p_white >= level and p_fold >= level and p_power >= level
    return ChannelTests(channel, n, chi2 / max(n, 1), dof, p_var, q, q_dof, p_white, t, t_dof, p_fold, bool(ok),
                        pc, pc_dof, p_power)


def residual_verdict(fit, alpha: float = VERDICT_ALPHA) -> Verdict:
    """The tests of the module docstring on ``fit``'s whitened residual."""
    channels: list[str] = []
    for w in fit.whitened_residuals:
        channels += [c for c in w if c not in channels]
    level = per_test_level(alpha, len(channels))
    n_all = sum(p.size for w in fit.whitened_residuals for p in w.values()) or 1
    out = []
    for c in channels:
        parts, folds, rel, noises, powers = [], [], [], [], []
        for k, w in enumerate(fit.whitened_residuals):
            if c not in w:
                continue
            parts.append(np.asarray(w[c], dtype=float))
            folds.append(_file_fold(fit, k, c, parts[-1]))
            noises.append(fit.noise[k][c] if k < len(fit.noise) and c in fit.noise[k] else None)
            powers.append(_file_powers(fit, k, c, parts[-1], noises[-1]))
            rel.append(noises[-1].variance_uncertainty if noises[-1] is not None else 0.0)
        share = fit.n_fitted * sum(p.size for p in parts) / n_all
        sizes = np.array([p.size for p in parts], dtype=float)
        pooled_rel = float(np.sqrt(np.sum((sizes / sizes.sum()) ** 2 * np.asarray(rel) ** 2)))
        out.append(_channel_tests(c, parts, folds, share, level, pooled_rel, noises, powers))
    return Verdict(out, alpha)


def _file_fold(fit, k: int, channel: str, w: np.ndarray) -> tuple[float, int]:
    """The switch-synchronous statistic of file k's whitened channel (0, 0 when not defined)."""
    m = fit.measurements[k]
    y = m.channels()[channel]
    if not np.all(np.isfinite(y)) or w.size != y.size:
        return 0.0, 0
    drive = m.sampled_drive("auto")          # the switches, whatever reading the fit used
    if drive.hold == "linear" or drive.steps.size < 2 or math.isnan(drive.dt_s):
        return 0.0, 0
    return fold_statistic(w, drive.steps, drive.levels)


def where_structure_is(verdict: Verdict) -> list[str]:
    """One sentence per channel whose tests fail: which test, and what it means about where
    the residual remains (in amplitude, over time, after each switch, or with the drive)."""
    out, level = [], verdict.level
    for c in verdict.channels:
        if c.consistent:
            continue
        what = []
        if c.p_variance < level:
            what.append(f"its variance is {c.chi2_per_sample:.3g} times the noise's (p {c.p_variance:.2g})")
        if c.p_whiteness < level:
            what.append(f"it is correlated from sample to sample beyond the noise model (Ljung-Box p "
                        f"{c.p_whiteness:.2g}: a slow structure over the record)")
        if c.p_fold < level:
            what.append(f"it repeats after every switch (p {c.p_fold:.2g})")
        if c.p_power < level:
            what.append(f"it follows powers of the drive voltage (p {c.p_power:.2g}: something that changes "
                        "with the voltage beyond what the model has)")
        out.append(f"the residual left in {c.channel} is not noise: " + "; ".join(what))
    return out


#: Powers of the drive regressed on in the drive-power test.
DRIVE_POWERS = (1, 2, 3)


def drive_power_statistic(w: np.ndarray, v: np.ndarray, noise) -> tuple[float, int]:
    """(P, k): the chi^2 of the whitened residual ``w`` captured by the whitened powers of the
    drive ``v`` at the same samples (:data:`DRIVE_POWERS`), the whitened constant projected
    out first; chi-square with k degrees of freedom when ``w`` is white unit noise."""
    v = np.asarray(v, dtype=float)
    scale = max(float(np.max(np.abs(v))), 1e-300)
    raw = np.column_stack([np.ones_like(v)] + [(v / scale) ** k for k in DRIVE_POWERS])
    X = noise.whiten(raw) if noise is not None else raw
    Q, R = np.linalg.qr(X)
    keep = np.abs(np.diag(R)) > 1e-10 * max(float(np.max(np.abs(np.diag(R)))), 1e-300)
    if keep.sum() < 2 or not keep[0]:
        return 0.0, 0
    Q = Q[:, keep]
    proj = Q.T @ w
    return float(proj[1:] @ proj[1:]), int(keep.sum() - 1)


def _file_powers(fit, k: int, channel: str, w: np.ndarray, noise) -> tuple[float, int]:
    """The drive-power statistic of file k's whitened channel (0, 0 when not defined: no
    voltage, missing samples, or a size mismatch)."""
    m = fit.measurements[k]
    y = m.channels()[channel]
    v = m.voltage_V
    if v is None or not np.all(np.isfinite(y)) or w.size != y.size or not np.all(np.isfinite(v)):
        return 0.0, 0
    if float(np.ptp(v)) == 0.0:
        return 0.0, 0
    return drive_power_statistic(w, v, noise)
