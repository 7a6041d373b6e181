"""Decay rate and viscous damping from a free decay of the tip (paper section 3.4, eqs. 3.6-3.7).

:func:`identify_damping` finds one peak per half cycle, fits ln|peak| against time
(eq. 3.7) and the damped cosine of eq. 3.6 to the whole decay, and reports gamma [1/s],
the pseudo period T_a [s] and, with a parameter set, xi = 2 rho A gamma [N s/m^2]
(:class:`DampingResult`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify.results import format_uncertain, jsonable
from pyactuator.inference.identify.signals import noise_sigma
from pyactuator.io.measurement import Measurement
from pyactuator.model.parameters import ActuatorParameters

__all__ = ["identify_damping", "DampingResult", "damped_cosine"]


def damped_cosine(x_s: np.ndarray, amplitude_m: float, gamma_1_s: float, omega_rad_s: float, phase_rad: float,
                  offset_m: float, drift_m_s: float) -> np.ndarray:
    """Eq. 3.6 on a linear baseline: b0 + b1 x + C exp(-gamma x) cos(omega_a x + phi) [m], x = t - t0 [s]."""
    return (offset_m + drift_m_s * x_s
            + amplitude_m * np.exp(-gamma_1_s * x_s) * np.cos(omega_rad_s * x_s + phase_rad))


@dataclass
class DampingResult:
    """Decay rate gamma and pseudo period T_a of a free decay (paper eqs. 3.6-3.7).

    ``gamma_1_s`` is the chosen method's estimate ("cosine": least-squares fit of eq. 3.6
    to the whole decay; "peaks": least-squares line through ln|peak| against time, eq. 3.7
    over many peaks); both estimates are kept.  With a parameter set,
    ``damping_N_s_m2`` = xi = 2 rho A gamma (the model's viscous damping per length).
    ``decay_t_s`` and ``decay_m`` are the finite samples of the record, ``cosine_parameters``
    the fitted (C [m], gamma [1/s], omega_a [rad/s], phi [rad], b0 [m], b1 [m/s]) of
    :func:`damped_cosine` (for plots).
    """

    gamma_1_s: float
    gamma_uncertainty_1_s: float
    pseudo_period_s: float
    pseudo_period_uncertainty_s: float
    method: str
    gamma_cosine_1_s: float
    gamma_cosine_uncertainty_1_s: float
    gamma_peaks_1_s: float
    gamma_peaks_uncertainty_1_s: float
    damping_ratio: float
    undamped_frequency_Hz: float
    damping_N_s_m2: float
    damping_uncertainty_N_s_m2: float
    peak_times_s: np.ndarray
    peak_values_m: np.ndarray
    start_s: float
    noise_m: float
    r_squared: float
    notes: list[str]
    source: str = ""
    decay_t_s: np.ndarray | None = field(default=None, repr=False)
    decay_m: np.ndarray | None = field(default=None, repr=False)
    cosine_parameters: np.ndarray | None = field(default=None, repr=False)

    @property
    def pseudo_frequency_Hz(self) -> float:
        """1 / T_a [Hz]."""
        return 1.0 / self.pseudo_period_s

    def model_m(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted eq. 3.6 (with its baseline) at times ``t_s`` [m]."""
        return damped_cosine(np.asarray(t_s) - self.start_s, *self.cosine_parameters)

    def baseline_m(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted linear baseline b0 + b1 (t - t0) at times ``t_s`` [m]; peaks are measured from it."""
        offset, drift = self.cosine_parameters[4], self.cosine_parameters[5]
        return offset + drift * (np.asarray(t_s) - self.start_s)

    def envelope_m(self, t_s: np.ndarray) -> np.ndarray:
        """|C| exp(-gamma (t - t0)) [m] with the chosen gamma (eq. 3.7): the decay of |peak - baseline|."""
        return abs(self.cosine_parameters[0]) * np.exp(-self.gamma_1_s * (np.asarray(t_s) - self.start_s))

    def parameters(self) -> dict[str, float]:
        """The identified values under their parameter-file keys (N s/m^2)."""
        return {"damping_N_s_m2": self.damping_N_s_m2} if math.isfinite(self.damping_N_s_m2) else {}

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("decay_t_s", "decay_m", "cosine_parameters")}
        d["estimator"] = d.pop("method")
        d["method"] = "damping"
        d["pseudo_frequency_Hz"] = self.pseudo_frequency_Hz
        d["parameters"] = self.parameters()
        return jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        cosine = format_uncertain(self.gamma_cosine_1_s, self.gamma_cosine_uncertainty_1_s, '1/s')
        peaks = format_uncertain(self.gamma_peaks_1_s, self.gamma_peaks_uncertainty_1_s, '1/s')
        lines = [f"damping identification (eqs. 3.6-3.7){' of ' + self.source if self.source else ''}: "
                 f"{len(self.peak_times_s)} peaks, method '{self.method}'",
                 f"  gamma = {format_uncertain(self.gamma_1_s, self.gamma_uncertainty_1_s, '1/s')}",
                 f"    (cosine fit {cosine}; peaks {peaks})",
                 f"  T_a   = {format_uncertain(self.pseudo_period_s, self.pseudo_period_uncertainty_s, 'ms', 1e3)} "
                 f"(f_a = {self.pseudo_frequency_Hz:.4g} Hz, undamped {self.undamped_frequency_Hz:.4g} Hz, "
                 f"damping ratio {self.damping_ratio:.3g})"]
        if math.isfinite(self.damping_N_s_m2):
            xi = format_uncertain(self.damping_N_s_m2, self.damping_uncertainty_N_s_m2, "N s/m^2")
            lines.append(f"  xi    = {xi} (= 2 rho A gamma)")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


class _PeakLine(NamedTuple):
    """Eq. 3.7 over many peaks: gamma [1/s] and T_a [s] with uncertainties, and the amplitude at t0 [m]."""

    gamma_1_s: float
    gamma_uncertainty_1_s: float
    period_s: float
    period_uncertainty_s: float
    amplitude_m: float


class _CosineFit(NamedTuple):
    """Least-squares eq. 3.6: parameters of :func:`damped_cosine`, gamma and T_a with uncertainties, R^2."""

    parameters: np.ndarray
    gamma_1_s: float
    gamma_uncertainty_1_s: float
    period_s: float
    period_uncertainty_s: float
    r_squared: float


def identify_damping(data, params: ActuatorParameters | None = None, *, start_s: float | None = None,
                     method: str = "cosine", min_peak_snr: float = 5.0) -> DampingResult:
    """Decay rate gamma [1/s] and pseudo period [s] of a free decay of the tip (paper section 3.4).

    ``data`` is a :class:`Measurement` (its ``tip_displacement_m``) or a pair (t_s, v_m).

    * Start: ``start_s``, or the largest excursion from the final value (median of the
      last 20 % of the record); for a flat hold before the release, its last sample.
    * Peaks: one extremum per half cycle (sign changes of v - baseline with a hysteresis
      of 3 noise sigmas), refined by a least-squares parabola over +/- T_a / 12 around
      the largest sample (the largest noisy sample itself is biased high), kept while
      |peak| > ``min_peak_snr`` x noise (noise from
      :func:`~pyactuator.inference.identify.signals.noise_sigma`).
    * "peaks": gamma from a weighted least-squares line through ln|peak| against time
      (eq. 3.7 over all peaks, weights peak^2 / sigma^2); T_a from the peak spacing.
    * "cosine" (default): non-linear least squares of eq. 3.6 with a linear baseline,
      v = b0 + b1 (t - t0) + C exp(-gamma (t - t0)) cos(omega_a (t - t0) + phi), over the
      decay until the envelope falls below the noise (at least three pseudo periods when
      the record is long enough), started from the peak estimate.  Covariance scaled by
      the residual variance.

    A real cantilever also rings in its higher modes, which a one-mode fit sees as
    structure: released from a static tip deflection, the second mode carries about 2.5 %
    of the tip amplitude and biases gamma by a few tenths of a per cent (the paper's beam);
    after a voltage pulse (uniform active curvature, like a tip moment) it carries 8 % and
    the bias is a few per cent.  Excite the first mode for this measurement.

    With ``params``: xi = 2 rho A gamma [N s/m^2] (docs/model.md section 2, "Damping"), with
    the damping ratio gamma / omega_0 and omega_0 = sqrt(omega_a^2 + gamma^2).
    """
    if method not in ("cosine", "peaks"):
        raise ParameterError(f"method = {method!r}: allowed: 'cosine', 'peaks'")
    t, v, source = _decay_record(data)
    where = source or "free decay"
    notes: list[str] = []
    sigma = noise_sigma(v)
    final = float(np.median(v[-max(5, v.size // 5):]))
    y = v - final
    k0 = _release_index(t, y, sigma, start_s, notes)
    t0 = float(t[k0])
    _check_drive_off(data, t0, where)
    tt, yy = t[k0:], y[k0:]
    pt, pv = _first_peaks(tt, yy, sigma, min_peak_snr, where)
    peaks = _peak_line(pt, pv, sigma, t0)
    if not (peaks.gamma_1_s > 0):
        raise MeasurementError(f"{where}: the {pt.size} peaks after t = {t0:.4g} s do not decay (gamma = "
                               f"{peaks.gamma_1_s:.3g} 1/s): not a free decay")
    cosine = None
    try:
        cosine = _fit_damped_cosine(tt, yy, t0, peaks, sigma)
    except (RuntimeError, ValueError) as exc:
        notes.append(f"damped-cosine fit failed ({exc}); peaks estimate used")
        method = "peaks"
    fit = cosine.parameters if cosine is not None else np.array(
        [peaks.amplitude_m, peaks.gamma_1_s, 2 * math.pi / peaks.period_s, 0.0, 0.0, 0.0])
    # peaks relative to the fitted baseline (the final value may drift)
    cosine_fitted = cosine is not None and math.isfinite(cosine.gamma_1_s)
    pt2, pv2 = _peaks_about_baseline(tt, yy, t0, fit, peaks.period_s, sigma, min_peak_snr, cosine_fitted)
    if pt2.size >= 2:
        pt, pv = pt2, pv2
        peaks = _peak_line(pt, pv, sigma, t0)
    if pt.size < 4:
        notes.append(f"only {pt.size} peaks above {min_peak_snr:g} x noise: the beam is heavily damped; the "
                     "damped-cosine fit uses every sample of the decay")
    nan = math.nan
    g_cos, ug_cos, r2 = (cosine.gamma_1_s, cosine.gamma_uncertainty_1_s, cosine.r_squared) if cosine else (nan,) * 3
    chosen = cosine if method == "cosine" else peaks
    gamma, u_gamma = chosen.gamma_1_s, chosen.gamma_uncertainty_1_s
    period, u_period = chosen.period_s, chosen.period_uncertainty_s
    omega_0 = math.sqrt((2 * math.pi / period) ** 2 + gamma**2)
    xi, u_xi = _damping_per_length(params, gamma, u_gamma)
    fit_with_final = np.array(fit, dtype=float)
    fit_with_final[4] += final
    return DampingResult(gamma, u_gamma, period, u_period, method, g_cos, ug_cos, peaks.gamma_1_s,
                         peaks.gamma_uncertainty_1_s, gamma / omega_0, omega_0 / (2 * math.pi), xi, u_xi, pt, pv, t0,
                         sigma, r2, notes, source, t, v, fit_with_final)


def _decay_record(data) -> tuple[np.ndarray, np.ndarray, str]:
    """The finite (t [s], tip displacement [m]) samples and the source name of ``data`` (at least 20)."""
    source = ""
    if isinstance(data, Measurement):
        if data.tip_displacement_m is None:
            raise MeasurementError(f"{data.source or 'measurement'}: "
                                   "identify damping needs a tip_displacement_m column")
        t_all, v_all, source = data.t_s, data.tip_displacement_m, data.source
    else:
        try:
            t_all, v_all = (np.asarray(a, dtype=float).ravel() for a in data)
        except (TypeError, ValueError):
            raise ParameterError("identify_damping: data must be a Measurement or a pair (t_s, v_m)") from None
    ok = np.isfinite(v_all) & np.isfinite(t_all)
    t, v = t_all[ok], v_all[ok]
    if t.size < 20:
        raise MeasurementError(f"{source or 'free decay'}: {t.size} displacement samples; a free decay needs at "
                               "least 20")
    return t, v, source


#: The drive may vary by this fraction of its largest magnitude after the release of a free decay.
DRIVE_OFF_TOLERANCE = 0.02


def _check_drive_off(data, t0: float, where: str) -> None:
    """Refuse a record whose drive still changes after the release: that is a driven response
    (e.g. a square-wave run), not the free decay of paper section 3.4."""
    volts = getattr(data, "voltage_V", None)
    if volts is None:
        return
    after = volts[data.t_s >= t0]
    span = float(np.ptp(after)) if after.size else 0.0
    scale = float(np.max(np.abs(volts)))
    if span > max(DRIVE_OFF_TOLERANCE * scale, 1e-3):
        raise MeasurementError(f"{where}: the drive still changes after the release at t = {t0:.4g} s "
                               f"(voltage {float(after.min()):.4g} .. {float(after.max()):.4g} V): identify damping "
                               "needs a free decay (drive off or constant after the release); give --start after "
                               "the last switch, or record the decay of a released tip")


def _release_index(t: np.ndarray, y: np.ndarray, sigma: float, start_s: float | None, notes: list[str]) -> int:
    """First sample of the decay: at ``start_s``, or the largest excursion (the end of a flat hold at it)."""
    if start_s is not None:
        k0 = int(np.searchsorted(t, float(start_s)))
        if k0 >= t.size - 10:
            raise ParameterError(f"start_s = {float(start_s):g} s (CLI: --start {float(start_s):g}): too close to the "
                                 f"end of the record ({float(t[-1]):g} s); the free decay must start at least 10 "
                                 f"samples before it")
        return k0
    k_max = int(np.argmax(np.abs(y)))
    sign = math.copysign(1.0, y[k_max])
    k0 = k_max
    threshold = abs(y[k_max]) - 3 * sigma
    while k0 + 1 < y.size and sign * y[k0 + 1] >= threshold and sign * y[k0 + 1] > 0 and k0 - k_max < y.size // 4:
        k0 += 1
    if k0 - k_max > 10:
        notes.append(f"flat hold of {t[k0] - t[k_max]:.3g} s before the release: decay taken from {t[k0]:.4g} s")
        return k0
    return k_max


def _first_peaks(tt: np.ndarray, yy: np.ndarray, sigma: float, min_peak_snr: float,
                 where: str) -> tuple[np.ndarray, np.ndarray]:
    """Half-cycle peaks of the decay from its start, refused when the decay is not above the noise."""
    if not (abs(yy[0]) > min_peak_snr * sigma):
        raise MeasurementError(f"{where}: the decay amplitude {abs(yy[0]):.3g} m is not above {min_peak_snr:g} x the "
                               f"noise ({sigma:.3g} m)")
    pt, pv = _refined_peaks(tt, yy, 3 * sigma, min_peak_snr * sigma)
    if pt.size < 2:
        raise MeasurementError(f"{where}: fewer than 2 peaks above {min_peak_snr:g} x noise: no oscillation to "
                               "measure (overdamped, or too slow sampling)")
    return pt, pv


def _damping_per_length(params: ActuatorParameters | None, gamma: float, u_gamma: float) -> tuple[float, float]:
    """xi = 2 rho A gamma [N s/m^2] and its uncertainty (NaN without a parameter set)."""
    if params is None:
        return math.nan, math.nan
    mass_per_length = params.mechanical.density_kg_m3 * params.geometry.cross_section_m2
    return 2 * mass_per_length * gamma, 2 * mass_per_length * u_gamma


def _refined_peaks(tt: np.ndarray, yy: np.ndarray, hysteresis: float, min_amplitude: float):
    """Half-cycle peaks, refined over +/- T_a / 12 once a first pass gives the spacing."""
    pt, pv = _half_cycle_peaks(tt, yy, hysteresis, min_amplitude)
    if pt.size >= 2:
        dt = float(np.median(np.diff(tt)))
        half_window = max(1, int(round(2 * np.median(np.diff(pt)) / 12 / dt)))
        pt, pv = _half_cycle_peaks(tt, yy, hysteresis, min_amplitude, half_window)
    return pt, pv


def _peak_line(times: np.ndarray, values: np.ndarray, sigma: float, t0: float) -> _PeakLine:
    """Weighted line ln|peak| = ln C - gamma (t - t0) (eq. 3.7, weights peak^2 / sigma^2) and T_a from the spacing."""
    log_peaks = np.log(np.abs(values))
    weights = (np.abs(values) / max(sigma, 1e-300)) ** 2
    A = np.column_stack([np.ones_like(times), times - t0])
    W = np.diag(weights)
    cov = np.linalg.inv(A.T @ W @ A)
    coef = cov @ A.T @ W @ log_peaks
    if times.size > 2:
        r = log_peaks - A @ coef
        chi2 = float(r @ W @ r) / (times.size - 2)
        cov = cov * max(chi2, 1.0)
    gamma = -float(coef[1])
    u_gamma = math.sqrt(max(cov[1, 1], 0.0))
    if times.size > 2:
        spacing, spacing_cov = np.polyfit(np.arange(times.size), times, 1, cov=True)
        period, u_period = 2 * float(spacing[0]), 2 * math.sqrt(max(spacing_cov[0, 0], 0.0))
    else:
        period, u_period = 2 * float(times[1] - times[0]), math.nan
    return _PeakLine(gamma, u_gamma, period, u_period, math.exp(coef[0]))


def _fit_damped_cosine(tt: np.ndarray, yy: np.ndarray, t0: float, peaks: _PeakLine, sigma: float) -> _CosineFit:
    """Least-squares eq. 3.6 over the decay until the envelope is below the noise (>= 3 T_a), from the peaks' start."""
    from scipy.optimize import curve_fit

    g_pk, period = peaks.gamma_1_s, peaks.period_s
    if g_pk > 0 and sigma > 0:
        envelope_end = math.log(max(peaks.amplitude_m, 1e-300) / max(sigma, 1e-300)) / g_pk
    else:
        envelope_end = tt[-1] - t0
    window = tt <= t0 + max(1.5 * envelope_end, 3 * period)
    if window.sum() < 10:
        window = slice(None)
    x, yw = tt[window] - t0, yy[window]
    omega0 = 2 * math.pi / period
    phase0 = math.atan2(-max(g_pk, 0.0), omega0)
    if yy[0] < 0:
        phase0 += math.pi
    amplitude0 = abs(yy[0]) / max(abs(math.cos(phase0)), 1e-3)
    p0 = [amplitude0, max(g_pk, 1e-3 / period), omega0, phase0, 0.0, 0.0]
    popt, pcov = curve_fit(damped_cosine, x, yw, p0=p0, maxfev=20000)
    if popt[0] < 0:
        popt[0] = -popt[0]
        popt[3] += math.pi
    r = yw - damped_cosine(x, *popt)
    r_squared = 1 - float(r @ r) / float(np.sum((yw - yw.mean()) ** 2))
    return _CosineFit(popt, float(popt[1]), math.sqrt(max(pcov[1, 1], 0.0)), 2 * math.pi / popt[2],
                      2 * math.pi / popt[2] ** 2 * math.sqrt(max(pcov[2, 2], 0.0)), r_squared)


def _peaks_about_baseline(tt: np.ndarray, yy: np.ndarray, t0: float, fit: np.ndarray, period: float, sigma: float,
                          min_peak_snr: float, cosine_fitted: bool) -> tuple[np.ndarray, np.ndarray]:
    """Half-cycle peaks of the decay minus the fitted baseline; the start sample dropped unless eq. 3.6
    has an extremum there."""
    baseline = fit[4] + fit[5] * (tt - t0)
    half_window = max(1, int(round(period / 12 / float(np.median(np.diff(tt))))))
    pt, pv = _half_cycle_peaks(tt, yy - baseline, 3 * sigma, min_peak_snr * sigma, half_window)
    if pt.size and pt[0] == tt[0] and cosine_fitted:
        # the start sample is a peak only when the decay starts at an extremum of eq. 3.6
        # (as after a release from rest); the fitted phase says where that extremum is:
        # d/dx [exp(-g x) cos(w x + phi)] = 0 at w x + phi = -atan(g / w) (mod pi)
        delta = (fit[3] + math.atan2(fit[1], fit[2]) + math.pi / 2) % math.pi - math.pi / 2
        if abs(delta) > math.pi / 12:
            pt, pv = pt[1:], pv[1:]
    return pt, pv


def _half_cycle_peaks(t: np.ndarray, y: np.ndarray, hysteresis: float, min_amplitude: float, half_window: int = 1):
    """Extrema of y, one per half cycle (sign changes with hysteresis): (times [s], values).

    Each extremum is refined by a least-squares parabola over the ``half_window`` samples
    on either side of the largest sample (three points when 1): its vertex, unlike the
    largest noisy sample, is not biased away from zero by the noise.
    """
    times, values = [], []
    n = y.size
    k = 0
    sign = 1.0 if y[0] >= 0 else -1.0
    while k < n:
        # scan the current half cycle until y crosses to the other side beyond -hysteresis
        j = k
        best = k
        while j < n and not (sign * y[j] < -hysteresis):
            if sign * y[j] > sign * y[best]:
                best = j
            j += 1
        if sign * y[best] < min_amplitude:
            break
        if j >= n and best >= n - 1 - half_window:
            break          # the last half cycle never closes and its extremum is at the record's end
        tb, yb = _parabola_vertex(t, y, best, half_window, sign)
        if sign * yb >= min_amplitude:
            times.append(tb)
            values.append(yb)
        if j >= n:
            break
        k = j
        sign = -sign
    return np.array(times), np.array(values)


def _parabola_vertex(t: np.ndarray, y: np.ndarray, best: int, half_window: int, sign: float) -> tuple[float, float]:
    """(time, value) of the extremum near sample ``best``: the vertex of a least-squares parabola over
    +/- ``half_window`` samples when it lies among them (the sample itself otherwise)."""
    n = y.size
    tb, yb = float(t[best]), float(y[best])
    lo, hi = max(best - half_window, 0), min(best + half_window, n - 1)
    if hi - lo >= 2:
        x = t[lo:hi + 1] - t[best]
        c2, c1, c0 = np.polyfit(x, y[lo:hi + 1], 2)
        if c2 * sign < 0:
            xv = -c1 / (2 * c2)
            if x[0] <= xv <= x[-1]:
                tb, yb = float(t[best] + xv), float(c0 - c1 * c1 / (4 * c2))
            elif lo == 0 and best == 0:
                tb, yb = float(t[0]), float(c0 + c1 * x[0] + c2 * x[0] ** 2)
    return tb, yb
