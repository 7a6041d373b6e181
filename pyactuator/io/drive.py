"""The drive as it was applied: from a sampled voltage column to a model input.

A DAQ records the voltage at each sample instant; what the actuator saw between two
samples is not in the file.  Three readings (``drive_hold``):

* ``linear`` — straight lines between samples: right for slow, continuous drives (sine,
  ramp) and for files that list every breakpoint of a piecewise-linear drive (what
  ``pyactuator simulate`` writes).
* ``zoh`` — zero-order hold: each sample's value holds until the next sample, so every
  change is a step at the sample instant where it first shows (a DAC that updates on the
  sample clock).
* ``auto`` (the default when the file does not say) — steps are detected (a jump between
  consecutive samples far beyond the voltage noise and the drive's own slope) and each is
  a step at an *unknown* instant inside its sample interval, ``t[k-1] + drive_delay_s``
  with 0 <= ``drive_delay_s`` <= dt (one per file, a nuisance parameter the fit
  determines; a square wave whose period is a whole number of samples switches at the
  same sub-sample offset every time).  Between steps the drive is linear through the
  samples, except that a run of samples consistent with one constant level (within 5
  noise sigmas) is that level, so voltage read-back noise does not become drive.

Reading a square wave that switches between samples as ``linear`` places each switch half
a sample early on average and turns it into a ramp; on a 100 Hz record of a 1.35 s RC
actuator that biases R, C and alpha by several standard errors and shows up as a
spurious lag of about dt / 2 in the displacement.  ``auto`` removes that bias.

:func:`reconstruct_drive` returns a :class:`SampledDrive`; its :meth:`SampledDrive.waveform`
gives the :class:`~pyactuator.model.waveforms.PiecewiseLinear` input for a delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pyactuator.errors import MeasurementError
from pyactuator.model.waveforms import PiecewiseLinear

__all__ = ["DRIVE_HOLDS", "SampledDrive", "reconstruct_drive", "voltage_noise_V", "without_collinear", "STEP_RAMP_S"]

#: Allowed readings of a voltage column (CSV metadata ``# drive_hold = ...``).
DRIVE_HOLDS = ("auto", "zoh", "linear")
#: A step is modelled as a linear ramp this long, centred on the step instant [s]; its
#: effect on the response is O(ramp^2) against an ideal step (1e-12 s^2 here).
STEP_RAMP_S = 1e-6
#: A jump is a step when it exceeds this many robust sigmas of the sample-to-sample changes.
STEP_JUMP_SIGMAS = 12.0
#: ... and this fraction of the voltage range (so read-back noise on a flat drive is no step).
STEP_MIN_FRACTION = 0.05
#: Samples within this many voltage-noise sigmas of a segment's median are that level.
LEVEL_SIGMAS = 5.0


def voltage_noise_V(v: np.ndarray) -> float:
    """Robust read-back noise sigma of a voltage column [V]: 1.4826 MAD of the second
    differences / sqrt(6) (steps and slopes contribute to few second differences)."""
    v = np.asarray(v, dtype=float)
    if v.size < 4:
        return 0.0
    d2 = np.diff(v, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


@dataclass(frozen=True)
class SampledDrive:
    """A voltage column with its reading: times [s], samples [V], the hold, the steps.

    ``steps`` are the indices k where a step lies between samples k-1 and k
    (``auto``; for ``zoh`` every change of value); ``levels`` the sample values with each
    flat run replaced by its median level (``auto``), else the samples themselves.
    ``dt_s`` is the median sample interval, the largest allowed ``drive_delay_s``.
    """

    t_s: np.ndarray
    voltage_V: np.ndarray
    hold: str
    steps: np.ndarray
    levels: np.ndarray
    noise_V: float
    source: str = ""

    @property
    def dt_s(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.t_s))) if self.t_s.size > 1 else math.nan

    @property
    def has_unknown_instants(self) -> bool:
        """True when the step instants are unknown inside their sample interval (``auto`` with steps)."""
        return self.hold == "auto" and self.steps.size > 0

    def waveform(self, delay_s: float | None = None) -> PiecewiseLinear:
        """The model input: steps completed at ``t[k-1] + delay_s`` (``auto``; default dt / 2),
        at ``t[k]`` (``zoh``), or lines through the samples (``linear``)."""
        t, v = self.t_s, self.levels
        if self.hold == "linear" or self.steps.size == 0:
            return _pwl(t, v, self.source)
        if self.hold == "zoh":
            instants = t[self.steps]
        else:
            d = 0.5 * self.dt_s if delay_s is None else float(delay_s)
            instants = t[self.steps - 1] + min(max(d, 0.0), self.dt_s)
        return _pwl(*_insert_steps(t, v, self.steps, instants), self.source)


def without_collinear(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same piecewise-linear function without interior points on the line through their
    neighbours (to 1e-12 of max |v|): a flat level keeps its two ends, so solvers that work
    segment by segment see a few corners instead of every sample."""
    if t.size <= 2:
        return t, v
    dt1, dt2 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    line = v[:-2] + (v[2:] - v[:-2]) * dt1 / (dt1 + dt2)
    span = float(np.max(np.abs(v)))
    keep = np.r_[True, np.abs(v[1:-1] - line) > 1e-12 * span, True]
    return t[keep], v[keep]


