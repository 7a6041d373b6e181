"""Parameter identification on the bench, the four methods of paper section 3.

Each method is a function returning a result object with ``.to_dict()`` (JSON-ready; an
infinite or undefined value is written as ``null``), ``.summary()`` (text) and
``.plot(path)``:

========================  =====================================  ==========================
function                  data                                   gives
========================  =====================================  ==========================
:func:`identify_rc`       clamp current under a square voltage   R, C (eq. 3.1), leakage R_cc
:func:`identify_coupling` current + tip displacement, square     alpha (eqs. 3.2-3.3)
:func:`identify_stiffness` force-displacement ramp (flexure)     k, E (eqs. 3.4-3.5)
:func:`identify_damping`  free decay of the tip displacement     gamma, T_a, xi (eqs. 3.6-3.7)
========================  =====================================  ==========================

Uncertainties are standard uncertainties (one sigma).  Where a method combines several
half periods, the result is the inverse-variance weighted mean of the per-half-period
values and its uncertainty the larger of the internal one (from the individual fits) and
the external one (from their scatter, Birge ratio); systematic terms are added in
quadrature and named in the docstrings.

:func:`simulate_release` makes a synthetic free decay (the beam released from a static tip
deflection) for examples and tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.io.measurement import ForceDisplacement, Measurement
from pyactuator.model.parameters import ActuatorParameters, Geometry

__all__ = [
    "identify_rc", "RCResult", "RCSegment",
    "identify_coupling", "CouplingResult", "CouplingSwing",
    "identify_stiffness", "StiffnessResult",
    "identify_damping", "DampingResult",
    "find_switches", "simulate_release", "noise_sigma",
]


# ===================================================================== helpers
def _num(x: Any) -> Any:
    """JSON-ready number: float, or None for inf / NaN."""
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, str) or obj is None:
        return obj
    return _num(obj)


def noise_sigma(y: np.ndarray) -> float:
    """Robust white-noise standard deviation of a sampled signal (same unit as ``y``).

    sigma = 1.4826 MAD(second differences) / sqrt(6): white noise gives the second
    difference y[k+1] - 2 y[k] + y[k-1] a variance 6 sigma^2, a smooth signal adds little
    to it, and the median ignores the few large values at switches.  NaN samples are
    skipped (differences are taken over consecutive finite samples).
    """
    y = np.asarray(y, dtype=float)
    y = y[np.isfinite(y)]
    if y.size < 5:
        return math.nan
    d2 = y[2:] - 2 * y[1:-1] + y[:-2]
    mad = np.median(np.abs(d2 - np.median(d2)))
    return float(1.4826 * mad / math.sqrt(6.0))


def _weighted_mean(values: np.ndarray, sigmas: np.ndarray) -> tuple[float, float]:
    """Inverse-variance weighted mean and its uncertainty (max of internal and external)."""
    v = np.asarray(values, dtype=float)
    s = np.asarray(sigmas, dtype=float)
    ok = np.isfinite(v) & np.isfinite(s) & (s > 0)
    if not ok.any():
        ok = np.isfinite(v)
        if not ok.any():
            return math.nan, math.nan
        vv = v[ok]
        return float(vv.mean()), (float(vv.std(ddof=1) / math.sqrt(vv.size)) if vv.size > 1 else math.nan)
    v, s = v[ok], s[ok]
    w = 1.0 / s**2
    mean = float(np.sum(w * v) / np.sum(w))
    internal = 1.0 / math.sqrt(np.sum(w))
    if v.size > 1:
        external = math.sqrt(float(np.sum(w * (v - mean) ** 2)) / ((v.size - 1) * np.sum(w)))
    else:
        external = 0.0
    return mean, max(internal, external)


def _geometry(params) -> Geometry:
    if isinstance(params, ActuatorParameters):
        return params.geometry
    if isinstance(params, Geometry):
        return params
    raise ParameterError(f"expected ActuatorParameters or Geometry for the sample geometry, got {type(params).__name__}")


def _fmt_u(value: float, u: float, unit: str, scale: float = 1.0) -> str:
    if not math.isfinite(value):
        return f"{value} {unit}"
    if not (math.isfinite(u) and u > 0):
        return f"{value * scale:.5g} {unit}"
    return f"{value * scale:.5g} +/- {u * scale:.2g} {unit} ({100 * u / abs(value):.2g} %)"


# ===================================================================== switches
@dataclass(frozen=True)
class Switch:
    """A voltage switch: samples ``first`` .. ``last`` + 1 span the transition.

    ``first`` is the last sample at the old level, ``last + 1`` the first at the new one;
    ``time_s`` is where the voltage crosses the middle of the jump (linear between
    samples), the instant at which the piecewise-linear reading of the drive switches.
    """

    first: int
    last: int
    time_s: float
    before_V: float
    after_V: float
    resolved: bool   # the transition spans more than one sample interval


def find_switches(t_s: np.ndarray, voltage_V: np.ndarray, jump_fraction: float = 0.05) -> list[Switch]:
    """Voltage switches of a square (or step) drive.

    A switch is a run of consecutive sample intervals whose voltage change exceeds
    ``jump_fraction`` of the voltage span.  Levels are the medians of the plateaus on
    either side (the sample before the transition when that plateau is shorter).
    """
    t = np.asarray(t_s, dtype=float)
    V = np.asarray(voltage_V, dtype=float)
    span = float(np.max(V) - np.min(V))
    if span <= 0:
        return []
    big = np.abs(np.diff(V)) > jump_fraction * span
    idx = np.flatnonzero(big)
    if idx.size == 0:
        return []
    runs, start = [], idx[0]
    for a, b in zip(idx[:-1], idx[1:]):
        if b != a + 1:
            runs.append((start, a))
            start = b
    runs.append((start, idx[-1]))
    out = []
    for j, (k0, k1) in enumerate(runs):
        prev_end = runs[j - 1][1] + 1 if j else 0
        next_start = runs[j + 1][0] if j + 1 < len(runs) else V.size - 1
        before = float(np.median(V[prev_end:k0 + 1]))
        after = float(np.median(V[k1 + 1:next_start + 1]))
        mid = 0.5 * (before + after)
        seg_t, seg_v = t[k0:k1 + 2], V[k0:k1 + 2]
        ts = float(t[k0])
        for a in range(seg_v.size - 1):
            va, vb = seg_v[a], seg_v[a + 1]
            if (va - mid) * (vb - mid) <= 0 and va != vb:
                ts = float(seg_t[a] + (mid - va) / (vb - va) * (seg_t[a + 1] - seg_t[a]))
                break
        out.append(Switch(int(k0), int(k1), ts, before, after, bool(k1 > k0)))
    return out


def _plateaus(t: np.ndarray, V: np.ndarray, jump_fraction: float):
    """(switch, first index, last index) of every plateau that follows a switch."""
    sw = find_switches(t, V, jump_fraction)
    out = []
    for j, s in enumerate(sw):
        a = s.last + 1
        b = sw[j + 1].first if j + 1 < len(sw) else V.size - 1
        out.append((s, a, b))
    return sw, out


# ===================================================================== RC (eq. 3.1)
@dataclass
class RCSegment:
    """One half period of :func:`identify_rc`: the exponential fit after one switch."""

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
    _cov: np.ndarray | None = field(default=None, repr=False)

    def current_A(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted current a exp(-(t - t_switch)/tau) + offset [A]."""
        return self.amplitude_A * np.exp(-(np.asarray(t_s) - self.t_switch_s) / self.time_constant_s) + self.offset_A

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        return _jsonable({k: v for k, v in self.__dict__.items() if not k.startswith("_")})


