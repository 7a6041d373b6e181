"""R and C from the clamp current under a square voltage (paper section 3.2, eq. 3.1).

:func:`identify_rc` fits ``i(t) = a exp(-(t - t_s)/tau) + b`` to every half period
(:class:`RCSegment`), takes R from the current jump at each switch and C = tau / R, and
combines the half periods into an :class:`RCResult` (values in ohm, F, s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify.results import (
    format_uncertain,
    jsonable,
    weighted_mean,
)
from pyactuator.inference.identify.signals import (
    HalfPeriod,
    Switch,
    half_periods,
    noise_sigma,
    record_ends_early,
    typical_half_period_s,
)
from pyactuator.io.measurement import Measurement

__all__ = ["identify_rc", "RCResult", "RCSegment"]


@dataclass
class RCSegment:
    """One half period of :func:`identify_rc`: the exponential fit after one switch (SI units)."""

    t_switch_s: float
    t_end_s: float
    level_V: float
    voltage_step_V: float
    samples: int
    amplitude_A: float
    time_constant_s: float
    time_constant_uncertainty_s: float
    offset_A: float
    offset_uncertainty_A: float
    current_before_A: float
    current_jump_A: float
    current_jump_uncertainty_A: float
    resistance_ohm: float = math.nan
    resistance_uncertainty_ohm: float = math.nan
    capacitance_F: float = math.nan
    capacitance_uncertainty_F: float = math.nan
    end_current_A: float = math.nan
    r_squared: float = math.nan
    residual_to_noise: float = math.nan
    residual_autocorrelation: float = math.nan
    timing_uncertainty_s: float = 0.0
    _covariance: np.ndarray | None = field(default=None, repr=False)   # of (a, tau, b)

    def current_A(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted current a exp(-(t - t_switch)/tau) + offset [A] (eq. 3.1) at times ``t_s`` [s]."""
        return self.amplitude_A * np.exp(-(np.asarray(t_s) - self.t_switch_s) / self.time_constant_s) + self.offset_A

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        return jsonable({k: v for k, v in self.__dict__.items() if not k.startswith("_")})