def _pwl(t: np.ndarray, v: np.ndarray, source: str) -> PiecewiseLinear:
    t, v = without_collinear(np.asarray(t, dtype=float), np.asarray(v, dtype=float))
    try:
        return PiecewiseLinear(t, v)
    except Exception as exc:  # ParameterError from the waveform checks
        raise MeasurementError(f"{source or 'measurement'}: {exc}") from None


def _insert_steps(t: np.ndarray, v: np.ndarray, steps: np.ndarray, instants: np.ndarray):
    """Piecewise-linear points with step k a ramp of :data:`STEP_RAMP_S` that *ends* at its
    instant (so a sample at the instant already sees the new level): hold v[k-1] from
    t[k-1], ramp to v[k], hold v[k] until t[k]."""
    ramp = min(STEP_RAMP_S, 1e-3 * float(np.min(np.diff(t))))
    ends = np.clip(instants, t[steps - 1] + ramp, t[steps])
    ramp_t = np.concatenate([ends - ramp, ends])
    ramp_v = np.concatenate([v[steps - 1], v[steps]])
    tt = np.concatenate([t, ramp_t])
    vv = np.concatenate([v, ramp_v])
    order = np.argsort(tt, kind="stable")
    tt, vv = tt[order], vv[order]
    keep = np.r_[True, np.diff(tt) > 0]      # a ramp point on a sample instant has the sample's value
    return tt[keep], vv[keep]


def _detect_steps(v: np.ndarray, noise_V: float) -> np.ndarray:
    """Indices k with a jump v[k] - v[k-1] far beyond the noise and the local slope."""
    dv = np.diff(v)
    span = float(np.max(v) - np.min(v)) if v.size else 0.0
    if span <= 0:
        return np.zeros(0, dtype=int)
    spread = 1.4826 * float(np.median(np.abs(dv - np.median(dv))))
    threshold = max(STEP_JUMP_SIGMAS * max(spread, noise_V * math.sqrt(2.0)), STEP_MIN_FRACTION * span)
    big = np.flatnonzero(np.abs(dv) > threshold)
    # a jump is a step only where the neighbouring changes are small against it (not a fast sine)
    out = []
    for i in big:
        neighbours = [abs(dv[j]) for j in (i - 1, i + 1) if 0 <= j < dv.size and j not in big]
        if not neighbours or max(neighbours) < 0.25 * abs(dv[i]):
            out.append(i + 1)
    return np.asarray(out, dtype=int)


