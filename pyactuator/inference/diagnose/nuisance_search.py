"""Which linear instrument terms a recording needs: mains lines and a drifting zero, by evidence.

Mains pick-up and a sensor's drifting zero are instrument, not physics
(:mod:`pyactuator.inference.fit.linear_nuisances`).  Left in, they make every residual test
fail and a slow physical candidate bend to a trend.  So after the baseline fit, on its
whitened residual, per channel (pooled over files):

* **lines**: for each mains harmonic h f0 (f0 = 50 and 60 Hz, h = 1 .. :data:`HARMONICS`),
  the frequency within +/- :data:`LINE_SEARCH_HZ` that captures most of the residual's
  power (a DAQ clock is not exact), on the real time stamps (so a line above the Nyquist
  frequency is found where it folds); taken when it lowers the BIC by more than
  :data:`NUISANCE_DELTA_BIC` counting three parameters (sine, cosine, frequency) *and*
  its gain is :data:`LINE_CONTRAST` times that of lines 1-3 Hz away (a missing effect's
  misfit is broad: it has power at every frequency).  A line that folds to within 3 / T of
  zero frequency is left to the offset and the drift; a harmonic that folds onto one
  already tried is not tried twice.
* **drift** (displacement channels: a sensor's zero): Legendre polynomials P_1 .. P_d of
  the time, d up to :data:`MAX_DRIFT_ORDER`, the order by the same BIC rule.  The
  current's zero is not given a drift: a slow trend of the current is a physical change
  (a through resistance or capacitance drifting), which the diagnosis must not absorb.

The gain is computed at a fit's physics with the terms profiled (a linear projection: no
refit per trial).  Lines are searched once, on the baseline (:func:`search_lines`); a
drift can also be a physical misfit, so :func:`search_drift` proposes it and the diagnosis
weighs it as a candidate against the physical ones at every step.  Cost: O(n) per trial
frequency.
"""

from __future__ import annotations

import math

import numpy as np

from pyactuator.inference.fit.linear_nuisances import LinearNuisances, nuisance_columns

__all__ = ["search_lines", "search_drift", "HARMONICS", "MAX_DRIFT_ORDER", "NUISANCE_DELTA_BIC", "LINE_SEARCH_HZ"]

#: Mains harmonics tried (of 50 and 60 Hz).
HARMONICS = 3
#: Highest drift order tried.
MAX_DRIFT_ORDER = 2
#: A term is taken when it lowers the BIC by more than this.
NUISANCE_DELTA_BIC = 10.0
#: A line's gain must exceed this many times the median gain of lines 1-3 Hz away (a line,
#: not a broad misfit that has power at every frequency).
LINE_CONTRAST = 10.0
#: Half-width of the frequency search around each mains harmonic [Hz].
LINE_SEARCH_HZ = 0.3


def _gain(parts: list[tuple], columns) -> float:
    """chi^2 removed by profiling ``columns(t)`` (raw, per file) off the whitened residuals
    ``parts`` = [(t, whitened residual, noise, offset basis Q0)], on top of the offset."""
    total = 0.0
    for t, w, noise, Q0 in parts:
        Xw = noise.whiten(columns(t))
        if Q0 is not None:
            Xw = Xw - Q0 @ (Q0.T @ Xw)
        Q, R = np.linalg.qr(Xw)
        keep = np.abs(np.diag(R)) > 1e-8 * max(float(np.max(np.abs(np.diag(R)))), 1e-300)
        if keep.any():
            Q = Q[:, keep]
            c = Q.T @ w
            total += float(c @ c)
    return total


def _channel_parts(fit, channel: str) -> list[tuple]:
    out = []
    for m, w, noise in zip(fit.measurements, fit.whitened_residuals, fit.noise):
        if channel not in w:
            continue
        y = m.channels()[channel]
        mk = np.isfinite(y)
        one = noise[channel].whiten(np.ones(int(mk.sum())))
        Q0 = (one / np.linalg.norm(one))[:, None]
        out.append((m.t_s[mk], np.asarray(w[channel], dtype=float), noise[channel], Q0))
    return out


def _folds_to_zero(f: float, fs: float, span_s: float) -> bool:
    alias = abs(f - fs * round(f / fs))
    return alias < 3.0 / span_s


def _line_gain(parts, f: float) -> float:
    return _gain(parts, lambda t: np.column_stack([np.sin(2 * math.pi * f * t), np.cos(2 * math.pi * f * t)]))


