"""Features of a residual described in words, each naming the effects it points at.

:func:`residual_features` computes the effect-neutral statistics of a fit's residual once
(:class:`ResidualEvidence`: the switch-aligned current with its exponential fits, the peak
current, the early decay, the displacement-vs-charge lag, the change with the drive
amplitude) and asks every registered effect which of them point at it
(:meth:`pyactuator.model.effects.Effect.residual_features`).  What points at no built-in
effect stays here: a current that overshoots zero, a peak above the model's, an early decay
bent the other way, a drift and a periodic disturbance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from pyactuator.inference.compare import _as_list, channel_label
from pyactuator.inference.diagnose.result import Feature
from pyactuator.inference.diagnose.thresholds import FEATURE_Z
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel


# ===================================================================== features
def _half_periods(m: Measurement):
    """[(switch, first sample, last sample)] of the full half periods (length within 10 % of the median)."""
    from pyactuator.inference.identify import find_switches

    sw = find_switches(m.t_s, m.voltage_V, 0.05)
    segs = []
    for j, s in enumerate(sw):
        a = s.last + 1
        b = sw[j + 1].first if j + 1 < len(sw) else m.t_s.size - 1
        segs.append((s, a, b))
    if not segs:
        return [], math.nan
    lengths = [m.t_s[b] - m.t_s[a] for _, a, b in segs]
    full_len = np.median(lengths[:-1]) if len(lengths) > 1 else lengths[0]
    full = [(s, a, b) for (s, a, b), L in zip(segs, lengths) if L >= 0.9 * full_len and b - a >= 20]
    return full, float(full_len)


def _signatures(effects: Sequence[str]) -> dict[str, str]:
    from pyactuator.model.effects import registry

    reg = registry()
    return {e: reg[e].signature for e in effects if e in reg and reg[e].signature}


def _tau_fit(model: ActuatorModel) -> float:
    p = model.effective_params
    R_series = p.electrochemical.through_resistance_ohm + p.flat()["contact_resistance_ohm"]
    return R_series * p.electrochemical.capacitance_F


def _switch_aligned_mean(y: np.ndarray, segs, sign_of) -> tuple[np.ndarray, int]:
    """Mean over half periods of sign * y, aligned at the first sample after the switch."""
    L = min(b - a for _, a, b in segs) + 1
    acc = np.zeros(L)
    cnt = np.zeros(L)
    for s, a, _ in segs:
        seg = sign_of(s) * y[a:a + L]
        ok = np.isfinite(seg)
        acc[ok] += seg[ok]
        cnt[ok] += 1
    with np.errstate(invalid="ignore"):
        return acc / np.where(cnt > 0, cnt, np.nan), int(cnt.max())


def _same_size_half_periods(segs):
    """The half periods whose voltage step is the most common one (drops the first one from rest)."""
    if not segs:
        return segs
    steps = [abs(sw.after_V - sw.before_V) for sw, _, _ in segs]
    ref = float(np.median(steps))
    return [seg for seg, st in zip(segs, steps) if abs(st - ref) <= 0.05 * ref]


def _tail_fits(tt: np.ndarray, y: np.ndarray, sigma: float, tau0: float) -> dict | None:
    """Fit the folded current per volt with one and with two exponentials plus a constant.

    ``P + B1 exp(-t / tau1)`` (an RC decay to a plateau P: leakage) and
    ``P + B1 exp(-t / tau1) + B2 exp(-t / tau2)`` (a second time constant: a slow tail).
    Returns the parameters, their standard errors and both chi^2, or None when a fit fails.
    """
    from scipy.optimize import curve_fit

    ok = np.isfinite(y)
    tt, y = tt[ok], y[ok]
    if tt.size < 30:
        return None
    sig = np.full(tt.size, sigma)
    end = float(np.mean(y[-max(3, y.size // 10):]))

    def f1(t, P, B1, t1):
        return P + B1 * np.exp(-t / t1)

    def f2(t, P, B1, t1, B2, t2):
        return P + B1 * np.exp(-t / t1) + B2 * np.exp(-t / t2)

    def j1(t, P, B1, t1):                   # analytic Jacobians (columns d/dP, d/dB, d/dtau)
        e = np.exp(-t / t1)
        return np.column_stack([np.ones_like(t), e, B1 * e * t / t1**2])

    def j2(t, P, B1, t1, B2, t2):
        e1, e2 = np.exp(-t / t1), np.exp(-t / t2)
        return np.column_stack([np.ones_like(t), e1, B1 * e1 * t / t1**2, e2, B2 * e2 * t / t2**2])

    T = float(tt[-1])
    try:
        p1, c1 = curve_fit(f1, tt, y, p0=[0.5 * end, y[0], tau0], sigma=sig, absolute_sigma=True, maxfev=5000,
                           jac=j1, bounds=([-np.inf, -np.inf, 0.01 * tau0], [np.inf, np.inf, 1e3 * T]))
        p2, c2 = curve_fit(f2, tt, y, p0=[0.5 * end, y[0], tau0, 0.1 * y[0], 3 * tau0], sigma=sig,
                           absolute_sigma=True, maxfev=20000, jac=j2,
                           bounds=([-np.inf, -np.inf, 0.01 * tau0, -np.inf, 0.01 * tau0],
                                   [np.inf, np.inf, 1e3 * T, np.inf, 1e3 * T]))
    except (RuntimeError, ValueError):
        return None
    if p2[4] < p2[2]:                       # order the two exponentials: tau1 < tau2
        p2 = p2[[0, 3, 4, 1, 2]]
        c2 = c2[np.ix_([0, 3, 4, 1, 2], [0, 3, 4, 1, 2])]
    e1 = np.sqrt(np.abs(np.diag(c1)))
    e2 = np.sqrt(np.abs(np.diag(c2)))
    chi1 = float(np.sum(((f1(tt, *p1) - y) / sigma) ** 2))
    chi2 = float(np.sum(((f2(tt, *p2) - y) / sigma) ** 2))
    return {"one": p1, "one_err": e1, "chi_one": chi1, "two": p2, "two_err": e2, "chi_two": chi2, "n": tt.size,
            "end": end, "t_max": 1e3 * T}


# ===================================================================== evidence
@dataclass(eq=False)
class FoldedCurrent:
    """One file's switch-aligned mean current per volt of step, with its exponential fits.

    The half periods of the most common step are averaged sample by sample from the first
    sample after each switch, each signed and divided by its step [A/V].  ``one`` =
    (P, B1, tau1) of P + B1 exp(-t / tau1), an RC decay to a plateau P; ``two`` =
    (P, B1, tau1, B2, tau2) with a second exponential (tau1 < tau2); ``*_err`` their
    standard errors, ``chi_*`` their chi^2 over ``n`` samples.
    """

    source: str
    t_s: np.ndarray
    current_per_V: np.ndarray
    step_V: float
    level_V: float
    half_periods: int
    one: np.ndarray
    one_err: np.ndarray
    chi_one: float
    two: np.ndarray
    two_err: np.ndarray
    chi_two: float
    n: int
    #: mean of the last 10 % of the fold [A/V]
    end_per_V: float
    #: upper bound of the fitted time constants: 1e3 x the fold's length [s]
    t_max_s: float
    #: sqrt of the chi^2 gain of the second exponential (likelihood ratio of 2 parameters)
    z_second: float
    #: the second exponential is significant (``z_second`` >= feature_z), distinct
    #: (tau2 > 1.5 tau1), positive (B2 > 0) and ends within the fold (tau2 < t_max_s / 2)
    second_time_constant: bool
    #: one exponential to a plateau describes the fold (chi_one within feature_z sigma of n)
    single_exponential: bool
    #: the plateau P of ``one`` in standard errors (0 when its error is 0)
    z_plateau: float


@dataclass(eq=False)
class PeakCurrent:
    """The first sample after each switch, per volt of step, data against the fitted model."""

    data_per_V: float
    model_per_V: float
    err_per_V: float
    #: (data - model) / err
    z: float
    #: data / model - 1 (NaN when the model's peak is 0)
    relative: float
    #: the comparison in words (lower / higher, both peaks, 1 / R_fit, sigma), no interpretation
    description: str


@dataclass(eq=False)
class EarlyDecay:
    """Mean signed residual current (data - model, in the direction of the step) after each switch."""

    #: mean over the first tau / 3 [A], and in standard errors
    first_A: float
    z_first: float
    #: mean from tau / 3 to 2 tau [A], and in standard errors
    later_A: float
    z_later: float
    first_end_s: float
    later_end_s: float


@dataclass(eq=False)
class DisplacementLag:
    """Delay of the displacement's half-rise after the delivered charge's, data minus model."""

    lag_s: float
    se_s: float
    z: float
    #: the same delay in the fitted model alone
    model_lag_s: float
    #: median sampling interval of the files
    sample_step_s: float
    #: per half period: (data delay, model delay) [s]
    rows: np.ndarray


@dataclass(eq=False)
class AmplitudeChange:
    """How a per-volt quantity changes from the lowest to the highest drive amplitude, data against model."""

    quantity: str
    unit: str
    unit_scale: float
    low_V: float
    high_V: float
    #: data's mean per volt at the lowest and highest amplitude
    low: float
    high: float
    #: high - low, in the data and in the fitted (linear) model
    change: float
    model_change: float
    err: float
    #: (change - model_change) / err
    z: float
    #: per file: (amplitude [V], data, model, err, source)
    rows: list = field(repr=False)
    #: the comparison in words (values, % changes, sigma), no interpretation; "" when low is 0
    description: str = ""


@dataclass(eq=False)
class ResidualEvidence:
    """The effect-neutral statistics of a fit's residual that residual features are read from.

    Built once by :func:`residual_evidence`, handed to every effect's
    :meth:`~pyactuator.model.effects.Effect.residual_features`.  Each record is None when
    the data do not give it (no current, a single amplitude, too few half periods).
    """

    #: standard errors a statistic must reach to be reported (thresholds.FEATURE_Z)
    feature_z: float
    #: number of measurement files (a feature names its file when there are several)
    files: int
    #: R and (R + R_contact) C of the fitted model [ohm], [s]
    through_resistance_ohm: float
    tau_s: float
    #: per file: the long-run noise sigma of each channel (the error of a mean of many samples)
    long_run_sigma: list[dict[str, float]]
    #: per file with a current: the switch-aligned current and its exponential fits
    folds: list[FoldedCurrent]
    #: the fold with the strongest second time constant, if any fold has one
    slow_tail: FoldedCurrent | None
    #: without a second time constant anywhere: the fold with the most significant plateau
    #: among those one exponential describes, if those plateaus per volt agree across files
    plateau: FoldedCurrent | None
    peak: PeakCurrent | None
    early_decay: EarlyDecay | None
    displacement_lag: DisplacementLag | None
    #: charge per volt of step in a half period, across amplitudes
    charge_amplitude: AmplitudeChange | None
    #: displacement swing per volt, across amplitudes
    displacement_amplitude: AmplitudeChange | None


@dataclass
class _Rows:
    """Per-half-period numbers collected file by file."""

    peak_d: list = field(default_factory=list)
    peak_m: list = field(default_factory=list)
    peak_sig: list = field(default_factory=list)
    early1: list = field(default_factory=list)
    early2: list = field(default_factory=list)
    n1: int = 0
    n2: int = 0
    sig_i: list = field(default_factory=list)
    folds: list = field(default_factory=list)
    lag: list = field(default_factory=list)
    charge: list = field(default_factory=list)
    disp: list = field(default_factory=list)
    dt: list = field(default_factory=list)
    sigma: list = field(default_factory=list)


def _step_sign_per_volt(sw) -> float:
    return math.copysign(1.0, sw.after_V - sw.before_V) / abs(sw.after_V - sw.before_V)


def _current_rows(rows: _Rows, m: Measurement, segs, y, ym, s_i: float, tau: float, dt: float, src: str) -> None:
    """Peak, early-decay sums and the folded current with its fits, of one file."""
    rows.sig_i.append(s_i)
    d = y - ym
    for s, a, b in segs:
        step = s.after_V - s.before_V
        sgn = math.copysign(1.0, step)
        if np.isfinite(y[a]):
            rows.peak_d.append(sgn * y[a] / abs(step))
            rows.peak_m.append(sgn * ym[a] / abs(step))
            rows.peak_sig.append(s_i / abs(step))
        tt = m.t_s[a:b + 1] - m.t_s[a]
        w1 = tt < tau / 3
        w2 = (tt >= tau / 3) & (tt < 2 * tau)
        seg = sgn * d[a:b + 1]
        rows.early1.append(float(np.nansum(seg[w1])))
        rows.early2.append(float(np.nansum(seg[w2])))
        rows.n1 += int(np.isfinite(seg[w1]).sum())
        rows.n2 += int(np.isfinite(seg[w2]).sum())
    alike = _same_size_half_periods(segs)
    if alike:
        fy, nh = _switch_aligned_mean(y, alike, _step_sign_per_volt)
        step_V = float(np.mean([abs(sw.after_V - sw.before_V) for sw, _, _ in alike]))
        level_V = float(np.mean([abs(sw.after_V) for sw, _, _ in alike]))
        tt = np.arange(fy.size) * dt
        fits = _tail_fits(tt, fy, s_i / step_V / math.sqrt(max(nh, 1)), tau)
        if fits is not None:
            rows.folds.append(_folded(fits, tt, fy, step_V, level_V, nh, src))


def _folded(fits: dict, tt, fy, step_V: float, level_V: float, nh: int, src: str) -> FoldedCurrent:
    t1, B2, t2 = fits["two"][2], fits["two"][3], fits["two"][4]
    z_second = math.sqrt(max(fits["chi_one"] - fits["chi_two"], 0.0))
    second = bool(z_second >= FEATURE_Z and t2 > 1.5 * t1 and B2 > 0 and t2 < 0.5 * fits["t_max"])
    P, sP = fits["one"][0], fits["one_err"][0]
    single = bool(fits["chi_one"] <= fits["n"] + FEATURE_Z * math.sqrt(2.0 * fits["n"]))
    return FoldedCurrent(src, tt, fy, step_V, level_V, nh, fits["one"], fits["one_err"], fits["chi_one"],
                         fits["two"], fits["two_err"], fits["chi_two"], fits["n"], fits["end"], fits["t_max"],
                         z_second, second, single, P / sP if sP > 0 else 0.0)


def _lag_rows(rows: _Rows, m: Measurement, segs, y, v, ym, vm) -> None:
    """Per half period: the displacement's half-rise after the delivered charge's, data and model."""
    from scipy.integrate import cumulative_trapezoid

    y = np.nan_to_num(y)
    for _, a, b in segs:
        tt = m.t_s[a - 1:b + 1]
        row = []
        for cur, disp in ((y, v), (ym, vm)):
            q = cumulative_trapezoid(cur[a - 1:b + 1], tt, initial=0.0)
            dd = disp[a - 1:b + 1] - disp[a - 1]
            row.append(_t50(tt, dd) - _t50(tt, q))
        rows.lag.append(row)


def _amplitude_row(m: Measurement, segs, cname: str, yy, yyM, sig: dict, dt: float, src: str) -> tuple:
    """(amplitude, data, model, err, source) of one file: charge per volt or displacement swing per volt."""
    from scipy.integrate import trapezoid

    amp = float(np.median([abs(s.after_V) for s, _, _ in segs]))
    vals, valsM, errs = [], [], []
    for s, a, b in segs:
        step = s.after_V - s.before_V
        if cname == "current_A":
            seg, segM = np.nan_to_num(yy[a - 1:b + 1]), yyM[a - 1:b + 1]
            tt = m.t_s[a - 1:b + 1]
            vals.append(trapezoid(seg, tt) / step)
            valsM.append(trapezoid(segM, tt) / step)
            errs.append(sig["current_A"] * dt * math.sqrt(seg.size) / abs(step))
        else:
            k = max(3, (b - a + 1) // 10)
            vals.append((np.nanmean(yy[b - k + 1:b + 1]) - yy[a - 1]) / step)
            valsM.append((np.mean(yyM[b - k + 1:b + 1]) - yyM[a - 1]) / step)
            errs.append(sig[cname] * math.sqrt(1 + 1 / k) / abs(step))
    return (amp, float(np.mean(vals)), float(np.mean(valsM)), float(np.sqrt(np.sum(np.square(errs)))) / len(errs),
            src)


def _collect(meas: list[Measurement], fit, tau: float) -> _Rows:
    """The per-half-period numbers of every file."""
    rows = _Rows()
    for j, m in enumerate(meas):
        sig = _long_run_sigma(fit, j)          # means over many samples: the long-run noise sigma
        rows.sigma.append(sig)
        segs, _ = _half_periods(m)
        if not segs:
            continue
        dt = float(np.median(np.diff(m.t_s)))
        rows.dt.append(dt)
        ch = m.channels()
        mo = fit.model_outputs[j]
        src = m.source or f"file {j}"
        if "current_A" in ch:
            _current_rows(rows, m, segs, ch["current_A"], mo["current_A"], sig["current_A"], tau, dt, src)
        disp_name = "tip_displacement_m" if "tip_displacement_m" in ch else next(
            (c for c in ch if c.startswith("displacement_m@")), None)
        if "current_A" in ch and disp_name is not None:
            _lag_rows(rows, m, segs, ch["current_A"], ch[disp_name], mo["current_A"], mo[disp_name])
        for cname, out in (("current_A", rows.charge), (disp_name, rows.disp)):
            if cname is not None and cname in ch:
                out.append(_amplitude_row(m, segs, cname, ch[cname], mo[cname], sig, dt, src))
    return rows


def _tail_and_plateau(folds: list[FoldedCurrent]) -> tuple[FoldedCurrent | None, FoldedCurrent | None]:
    """The strongest second time constant; else the most significant plateau, if plateaus agree across files."""
    tail = None
    plateau = None
    plateaus = []
    for f in folds:
        if f.second_time_constant:
            if tail is None or f.z_second > tail.z_second:
                tail = f
            continue
        if f.single_exponential:
            plateaus.append((f.one[0], f.one_err[0]))
            if abs(f.z_plateau) >= FEATURE_Z and (plateau is None or abs(f.z_plateau) > abs(plateau.z_plateau)):
                plateau = f
    if tail is not None:
        return tail, None
    if plateau is not None and len(plateaus) >= 2:
        # a leakage current is proportional to the drive: the plateau per volt must agree across files
        P_ = np.array([p for p, _ in plateaus])
        w_ = 1.0 / np.square([e for _, e in plateaus])
        mean = float(np.sum(w_ * P_) / np.sum(w_))
        chi = float(np.sum(w_ * (P_ - mean) ** 2))
        dof = len(plateaus) - 1
        if chi > dof + FEATURE_Z * math.sqrt(2.0 * dof):
            plateau = None
    return None, plateau


def _peak(rows: _Rows, R: float) -> PeakCurrent | None:
    if not rows.peak_d:
        return None
    pd_, pm_ = float(np.mean(rows.peak_d)), float(np.mean(rows.peak_m))
    err = float(np.sqrt(np.sum(np.square(rows.peak_sig)))) / len(rows.peak_sig)
    z = (pd_ - pm_) / err if err > 0 else 0.0
    rel = pd_ / pm_ - 1.0 if pm_ else math.nan
    text = (f"peak current (first sample after each switch) is {abs(rel) * 100:.2g} % "
            f"{'lower' if rel < 0 else 'higher'} than the fitted model's: {pd_ * 1e3:.4g} against "
            f"{pm_ * 1e3:.4g} mA per volt of step (1/R_fit = {1e3 / R:.4g} mA/V; {abs(z):.0f} sigma)")
    return PeakCurrent(pd_, pm_, err, float(z), rel, text)


def _early(rows: _Rows, tau: float) -> EarlyDecay | None:
    if not (rows.n1 and rows.n2 and rows.sig_i):
        return None
    s_i = float(np.mean(rows.sig_i))
    m1, m2 = float(np.sum(rows.early1) / rows.n1), float(np.sum(rows.early2) / rows.n2)
    z1, z2 = m1 / (s_i / math.sqrt(rows.n1)), m2 / (s_i / math.sqrt(rows.n2))
    return EarlyDecay(m1, z1, m2, z2, tau / 3, 2 * tau)


def _lag(rows: _Rows) -> DisplacementLag | None:
    if len(rows.lag) < 2:
        return None
    L = np.asarray(rows.lag)
    dl = L[:, 0] - L[:, 1]
    ok = np.isfinite(dl)
    if ok.sum() < 2:
        return None
    mean = float(np.mean(dl[ok]))
    se = float(np.std(dl[ok], ddof=1) / math.sqrt(ok.sum()))
    dtm = float(np.median(rows.dt))
    se = max(se, dtm / math.sqrt(12 * ok.sum()))
    return DisplacementLag(mean, se, mean / se, float(np.nanmean(L[:, 1])), dtm, L)


#: Amplitude dependence needs drive amplitudes at least this factor apart (files at the same
#: amplitude differ by sample-to-sample scatter, not by the voltage).
AMPLITUDE_MIN_RATIO = 1.1


def _amplitude(rows: list, quantity: str, unit_scale: float, unit: str) -> AmplitudeChange | None:
    """Per-volt quantity at the lowest against the highest drive amplitude; None without two
    amplitudes :data:`AMPLITUDE_MIN_RATIO` apart."""
    amps = sorted({round(r[0], 6) for r in rows})
    if len(amps) < 2 or not amps[-1] >= AMPLITUDE_MIN_RATIO * amps[0]:
        return None
    # files within 2 % of the extreme amplitudes count as at it (amplitudes read from noisy voltages)
    lo = [r for r in rows if r[0] <= 1.02 * amps[0]]
    hi = [r for r in rows if r[0] >= amps[-1] / 1.02]
    low, high = np.mean([r[1] for r in lo]), np.mean([r[1] for r in hi])
    vd = high - low
    vm = np.mean([r[2] for r in hi]) - np.mean([r[2] for r in lo])
    err = math.hypot(np.mean([r[3] for r in hi]), np.mean([r[3] for r in lo]))
    z = (vd - vm) / err if err > 0 else 0.0
    text = ""
    if low:
        text = (f"shape depends on amplitude: the {quantity} is {low * unit_scale:.4g} {unit} at "
                f"{amps[0]:g} V and {high * unit_scale:.4g} {unit} at {amps[-1]:g} V "
                f"({100 * vd / low:+.2f} %; the fitted linear model: {100 * vm / low:+.2f} %; {abs(z):.0f} sigma)")
    return AmplitudeChange(quantity, unit, unit_scale, amps[0], amps[-1], low, high, vd, vm, err, z, rows, text)


def residual_evidence(measurements, fit) -> ResidualEvidence:
    """The effect-neutral statistics of the residual of ``fit`` (:class:`ResidualEvidence`)."""
    meas = _as_list(measurements)
    tau = _tau_fit(fit.model)
    R = fit.model.effective_params.electrochemical.through_resistance_ohm
    rows = _collect(meas, fit, tau)
    tail, plateau = _tail_and_plateau(rows.folds)
    return ResidualEvidence(
        feature_z=FEATURE_Z, files=len(meas), through_resistance_ohm=R, tau_s=tau, long_run_sigma=rows.sigma,
        folds=rows.folds, slow_tail=tail, plateau=plateau, peak=_peak(rows, R), early_decay=_early(rows, tau),
        displacement_lag=_lag(rows),
        charge_amplitude=_amplitude(rows.charge, "charge per volt of step in a half period", 1e3, "mC/V"),
        displacement_amplitude=_amplitude(rows.disp, "displacement swing per volt", 1e6, "um/V"))


# ===================================================================== features
#: Order of the report: along the half period (tail or end current), the peak, the early decay,
#: the displacement, the amplitude; features of other names follow in the registry's order.
FEATURE_ORDER = ("slow_tail", "end_current", "peak_current", "early_decay", "displacement_lag",
                 "amplitude_dependence", "amplitude_dependence_displacement")
_FEATURE_KEYS = ("name", "text", "value", "unit", "z")


def residual_features(measurements, fit, outside_fit=None, outside: bool = True) -> list[Feature]:
    """Features of the residual of ``fit`` (normally the baseline) in words (module docstring, point 8).

    Each is reported only when its statistic exceeds ``FEATURE_Z`` standard errors.  The
    evidence is computed once (:func:`residual_evidence`); every registered effect says which
    features point at it (``Effect.residual_features``), and the features that point at no
    built-in effect are added here.  Those of the drift and the periodic disturbance are
    computed on ``outside_fit`` when given (the chosen model: what its effects do not explain),
    else on ``fit``; ``outside=False`` skips them (diagnose does when the chosen model's
    residual is consistent with the noise).
    """
    meas = _as_list(measurements)
    evidence = residual_evidence(meas, fit)
    feats = _effect_features(evidence) + _unexplained_features(evidence)
    feats.sort(key=lambda f: FEATURE_ORDER.index(f.name) if f.name in FEATURE_ORDER else len(FEATURE_ORDER))
    other = fit if outside_fit is None else outside_fit
    prefix = ""
    if other is not fit:
        extra = [e for e in other.model.effect_names if e not in fit.model.effect_names]
        prefix = f"after adding {', '.join(extra)}: " if extra else "in the chosen model: "
    if outside:
        feats += _drift_features(meas, other, prefix)
        feats += _periodic_features(meas, other, prefix)
    return feats


def _effect_features(evidence: ResidualEvidence) -> list[Feature]:
    """Every registered effect's features, in the registry's order; same names merged."""
    from pyactuator.model.effects import registry

    found: dict[str, tuple[dict, list[str]]] = {}
    for name, cls in registry().items():
        out = cls().residual_features(evidence)
        if not isinstance(out, list):
            raise TypeError(f"effect {name!r}: residual_features must return a list of dicts, got {type(out).__name__}")
        for d in out:
            missing = [k for k in _FEATURE_KEYS if k not in d] if isinstance(d, dict) else list(_FEATURE_KEYS)
            if missing:
                raise TypeError(f"effect {name!r}: residual feature {d!r} lacks {', '.join(missing)}")
            effects = list(d.get("effects", [name]))
            if d["name"] in found:
                known = found[d["name"]][1]
                known += [e for e in effects if e not in known]
            else:
                found[d["name"]] = (d, effects)
    return [Feature(d["name"], d["text"], effects, d["value"], d["unit"], d["z"], _signatures(effects))
            for d, effects in found.values()]


def _unexplained_features(ev: ResidualEvidence) -> list[Feature]:
    """The current features that point at no built-in effect (the other sign of an effect's feature)."""
    z_min = ev.feature_z
    out = []
    f = ev.plateau
    if f is not None and not f.one[0] > 0:
        where = f" ({f.source})" if ev.files > 1 else ""
        plateau = f.one[0] * f.step_V
        out.append(Feature(
            "end_current",
            f"the current overshoots zero at the end of half periods{where}: it decays to "
            f"{plateau * 1e6:.3g} uA, against the drive level ({-f.z_plateau:.0f} sigma)",
            [], float(plateau), "A", float(f.z_plateau), {}))
    p = ev.peak
    if p is not None and abs(p.z) >= z_min and abs(p.relative) > 0.005 and not p.relative < 0:
        out.append(Feature("peak_current", p.description, [], p.relative, "", p.z, {}))
    e = ev.early_decay
    if e is not None and e.z_first >= z_min and e.z_later <= -z_min:
        out.append(Feature(
            "early_decay",
            f"the early decay is not one exponential: the measured current stays above the model's right "
            f"after the switch ({e.first_A * 1e6:+.3g} uA over the first {e.first_end_s:.2g} s) and falls below "
            f"it later ({e.later_A * 1e6:.3g} uA from {e.first_end_s:.2g} to {e.later_end_s:.2g} s)",
            [], e.first_A, "A", float(min(e.z_first, -e.z_later)), {}))
    return out


def _t50(t: np.ndarray, y: np.ndarray) -> float:
    """Time at which y first crosses half of its final value (mean of the last 10 %), linear between samples."""
    k = max(3, y.size // 10)
    final = float(np.nanmean(y[-k:]))
    if not (np.isfinite(final) and final != 0):
        return math.nan
    f = y / final
    idx = np.flatnonzero(np.isfinite(f) & (f >= 0.5))
    if idx.size == 0 or idx[0] == 0:
        return math.nan
    i = idx[0]
    f0, f1 = f[i - 1], f[i]
    if not np.isfinite(f0) or f1 == f0:
        return float(t[i])
    return float(t[i - 1] + (0.5 - f0) / (f1 - f0) * (t[i] - t[i - 1]))


def _drift_features(meas: list[Measurement], fit, prefix: str = "") -> list[Feature]:
    """Trend of the per-half-period mean residual over alike half periods (same level, same step).

    A wrong model of the actuator gives every alike half period the same residual (periodic
    steady state), so only a drift changes it from one to the next; it needs at least two
    alike half periods of a sign (two full drive periods after the first half period).
    """
    out = []
    for c_kind in ("current_A", "displacement"):
        slopes, errs, spans, sigs = [], [], [], []
        for j, m in enumerate(meas):
            segs, _ = _half_periods(m)
            ch = m.channels()
            names = [c for c in ch if (c == "current_A") == (c_kind == "current_A")]
            for c in names:
                d = -fit.residuals[j][c]          # data - model
                s = _long_run_sigma(fit, j)[c]
                span_V = float(np.max(m.voltage_V) - np.min(m.voltage_V)) or 1.0
                groups: dict[tuple, list] = {}
                for (sw, a, b) in segs:
                    # half periods alike: same level and same step (the first one, from rest, differs)
                    key = (round(sw.after_V / (0.02 * span_V)), round((sw.after_V - sw.before_V) / (0.02 * span_V)))
                    groups.setdefault(key, []).append((0.5 * (m.t_s[a] + m.t_s[b]), float(np.nanmean(d[a:b + 1])),
                                                       s / math.sqrt(b - a + 1)))
                for key, pts in groups.items():
                    if key[0] == 0 or len(pts) < 2:
                        continue
                    tt = np.array([p[0] for p in pts])
                    yy = np.array([p[1] for p in pts])
                    ee = np.array([p[2] for p in pts])
                    w = 1 / ee**2
                    tm = np.sum(w * tt) / np.sum(w)
                    sxx = np.sum(w * (tt - tm) ** 2)
                    if sxx <= 0:
                        continue
                    slope = float(np.sum(w * (tt - tm) * (yy - np.sum(w * yy) / np.sum(w))) / sxx)
                    slopes.append(slope)
                    errs.append(1 / math.sqrt(sxx))
                    spans.append(float(tt[-1] - tt[0]))
                    sigs.append(s)
        if not slopes:
            continue
        w = 1 / np.square(errs)
        slope = float(np.sum(w * np.array(slopes)) / np.sum(w))
        err = float(1 / math.sqrt(np.sum(w)))
        z = slope / err
        # a consistent trend in every group (periodic model errors cancel within one group)
        same_sign = all(np.sign(s) == np.sign(slope) for s in slopes)
        if abs(z) >= FEATURE_Z and same_sign:
            span = max(spans)
            if c_kind == "current_A":
                scale, unit, what = 1e6, "uA", "current"
            else:
                scale, unit, what = 1e6, "um", "displacement"
            out.append(Feature(
                f"{what}_drift",
                f"{prefix}the {what} drifts relative to the model: {slope * span * scale:+.3g} {unit} over "
                f"{span:.3g} s, "
                f"the same trend in positive and negative half periods ({abs(z):.0f} sigma): a slow baseline drift "
                "that the drive does not explain (thermal creep, sensor drift; no built-in effect describes it)",
                [], slope, f"{unit[0] if unit != 'um' else 'm'}/s", float(z), {}))
    return out


def _drive_synchronous(t: np.ndarray, r: np.ndarray, t0: float, period: float) -> np.ndarray:
    """r minus its average over the drive periods, from the second period after t0 on.

    The rest before t0 and the first period (the start-up from rest) are set to NaN: they
    are not periodic, so no drive-locked average describes them.
    """
    out = np.array(r, dtype=float)
    if not (math.isfinite(period) and period > 0):
        return out
    dt = float(np.median(np.diff(t)))
    t0 = t0 + period
    if t[-1] - t0 < 1.5 * period:
        return out
    out[t < t0] = np.nan
    after = t >= t0
    k = np.floor((t[after] - t0) / period + 1e-9).astype(int)
    i = np.round(((t[after] - t0) - k * period) / dt).astype(int)
    n_i = int(round(period / dt)) + 1
    i = np.clip(i, 0, n_i - 1)
    vals = np.where(np.isfinite(out[after]), out[after], 0.0)
    cnt = np.bincount(i, weights=np.isfinite(out[after]).astype(float), minlength=n_i)
    acc = np.bincount(i, weights=vals, minlength=n_i)
    sync = np.where(cnt >= 2, acc / np.where(cnt > 0, cnt, 1.0), 0.0)
    out[after] = out[after] - sync[i]
    return out


def _long_run_sigma(fit, j: int) -> dict[str, float]:
    """Per channel of file j: the noise sigma that sets the uncertainty of a mean over many samples."""
    if j < len(fit.noise) and fit.noise[j]:
        return {c: n.long_run_sigma for c, n in fit.noise[j].items()}
    return dict(fit.noise_sigma[j])


def _whitened_full(fit, j: int, c: str, r: np.ndarray) -> np.ndarray:
    """File j's whitened residual of channel c on all samples (NaN where the data have none)."""
    ok = np.isfinite(r)
    out = np.full(r.size, np.nan)
    out[ok] = fit.whitened_residuals[j][c]
    return out


def _unwhitening_gain(noise, f_Hz: float, dt_s: float) -> float:
    """Amplitude of a sine in the data per unit amplitude in the whitened residual: sigma_w / |H(f)|,
    H(f) = 1 - sum_k phi_k exp(-2 pi i f k dt) the whitening filter."""
    k = np.arange(1, noise.order + 1)
    h = abs(1.0 - np.sum(np.asarray(noise.phi) * np.exp(-2j * math.pi * f_Hz * k * dt_s)))
    return float(noise.sigma_w / h) if h > 0 else math.inf


def _periodic_features(meas: list[Measurement], fit, prefix: str = "") -> list[Feature]:
    """A spectral line in the residual that is not locked to the drive.

    The drive-synchronous part of the residual (its average over the drive periods: what a
    wrong model of the actuator leaves) is removed first; the periodogram of the rest (each
    file on its own, on the stretch the removal keeps), normalised by the noise, is searched
    above 3 / T, away from the drive's harmonics (which the removal empties), for a bin that
    stands out from the noise floor (white noise: P / mean ~ Exp(1), so the largest of M bins exceeds
    ln M + 12 with probability ~6e-6) and from its neighbours (a line, not a hump).
    """
    from pyactuator.inference.identify import find_switches

    out = []
    for j, m in enumerate(meas):
        _, half = _half_periods(m)
        sw = find_switches(m.t_s, m.voltage_V, 0.05)
        f_drive = 1.0 / (2 * half) if math.isfinite(half) and half > 0 else math.nan
        dt = float(np.median(np.diff(m.t_s)))
        for c, r in fit.residuals[j].items():
            z = _whitened_full(fit, j, c, r)      # coloured noise would make its own "lines"
            if sw and math.isfinite(half):
                z = _drive_synchronous(m.t_s, z, sw[0].time_s, 2 * half)
            okz = np.isfinite(z)
            if okz.sum() < 64:
                continue
            # the stretch used (after the start-up the drive-synchronous removal drops): no zero padding
            first, last = np.flatnonzero(okz)[[0, -1]]
            z, okz, tt_all = z[first:last + 1], okz[first:last + 1], m.t_s[first:last + 1]
            n = z.size
            z = np.where(okz, z - np.mean(z[okz]), 0.0)
            P = np.abs(np.fft.rfft(z)) ** 2 / okz.sum()
            f = np.fft.rfftfreq(n, dt)
            mask = f > 3.0 / (okz.sum() * dt)
            if math.isfinite(f_drive) and sw:
                # removing the drive-synchronous average empties the bins at the drive's harmonics:
                # they would bias the noise floor (a median) low, and a line there is locked to the drive
                mask &= np.abs(f - np.round(f / f_drive) * f_drive) >= 0.5 / (n * dt)
            if mask.sum() < 16:
                continue
            floor = float(np.median(P[mask])) / math.log(2)       # exponential: median = mean ln 2
            k = int(np.flatnonzero(mask)[np.argmax(P[mask])])
            ratio = P[k] / floor if floor > 0 else 0.0
            thresh = math.log(mask.sum()) + 12.0
            nb = P[max(k - 8, 0):max(k - 2, 0)].tolist() + P[k + 3:k + 9].tolist()
            local = float(np.median(nb)) if nb else floor
            if ratio >= thresh and P[k] >= 8 * local:
                # amplitude of a sine whose power is split over (at most) the two nearest bins
                left = P[k - 1] if k > 0 else 0.0
                right = P[k + 1] if k + 1 < P.size else 0.0
                side = 1 if right >= left else -1
                # frequency between the two largest bins (rectangular window: amplitude ratio)
                a0, a1 = math.sqrt(P[k]), math.sqrt(max(left, right))
                f_line = float(f[k] + side * (f[1] - f[0]) * a1 / (a0 + a1)) if a0 + a1 > 0 else float(f[k])
                # amplitude: least-squares sine at that frequency on the samples used
                tt = tt_all[okz]
                X = np.column_stack([np.sin(2 * math.pi * f_line * tt), np.cos(2 * math.pi * f_line * tt)])
                coef = np.linalg.lstsq(X, z[okz], rcond=None)[0]
                amp = float(math.hypot(*coef)) * _unwhitening_gain(fit.noise[j][c], f_line, dt)
                scale, unit = (1e6, "uA") if c == "current_A" else (1e6, "um")
                src = f" ({m.source})" if len(meas) > 1 and m.source else ""
                harmonic = ""
                if math.isfinite(f_drive):
                    harmonic = f", not locked to the drive ({f_drive:.3g} Hz)"
                out.append(Feature(
                    "periodic_disturbance",
                    f"{prefix}periodic component at {f_line:.3g} Hz in the {channel_label(c)} residual{src} (amplitude "
                    f"~{amp * scale:.3g} {unit}, {ratio:.0f} x the noise floor){harmonic}: a disturbance no "
                    "built-in effect describes (pick-up, vibration)",
                    [], f_line, "Hz", float(ratio), {}))
    return out