def _without_ramps(steps: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``steps`` without the runs of jumps closer than 3 samples that all go the same way: a
    fast ramp sampled by a few points, read linearly between them (it is a ramp, not
    several switches).  Close jumps of opposite signs stay (an undersampled switching)."""
    if steps.size < 2:
        return steps
    sign = np.sign(v[steps] - v[steps - 1])
    close = np.diff(steps) < 3
    drop = np.zeros(steps.size, dtype=bool)
    i = 0
    while i < close.size:
        if not close[i]:
            i += 1
            continue
        j = i
        while j < close.size and close[j]:
            j += 1
        if np.all(sign[i: j + 1] == sign[i]):
            drop[i: j + 1] = True
        i = j + 1
    return steps[~drop]


def _without_spikes(steps: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(steps, spike samples): a jump out at sample k and back at k + 1 to within a tenth of
    it (v[k + 1] close to v[k - 1]) is a one-sample glitch of the drive (a DAC update gone
    wrong), not two switches: both jumps leave ``steps``, and the drive is read linearly
    through sample k (the response at that instant sees the glitch as the sample does; a
    glitch shorter than the sampling interval then lasts a little longer in the model)."""
    if steps.size < 2:
        return steps, np.zeros(0, dtype=int)
    keep = np.ones(steps.size, dtype=bool)
    spikes = []
    for i in range(steps.size - 1):
        k = steps[i]
        if keep[i] and steps[i + 1] == k + 1 and k + 1 < v.size:
            out, back = v[k] - v[k - 1], v[k + 1] - v[k]
            if out * back < 0 and abs(v[k + 1] - v[k - 1]) <= 0.1 * abs(out):
                keep[i] = keep[i + 1] = False
                spikes.append(int(k))
    return steps[keep], np.asarray(spikes, dtype=int)


def _flat_levels(v: np.ndarray, steps: np.ndarray, noise_V: float) -> np.ndarray:
    """Each run between steps that is one constant level within the noise becomes its median."""
    out = v.copy()
    edges = np.r_[0, steps, v.size]
    tol = LEVEL_SIGMAS * max(noise_V, 1e-12 * float(np.max(np.abs(v)) or 1.0))
    for a, b in zip(edges[:-1], edges[1:]):
        seg = v[a:b]
        level = float(np.median(seg))
        if np.all(np.abs(seg - level) <= tol):
            out[a:b] = level
    return out


def _check_smooth(v: np.ndarray, source: str) -> None:
    """A drive without resolvable steps must be smooth: refuse one that jumps by a quarter of
    its range on more than 5 % of the samples (switching faster than it is sampled)."""
    span = float(np.max(v) - np.min(v)) if v.size else 0.0
    if span <= 0 or v.size < 3:
        return
    jumps = int(np.sum(np.abs(np.diff(v)) > 0.25 * span))
    if jumps > 0.05 * (v.size - 1):
        raise MeasurementError(
            f"{source or 'measurement'}: the voltage jumps by more than a quarter of its range on {jumps} of "
            f"{v.size - 1} sample intervals: neither steps that the sampling resolves nor a smooth drive; "
            "record faster, or say how to read it with --drive-hold zoh or --drive-hold linear")


def reconstruct_drive(t_s: np.ndarray, voltage_V: np.ndarray, hold: str = "auto",
                      source: str = "") -> SampledDrive:
    """Read a sampled voltage column as the drive that was applied (see the module docstring).

    ``hold`` is ``auto``, ``zoh`` or ``linear``.  With ``auto`` a drive with no steps is read
    ``linear``.  Raises :class:`MeasurementError` (naming ``source``) when ``auto`` finds
    steps closer together than 3 samples: the sampling is too slow for the switches, so
    their instants cannot be placed (give ``--drive-hold zoh`` or ``linear``).
    """
    if hold not in DRIVE_HOLDS:
        raise MeasurementError(f"{source or 'measurement'}: drive_hold = {hold!r}: unknown; allowed: "
                               + ", ".join(DRIVE_HOLDS))
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(voltage_V, dtype=float)
    noise = voltage_noise_V(v)
    if hold == "linear":
        return SampledDrive(t, v, "linear", np.zeros(0, dtype=int), v, noise, source)
    if hold == "zoh":
        steps = np.flatnonzero(np.diff(v) != 0) + 1
        return SampledDrive(t, v, "zoh", steps, v, noise, source)
    steps, _ = _without_spikes(_without_ramps(_detect_steps(v, noise), v), v)
    read = v
    if steps.size == 0:
        _check_smooth(read, source)
        return SampledDrive(t, v, "linear", steps, read, noise, source)
    if steps.size > 1 and int(np.min(np.diff(steps))) < 3:
        raise MeasurementError(
            f"{source or 'measurement'}: the voltage switches within {int(np.min(np.diff(steps)))} sample(s) "
            "of the previous switch: sampled too slowly to place the switches; record faster, or give "
            "--drive-hold zoh (steps at the sample instants) or --drive-hold linear")
    return SampledDrive(t, v, "auto", steps, _flat_levels(read, steps, noise), noise, source)
