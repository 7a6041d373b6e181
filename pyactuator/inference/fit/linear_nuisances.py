"""Instrument terms that enter the recording linearly: mains pick-up and a drifting zero.

A bench adds to the physics what the physics cannot make: a line at the mains frequency
(50 or 60 Hz and harmonics, folded into the sampled band when the sampling is slow) picked
up by the current amplifier, and a slow drift of a sensor's zero (the laser's mount
warming up).  Each is a few known columns X of the channel, at the file's own time stamps,

* a line at f Hz: sin(2 pi f t) and cos(2 pi f t);
* a drift of order d: the Legendre polynomials P_1 .. P_d of the time scaled to [-1, 1]
  (P_0 is the offset, profiled with them),

with unknown coefficients beta.  They are *profiled* like the offsets
(:mod:`pyactuator.inference.fit.instrument`): for any physics, the beta that minimises the
whitened chi^2 is the least-squares solution of W X beta = -W r, so the fit sees the
residual projected off the whitened columns (variable projection); each column counts as
a fitted parameter in the BIC, and the terms are reported apart from the physics, as
instrument, with the amplitude of each line and the size of the drift.

:class:`LinearNuisances` says which terms each channel has (none by default);
:func:`pyactuator.inference.diagnose.nuisance_search` decides them by evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from pyactuator.errors import ParameterError

__all__ = ["LinearNuisances", "nuisance_columns", "describe_terms"]


@dataclass(frozen=True)
class LinearNuisances:
    """Linear instrument terms per channel: ``lines_Hz[channel]`` the frequencies [Hz] of
    mains lines (each a sine and a cosine), ``drift_order[channel]`` the order of the
    zero's drift polynomial (0: none)."""

    lines_Hz: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    drift_order: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for c, fs in self.lines_Hz.items():
            if not all(math.isfinite(f) and f > 0 for f in fs):
                raise ParameterError(f"instrument: lines_Hz[{c!r}] = {fs!r}: must be frequencies > 0 [Hz]")
        for c, d in self.drift_order.items():
            if int(d) != d or d < 0:
                raise ParameterError(f"instrument: drift_order[{c!r}] = {d!r}: must be an integer >= 0")

    def count(self, channel: str) -> int:
        """Number of columns of ``channel``."""
        return 2 * len(self.lines_Hz.get(channel, ())) + int(self.drift_order.get(channel, 0))

    def __bool__(self) -> bool:
        return any(self.count(c) for c in set(self.lines_Hz) | set(self.drift_order))

    def labels(self, channel: str) -> list[str]:
        """Names of the columns of ``channel`` (``sin@50Hz``, ``cos@50Hz``, ``P1``, ...)."""
        out = []
        for f in self.lines_Hz.get(channel, ()):
            out += [f"sin@{f:.6g}Hz", f"cos@{f:.6g}Hz"]
        return out + [f"P{k}" for k in range(1, int(self.drift_order.get(channel, 0)) + 1)]

    def with_terms(self, channel: str, lines_Hz: tuple[float, ...] = (), drift_order: int = 0) -> "LinearNuisances":
        """A copy with ``channel``'s terms replaced."""
        lines = dict(self.lines_Hz)
        drift = dict(self.drift_order)
        lines[channel] = tuple(lines_Hz)
        drift[channel] = int(drift_order)
        return LinearNuisances(lines, drift)

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {"lines_Hz": {c: list(v) for c, v in self.lines_Hz.items() if v},
                "drift_order": {c: int(v) for c, v in self.drift_order.items() if v}}


def nuisance_columns(terms: LinearNuisances, channel: str, t_s: np.ndarray) -> np.ndarray:
    """The raw columns (samples x count) of ``channel``'s terms at the times ``t_s`` [s]."""
    t = np.asarray(t_s, dtype=float)
    cols = []
    for f in terms.lines_Hz.get(channel, ()):
        ph = 2.0 * math.pi * f * t
        cols += [np.sin(ph), np.cos(ph)]
    order = int(terms.drift_order.get(channel, 0))
    if order:
        span = max(float(t[-1] - t[0]), 1e-300)
        x = 2.0 * (t - t[0]) / span - 1.0
        V = np.polynomial.legendre.legvander(x, order)
        cols += [V[:, k] for k in range(1, order + 1)]
    return np.column_stack(cols) if cols else np.zeros((t.size, 0))


def describe_terms(terms: LinearNuisances, channel: str, beta: np.ndarray, t_s: np.ndarray,
                   unit_scale: float, unit: str) -> list[str]:
    """Phrases for the fitted terms: each line's amplitude as the samples see it (the peak of
    the fitted sinusoid at the time stamps: near the Nyquist frequency, or at an alias of
    zero, one of the two columns nearly vanishes on the samples and its coefficient alone
    says nothing), the drift's change over the record."""
    out, k = [], 0
    t = np.asarray(t_s, dtype=float)
    for f in terms.lines_Hz.get(channel, ()):
        ph = 2.0 * math.pi * f * t
        amp = float(np.max(np.abs(float(beta[k]) * np.sin(ph) + float(beta[k + 1]) * np.cos(ph)))) if t.size else 0.0
        out.append(f"{f:.4g} Hz line {amp * unit_scale:.3g} {unit}")
        k += 2
    order = int(terms.drift_order.get(channel, 0))
    if order:
        X = nuisance_columns(LinearNuisances({}, {channel: order}), channel, t_s)
        drift = X @ np.asarray(beta[k: k + order], dtype=float)
        out.append(f"zero drift {float(drift[-1] - drift[0]) * unit_scale:+.3g} {unit} over the record "
                   f"(order {order})")
    return out