@dataclass
class RCResult:
    """R, C and leakage from the current under a square voltage (paper eq. 3.1).

    ``resistance_ohm`` is the whole-sample shunt-branch resistance (2 R_e,t + R_EHM, the
    ``through_resistance_ohm`` key), ``capacitance_F`` the whole-sample C_eq.
    ``measurement`` is the record the fits were made on (for plots).
    """

    resistance_ohm: float
    resistance_uncertainty_ohm: float
    capacitance_F: float
    capacitance_uncertainty_F: float
    time_constant_s: float
    time_constant_uncertainty_s: float
    leakage_detected: bool
    leakage_resistance_ohm: float
    leakage_resistance_uncertainty_ohm: float
    leakage_resistance_lower_bound_ohm: float
    looks_like_rc: bool
    returns_to_zero: bool
    segments: list[RCSegment]
    notes: list[str]
    source: str = ""
    measurement: Measurement | None = field(default=None, repr=False)

    def parameters(self) -> dict[str, float]:
        """The identified values under their parameter-file keys (ohm, F)."""
        out = {"through_resistance_ohm": self.resistance_ohm, "capacitance_F": self.capacitance_F}
        if self.leakage_detected:
            out["leakage_resistance_ohm"] = self.leakage_resistance_ohm
        return out

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("segments", "measurement")}
        d["method"] = "rc"
        d["parameters"] = self.parameters()
        d["segments"] = [s.to_dict() for s in self.segments]
        return jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        lines = [f"RC identification (eq. 3.1){' of ' + self.source if self.source else ''}: "
                 f"{len(self.segments)} half periods",
                 f"  R   = {format_uncertain(self.resistance_ohm, self.resistance_uncertainty_ohm, 'ohm')}",
                 f"  C   = {format_uncertain(self.capacitance_F, self.capacitance_uncertainty_F, 'mF', 1e3)}",
                 f"  tau = {format_uncertain(self.time_constant_s, self.time_constant_uncertainty_s, 's')}"]
        if self.leakage_detected:
            leak = format_uncertain(self.leakage_resistance_ohm, self.leakage_resistance_uncertainty_ohm, 'ohm')
            lines.append(f"  leakage R_cc = {leak}")
        else:
            lines.append(f"  no leakage detected (R_cc > {self.leakage_resistance_lower_bound_ohm:.3g} ohm)")
        lines.append(f"  looks like RC charging: {'yes' if self.looks_like_rc else 'NO'}; "
                     f"current returns to zero: {'yes' if self.returns_to_zero else 'NO'}")
        lines.append("  half period   t_switch[s]  dV[V]   R[ohm]     C[mF]     tau[s]   R^2      resid/noise")
        for k, s in enumerate(self.segments):
            lines.append(f"  {k:11d}   {s.t_switch_s:10.4g}  {s.voltage_step_V:+6.3g}  {s.resistance_ohm:9.5g}  "
                         f"{s.capacitance_F * 1e3:8.5g}  {s.time_constant_s:7.4g}  {s.r_squared:.5f}  "
                         f"{s.residual_to_noise:6.3g}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


class _FitWindow(NamedTuple):
    """A half period to fit: its position among the half periods and its finite current samples."""

    index: int
    switch: Switch
    samples: np.ndarray


class _ExponentialFit(NamedTuple):
    """Least-squares fit of one half period: (a [A], tau [s], b [A]), their covariance, residuals [A]."""

    parameters: np.ndarray
    covariance: np.ndarray
    residuals: np.ndarray


def identify_rc(measurement: Measurement, *, leakage: str | bool = "auto", jump_fraction: float = 0.05,
                min_samples: int = 8) -> RCResult:
    """R and C from the clamp current under a square voltage (paper section 3.2, eq. 3.1).

    For every half period (a plateau of the voltage after a switch found by
    :func:`~pyactuator.inference.identify.signals.find_switches`) the current is fitted by
    non-linear least squares with ``i(t) = a exp(-(t - t_s)/tau) + b`` (``b`` = leakage
    current V / R_cc, or 0), started from the time the current takes to fall to 1/e.
    Then, with dV the voltage jump at the switch and i(t_s-) the current just before it
    (the previous half period's fit, or the mean of the last samples, or 0 at rest),

    * ``1/R = (i(t_s+) - i(t_s-)) / dV - 1/R_cc``: the current jumps by dV / R because the
      capacitor voltage is continuous (this is "R from the peak", corrected for the charge
      left from the previous half period);
    * ``C = tau / R`` (tau = R C, eq. 3.1).

    The switch instant t_s is where the sampled voltage crosses the middle of the jump.
    When the jump happens within one sample interval dt its true instant is unknown
    within dt, which shifts i(t_s+) by a relative dt/tau: a systematic standard
    uncertainty (dt / sqrt 12) / tau is added in quadrature to R and C.

    ``leakage``: "auto" fits the offset b and keeps it when it is significant (> 3 sigma)
    with the sign of the voltage in most half periods; True always fits it; False never.
    With leakage, R_cc = V_level / b (mean over half periods); without, a lower bound
    V / (|b| + 3 sigma_b) is reported.

    Checks: R^2 of each exponential fit, the ratio of the residual RMS to the noise
    (:func:`~pyactuator.inference.identify.signals.noise_sigma`) and the lag-1
    autocorrelation of the residuals tell whether the current looks like single-RC
    charging (a sheet resistance or diffusion gives several time constants and structured
    residuals); ``returns_to_zero`` says whether the current at the end of each half
    period is below 5 % of its jump (after removing the leakage current), i.e. whether
    the half period is long enough compared with RC.

    The circuit assumed is the paper's fig. 7b (sheet resistance removed by clamping the
    whole sample), with R_cc, when present, directly across the R + C branch.
    """
    m = measurement
    where = m.source or "measurement"
    _check_inputs(m, leakage, where)
    t, i = m.t_s, m.current_A
    switches, halves = half_periods(t, m.voltage_V, jump_fraction)
    if not switches:
        raise MeasurementError(f"{where}: no voltage switch found (identify rc needs a square or step voltage; "
                               f"switches are changes larger than {jump_fraction:g} of the voltage span)")
    notes: list[str] = []
    windows = _fit_windows(t, i, halves, min_samples, notes, where)
    fits_with_offset = _fit_exponentials(t, i, windows, True, notes) if leakage in ("auto", True) else {}
    use_offset = leakage is True
    if leakage == "auto" and fits_with_offset:
        use_offset = _offset_is_leakage(windows, fits_with_offset, notes)
    fits = fits_with_offset if use_offset else _fit_exponentials(t, i, windows, False, notes)
    if not fits:
        raise MeasurementError(f"{where}: no half period could be fitted by an exponential")

    leak_ohm, leak_u_ohm, leak_lower_ohm = math.inf, math.nan, math.nan
    if use_offset:
        conductance, conductance_u = _leakage_conductance(windows, fits)
        if conductance > 0:
            leak_ohm, leak_u_ohm = 1.0 / conductance, conductance_u / conductance**2
        else:
            notes.append("leakage offset has the wrong sign on average: leakage ignored")
            use_offset = False
            fits = _fit_exponentials(t, i, windows, False, notes)
    if not use_offset and fits_with_offset:
        leak_lower_ohm = _leakage_lower_bound(windows, fits_with_offset)
    leak_conductance = 0.0 if not math.isfinite(leak_ohm) else 1.0 / leak_ohm

    segments = _segments(t, i, halves, windows, fits, leak_conductance, min_samples, notes)
    good = [s for s in segments if math.isfinite(s.resistance_ohm)]
    if not good:
        raise MeasurementError(f"{where}: no half period gave a positive resistance (check the sign of the "
                               "current: positive voltage must drive positive current into the actuator)")
    R, uR, C, uC, tau, utau = _combined_values(good, notes)
    looks, returns = _shape_checks(good, notes)
    return RCResult(R, uR, C, uC, tau, utau, use_offset, leak_ohm, leak_u_ohm, leak_lower_ohm, looks, returns,
                    segments, notes, m.source, m)


def _check_inputs(m: Measurement, leakage, where: str) -> None:
    """Refuse a record without current or voltage, and an unknown ``leakage`` choice."""
    if m.current_A is None:
        raise MeasurementError(f"{where}: identify rc needs a current column (current_A)")
    if m.voltage_V is None:
        raise MeasurementError(f"{where}: identify rc needs the voltage_V column")
    if leakage not in ("auto", True, False):
        raise ParameterError(f"leakage = {leakage!r}: allowed: 'auto', True, False")


def _fit_windows(t: np.ndarray, i: np.ndarray, halves: list[HalfPeriod], min_samples: int, notes: list[str],
                 where: str) -> list[_FitWindow]:
    """The half periods with enough current samples, without a last one cut short by the record's end."""
    windows = []
    for j, half in enumerate(halves):
        s = half.switch
        samples = np.arange(half.first, half.last + 1)
        samples = samples[np.isfinite(i[samples])]
        if samples.size < min_samples:
            notes.append(f"half period after the switch at {s.time_s:.4g} s skipped: {samples.size} current samples "
                         f"(< {min_samples})")
            continue
        if record_ends_early(t, halves, j):
            notes.append(f"last half period (from {s.time_s:.4g} s) skipped: the record ends after "
                         f"{half.duration_s(t):.3g} s of {typical_half_period_s(t, halves):.3g} s")
            continue
        windows.append(_FitWindow(j, s, samples))
    if not windows:
        raise MeasurementError(f"{where}: no half period with at least {min_samples} current samples after a switch")
    return windows


def _fit_exponentials(t: np.ndarray, i: np.ndarray, windows: list[_FitWindow], with_offset: bool,
                      notes: list[str]) -> dict[int, _ExponentialFit]:
    """Eq. 3.1 fitted to every window (with or without the leakage offset b), by window index."""
    fits = {}
    for w in windows:
        tp = t[w.samples] - w.switch.time_s
        y = i[w.samples]
        fit, error = _fit_exponential(tp, y, with_offset, _initial_time_constant(tp, y))
        if fit is None:
            notes.append(f"half period after {w.switch.time_s:.4g} s: exponential fit failed ({error})")
            continue
        fits[w.index] = fit
    return fits


def _fit_exponential(tp: np.ndarray, y: np.ndarray, with_offset: bool,
                     tau_guess: float) -> tuple[_ExponentialFit | None, str]:
    """Least-squares fit of y = a exp(-tp/tau) (+ b); (fit, "") or (None, the fitter's message)."""
    from scipy.optimize import curve_fit

    def decay(x, a, tau):
        return a * np.exp(-x / tau)

    def decay_with_offset(x, a, tau, b):
        return a * np.exp(-x / tau) + b

    a0 = float(y[0] * math.exp(tp[0] / tau_guess))
    if with_offset:
        model = decay_with_offset
        p0 = [a0, tau_guess, float(np.median(y[-max(3, y.size // 20):]))]
        lo, hi = [-np.inf, 1e-12, -np.inf], [np.inf, np.inf, np.inf]
    else:
        model = decay
        p0 = [a0, tau_guess]
        lo, hi = [-np.inf, 1e-12], [np.inf, np.inf]
    try:
        p, cov = curve_fit(model, tp, y, p0=p0, bounds=(lo, hi), maxfev=5000)
    except (RuntimeError, ValueError) as exc:
        return None, str(exc)
    residuals = y - model(tp, *p)
    if not with_offset:
        p = np.r_[p, 0.0]
        cov = np.pad(cov, ((0, 1), (0, 1)))
    return _ExponentialFit(p, cov, residuals), ""


def _initial_time_constant(tp: np.ndarray, y: np.ndarray) -> float:
    """Time for the current to fall to 1/e of its first value [s] (rough start of the fit)."""
    y0 = y[0] - np.median(y[-max(3, y.size // 20):])
    target = abs(y0) / math.e
    rel = np.abs(y - np.median(y[-max(3, y.size // 20):]))
    below = np.flatnonzero(rel < target)
    if below.size and tp[below[0]] > tp[0]:
        return float(tp[below[0]] - tp[0]) or float(tp[-1] - tp[0]) / 3
    return float(tp[-1] - tp[0]) / 3 if tp[-1] > tp[0] else 1.0


def _offset_sigma(fit: _ExponentialFit) -> float:
    """Standard uncertainty of the fitted offset b [A]."""
    return math.sqrt(max(fit.covariance[2, 2], 0.0))


def _offset_is_leakage(windows: list[_FitWindow], fits: dict[int, _ExponentialFit], notes: list[str]) -> bool:
    """"auto" leakage: keep the offset when it is significant with the voltage's sign in most half
    periods and the conductance b / V agrees between them (Birge ratio <= 2)."""
    votes, conductances, sigmas = [], [], []
    for w in windows:
        level = w.switch.after_V
        if w.index in fits and abs(level) > 0:
            fit = fits[w.index]
            offset = fit.parameters[2]
            sigma = _offset_sigma(fit) or math.inf
            votes.append(offset * math.copysign(1.0, level) / sigma >= 3.0)
            conductances.append(offset / level)
            sigmas.append(sigma / abs(level))
    keep = bool(votes) and sum(votes) > len(votes) / 2
    if keep and len(conductances) > 1:
        mean, _ = weighted_mean(np.array(conductances), np.array(sigmas))
        birge = math.sqrt(float(np.sum(((np.array(conductances) - mean) / np.array(sigmas)) ** 2))
                          / (len(conductances) - 1))
        if birge > 2.0:
            keep = False
            notes.append(f"the current settles to an offset, but it is not proportional to the voltage in every "
                         f"half period (scatter {birge:.2g} x its uncertainty): not a leakage resistance "
                         "(a slow tail, e.g. of the sheet resistance?); fitted without offset")
    return keep


def _leakage_conductance(windows: list[_FitWindow], fits: dict[int, _ExponentialFit]) -> tuple[float, float]:
    """1 / R_cc [S]: weighted mean over the half periods of offset / voltage level, and its uncertainty."""
    values, sigmas = [], []
    for w in windows:
        level = w.switch.after_V
        if w.index in fits and abs(level) > 0:
            fit = fits[w.index]
            values.append(fit.parameters[2] / level)
            sigmas.append(_offset_sigma(fit) / abs(level))
    return weighted_mean(np.array(values), np.array(sigmas))


def _leakage_lower_bound(windows: list[_FitWindow], fits: dict[int, _ExponentialFit]) -> float:
    """Smallest V / (|b| + 3 sigma_b) over the half periods [ohm]: R_cc is above it."""
    bounds = []
    for w in windows:
        level = w.switch.after_V
        if w.index in fits and abs(level) > 0:
            fit = fits[w.index]
            bounds.append(abs(level) / (abs(fit.parameters[2]) + 3 * _offset_sigma(fit)))
    return float(np.min(bounds)) if bounds else math.nan


def _segments(t: np.ndarray, i: np.ndarray, halves: list[HalfPeriod], windows: list[_FitWindow],
              fits: dict[int, _ExponentialFit], leak_conductance: float, min_samples: int,
              notes: list[str]) -> list[RCSegment]:
    """One :class:`RCSegment` per fitted window, each continuing from the one before when adjacent."""
    segments: list[RCSegment] = []
    previous: tuple[int, RCSegment] | None = None
    for w in windows:
        if w.index not in fits:
            previous = None
            continue
        before = _current_before_switch(i, halves, w, previous, min_samples, notes)
        segment = _segment(t, i, w, fits[w.index], before, leak_conductance, notes)
        segments.append(segment)
        previous = (w.index, segment)
    return segments


def _current_before_switch(i: np.ndarray, halves: list[HalfPeriod], w: _FitWindow,
                           previous: tuple[int, RCSegment] | None, min_samples: int,
                           notes: list[str]) -> tuple[float, float]:
    """i(t_s-) [A] and its uncertainty: the previous half period's fit at the switch when it was
    fitted, else the mean of the last (up to 20) samples before the switch, else 0 (at rest)."""
    j, s = w.index, w.switch
    if previous is not None and previous[0] == j - 1:
        fit = previous[1]
        since = s.time_s - fit.t_switch_s
        e = math.exp(-since / fit.time_constant_s)
        value = fit.amplitude_A * e + fit.offset_A
        grad = np.array([e, fit.amplitude_A * e * since / fit.time_constant_s**2, 1.0])
        return value, math.sqrt(max(float(grad @ fit._covariance @ grad), 0.0))
    lo = halves[j - 1].first if j > 0 else 0
    before = i[lo:s.first + 1]
    before = before[np.isfinite(before)]
    if before.size >= min_samples:
        tail = before[-min(before.size, 20):]
        return float(np.mean(tail)), float(np.std(tail, ddof=1) / math.sqrt(tail.size))
    if j == 0:
        notes.append(f"the record starts at the first switch ({s.time_s:.4g} s): the actuator is "
                     "assumed at rest before it (current 0)")
    return 0.0, 0.0


def _segment(t: np.ndarray, i: np.ndarray, w: _FitWindow, fit: _ExponentialFit, before: tuple[float, float],
             leak_conductance: float, notes: list[str]) -> RCSegment:
    """R from the current jump, C = tau / R (eq. 3.1) and the fit quality of one half period."""
    s, cov = w.switch, fit.covariance
    amplitude, tau, offset = fit.parameters
    current_before, current_before_u = before
    dV = s.after_V - s.before_V
    jump = amplitude + offset - current_before
    u_jump = math.sqrt(max(cov[0, 0] + cov[2, 2] + 2 * cov[0, 2], 0.0) + current_before_u**2)
    u_tau = math.sqrt(max(cov[1, 1], 0.0))
    timing_u = (float(t[s.first + 1] - t[s.first]) / math.sqrt(12.0)) if not s.resolved else 0.0
    seg = RCSegment(s.time_s, float(t[w.samples[-1]]), s.after_V, dV, int(w.samples.size), float(amplitude),
                    float(tau), u_tau, float(offset), _offset_sigma(fit), float(current_before), float(jump), u_jump,
                    timing_uncertainty_s=timing_u, _covariance=cov)
    G = jump / dV - leak_conductance                       # 1 / R
    if G > 0 and dV != 0:
        R = 1.0 / G
        C = tau / R                                         # = tau * G
        # C = tau (jump/dV - g): d C / d tau = G, d C / d jump = tau / dV
        var_C = (G * u_tau) ** 2 + (tau / dV * u_jump) ** 2 + 2 * G * tau / dV * (cov[1, 0] + cov[1, 2])
        seg.resistance_ohm, seg.resistance_uncertainty_ohm = R, R * R * (u_jump / abs(dV))
        seg.capacitance_F, seg.capacitance_uncertainty_F = C, math.sqrt(max(var_C, 0.0))
    else:
        notes.append(f"half period after {s.time_s:.4g} s: the current jump {jump:.3g} A has the wrong sign "
                     f"for the voltage step {dV:+.3g} V")
    seg.r_squared, seg.residual_to_noise, seg.residual_autocorrelation = _fit_quality(i[w.samples], fit.residuals)
    seg.end_current_A = float(seg.current_A(np.array([seg.t_end_s]))[0])
    return seg


def _fit_quality(y: np.ndarray, residuals: np.ndarray) -> tuple[float, float, float]:
    """R^2, residual RMS / noise (:func:`noise_sigma` of the data) and lag-1 residual autocorrelation."""
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r_squared = 1.0 - float(np.sum(residuals**2)) / ss_tot if ss_tot > 0 else math.nan
    noise = noise_sigma(y)
    rms = float(np.sqrt(np.mean(residuals**2)))
    to_noise = rms / noise if noise > 0 else (0.0 if rms == 0 else math.inf)
    centred = residuals - residuals.mean()
    den = float(np.sum(centred * centred))
    autocorrelation = float(np.sum(centred[1:] * centred[:-1]) / den) if den > 0 else 0.0
    return r_squared, to_noise, autocorrelation


def _combined_values(good: list[RCSegment], notes: list[str]) -> tuple[float, float, float, float, float, float]:
    """R, u_R, C, u_C, tau, u_tau over the half periods, with the switch-timing systematic."""
    def mean_of(value: str, uncertainty: str) -> tuple[float, float]:
        return weighted_mean(np.array([getattr(s, value) for s in good]),
                             np.array([getattr(s, uncertainty) for s in good]))

    R, uR = mean_of("resistance_ohm", "resistance_uncertainty_ohm")
    C, uC = mean_of("capacitance_F", "capacitance_uncertainty_F")
    tau, utau = mean_of("time_constant_s", "time_constant_uncertainty_s")
    rel_timing = float(np.median([s.timing_uncertainty_s / s.time_constant_s for s in good]))
    if rel_timing > 0:
        uR = math.hypot(uR, R * rel_timing)
        uC = math.hypot(uC, C * rel_timing)
        notes.append(f"switch instants known to one sample interval: systematic {100 * rel_timing:.2g} % "
                     "included in the R and C uncertainties")
    return R, uR, C, uC, tau, utau


def _shape_checks(good: list[RCSegment], notes: list[str]) -> tuple[bool, bool]:
    """Whether the current looks like single-RC charging, and whether it returns to zero."""
    r2_min = min(s.r_squared for s in good)
    to_noise = float(np.median([s.residual_to_noise for s in good]))
    autocorrelation = float(np.median([s.residual_autocorrelation for s in good]))
    looks = bool(r2_min >= 0.99 and (to_noise <= 1.5 or autocorrelation <= 0.5))
    if not looks:
        notes.append(f"the current does not look like single-RC charging (min R^2 = {r2_min:.4f}, residual RMS = "
                     f"{to_noise:.3g} x noise, residual autocorrelation {autocorrelation:.2f}): several time "
                     "constants (sheet resistance, ion diffusion)? use the full-model fit")
    end_rel = [abs(s.end_current_A - s.offset_A) / abs(s.current_jump_A) for s in good if s.current_jump_A]
    returns = bool(end_rel and max(end_rel) < 0.05)
    if not returns and end_rel:
        notes.append(f"the current has not decayed by the end of the half periods (up to {100 * max(end_rel):.2g} % "
                     "of its jump): the half period is short compared with RC")
    return looks, returns