def _best_line(parts, f0: float) -> tuple[float, float, float]:
    """(frequency, chi^2 gain, background gain) of the best line within LINE_SEARCH_HZ of
    f0; the background is the median gain of lines 1-3 Hz away, where a broad misfit has
    as much power as at f0 and a mains line none."""
    span = max(float(p[0][-1] - p[0][0]) for p in parts)
    step = 0.25 / span
    grid = np.arange(f0 - LINE_SEARCH_HZ, f0 + LINE_SEARCH_HZ + step / 2, step)
    g = np.array([_line_gain(parts, f) for f in grid])
    k = int(np.argmax(g))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(lambda f: -_line_gain(parts, f), bounds=(lo, hi), method="bounded",
                          options={"xatol": step * 1e-3})
    f, gain = (float(res.x), -float(res.fun)) if -res.fun > g[k] else (float(grid[k]), float(g[k]))
    offsets = np.r_[-np.linspace(1.0, 3.0, 6), np.linspace(1.0, 3.0, 6)]
    background = float(np.median([_line_gain(parts, f + d) for d in offsets]))
    return f, gain, background


def _alias(f: float, fs: float) -> float:
    """The frequency [Hz] a line at f appears at when sampled at fs."""
    a = f % fs
    return min(a, fs - a)


def _channels(fit) -> list[str]:
    out: list[str] = []
    for w in fit.whitened_residuals:
        out += [c for c in w if c not in out]
    return out


def search_lines(fit, base: LinearNuisances | None = None) -> tuple[LinearNuisances, list[str]]:
    """``base`` with the mains lines ``fit``'s residual asks for (module docstring), and one
    note per channel with lines.  Lines are sharp: no physical misfit of a drive far below
    the mains frequency makes one, so they are searched once, on the baseline."""
    terms, notes = base or LinearNuisances(), []
    for c in _channels(fit):
        parts = _channel_parts(fit, c)
        n = sum(p[1].size for p in parts)
        fs = 1.0 / float(np.median(np.diff(parts[0][0])))
        span = float(parts[0][0][-1] - parts[0][0][0])
        lines, seen = [], []
        for f0 in (50.0, 60.0):
            for h in range(1, HARMONICS + 1):
                alias = _alias(h * f0, fs)
                if _folds_to_zero(h * f0, fs, span) or any(abs(alias - a) < 2 * LINE_SEARCH_HZ for a in seen):
                    continue                 # at zero frequency, or on top of a harmonic already tried
                seen.append(alias)
                f, g, background = _best_line(parts, h * f0)
                if g - 3 * math.log(n) > NUISANCE_DELTA_BIC and g > LINE_CONTRAST * max(background, 1.0):
                    lines.append(f)
        if lines:
            terms = terms.with_terms(c, tuple(lines), int(terms.drift_order.get(c, 0)))
            notes.append(f"{c}: the residual holds " + " and ".join(f"a {f:.4g} Hz line" for f in lines)
                         + ": fitted as instrument terms (mains pick-up, not physics)")
    return terms, notes


def search_drift(fit, base: LinearNuisances) -> tuple[LinearNuisances, dict[str, int]]:
    """``base`` with a drift of the order ``fit``'s residual asks for on each displacement
    channel that has none yet, and those orders.  A slow trend can also be a physical misfit (an effect
    missing from the start of the record on): the diagnosis offers the drift as a
    candidate beside the physical ones, judged by the same BIC (:mod:`~.engine`)."""
    terms, found = base, {}
    for c in _channels(fit):
        if c == "current_A" or base.drift_order.get(c, 0):
            continue                  # a sensor zero drifts (the laser's mount); the current's zero is the
            #                           potentiostat's, and a slow current trend is physics (a drifting R or C)
        parts = _channel_parts(fit, c)
        n = sum(p[1].size for p in parts)
        order, best = 0, 0.0
        for d in range(1, MAX_DRIFT_ORDER + 1):
            cols = LinearNuisances({}, {c: d})
            g = _gain(parts, lambda t, cols=cols, c=c: nuisance_columns(cols, c, t))
            if g - best - (d - order) * math.log(n) > NUISANCE_DELTA_BIC:
                order, best = d, g
        if order:
            terms = terms.with_terms(c, tuple(base.lines_Hz.get(c, ())), order)
            found[c] = order
    return terms, found
