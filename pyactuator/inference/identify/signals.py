"""Signal helpers shared by the bench methods (and by fit, compare and diagnose).

* :func:`noise_sigma`: robust white-noise estimate of a sampled signal;
* :func:`find_switches`: the switches of a square (or step) voltage, :class:`Switch`;
* :func:`half_periods`: the plateau after every switch, :class:`HalfPeriod`;
* :func:`end_value`: a local straight-line fit evaluated at one instant (the value of a
  slow signal at the end of a half period, with its standard error);
* :func:`bridge_missing`: missing (NaN) samples filled by linear interpolation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["noise_sigma", "Switch", "find_switches", "HalfPeriod", "half_periods", "typical_half_period_s",
           "record_ends_early", "end_value", "bridge_missing"]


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


# ===================================================================== switches
@dataclass(frozen=True)
class Switch:
    """A voltage switch: samples ``first`` .. ``last`` + 1 span the transition.

    ``first`` is the last sample at the old level, ``last + 1`` the first at the new one;
    ``time_s`` is where the voltage crosses the middle of the jump (linear between
    samples), the instant at which the piecewise-linear reading of the drive switches.
    ``before_V`` and ``after_V`` are the levels on either side [V].
    """

    first: int
    last: int
    time_s: float
    before_V: float
    after_V: float
    resolved: bool   # the transition spans more than one sample interval


def find_switches(t_s: np.ndarray, voltage_V: np.ndarray, jump_fraction: float = 0.05) -> list[Switch]:
    """Voltage switches of a square (or step) drive (time in s, voltage in V).

    A switch is a run of consecutive sample intervals whose voltage change exceeds
    ``jump_fraction`` of the voltage span.  Levels are the medians of the plateaus on
    either side (the sample before the transition when that plateau is shorter).
    """
    t = np.asarray(t_s, dtype=float)
    V = np.asarray(voltage_V, dtype=float)
    span = float(np.max(V) - np.min(V))
    if span <= 0:
        return []
    jumps = np.flatnonzero(np.abs(np.diff(V)) > jump_fraction * span)
    if jumps.size == 0:
        return []
    runs = _consecutive_runs(jumps)
    switches = []
    for j, (k0, k1) in enumerate(runs):
        previous_end = runs[j - 1][1] + 1 if j else 0
        next_start = runs[j + 1][0] if j + 1 < len(runs) else V.size - 1
        before = float(np.median(V[previous_end:k0 + 1]))
        after = float(np.median(V[k1 + 1:next_start + 1]))
        time_s = _mid_jump_time(t[k0:k1 + 2], V[k0:k1 + 2], 0.5 * (before + after))
        switches.append(Switch(int(k0), int(k1), time_s, before, after, bool(k1 > k0)))
    return switches


def _consecutive_runs(indices: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) of every run of consecutive integers in the sorted ``indices``."""
    runs, start = [], indices[0]
    for a, b in zip(indices[:-1], indices[1:]):
        if b != a + 1:
            runs.append((start, a))
            start = b
    runs.append((start, indices[-1]))
    return runs


def _mid_jump_time(t: np.ndarray, V: np.ndarray, middle_V: float) -> float:
    """First instant where the piecewise-linear V(t) crosses ``middle_V`` (``t[0]`` if none)."""
    for a in range(V.size - 1):
        va, vb = V[a], V[a + 1]
        if (va - middle_V) * (vb - middle_V) <= 0 and va != vb:
            return float(t[a] + (middle_V - va) / (vb - va) * (t[a + 1] - t[a]))
    return float(t[0])


# ===================================================================== half periods
class HalfPeriod(NamedTuple):
    """The plateau after one switch: samples ``first`` .. ``last`` (inclusive).

    ``first`` is the first sample at the new level, ``last`` the last before the next
    switch (or the record's last sample).
    """

    switch: Switch
    first: int
    last: int

    def duration_s(self, t_s: np.ndarray) -> float:
        """Time from the first to the last sample of the plateau [s]."""
        return t_s[self.last] - t_s[self.first]


def half_periods(t_s: np.ndarray, voltage_V: np.ndarray,
                 jump_fraction: float) -> tuple[list[Switch], list[HalfPeriod]]:
    """The switches of the drive (:func:`find_switches`) and the half period after each."""
    switches = find_switches(t_s, voltage_V, jump_fraction)
    halves = []
    for j, s in enumerate(switches):
        last = switches[j + 1].first if j + 1 < len(switches) else np.asarray(voltage_V).size - 1
        halves.append(HalfPeriod(s, s.last + 1, last))
    return switches, halves


def typical_half_period_s(t_s: np.ndarray, halves: list[HalfPeriod]) -> float:
    """Median duration of the complete half periods (all but the last) [s]; inf when only one."""
    durations = [h.duration_s(t_s) for h in halves[:-1]]
    return float(np.median(durations)) if durations else math.inf


def record_ends_early(t_s: np.ndarray, halves: list[HalfPeriod], j: int) -> bool:
    """True for the last half period when it is shorter than 0.8 of the others (the record stops)."""
    return (j == len(halves) - 1 and len(halves) > 1
            and halves[j].duration_s(t_s) < 0.8 * typical_half_period_s(t_s, halves))


# ===================================================================== values of slow signals
def end_value(t_s: np.ndarray, y: np.ndarray, indices: np.ndarray, at_s: float) -> tuple[float, float]:
    """Straight line fitted to ``y`` over samples ``indices``, evaluated at ``at_s``; (value, standard error).

    Missing samples are skipped; with fewer than three, the mean (and NaN) is returned.
    """
    ok = indices[np.isfinite(y[indices])]
    if ok.size == 0:
        return math.nan, math.nan
    if ok.size < 3:
        return float(np.mean(y[ok])), math.nan
    x = t_s[ok] - at_s
    A = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(A, y[ok], rcond=None)
    res = y[ok] - A @ coef
    s2 = float(res @ res) / max(ok.size - 2, 1)
    cov = s2 * np.linalg.inv(A.T @ A)
    return float(coef[0]), math.sqrt(max(cov[0, 0], 0.0))


def bridge_missing(t_s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``y`` with its missing (NaN) samples linearly interpolated in time (``y`` itself when none)."""
    ok = np.isfinite(y)
    return y if ok.all() else np.interp(t_s, t_s[ok], y[ok])
