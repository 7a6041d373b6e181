"""Features of a residual described in words, each naming the effects it points at."""

from __future__ import annotations

import math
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
    return (p.electrochemical.through_resistance_ohm + p.flat()["contact_resistance_ohm"]) * p.electrochemical.capacitance_F


def _switch_aligned_mean(y: np.ndarray, segs, sign_of) -> tuple[np.ndarray, int]:
    """Mean over half periods of sign * y, aligned at the first sample after the switch."""
    L = min(b - a for _, a, b in segs) + 1
    acc = np.zeros(L)
    cnt = np.zeros(L)
    for s, a, b in segs:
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

    T = float(tt[-1])
    try:
        p1, c1 = curve_fit(f1, tt, y, p0=[0.5 * end, y[0], tau0], sigma=sig, absolute_sigma=True, maxfev=5000,
                           bounds=([-np.inf, -np.inf, 0.01 * tau0], [np.inf, np.inf, 1e3 * T]))
        p2, c2 = curve_fit(f2, tt, y, p0=[0.5 * end, y[0], tau0, 0.1 * y[0], 3 * tau0], sigma=sig,
                           absolute_sigma=True, maxfev=20000,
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


def residual_features(measurements, fit, outside_fit=None, outside: bool = True) -> list[Feature]:
    """Features of the residual of ``fit`` (normally the baseline) in words (module docstring, point 8).

    Each is reported only when its statistic exceeds ``FEATURE_Z`` standard errors.  The
    features that point at no built-in effect (a drift, a periodic disturbance) are computed
    on ``outside_fit`` when given (the chosen model: what its effects do not explain), else
    on ``fit``; ``outside=False`` skips them (diagnose does when the chosen model's residual
    is consistent with the noise).
    """
    meas = _as_list(measurements)
    feats: list[Feature] = []
    tau = _tau_fit(fit.model)
    R = fit.model.effective_params.electrochemical.through_resistance_ohm
    # ---------------------------------------------------------------- per-file current features
    peak_d, peak_m, peak_sig = [], [], []
    early1, early2, n1, n2, sig_i = [], [], 0, 0, []
    tails = []
    lag_rows = []
    charge_rows = []
    disp_rows = []
    dt_all = []
    for j, m in enumerate(meas):
        segs, half = _half_periods(m)
        if not segs:
            continue
        dt = float(np.median(np.diff(m.t_s)))
        dt_all.append(dt)
        ch = m.channels()
        mo = fit.model_outputs[j]
        sig = _long_run_sigma(fit, j)          # means over many samples: the long-run noise sigma
        if "current_A" in ch:
            y, ym, s_i = ch["current_A"], mo["current_A"], sig["current_A"]
            sig_i.append(s_i)
            d = y - ym
            for s, a, b in segs:
                step = s.after_V - s.before_V
                sgn = math.copysign(1.0, step)
                if np.isfinite(y[a]):
                    peak_d.append(sgn * y[a] / abs(step))
                    peak_m.append(sgn * ym[a] / abs(step))
                    peak_sig.append(s_i / abs(step))
                tt = m.t_s[a:b + 1] - m.t_s[a]
                w1 = tt < tau / 3
                w2 = (tt >= tau / 3) & (tt < 2 * tau)
                seg = sgn * d[a:b + 1]
                early1.append(float(np.nansum(seg[w1])))
                early2.append(float(np.nansum(seg[w2])))
                n1 += int(np.isfinite(seg[w1]).sum())
                n2 += int(np.isfinite(seg[w2]).sum())
            # plateau and slow tail: exponential fits of the folded current per volt of step
            def per_volt(sw):
                return math.copysign(1.0, sw.after_V - sw.before_V) / abs(sw.after_V - sw.before_V)

            alike = _same_size_half_periods(segs)
            if alike:
                fy, nh = _switch_aligned_mean(y, alike, per_volt)
                step_V = float(np.mean([abs(sw.after_V - sw.before_V) for sw, _, _ in alike]))
                level_V = float(np.mean([abs(sw.after_V) for sw, _, _ in alike]))
                fits = _tail_fits(np.arange(fy.size) * dt, fy, s_i / step_V / math.sqrt(max(nh, 1)), tau)
                if fits is not None:
                    tails.append((fits, step_V, level_V, nh, m.source or f"file {j}"))
        # ------------------------------------------------------------ displacement vs charge lag
        disp_name = "tip_displacement_m" if "tip_displacement_m" in ch else next(
            (c for c in ch if c.startswith("displacement_m@")), None)
        if "current_A" in ch and disp_name is not None:
            from scipy.integrate import cumulative_trapezoid

            y = np.nan_to_num(ch["current_A"])
            v = ch[disp_name]
            ym, vm = mo["current_A"], mo[disp_name]
            for s, a, b in segs:
                tt = m.t_s[a - 1:b + 1]
                row = []
                for cur, disp in ((y, v), (ym, vm)):
                    q = cumulative_trapezoid(cur[a - 1:b + 1], tt, initial=0.0)
                    dd = disp[a - 1:b + 1] - disp[a - 1]
                    t50q = _t50(tt, q)
                    t50v = _t50(tt, dd)
                    row.append(t50v - t50q)
                lag_rows.append(row)
        # ------------------------------------------------------------ amplitude dependence
        amp = float(np.median([abs(s.after_V) for s, _, _ in segs]))
        for cname, rows in (("current_A", charge_rows), (disp_name, disp_rows)):
            if cname is None or cname not in ch:
                continue
            yy, yyM = ch[cname], mo[cname]
            vals, valsM, errs = [], [], []
            for s, a, b in segs:
                step = s.after_V - s.before_V
                if cname == "current_A":
                    from scipy.integrate import trapezoid

                    seg, segM = np.nan_to_num(yy[a - 1:b + 1]), yyM[a - 1:b + 1]
                    tt = m.t_s[a - 1:b + 1]
                    vals.append(trapezoid(seg, tt) / step)
                    valsM.append(trapezoid(segM, tt) / step)
                    errs.append(sig["current_A"] * dt * math.sqrt(seg.size) / abs(step))
                else:
                    k = max(3, (b - a + 1) // 10)
                    sw = (np.nanmean(yy[b - k + 1:b + 1]) - yy[a - 1]) / step
                    swM = (np.mean(yyM[b - k + 1:b + 1]) - yyM[a - 1]) / step
                    vals.append(sw)
                    valsM.append(swM)
                    errs.append(sig[cname] * math.sqrt(1 + 1 / k) / abs(step))
            rows.append((amp, float(np.mean(vals)), float(np.mean(valsM)),
                         float(np.sqrt(np.sum(np.square(errs)))) / len(errs), m.source or f"file {j}"))
    # ---------------------------------------------------------------- plateau current and slow tail
    best_tail, best_plateau = None, None
    plateaus = []
    for fits, step_V, level_V, nh, src in tails:
        gain = fits["chi_one"] - fits["chi_two"]
        B2, t2 = fits["two"][3], fits["two"][4]
        t1 = fits["two"][2]
        z_tail = math.sqrt(max(gain, 0.0))          # likelihood-ratio: chi^2 gain of 2 parameters
        t_max = fits["t_max"]
        if z_tail >= FEATURE_Z and t2 > 1.5 * t1 and B2 > 0 and t2 < 0.5 * t_max:
            if best_tail is None or z_tail > best_tail[0]:
                best_tail = (z_tail, fits, src)
        else:
            P, sP = fits["one"][0], fits["one_err"][0]
            z = P / sP if sP > 0 else 0.0
            # the plateau means something only when one exponential to a plateau describes the fold
            good = fits["chi_one"] <= fits["n"] + FEATURE_Z * math.sqrt(2.0 * fits["n"])
            if good:
                plateaus.append((P, sP))
            if good and abs(z) >= FEATURE_Z and (best_plateau is None or abs(z) > abs(best_plateau[0])):
                best_plateau = (z, fits, step_V, level_V, src)
    if best_plateau is not None and len(plateaus) >= 2:
        # a leakage current is proportional to the drive: the plateau per volt must agree across files
        P_ = np.array([p for p, _ in plateaus])
        w_ = 1.0 / np.square([e for _, e in plateaus])
        mean = float(np.sum(w_ * P_) / np.sum(w_))
        chi = float(np.sum(w_ * (P_ - mean) ** 2))
        dof = len(plateaus) - 1
        if chi > dof + FEATURE_Z * math.sqrt(2.0 * dof):
            best_plateau = None
    if best_tail is not None:
        z_tail, fits, src = best_tail
        t1, t2, st2 = fits["two"][2], fits["two"][4], fits["two_err"][4]
        known = math.isfinite(st2) and st2 < 0.5 * t2
        where = f" ({src})" if len(meas) > 1 else ""
        effs = ["ion_diffusion"]
        feats.append(Feature(
            "slow_tail",
            f"slow tail: after the RC decay (time constant {t1:.3g} s) the measured current{where} decays with a "
            + (f"second, longer time constant of ~{t2:.3g} s (+/- {st2:.2g} s)" if known else
               f"second, longer time constant (> {1.5 * t1:.2g} s; not resolved within a half period)")
            + f"; one exponential to a plateau leaves chi^2 larger by {fits['chi_one'] - fits['chi_two']:.0f} "
            f"({z_tail:.0f} sigma): a second, slower charging path (ion_diffusion)",
            effs, float(t2), "s", float(z_tail), _signatures(effs)))
    elif best_plateau is not None:
        z, fits, step_V, level_V, src = best_plateau
        P = fits["one"][0]
        where = f" ({src})" if len(meas) > 1 else ""
        end_uA = fits["end"] * step_V * 1e6
        plateau = P * step_V        # P is per volt of step; the plateau is in the direction of the level
        if P > 0:
            effs = ["leakage"]
            feats.append(Feature(
                "end_current",
                f"the current does not return to zero at the end of half periods{where}: it decays to a plateau "
                f"of {plateau * 1e6:.3g} uA at the +/-{level_V:.3g} V level (V / I = {level_V / plateau:.3g} ohm; "
                f"mean {end_uA:.3g} uA over the last 10 % of the half periods, RC tail included; {z:.0f} sigma): "
                "a steady current through the membrane (leakage)",
                effs, float(plateau), "A", float(z), _signatures(effs)))
        else:
            feats.append(Feature(
                "end_current",
                f"the current overshoots zero at the end of half periods{where}: it decays to "
                f"{plateau * 1e6:.3g} uA, against the drive level ({-z:.0f} sigma)",
                [], float(plateau), "A", float(z), {}))
    # ---------------------------------------------------------------- peak current
    if peak_d:
        pd_, pm_ = float(np.mean(peak_d)), float(np.mean(peak_m))
        err = float(np.sqrt(np.sum(np.square(peak_sig)))) / len(peak_sig)
        z = (pd_ - pm_) / err if err > 0 else 0.0
        rel = pd_ / pm_ - 1.0 if pm_ else math.nan
        if abs(z) >= FEATURE_Z and abs(rel) > 0.005:
            lower = rel < 0
            effs = ["contact_resistance", "surface_resistance"] if lower else []
            feats.append(Feature(
                "peak_current",
                f"peak current (first sample after each switch) is {abs(rel) * 100:.2g} % "
                f"{'lower' if lower else 'higher'} than the fitted model's: {pd_ * 1e3:.4g} against "
                f"{pm_ * 1e3:.4g} mA per volt of step (1/R_fit = {1e3 / R:.4g} mA/V; {abs(z):.0f} sigma)"
                + (": a resistance in series with the double layer that the fit cannot place (contact or "
                   "surface resistance)" if lower else ""),
                effs, rel, "", float(z), _signatures(effs)))
    # ---------------------------------------------------------------- early decay shape
    if n1 and n2 and sig_i:
        s_i = float(np.mean(sig_i))
        m1, m2 = float(np.sum(early1) / n1), float(np.sum(early2) / n2)
        z1, z2 = m1 / (s_i / math.sqrt(n1)), m2 / (s_i / math.sqrt(n2))
        if z1 <= -FEATURE_Z and z2 >= FEATURE_Z:
            effs = ["surface_resistance", "contact_resistance"]
            feats.append(Feature(
                "early_decay",
                f"the early decay is not one exponential: the measured current falls faster than the model's "
                f"right after the switch ({m1 * 1e6:.3g} uA over the first {tau / 3:.2g} s, {z1:.0f} sigma) and "
                f"more slowly afterwards ({m2 * 1e6:+.3g} uA from {tau / 3:.2g} to {2 * tau:.2g} s, {z2:.0f} sigma): "
                "resistance distributed along or in series with the electrodes (surface or contact resistance), unless "
                "the baseline bends this way to fit another missing effect",
                effs, m1, "A", float(min(abs(z1), z2)), _signatures(effs)))
        elif z1 >= FEATURE_Z and z2 <= -FEATURE_Z:
            feats.append(Feature(
                "early_decay",
                f"the early decay is not one exponential: the measured current stays above the model's right "
                f"after the switch ({m1 * 1e6:+.3g} uA over the first {tau / 3:.2g} s) and falls below it later "
                f"({m2 * 1e6:.3g} uA from {tau / 3:.2g} to {2 * tau:.2g} s)",
                [], m1, "A", float(min(z1, -z2)), {}))
    # ---------------------------------------------------------------- displacement lag
    if len(lag_rows) >= 2:
        L = np.asarray(lag_rows)
        dl = L[:, 0] - L[:, 1]
        ok = np.isfinite(dl)
        if ok.sum() >= 2:
            mean = float(np.mean(dl[ok]))
            se = float(np.std(dl[ok], ddof=1) / math.sqrt(ok.sum()))
            dtm = float(np.median(dt_all))
            se = max(se, dtm / math.sqrt(12 * ok.sum()))
            z = mean / se
            if abs(z) >= FEATURE_Z and abs(mean) > 2 * dtm:
                if mean > 0:
                    effs = ["strain_lag"]
                    text = (f"displacement lags charge by ~{mean:.3g} s beyond the model (half-rise of the displacement "
                            f"after the half-rise of the delivered charge; model lag {np.nanmean(L[:, 1]):.3g} s, "
                            f"{z:.0f} sigma): the strain follows the charge with a delay (strain_lag)")
                else:
                    effs = ["leakage"]
                    text = (f"displacement leads the delivered charge by ~{-mean:.3g} s beyond the model ({-z:.0f} "
                            "sigma): part of the charge keeps flowing without straining (leakage)")
                feats.append(Feature("displacement_lag", text, effs, mean, "s", float(z), _signatures(effs)))
    # ---------------------------------------------------------------- amplitude dependence
    for rows, what, unit_scale, unit, effs in ((charge_rows, "charge per volt of step in a half period", 1e3, "mC/V",
                                                ["nonlinear_capacitance"]),
                                               (disp_rows, "displacement swing per volt", 1e6, "um/V",
                                                ["large_deflection", "nonlinear_capacitance"])):
        amps = sorted({round(r[0], 6) for r in rows})
        if len(amps) < 2:
            continue
        lo = [r for r in rows if round(r[0], 6) == amps[0]]
        hi = [r for r in rows if round(r[0], 6) == amps[-1]]
        vd = np.mean([r[1] for r in hi]) - np.mean([r[1] for r in lo])
        vm = np.mean([r[2] for r in hi]) - np.mean([r[2] for r in lo])
        err = math.hypot(np.mean([r[3] for r in hi]), np.mean([r[3] for r in lo]))
        ref = np.mean([r[1] for r in lo])
        z = (vd - vm) / err if err > 0 else 0.0
        if abs(z) >= FEATURE_Z and ref:
            if what.startswith("displacement") and any(f.name == "amplitude_dependence" for f in feats):
                effs = ["nonlinear_capacitance"]
            feats.append(Feature(
                "amplitude_dependence" if what.startswith("charge") else "amplitude_dependence_displacement",
                f"shape depends on amplitude: the {what} is {np.mean([r[1] for r in lo]) * unit_scale:.4g} {unit} at "
                f"{amps[0]:g} V and {np.mean([r[1] for r in hi]) * unit_scale:.4g} {unit} at {amps[-1]:g} V "
                f"({100 * vd / ref:+.2f} %; the fitted linear model: {100 * vm / ref:+.2f} %; {abs(z):.0f} sigma)"
                + (": a voltage-dependent capacitance (nonlinear_capacitance)" if what.startswith("charge") else
                   (": sub-linear displacement at large amplitude (large_deflection)" if vd < 0 and
                    "large_deflection" in effs else "")),
                effs, float(vd / ref), "", float(z), _signatures(effs)))
    # ---------------------------------------------------------------- drift and periodic disturbance
    other = fit if outside_fit is None else outside_fit
    prefix = ""
    if other is not fit:
        prefix = f"after adding {', '.join(e for e in other.model.effect_names if e not in fit.model.effect_names)}: "
    if outside:
        feats += _drift_features(meas, other, prefix)
        feats += _periodic_features(meas, other, prefix)
    return feats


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
                f"{prefix}the {what} drifts relative to the model: {slope * span * scale:+.3g} {unit} over {span:.3g} s, "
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
    wrong model of the actuator leaves) is removed first; the periodogram of the rest,
    normalised by the noise, is searched above 3 / T for a bin that stands out from the
    noise floor (white noise: P / mean ~ Exp(1), so the largest of M bins exceeds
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
            n = z.size
            if okz.sum() < 64:
                continue
            z = np.where(okz, z - np.mean(z[okz]), 0.0)
            P = np.abs(np.fft.rfft(z)) ** 2 / okz.sum()
            f = np.fft.rfftfreq(n, dt)
            mask = f > 3.0 / (okz.sum() * dt)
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
                tt = m.t_s[okz]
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