@dataclass
class RCResult:
    """R, C and leakage from the current under a square voltage (paper eq. 3.1).

    ``resistance_ohm`` is the whole-sample shunt-branch resistance (2 R_e,t + R_EHM, the
    ``through_resistance_ohm`` key), ``capacitance_F`` the whole-sample C_eq.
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
        """The identified values under their parameter-file keys."""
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
        return _jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        lines = [f"RC identification (eq. 3.1){' of ' + self.source if self.source else ''}: "
                 f"{len(self.segments)} half periods",
                 f"  R   = {_fmt_u(self.resistance_ohm, self.resistance_uncertainty_ohm, 'ohm')}",
                 f"  C   = {_fmt_u(self.capacitance_F, self.capacitance_uncertainty_F, 'mF', 1e3)}",
                 f"  tau = {_fmt_u(self.time_constant_s, self.time_constant_uncertainty_s, 's')}"]
        if self.leakage_detected:
            lines.append(f"  leakage R_cc = {_fmt_u(self.leakage_resistance_ohm, self.leakage_resistance_uncertainty_ohm, 'ohm')}")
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

    def plot(self, path: str | Path | None = None):
        """Measured current with the fitted exponentials, and the residuals; returns the axes."""
        from pyactuator.plotting import pyplot, save_figure

        m = self.measurement
        plt = pyplot()
        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 6), gridspec_kw={"height_ratios": [2, 1]})
        if m is not None:
            axes[0].plot(m.t_s, m.current_A * 1e3, ".", ms=2, color="0.5", label="measured")
        for k, s in enumerate(self.segments):
            if m is None:
                break
            sel = (m.t_s > s.t_switch_s) & (m.t_s <= s.t_end_s)
            tt = m.t_s[sel]
            axes[0].plot(tt, s.current_A(tt) * 1e3, "-", color="C1", label="fit eq. 3.1" if k == 0 else None)
            axes[1].plot(tt, (m.current_A[sel] - s.current_A(tt)) * 1e6, ".", ms=2, color="C0")
        axes[0].set_ylabel("clamp current [mA]")
        axes[0].set_title(f"R = {self.resistance_ohm:.4g} ohm, C = {self.capacitance_F * 1e3:.4g} mF"
                          + (f", R_cc = {self.leakage_resistance_ohm:.3g} ohm" if self.leakage_detected else ""),
                          fontsize=9)
        axes[0].legend(loc="best", fontsize=8)
        axes[1].set_ylabel("residual [uA]")
        axes[1].set_xlabel("time [s]")
        for ax in axes:
            ax.grid(True, alpha=0.3)
        if path is not None:
            save_figure(fig, path)
        return axes


def _fit_exponential(tp: np.ndarray, y: np.ndarray, with_offset: bool, tau_guess: float):
    """Least-squares fit of y = a exp(-tp/tau) (+ b); returns (params, covariance, residuals)."""
    from scipy.optimize import curve_fit

    a0 = float(y[0] * math.exp(tp[0] / tau_guess))
    if with_offset:
        f = lambda x, a, tau, b: a * np.exp(-x / tau) + b  # noqa: E731
        p0 = [a0, tau_guess, float(np.median(y[-max(3, y.size // 20):]))]
        lo, hi = [-np.inf, 1e-12, -np.inf], [np.inf, np.inf, np.inf]
    else:
        f = lambda x, a, tau: a * np.exp(-x / tau)  # noqa: E731
        p0 = [a0, tau_guess]
        lo, hi = [-np.inf, 1e-12], [np.inf, np.inf]
    try:
        p, cov = curve_fit(f, tp, y, p0=p0, bounds=(lo, hi), maxfev=5000)
    except (RuntimeError, ValueError) as exc:
        return None, None, None, str(exc)
    if not with_offset:
        p = np.r_[p, 0.0]
        cov = np.pad(cov, ((0, 1), (0, 1)))
    return p, cov, y - f(tp, *p[: 3 if with_offset else 2]), ""


def _tau_guess(tp: np.ndarray, y: np.ndarray) -> float:
    """Time for the current to fall to 1/e of its first value (rough start of the fit)."""
    y0 = y[0] - np.median(y[-max(3, y.size // 20):])
    target = abs(y0) / math.e
    rel = np.abs(y - np.median(y[-max(3, y.size // 20):]))
    below = np.flatnonzero(rel < target)
    if below.size and tp[below[0]] > tp[0]:
        return float(tp[below[0]] - tp[0]) or float(tp[-1] - tp[0]) / 3
    return float(tp[-1] - tp[0]) / 3 if tp[-1] > tp[0] else 1.0


def identify_rc(measurement: Measurement, *, leakage: str | bool = "auto", jump_fraction: float = 0.05,
                min_samples: int = 8) -> RCResult:
    """R and C from the clamp current under a square voltage (paper section 3.2, eq. 3.1).

    For every half period (a plateau of the voltage after a switch found by
    :func:`find_switches`) the current is fitted by non-linear least squares with
    ``i(t) = a exp(-(t - t_s)/tau) + b`` (``b`` = leakage current V / R_cc, or 0), started
    from a log-linear estimate of tau.  Then, with dV the voltage jump at the switch and
    i(t_s-) the current just before it (the previous half period's fit, or 0 at rest),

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
    (:func:`noise_sigma`) and the lag-1 autocorrelation of the residuals tell whether the
    current looks like single-RC charging (a sheet resistance or diffusion gives several
    time constants and structured residuals); ``returns_to_zero`` says whether the
    current at the end of each half period is below 5 % of its jump (after removing the
    leakage current), i.e. whether the half period is long enough compared with RC.

    The circuit assumed is the paper's fig. 7b (sheet resistance removed by clamping the
    whole sample), with R_cc, when present, directly across the R + C branch.
    """
    m = measurement
    where = m.source or "measurement"
    if m.current_A is None:
        raise MeasurementError(f"{where}: identify rc needs a current column (current_A)")
    if m.voltage_V is None:
        raise MeasurementError(f"{where}: identify rc needs the voltage_V column")
    if leakage not in ("auto", True, False):
        raise ParameterError(f"leakage = {leakage!r}: allowed: 'auto', True, False")
    t, V, i = m.t_s, m.voltage_V, m.current_A
    switches, plats = _plateaus(t, V, jump_fraction)
    if not switches:
        raise MeasurementError(f"{where}: no voltage switch found (identify rc needs a square or step voltage; "
                               f"switches are changes larger than {jump_fraction:g} of the voltage span)")
    notes: list[str] = []
    durations = [t[b] - t[a] for (_, a, b) in plats[:-1]]
    full = float(np.median(durations)) if durations else math.inf
    candidates = []
    for j, (s, a, b) in enumerate(plats):
        sel = np.arange(a, b + 1)
        sel = sel[np.isfinite(i[sel])]
        if sel.size < min_samples:
            notes.append(f"half period after the switch at {s.time_s:.4g} s skipped: {sel.size} current samples "
                         f"(< {min_samples})")
            continue
        if j == len(plats) - 1 and durations and (t[b] - t[a]) < 0.8 * full:
            notes.append(f"last half period (from {s.time_s:.4g} s) skipped: the record ends after "
                         f"{t[b] - t[a]:.3g} s of {full:.3g} s")
            continue
        candidates.append((j, s, sel))
    if not candidates:
        raise MeasurementError(f"{where}: no half period with at least {min_samples} current samples after a switch")

    def fit_all(with_offset: bool):
        fits = {}
        for j, s, sel in candidates:
            tp = t[sel] - s.time_s
            y = i[sel]
            p, cov, res, err = _fit_exponential(tp, y, with_offset, _tau_guess(tp, y))
            if p is None:
                notes.append(f"half period after {s.time_s:.4g} s: exponential fit failed ({err})")
                continue
            fits[j] = (p, cov, res)
        return fits

    fits_off = fit_all(True) if leakage in ("auto", True) else {}
    use_offset = leakage is True
    if leakage == "auto" and fits_off:
        votes, gs, sgs = [], [], []
        for j, s, _ in candidates:
            if j in fits_off and abs(s.after_V) > 0:
                p, cov, _ = fits_off[j]
                sb = math.sqrt(max(cov[2, 2], 0.0)) or math.inf
                votes.append(p[2] * math.copysign(1.0, s.after_V) / sb >= 3.0)
                gs.append(p[2] / s.after_V)
                sgs.append(sb / abs(s.after_V))
        use_offset = bool(votes) and sum(votes) > len(votes) / 2
        if use_offset and len(gs) > 1:
            gm, _ = _weighted_mean(np.array(gs), np.array(sgs))
            birge = math.sqrt(float(np.sum(((np.array(gs) - gm) / np.array(sgs)) ** 2)) / (len(gs) - 1))
            if birge > 2.0:
                use_offset = False
                notes.append(f"the current settles to an offset, but it is not proportional to the voltage in every "
                             f"half period (scatter {birge:.2g} x its uncertainty): not a leakage resistance "
                             "(a slow tail, e.g. of the sheet resistance?); fitted without offset")
    fits = fits_off if use_offset else fit_all(False)
    if not fits:
        raise MeasurementError(f"{where}: no half period could be fitted by an exponential")

    # leakage resistance
    rcc, rcc_u, rcc_lower = math.inf, math.nan, math.nan
    if use_offset:
        vals, sig = [], []
        for j, s, _ in candidates:
            if j in fits and abs(s.after_V) > 0:
                p, cov, _ = fits[j]
                g, sg = p[2] / s.after_V, math.sqrt(max(cov[2, 2], 0.0)) / abs(s.after_V)
                vals.append(g)
                sig.append(sg)
        g, ug = _weighted_mean(np.array(vals), np.array(sig))
        if g > 0:
            rcc, rcc_u = 1.0 / g, ug / g**2
        else:
            notes.append("leakage offset has the wrong sign on average: leakage ignored")
            use_offset = False
            fits = fit_all(False)
    if not use_offset and fits_off:
        bounds = []
        for j, s, _ in candidates:
            if j in fits_off and abs(s.after_V) > 0:
                p, cov, _ = fits_off[j]
                bounds.append(abs(s.after_V) / (abs(p[2]) + 3 * math.sqrt(max(cov[2, 2], 0.0))))
        rcc_lower = float(np.min(bounds)) if bounds else math.nan
    g_leak = 0.0 if not math.isfinite(rcc) else 1.0 / rcc

    segments: list[RCSegment] = []
    prev: tuple[int, RCSegment] | None = None
    for j, s, sel in candidates:
        if j not in fits:
            prev = None
            continue
        p, cov, res = fits[j]
        a_, tau, b_ = p
        # current just before the switch
        if prev is not None and prev[0] == j - 1:
            ps = prev[1]
            dtp = s.time_s - ps.t_switch_s
            e = math.exp(-dtp / ps.time_constant_s)
            i_before = ps.amplitude_A * e + ps.offset_A
            grad = np.array([e, ps.amplitude_A * e * dtp / ps.time_constant_s**2, 1.0])
            u_before = math.sqrt(max(float(grad @ ps._cov @ grad), 0.0))
        else:
            lo = plats[j - 1][1] if j > 0 else 0
            before = i[lo:s.first + 1]
            before = before[np.isfinite(before)]
            if before.size >= min_samples:
                tail = before[-min(before.size, 20):]
                i_before, u_before = float(np.mean(tail)), float(np.std(tail, ddof=1) / math.sqrt(tail.size))
            else:
                i_before, u_before = 0.0, 0.0
                if j == 0:
                    notes.append(f"the record starts at the first switch ({s.time_s:.4g} s): the actuator is "
                                 "assumed at rest before it (current 0)")
        dV = s.after_V - s.before_V
        jump = a_ + b_ - i_before
        u_jump = math.sqrt(max(cov[0, 0] + cov[2, 2] + 2 * cov[0, 2], 0.0) + u_before**2)
        u_tau = math.sqrt(max(cov[1, 1], 0.0))
        cov_tau_jump = cov[1, 0] + cov[1, 2]
        dt_switch = (float(t[s.first + 1] - t[s.first]) / math.sqrt(12.0)) if not s.resolved else 0.0
        seg = RCSegment(s.time_s, float(t[sel[-1]]), s.after_V, dV, int(sel.size), float(a_), float(tau), u_tau,
                        float(b_), math.sqrt(max(cov[2, 2], 0.0)), float(i_before), float(jump), u_jump,
                        timing_uncertainty_s=dt_switch, _cov=cov)
        G = jump / dV - g_leak                       # 1 / R
        if G > 0 and dV != 0:
            R = 1.0 / G
            uR = R * R * (u_jump / abs(dV))
            C = tau / R                               # = tau * G
            # C = tau (jump/dV - g): d C / d tau = G, d C / d jump = tau / dV
            varC = (G * u_tau) ** 2 + (tau / dV * u_jump) ** 2 + 2 * G * tau / dV * cov_tau_jump
            seg.resistance_ohm, seg.resistance_uncertainty_ohm = R, uR
            seg.capacitance_F, seg.capacitance_uncertainty_F = C, math.sqrt(max(varC, 0.0))
        else:
            notes.append(f"half period after {s.time_s:.4g} s: the current jump {jump:.3g} A has the wrong sign "
                         f"for the voltage step {dV:+.3g} V")
        y = i[sel]
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        seg.r_squared = 1.0 - float(np.sum(res**2)) / ss_tot if ss_tot > 0 else math.nan
        sig_n = noise_sigma(y)
        rms = float(np.sqrt(np.mean(res**2)))
        seg.residual_to_noise = rms / sig_n if sig_n > 0 else (0.0 if rms == 0 else math.inf)
        r0 = res - res.mean()
        den = float(np.sum(r0 * r0))
        seg.residual_autocorrelation = float(np.sum(r0[1:] * r0[:-1]) / den) if den > 0 else 0.0
        seg.end_current_A = float(seg.current_A(np.array([seg.t_end_s]))[0])
        segments.append(seg)
        prev = (j, seg)
    good = [s for s in segments if math.isfinite(s.resistance_ohm)]
    if not good:
        raise MeasurementError(f"{where}: no half period gave a positive resistance (check the sign of the "
                               "current: positive voltage must drive positive current into the actuator)")
    R, uR = _weighted_mean(np.array([s.resistance_ohm for s in good]), np.array([s.resistance_uncertainty_ohm for s in good]))
    C, uC = _weighted_mean(np.array([s.capacitance_F for s in good]), np.array([s.capacitance_uncertainty_F for s in good]))
    tau, utau = _weighted_mean(np.array([s.time_constant_s for s in good]),
                               np.array([s.time_constant_uncertainty_s for s in good]))
    rel_timing = float(np.median([s.timing_uncertainty_s / s.time_constant_s for s in good]))
    if rel_timing > 0:
        uR = math.hypot(uR, R * rel_timing)
        uC = math.hypot(uC, C * rel_timing)
        notes.append(f"switch instants known to one sample interval: systematic {100 * rel_timing:.2g} % "
                     "included in the R and C uncertainties")
    r2_min = min(s.r_squared for s in good)
    rtn = float(np.median([s.residual_to_noise for s in good]))
    ac = float(np.median([s.residual_autocorrelation for s in good]))
    looks = bool(r2_min >= 0.99 and (rtn <= 1.5 or ac <= 0.5))
    if not looks:
        notes.append(f"the current does not look like single-RC charging (min R^2 = {r2_min:.4f}, residual RMS = "
                     f"{rtn:.3g} x noise, residual autocorrelation {ac:.2f}): several time constants "
                     "(sheet resistance, ion diffusion)? use the full-model fit")
    end_rel = [abs(s.end_current_A - s.offset_A) / abs(s.current_jump_A) for s in good if s.current_jump_A]
    returns = bool(end_rel and max(end_rel) < 0.05)
    if not returns and end_rel:
        notes.append(f"the current has not decayed by the end of the half periods (up to {100 * max(end_rel):.2g} % "
                     "of its jump): the half period is short compared with RC")
    return RCResult(R, uR, C, uC, tau, utau, use_offset, rcc, rcc_u, rcc_lower, looks, returns, segments, notes,
                    m.source, m)


# ===================================================================== coupling (eqs. 3.2-3.3)
@dataclass
class CouplingSwing:
    """One peak-to-peak swing between the ends of two consecutive half periods."""

    t_from_s: float
    t_to_s: float
    charge_C: float
    charge_density_C_m3: float
    tip_displacement_m: float
    strain: float
    alpha_m3_C: float
    alpha_uncertainty_m3_C: float

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        return _jsonable(dict(self.__dict__))


@dataclass
class CouplingResult:
    """Strain-to-charge ratio alpha = dS / d(rho_c) (paper eqs. 3.2-3.3).

    ``strain`` is how the bending strain was computed: "arc" (eq. 3.3 as a fraction,
    eps_b = h v / (L^2 + v^2), exact for a circular arc) or "linear" (h v / L^2, the
    small-deflection limit, which matches the package's linear beam exactly).
    """

    alpha_m3_C: float
    alpha_uncertainty_m3_C: float
    alpha_regression_m3_C: float
    strain: str
    swings: list[CouplingSwing]
    notes: list[str]
    source: str = ""
    measurement: Measurement | None = field(default=None, repr=False)
    _series: dict = field(default_factory=dict, repr=False)

    def parameters(self) -> dict[str, float]:
        """The identified values under their parameter-file keys."""
        return {"strain_to_charge_m3_C": self.alpha_m3_C}

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("swings", "measurement", "_series")}
        d["method"] = "coupling"
        d["parameters"] = self.parameters()
        d["swings"] = [s.to_dict() for s in self.swings]
        return _jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        lines = [f"coupling identification (eqs. 3.2-3.3){' of ' + self.source if self.source else ''}: "
                 f"{len(self.swings)} peak-to-peak swings, strain '{self.strain}'",
                 f"  alpha = {_fmt_u(self.alpha_m3_C, self.alpha_uncertainty_m3_C, 'm^3/C')}",
                 f"  (all-sample regression of strain on charge density: {self.alpha_regression_m3_C:.5g} m^3/C)",
                 "  swing  from[s]   to[s]    dQ[mC]     drho[C/m^3]   dv[um]     d eps      alpha[m^3/C]"]
        for k, s in enumerate(self.swings):
            lines.append(f"  {k:5d}  {s.t_from_s:7.4g}  {s.t_to_s:7.4g}  {s.charge_C * 1e3:+9.4g}  {s.charge_density_C_m3:+12.5g}  "
                         f"{s.tip_displacement_m * 1e6:+9.4g}  {s.strain:+.4e}  {s.alpha_m3_C:.5g}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def plot(self, path: str | Path | None = None):
        """Charge density and strain against time, and strain against charge density."""
        from pyactuator.plotting import pyplot, save_figure

        plt = pyplot()
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        s = self._series
        if s:
            ax = axes[0]
            ax.plot(s["t_s"], s["rho_C_m3"] * 1e-6, color="C0")
            ax.set_xlabel("time [s]")
            ax.set_ylabel("charge density [MC/m^3]", color="C0")
            ax2 = ax.twinx()
            ax2.plot(s["t_s"], s["eps"] * 1e3, color="C1", lw=0.8)
            ax2.set_ylabel("bending strain [1e-3]", color="C1")
            ax.grid(True, alpha=0.3)
            axes[1].plot(s["rho_C_m3"] * 1e-6, s["eps"] * 1e3, ".", ms=2, color="0.5", label="samples")
            r = np.array([np.nanmin(s["rho_C_m3"]), np.nanmax(s["rho_C_m3"])])
            axes[1].plot(r * 1e-6, self.alpha_m3_C * r * 1e3, "C3-", label=f"alpha = {self.alpha_m3_C:.4g} m^3/C")
        axes[1].set_xlabel("charge density [MC/m^3]")
        axes[1].set_ylabel("bending strain [1e-3]")
        axes[1].legend(loc="best", fontsize=8)
        axes[1].grid(True, alpha=0.3)
        fig.tight_layout()
        if path is not None:
            save_figure(fig, path)
        return axes


def _end_value(t: np.ndarray, y: np.ndarray, idx: np.ndarray, at: float) -> tuple[float, float]:
    """Local linear fit of y over samples ``idx`` evaluated at ``at``; (value, standard error)."""
    ok = idx[np.isfinite(y[idx])]
    if ok.size == 0:
        return math.nan, math.nan
    if ok.size < 3:
        return float(np.mean(y[ok])), math.nan
    x = t[ok] - at
    A = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(A, y[ok], rcond=None)
    res = y[ok] - A @ coef
    s2 = float(res @ res) / max(ok.size - 2, 1)
    cov = s2 * np.linalg.inv(A.T @ A)
    return float(coef[0]), math.sqrt(max(cov[0, 0], 0.0))


def _bridge_nan(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    ok = np.isfinite(y)
    return y if ok.all() else np.interp(t, t[ok], y[ok])


def identify_coupling(measurement: Measurement, params, *, leakage_resistance_ohm: float | None = None,
                      strain: str = "arc", end_fraction: float = 0.1, jump_fraction: float = 0.05) -> CouplingResult:
    """Strain-to-charge ratio alpha from current and tip displacement under a square voltage.

    Paper section 3.3: alpha = dS / d(rho_c) (eq. 3.2), peak-to-peak.

    * Charge: the clamp current integrated from the first sample (trapezoid; missing
      samples bridged linearly), minus the leakage current V / R_cc when
      ``leakage_resistance_ohm`` (default: the parameter set's) is finite; charge
      density rho_c = Q / (L w h), the sample volume.
    * Strain: eps_b = h v / (L^2 + v^2) (eq. 3.3 as a fraction, not per cent; DESIGN.md
      section 2), or h v / L^2 with ``strain="linear"``.
    * Peaks: charge and displacement are extreme at the end of each half period (the
      beam is quasi-static there); each end value is a local linear fit over the last
      ``end_fraction`` of the half period's samples, evaluated at its last sample.
    * One alpha per swing between consecutive half-period ends; the result is their
      weighted mean, the uncertainty the larger of the propagated one and the spread
      over half periods.  With a single switch (a step), the swing from the state
      before the switch is used.
    * The charge moved during the sample interval that contains a switch is known only
      to |current jump| dt / sqrt(12) (the switch instant is unknown within dt); this
      systematic is added in quadrature.

    The "arc" reading (eq. 3.3) is exact for a circular arc; against the package's linear
    beam (tip v = kappa L^2 / 2) it is low by v^2 / L^2 (3e-4 for the paper's sample at
    +/-1.5 V), which ``strain="linear"`` avoids.

    ``params`` is an :class:`ActuatorParameters` (or a :class:`Geometry`).
    """
    m = measurement
    where = m.source or "measurement"
    if strain not in ("arc", "linear"):
        raise ParameterError(f"strain = {strain!r}: allowed: 'arc' (eq. 3.3), 'linear'")
    if m.current_A is None or m.tip_displacement_m is None or m.voltage_V is None:
        raise MeasurementError(f"{where}: identify coupling needs voltage_V, current_A and tip_displacement_m columns")
    g = _geometry(params)
    if leakage_resistance_ohm is None:
        leakage_resistance_ohm = (params.electrochemical.leakage_resistance_ohm
                                  if isinstance(params, ActuatorParameters) else math.inf)
    L, w, h = g.length_m, g.width_m, g.thickness_m
    t = m.t_s
    Q = m.charge_C(leakage_resistance_ohm)
    v = m.tip_displacement_m
    rho = Q / (L * w * h)

    def eps(x):
        return h * x / (L**2 + x**2) if strain == "arc" else h * x / L**2

    switches, plats = _plateaus(t, m.voltage_V, jump_fraction)
    if not switches:
        raise MeasurementError(f"{where}: no voltage switch found (identify coupling needs a square or step voltage)")
    notes: list[str] = []
    if math.isfinite(leakage_resistance_ohm):
        notes.append(f"leakage current V / {leakage_resistance_ohm:.4g} ohm subtracted from the current")
    durations = [t[b] - t[a] for (_, a, b) in plats[:-1]]
    full = float(np.median(durations)) if durations else math.inf
    ends = []   # (time, Q, uQ, v, uv)
    first_sw = switches[0]
    pre = np.arange(0, first_sw.first + 1)
    if pre.size:
        at = float(t[first_sw.first])
        n_end = max(3, int(round(end_fraction * pre.size)))
        qa, uqa = _end_value(t, Q, pre[-n_end:], at)
        va, uva = _end_value(t, v, pre[-n_end:], at)
        ends.append((at, qa, uqa, va, uva, "before the first switch"))
    for j, (s, a, b) in enumerate(plats):
        if j == len(plats) - 1 and durations and (t[b] - t[a]) < 0.8 * full:
            notes.append(f"last half period (from {s.time_s:.4g} s) ignored: the record ends after {t[b] - t[a]:.3g} s")
            continue
        idx = np.arange(a, b + 1)
        n_end = max(3, int(round(end_fraction * idx.size)))
        at = float(t[b])
        qa, uqa = _end_value(t, Q, idx[-n_end:], at)
        va, uva = _end_value(t, v, idx[-n_end:], at)
        ends.append((at, qa, uqa, va, uva, "end of half period"))
    swings: list[CouplingSwing] = []
    pairs = list(zip(ends[:-1], ends[1:]))
    if len(pairs) > 1 and ends[0][5] == "before the first switch":
        pairs = pairs[1:]           # peak-to-peak swings only; the rise from rest is half a swing
    for e0, e1 in pairs:
        dQ = e1[1] - e0[1]
        drho = dQ / (L * w * h)
        de = eps(e1[3]) - eps(e0[3])
        if drho == 0 or not math.isfinite(drho) or not math.isfinite(de):
            continue
        a_k = de / drho
        # propagate: d eps / dv ~ h / L^2 (both readings to first order)
        u_de = h / L**2 * math.sqrt(np.nan_to_num(e0[4]) ** 2 + np.nan_to_num(e1[4]) ** 2)
        u_drho = math.sqrt(np.nan_to_num(e0[2]) ** 2 + np.nan_to_num(e1[2]) ** 2) / (L * w * h)
        u_a = abs(a_k) * math.hypot(u_de / de if de else 0.0, u_drho / drho)
        swings.append(CouplingSwing(e0[0], e1[0], dQ, drho, e1[3] - e0[3], de, a_k, u_a))
    if not swings:
        raise MeasurementError(f"{where}: no complete half period to measure a peak-to-peak swing")
    alphas = np.array([s.alpha_m3_C for s in swings])
    sig = np.array([s.alpha_uncertainty_m3_C for s in swings])
    if np.all(sig > 0):
        alpha, u = _weighted_mean(alphas, sig)
    else:
        alpha = float(alphas.mean())
        u = float(alphas.std(ddof=1) / math.sqrt(alphas.size)) if alphas.size > 1 else math.nan
    # the charge moved within the sample interval of an (unresolved) switch is known only to
    # |current jump| dt / sqrt(12): a systematic common to every swing
    i_b = _bridge_nan(t, m.current_A)
    rel_sys = []
    for sw in swings:
        u2 = 0.0
        for s in switches:
            if sw.t_from_s < s.time_s <= sw.t_to_s and not s.resolved:
                u2 += (abs(i_b[s.last + 1] - i_b[s.first]) * (t[s.first + 1] - t[s.first]) / math.sqrt(12.0)) ** 2
        rel_sys.append(math.sqrt(u2) / abs(sw.charge_C))
    rel = float(np.median(rel_sys))
    if rel > 0:
        u = math.hypot(u, abs(alpha) * rel)
        notes.append(f"switch instants known to one sample interval: systematic {100 * rel:.2g} % of the "
                     "transferred charge included in the uncertainty")
    if alpha < 0:
        notes.append("the tip moves against the charge (alpha < 0): check the sign of the displacement channel; "
                     "|alpha| reported")
        alpha = -alpha
    ok = np.isfinite(v)
    e_all = eps(v[ok])
    r_all = rho[ok]
    A = np.column_stack([r_all, np.ones_like(r_all)])
    slope = float(np.linalg.lstsq(A, e_all, rcond=None)[0][0]) if r_all.size > 2 else math.nan
    series = {"t_s": t, "rho_C_m3": rho, "eps": eps(v)}
    return CouplingResult(alpha, u, abs(slope), strain, swings, notes, m.source, m, series)


# ===================================================================== stiffness (eqs. 3.4-3.5)
@dataclass
class StiffnessResult:
    """Flexure-test stiffness and Young's modulus (paper eqs. 3.4-3.5).

    E = 4 k l^3 / (w h^3) is the cantilever stiffness k = 3 E I / l^3 solved for E, with
    l the distance from the clamp to the probe.
    """

    stiffness_N_m: float
    stiffness_uncertainty_N_m: float
    intercept_N: float
    intercept_uncertainty_N: float
    r_squared: float
    curvature_t: float
    linear: bool
    young_modulus_Pa: float
    young_modulus_uncertainty_Pa: float
    load_position_m: float
    samples: int
    notes: list[str]
    source: str = ""
    displacement_m: np.ndarray | None = field(default=None, repr=False)
    force_N: np.ndarray | None = field(default=None, repr=False)

    def parameters(self) -> dict[str, float]:
        """The identified values under their parameter-file keys."""
        return {"young_modulus_Pa": self.young_modulus_Pa}

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("displacement_m", "force_N")}
        d["method"] = "stiffness"
        d["parameters"] = self.parameters()
        return _jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        lines = [f"stiffness identification (eqs. 3.4-3.5){' of ' + self.source if self.source else ''}: "
                 f"{self.samples} points, load at {self.load_position_m * 1e3:.4g} mm",
                 f"  k = {_fmt_u(self.stiffness_N_m, self.stiffness_uncertainty_N_m, 'N/m')}",
                 f"  E = {_fmt_u(self.young_modulus_Pa, self.young_modulus_uncertainty_Pa, 'MPa', 1e-6)}",
                 f"  intercept {self.intercept_N * 1e6:.3g} +/- {self.intercept_uncertainty_N * 1e6:.2g} uN, "
                 f"R^2 = {self.r_squared:.6f}, curvature t = {self.curvature_t:.2f} "
                 f"({'linear' if self.linear else 'NOT linear'})"]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def plot(self, path: str | Path | None = None):
        """Force against displacement with the fitted line, and the residuals."""
        from pyactuator.plotting import pyplot, save_figure

        plt = pyplot()
        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 6), gridspec_kw={"height_ratios": [2, 1]})
        x, F = self.displacement_m, self.force_N
        if x is not None:
            line = self.intercept_N + self.stiffness_N_m * x
            axes[0].plot(x * 1e6, F * 1e6, "o", label="measured")
            axes[0].plot(x * 1e6, line * 1e6, "-", label=f"k = {self.stiffness_N_m:.4g} N/m")
            axes[1].plot(x * 1e6, (F - line) * 1e6, "o")
        axes[0].set_ylabel("force [uN]")
        axes[0].set_title(f"E = {self.young_modulus_Pa / 1e6:.4g} +/- {self.young_modulus_uncertainty_Pa / 1e6:.2g} MPa",
                          fontsize=9)
        axes[0].legend(loc="best", fontsize=8)
        axes[1].set_ylabel("residual [uN]")
        axes[1].set_xlabel("displacement [um]")
        for ax in axes:
            ax.grid(True, alpha=0.3)
        if path is not None:
            save_figure(fig, path)
        return axes


def identify_stiffness(force_N, displacement_m=None, geometry=None, *, load_position_m: float | None = None,
                       geometry_uncertainty_m: Sequence[float] | None = None,
                       fit_intercept: bool = True) -> StiffnessResult:
    """Stiffness k and Young's modulus E from a force-displacement ramp (paper section 3.4).

    ``force_N`` and ``displacement_m`` are arrays (or pass a :class:`ForceDisplacement`
    as the first argument).  F = k v + F_0 is fitted by linear least squares (the
    intercept absorbs the probe's contact offset; ``fit_intercept=False`` forces F_0 = 0),
    with the standard error of k from the residuals.  Linearity: R^2, and the t-statistic
    of a quadratic term added to the fit (|t| > 3 means a significant curvature: beyond
    the linear range, or the probe slipping).  E = 4 k l^3 / (w h^3) (eq. 3.5) with l =
    ``load_position_m`` (default: the sample length) and w, h from ``geometry`` (a
    :class:`Geometry` or :class:`ActuatorParameters`); its uncertainty propagates the
    uncertainty of k and, optionally, ``geometry_uncertainty_m`` = (u_l, u_w, u_h):
    (u_E/E)^2 = (u_k/k)^2 + (3 u_l/l)^2 + (u_w/w)^2 + (3 u_h/h)^2.
    """
    source = ""
    if isinstance(force_N, ForceDisplacement):
        fd = force_N
        if geometry is None and displacement_m is not None:
            geometry = displacement_m
        force_N, displacement_m, source = fd.force_N, fd.displacement_m, fd.source
    if geometry is None:
        raise ParameterError("identify_stiffness needs the sample geometry (Geometry or ActuatorParameters)")
    g = _geometry(geometry)
    F = np.asarray(force_N, dtype=float).ravel()
    x = np.asarray(displacement_m, dtype=float).ravel()
    if F.size != x.size:
        raise MeasurementError(f"force has {F.size} samples but displacement has {x.size}")
    ok = np.isfinite(F) & np.isfinite(x)
    F, x = F[ok], x[ok]
    n = F.size
    nmin = 3 if fit_intercept else 2
    if n < nmin:
        raise MeasurementError(f"identify stiffness needs at least {nmin} force-displacement points, got {n}")
    if np.ptp(x) == 0:
        raise MeasurementError("identify stiffness: all displacements are equal")
    A = np.column_stack([x, np.ones_like(x)]) if fit_intercept else x[:, None]
    coef, *_ = np.linalg.lstsq(A, F, rcond=None)
    res = F - A @ coef
    dof = n - A.shape[1]
    notes: list[str] = []
    s2 = float(res @ res) / dof if dof > 0 else 0.0
    cov = s2 * np.linalg.inv(A.T @ A)
    k, uk = float(coef[0]), math.sqrt(max(cov[0, 0], 0.0))
    F0, uF0 = (float(coef[1]), math.sqrt(max(cov[1, 1], 0.0))) if fit_intercept else (0.0, 0.0)
    ss_tot = float(np.sum((F - F.mean()) ** 2)) if fit_intercept else float(np.sum(F**2))
    r2 = 1.0 - float(res @ res) / ss_tot if ss_tot > 0 else math.nan
    curv_t = 0.0
    if n >= A.shape[1] + 2:
        xc = (x - x.mean()) / np.ptp(x)
        A2 = np.column_stack([A, xc**2])
        c2, *_ = np.linalg.lstsq(A2, F, rcond=None)
        r2res = F - A2 @ c2
        s22 = float(r2res @ r2res) / (n - A2.shape[1])
        cov2 = s22 * np.linalg.inv(A2.T @ A2)
        curv_t = float(c2[-1] / math.sqrt(cov2[-1, -1])) if cov2[-1, -1] > 0 else (0.0 if c2[-1] == 0 else math.inf)
    else:
        notes.append("too few points to test the linearity with a quadratic term")
    linear = bool(abs(curv_t) <= 3.0 and (not math.isfinite(r2) or r2 >= 0.99))
    if not linear:
        notes.append(f"the force-displacement curve is not linear (quadratic-term t = {curv_t:.3g}, R^2 = {r2:.5f}): "
                     "use the initial, linear part of the ramp")
    if k <= 0:
        notes.append("the stiffness is not positive: check the signs of force and displacement")
    l = float(load_position_m) if load_position_m is not None else g.length_m
    if not (0 < l <= g.length_m * (1 + 1e-9)):
        raise ParameterError(f"load_position_m = {l!r}: must be in (0, length_m = {g.length_m!r}]")
    w, h = g.width_m, g.thickness_m
    E = 4.0 * k * l**3 / (w * h**3)
    rel2 = (uk / k) ** 2 if k else math.inf
    if geometry_uncertainty_m is not None:
        ul, uw, uh = (float(v) for v in geometry_uncertainty_m)
        rel2 += (3 * ul / l) ** 2 + (uw / w) ** 2 + (3 * uh / h) ** 2
    uE = abs(E) * math.sqrt(rel2)
    return StiffnessResult(k, uk, F0, uF0, r2, curv_t, linear, E, uE, l, n, notes, source, x, F)


# ===================================================================== damping (eqs. 3.6-3.7)
@dataclass
class DampingResult:
    """Decay rate gamma and pseudo period T_a of a free decay (paper eqs. 3.6-3.7).

    ``gamma_1_s`` is the chosen method's estimate ("cosine": least-squares fit of eq. 3.6
    to the whole decay; "peaks": least-squares line through ln|peak| against time, eq. 3.7
    over many peaks); both estimates are kept.  With a parameter set,
    ``damping_N_s_m2`` = xi = 2 rho A gamma (the model's viscous damping per length).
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
    _t: np.ndarray | None = field(default=None, repr=False)
    _v: np.ndarray | None = field(default=None, repr=False)
    _fit: np.ndarray | None = field(default=None, repr=False)

    @property
    def pseudo_frequency_Hz(self) -> float:
        """1 / T_a [Hz]."""
        return 1.0 / self.pseudo_period_s

    def model_m(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted eq. 3.6 (with its baseline) at times ``t_s`` [m]."""
        C, gam, om, ph, b0, b1 = self._fit
        x = np.asarray(t_s) - self.start_s
        return b0 + b1 * x + C * np.exp(-gam * x) * np.cos(om * x + ph)

    def parameters(self) -> dict[str, float]:
        """The identified values under their parameter-file keys."""
        return {"damping_N_s_m2": self.damping_N_s_m2} if math.isfinite(self.damping_N_s_m2) else {}

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        d = {k: v for k, v in self.__dict__.items() if not k.startswith("_")}
        d["estimator"] = d.pop("method")
        d["method"] = "damping"
        d["pseudo_frequency_Hz"] = self.pseudo_frequency_Hz
        d["parameters"] = self.parameters()
        return _jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        lines = [f"damping identification (eqs. 3.6-3.7){' of ' + self.source if self.source else ''}: "
                 f"{len(self.peak_times_s)} peaks, method '{self.method}'",
                 f"  gamma = {_fmt_u(self.gamma_1_s, self.gamma_uncertainty_1_s, '1/s')}",
                 f"    (cosine fit {_fmt_u(self.gamma_cosine_1_s, self.gamma_cosine_uncertainty_1_s, '1/s')}; "
                 f"peaks {_fmt_u(self.gamma_peaks_1_s, self.gamma_peaks_uncertainty_1_s, '1/s')})",
                 f"  T_a   = {_fmt_u(self.pseudo_period_s, self.pseudo_period_uncertainty_s, 'ms', 1e3)} "
                 f"(f_a = {self.pseudo_frequency_Hz:.4g} Hz, undamped {self.undamped_frequency_Hz:.4g} Hz, "
                 f"damping ratio {self.damping_ratio:.3g})"]
        if math.isfinite(self.damping_N_s_m2):
            lines.append(f"  xi    = {_fmt_u(self.damping_N_s_m2, self.damping_uncertainty_N_s_m2, 'N s/m^2')} "
                         "(= 2 rho A gamma)")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def plot(self, path: str | Path | None = None):
        """The decay with the fitted eq. 3.6 and the peaks; ln|peak| against time."""
        from pyactuator.plotting import pyplot, save_figure

        plt = pyplot()
        fig, axes = plt.subplots(2, 1, figsize=(8, 6.5))
        if self._t is not None:
            t, v = self._t, self._v
            axes[0].plot(t * 1e3, v * 1e6, ".", ms=2, color="0.5", label="measured")
            sel = t >= self.start_s
            axes[0].plot(t[sel] * 1e3, self.model_m(t[sel]) * 1e6, "C1-", lw=1, label="fit eq. 3.6")
            base = self._fit[4] + self._fit[5] * (self.peak_times_s - self.start_s)
            axes[0].plot(self.peak_times_s * 1e3, (self.peak_values_m + base) * 1e6, "rv", label="peaks")
            pk = np.abs(self.peak_values_m)
            axes[1].semilogy(self.peak_times_s * 1e3, pk * 1e6, "o", label="|peak|")
            tt = np.linspace(self.start_s, float(self.peak_times_s.max()) if pk.size else self.start_s, 50)
            axes[1].semilogy(tt * 1e3, abs(self._fit[0]) * np.exp(-self.gamma_1_s * (tt - self.start_s)) * 1e6, "C1-",
                             label=f"exp(-gamma t), gamma = {self.gamma_1_s:.4g} 1/s")
        axes[0].set_xlabel("time [ms]")
        axes[0].set_ylabel("tip displacement [um]")
        axes[0].legend(loc="best", fontsize=8)
        axes[1].set_xlabel("time [ms]")
        axes[1].set_ylabel("|peak - baseline| [um]")
        axes[1].legend(loc="best", fontsize=8)
        for ax in axes:
            ax.grid(True, alpha=0.3, which="both")
        fig.tight_layout()
        if path is not None:
            save_figure(fig, path)
        return axes


def _half_cycle_peaks(t: np.ndarray, y: np.ndarray, hyst: float, min_amp: float, half_window: int = 1):
    """Extrema of y, one per half cycle (sign changes with hysteresis).

    Each extremum is refined by a least-squares parabola over the ``half_window`` samples
    on either side of the largest sample (three points when 1): its vertex, unlike the
    largest noisy sample, is not biased away from zero by the noise.
    """
    times, vals = [], []
    n = y.size
    k = 0
    sign = 1.0 if y[0] >= 0 else -1.0
    while k < n:
        # scan the current half cycle until y crosses to the other side beyond -hyst
        j = k
        best = k
        while j < n and not (sign * y[j] < -hyst):
            if sign * y[j] > sign * y[best]:
                best = j
            j += 1
        if sign * y[best] < min_amp:
            break
        if j >= n and best >= n - 1 - half_window:
            break          # the last half cycle never closes and its extremum is at the record's end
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
        if sign * yb >= min_amp:
            times.append(tb)
            vals.append(yb)
        if j >= n:
            break
        k = j
        sign = -sign
    return np.array(times), np.array(vals)


def identify_damping(data, params: ActuatorParameters | None = None, *, start_s: float | None = None,
                     method: str = "cosine", min_peak_snr: float = 5.0) -> DampingResult:
    """Decay rate gamma and pseudo period of a free decay of the tip (paper section 3.4).

    ``data`` is a :class:`Measurement` (its ``tip_displacement_m``) or a pair (t_s, v_m).

    * Start: ``start_s``, or the largest excursion from the final value (median of the
      last 20 % of the record); for a flat hold before the release, its last sample.
    * Peaks: one extremum per half cycle (sign changes of v - baseline with a hysteresis
      of 3 noise sigmas), refined by a least-squares parabola over +/- T_a / 12 around
      the largest sample (the largest noisy sample itself is biased high), kept while
      |peak| > ``min_peak_snr`` x noise (noise from :func:`noise_sigma`).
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

    With ``params``: xi = 2 rho A gamma [N s/m^2] (DESIGN.md section 2, "Damping"), with
    the damping ratio gamma / omega_0 and omega_0 = sqrt(omega_a^2 + gamma^2).
    """
    from scipy.optimize import curve_fit

    if method not in ("cosine", "peaks"):
        raise ParameterError(f"method = {method!r}: allowed: 'cosine', 'peaks'")
    source = ""
    if isinstance(data, Measurement):
        if data.tip_displacement_m is None:
            raise MeasurementError(f"{data.source or 'measurement'}: identify damping needs a tip_displacement_m column")
        t_all, v_all, source = data.t_s, data.tip_displacement_m, data.source
    else:
        try:
            t_all, v_all = (np.asarray(a, dtype=float).ravel() for a in data)
        except (TypeError, ValueError):
            raise ParameterError("identify_damping: data must be a Measurement or a pair (t_s, v_m)") from None
    where = source or "free decay"
    ok = np.isfinite(v_all) & np.isfinite(t_all)
    t, v = t_all[ok], v_all[ok]
    if t.size < 20:
        raise MeasurementError(f"{where}: {t.size} displacement samples; a free decay needs at least 20")
    notes: list[str] = []
    sigma = noise_sigma(v)
    final = float(np.median(v[-max(5, v.size // 5):]))
    y = v - final
    if start_s is None:
        kmax = int(np.argmax(np.abs(y)))
        sgn = math.copysign(1.0, y[kmax])
        k0 = kmax
        thr = abs(y[kmax]) - 3 * sigma
        while k0 + 1 < y.size and sgn * y[k0 + 1] >= thr and sgn * y[k0 + 1] > 0 and k0 - kmax < y.size // 4:
            k0 += 1
        if k0 - kmax > 10:
            notes.append(f"flat hold of {t[k0] - t[kmax]:.3g} s before the release: decay taken from {t[k0]:.4g} s")
        else:
            k0 = kmax
    else:
        k0 = int(np.searchsorted(t, float(start_s)))
        if k0 >= t.size - 10:
            raise ParameterError(f"start_s = {start_s!r}: too close to the end of the record ({t[-1]!r} s)")
    t0 = float(t[k0])
    tt, yy = t[k0:], y[k0:]
    amp0 = abs(yy[0])
    if not (amp0 > min_peak_snr * sigma):
        raise MeasurementError(f"{where}: the decay amplitude {amp0:.3g} m is not above {min_peak_snr:g} x the noise "
                               f"({sigma:.3g} m)")
    pt, pv = _half_cycle_peaks(tt, yy, 3 * sigma, min_peak_snr * sigma)
    if pt.size >= 2:
        dt = float(np.median(np.diff(tt)))
        hw = max(1, int(round(2 * np.median(np.diff(pt)) / 12 / dt)))
        pt, pv = _half_cycle_peaks(tt, yy, 3 * sigma, min_peak_snr * sigma, hw)
    if pt.size < 2:
        raise MeasurementError(f"{where}: fewer than 2 peaks above {min_peak_snr:g} x noise: no oscillation to "
                               "measure (overdamped, or too slow sampling)")

    def peak_fit(times, vals):
        lv = np.log(np.abs(vals))
        wts = (np.abs(vals) / max(sigma, 1e-300)) ** 2
        A = np.column_stack([np.ones_like(times), times - t0])
        W = np.diag(wts)
        covm = np.linalg.inv(A.T @ W @ A)
        coef = covm @ A.T @ W @ lv
        if times.size > 2:
            r = lv - A @ coef
            chi2 = float(r @ W @ r) / (times.size - 2)
            covm = covm * max(chi2, 1.0)
        g_ = -float(coef[1])
        ug_ = math.sqrt(max(covm[1, 1], 0.0))
        j = np.arange(times.size)
        if times.size > 2:
            pc, pcov = np.polyfit(j, times, 1, cov=True)
            Ta_, uTa_ = 2 * float(pc[0]), 2 * math.sqrt(max(pcov[0, 0], 0.0))
        else:
            Ta_, uTa_ = 2 * float(times[1] - times[0]), math.nan
        return g_, ug_, Ta_, uTa_, math.exp(coef[0])

    g_pk, ug_pk, Ta, uTa, c_pk = peak_fit(pt, pv)
    if not (g_pk > 0):
        notes.append("the peaks do not decay: not a free decay?")
    # cosine fit window: until the envelope is below the noise, at least 3 pseudo periods
    env_end = (math.log(max(c_pk, 1e-300) / max(sigma, 1e-300)) / g_pk) if g_pk > 0 and sigma > 0 else tt[-1] - t0
    t_end = t0 + max(1.5 * env_end, 3 * Ta)
    sel = tt <= t_end
    if sel.sum() < 10:
        sel = slice(None)
    x = tt[sel] - t0
    yw = yy[sel]

    def f(xx, C, gam, om, ph, b0, b1):
        return b0 + b1 * xx + C * np.exp(-gam * xx) * np.cos(om * xx + ph)

    om0 = 2 * math.pi / Ta
    ph0 = math.atan2(-max(g_pk, 0.0), om0) if yy[0] >= 0 else math.atan2(-max(g_pk, 0.0), om0) + math.pi
    C0 = abs(yy[0]) / max(abs(math.cos(ph0)), 1e-3)
    fit = None
    try:
        popt, pcov = curve_fit(f, x, yw, p0=[C0, max(g_pk, 1e-3 / Ta), om0, ph0, 0.0, 0.0], maxfev=20000)
        if popt[0] < 0:
            popt[0] = -popt[0]
            popt[3] += math.pi
        fit = popt
        g_cos, ug_cos = float(popt[1]), math.sqrt(max(pcov[1, 1], 0.0))
        Ta_cos, uTa_cos = 2 * math.pi / popt[2], 2 * math.pi / popt[2] ** 2 * math.sqrt(max(pcov[2, 2], 0.0))
        r = yw - f(x, *popt)
        r2 = 1 - float(r @ r) / float(np.sum((yw - yw.mean()) ** 2))
    except (RuntimeError, ValueError) as exc:
        g_cos = ug_cos = Ta_cos = uTa_cos = r2 = math.nan
        notes.append(f"damped-cosine fit failed ({exc}); peaks estimate used")
        method = "peaks"
    if fit is None:
        fit = np.array([c_pk, g_pk, 2 * math.pi / Ta, 0.0, 0.0, 0.0])
    # peaks relative to the fitted baseline (the final value may drift)
    base = fit[4] + fit[5] * (tt - t0)
    hw = max(1, int(round(Ta / 12 / float(np.median(np.diff(tt))))))
    pt2, pv2 = _half_cycle_peaks(tt, yy - base, 3 * sigma, min_peak_snr * sigma, hw)
    if pt2.size and pt2[0] == tt[0] and math.isfinite(g_cos):
        # the start sample is a peak only when the decay starts at an extremum of eq. 3.6
        # (as after a release from rest); the fitted phase says where that extremum is:
        # d/dx [exp(-g x) cos(w x + phi)] = 0 at w x + phi = -atan(g / w) (mod pi)
        delta = (fit[3] + math.atan2(fit[1], fit[2]) + math.pi / 2) % math.pi - math.pi / 2
        if abs(delta) > math.pi / 12:
            pt2, pv2 = pt2[1:], pv2[1:]
    if pt2.size >= 2:
        pt, pv = pt2, pv2
        g_pk, ug_pk, Ta, uTa, _ = peak_fit(pt, pv)
    if pt.size < 4:
        notes.append(f"only {pt.size} peaks above {min_peak_snr:g} x noise: the beam is heavily damped; the "
                     "damped-cosine fit uses every sample of the decay")
    if method == "cosine":
        gam, ugam, Ta_out, uTa_out = g_cos, ug_cos, Ta_cos, uTa_cos
    else:
        gam, ugam, Ta_out, uTa_out = g_pk, ug_pk, Ta, uTa
    om_a = 2 * math.pi / Ta_out
    om_0 = math.sqrt(om_a**2 + gam**2)
    xi = uxi = math.nan
    if params is not None:
        rhoA = params.mechanical.density_kg_m3 * params.geometry.cross_section_m2
        xi, uxi = 2 * rhoA * gam, 2 * rhoA * ugam
    fit_full = np.array(fit, dtype=float)
    fit_full[4] += final
    return DampingResult(gam, ugam, Ta_out, uTa_out, method, g_cos, ug_cos, g_pk, ug_pk, gam / om_0,
                         om_0 / (2 * math.pi), xi, uxi, pt, pv, t0, sigma, r2, notes, source,
                         t, v, fit_full)


def simulate_release(params: ActuatorParameters, t_s: np.ndarray, tip_force_N: float = 1e-4,
                     cells: int = 10) -> Measurement:
    """Free decay of the cantilever released at t = 0 from the static deflection under a tip force.

    Exact modal solution of the finite-difference beam (:class:`pyactuator.model.beam.Beam`,
    every mode decaying at gamma = xi / (2 rho A)): each mode starts at its static value
    with zero velocity, q(t) = q0 (l+ e^(l- t) - l- e^(l+ t)) / (l+ - l-),
    l+- = -gamma +- sqrt(gamma^2 - omega^2).  Returns a Measurement with the tip
    displacement (no voltage, no current), the synthetic record of paper fig. 10b.
    """
    from pyactuator.model.beam import Beam

    t = np.asarray(t_s, dtype=float)
    beam = Beam(params.geometry, params.mechanical, int(cells))
    f = np.zeros(beam.cells)
    f[-1] = float(tip_force_N)
    v0 = beam.static_displacement(nodal_force_N=f)[1:]
    omega, phi = beam.modes
    q0 = phi.T @ (beam.mass_diagonal * v0)
    g = beam.decay_rate_1_s
    root = np.sqrt(g**2 - omega.astype(complex) ** 2)
    root = np.where(np.abs(root) < 1e-9 * np.maximum(omega, 1.0), 1e-6 * np.maximum(omega, 1.0), root)
    lp, lm = -g + root, -g - root
    Q = q0[:, None] * (lp[:, None] * np.exp(np.outer(lm, t)) - lm[:, None] * np.exp(np.outer(lp, t))) / (lp - lm)[:, None]
    tip = np.real(phi[-1] @ Q)
    meta = {"parameters": params.name, "cells": cells, "record": f"free decay after release from a tip force "
            f"{tip_force_N:g} N (static tip deflection {v0[-1]:.6g} m)"}
    return Measurement(t, None, None, tip, {}, meta, [], "")
