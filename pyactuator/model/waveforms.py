"""Drive voltages applied at the clamp [V] as functions of time [s].

Each waveform is one object with three faces that agree by construction:

* ``wave(t)``: the voltage as a numpy function (vectorised over ``t``);
* ``wave.spice_source(duration_s)``: the same voltage as a SPICE independent-source value;
* ``wave.breakpoints(duration_s)``: the times where the waveform has a kink or a jump, so
  that the native solver can put grid points there and integrate piecewise-linear input
  exactly.

Square, step and piecewise-linear drives are piecewise linear, and are rendered in SPICE
as the same ``PWL`` source; the sine is rendered as ``SIN``.  Every waveform starts at the
time origin from the actuator's rest state (0 V before ``t = 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pyactuator.errors import ParameterError

__all__ = ["Waveform", "SquareWave", "SineWave", "StepWave", "PiecewiseLinear", "make_waveform"]


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r}: must be a number") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ParameterError(f"{name} = {value!r}: must be a finite number {'>=' if allow_zero else '>'} 0")
    return v


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r}: must be a number") from None
    if not math.isfinite(v):
        raise ParameterError(f"{name} = {value!r}: must be finite")
    return v


def _fmt(x: float) -> str:
    return repr(float(x))


def _pwl_spice(t: np.ndarray, v: np.ndarray) -> str:
    pairs = [f"{_fmt(a)} {_fmt(b)}" for a, b in zip(t, v)]
    lines, line = [], "PWL("
    for p in pairs:
        if len(line) + len(p) > 200:
            lines.append(line)
            line = "+ "
        line += p + " "
    lines.append(line.rstrip() + ")")
    return "\n".join(lines)


class Waveform:
    """Base class: a voltage drive v(t) [V]; subclasses define :meth:`pwl` or override."""

    label = "waveform"

    def pwl(self, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact piecewise-linear form (times [s], volts [V]) covering [0, duration_s]."""
        raise NotImplementedError

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Voltage [V] at times ``t`` [s] (0 V before t = 0)."""
        t = np.asarray(t, dtype=float)
        end = float(np.max(t)) if t.size else 0.0
        tp, vp = self.pwl(max(end, 0.0) + 1.0)
        out = np.interp(t, tp, vp)
        return np.where(t < 0, 0.0, out)

    def breakpoints(self, duration_s: float) -> np.ndarray:
        """Times in [0, duration_s] [s] where the waveform's slope changes."""
        tp, _ = self.pwl(duration_s)
        return tp[(tp >= 0) & (tp <= duration_s)]

    def spice_source(self, duration_s: float) -> str:
        """SPICE source value (``PWL(...)`` or ``SIN(...)``) valid up to ``duration_s``."""
        tp, vp = self.pwl(duration_s)
        return _pwl_spice(tp, vp)

    def describe(self) -> str:
        """One-line human description (used in CSV metadata and plots)."""
        return self.label


@dataclass(frozen=True)
class SquareWave(Waveform):
    """Square wave: ``offset + amplitude`` for the first half period, then ``offset - amplitude``.

    Starts from 0 V at t = 0 and reaches the first level after ``rise_time_s``; each switch
    is a linear ramp of ``rise_time_s`` (the ramp is centred on no point: it starts at the
    nominal switching time k / (2 f)).  The paper's drive is ``SquareWave(1.5, 0.1)``.
    """

    amplitude_V: float
    frequency_Hz: float
    offset_V: float = 0.0
    rise_time_s: float = 1e-4
    label = "square"

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude_V", _finite("amplitude_V", self.amplitude_V))
        object.__setattr__(self, "frequency_Hz", _positive("frequency_Hz", self.frequency_Hz))
        object.__setattr__(self, "offset_V", _finite("offset_V", self.offset_V))
        object.__setattr__(self, "rise_time_s", _positive("rise_time_s", self.rise_time_s))
        half = 0.5 / self.frequency_Hz
        if self.rise_time_s >= half:
            raise ParameterError(
                f"rise_time_s = {self.rise_time_s!r}: must be shorter than half a period ({half!r} s)"
            )

    def pwl(self, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        half = 0.5 / self.frequency_Hz
        n = int(math.ceil(duration_s / half)) + 1
        t = [0.0]
        v = [0.0]
        level = self.offset_V + self.amplitude_V
        t.append(self.rise_time_s)
        v.append(level)
        for k in range(1, n + 1):
            ts = k * half
            t += [ts, ts + self.rise_time_s]
            new = self.offset_V + (self.amplitude_V if k % 2 == 0 else -self.amplitude_V)
            v += [level, new]
            level = new
        return np.array(t), np.array(v)

    def describe(self) -> str:
        return (f"square +/-{self.amplitude_V:g} V at {self.frequency_Hz:g} Hz"
                + (f", offset {self.offset_V:g} V" if self.offset_V else "")
                + f", rise {self.rise_time_s:g} s")


@dataclass(frozen=True)
class StepWave(Waveform):
    """Step from 0 V to ``amplitude_V`` starting at ``start_s``, with a linear ramp ``rise_time_s``."""

    amplitude_V: float
    start_s: float = 0.0
    rise_time_s: float = 1e-4
    label = "step"

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude_V", _finite("amplitude_V", self.amplitude_V))
        object.__setattr__(self, "start_s", _positive("start_s", self.start_s, allow_zero=True))
        object.__setattr__(self, "rise_time_s", _positive("rise_time_s", self.rise_time_s))

    def pwl(self, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        t0 = self.start_s
        end = max(duration_s, t0 + self.rise_time_s) + 1.0
        if t0 > 0:
            times = np.array([0.0, t0, t0 + self.rise_time_s, end])
            return times, np.array([0.0, 0.0, self.amplitude_V, self.amplitude_V])
        return np.array([0.0, self.rise_time_s, end]), np.array([0.0, self.amplitude_V, self.amplitude_V])

    def describe(self) -> str:
        return f"step to {self.amplitude_V:g} V at {self.start_s:g} s, rise {self.rise_time_s:g} s"


@dataclass(frozen=True)
class SineWave(Waveform):
    """``offset + amplitude sin(2 pi f t)`` for t >= 0 (SPICE ``SIN(offset amplitude f)``).

    Not piecewise linear: :meth:`pwl` samples it with ``points_per_period`` points, which
    the native solver uses as its integration grid (second-order accurate in that step).
    """

    amplitude_V: float
    frequency_Hz: float
    offset_V: float = 0.0
    points_per_period: int = 400
    label = "sine"

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude_V", _finite("amplitude_V", self.amplitude_V))
        object.__setattr__(self, "frequency_Hz", _positive("frequency_Hz", self.frequency_Hz))
        object.__setattr__(self, "offset_V", _finite("offset_V", self.offset_V))
        if int(self.points_per_period) < 8:
            raise ParameterError(f"points_per_period = {self.points_per_period!r}: must be >= 8")

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        v = self.offset_V + self.amplitude_V * np.sin(2 * np.pi * self.frequency_Hz * t)
        return np.where(t < 0, 0.0, v)

    def pwl(self, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        n = int(math.ceil(duration_s * self.frequency_Hz * self.points_per_period)) + 1
        t = np.linspace(0.0, n / (self.frequency_Hz * self.points_per_period), n + 1)
        return t, self(t)

    def breakpoints(self, duration_s: float) -> np.ndarray:
        return np.array([0.0])

    def spice_source(self, duration_s: float) -> str:
        return f"SIN({_fmt(self.offset_V)} {_fmt(self.amplitude_V)} {_fmt(self.frequency_Hz)})"

    def describe(self) -> str:
        return f"sine {self.amplitude_V:g} V at {self.frequency_Hz:g} Hz" + (
            f", offset {self.offset_V:g} V" if self.offset_V else "")


@dataclass(frozen=True)
class PiecewiseLinear(Waveform):
    """Measured drive: linear interpolation of (time_s, voltage_V) samples.

    Times must be strictly increasing and start at >= 0; before the first sample the
    voltage is the first sample's, after the last it is held at the last one's.
    """

    time_s: np.ndarray = field(repr=False)
    voltage_V: np.ndarray = field(repr=False)
    label = "pwl"

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float).ravel()
        v = np.asarray(self.voltage_V, dtype=float).ravel()
        if t.size != v.size:
            raise ParameterError(f"time_s has {t.size} samples but voltage_V has {v.size}")
        if t.size < 2:
            raise ParameterError(f"piecewise-linear drive needs at least 2 samples, got {t.size}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            bad = int(np.flatnonzero(~(np.isfinite(t) & np.isfinite(v)))[0])
            raise ParameterError(f"piecewise-linear drive: sample {bad} is not finite (t={t[bad]!r}, v={v[bad]!r})")
        d = np.diff(t)
        if np.any(d <= 0):
            bad = int(np.flatnonzero(d <= 0)[0]) + 1
            raise ParameterError(
                f"piecewise-linear drive: time must be strictly increasing; sample {bad} "
                f"(t={t[bad]!r}) follows t={t[bad - 1]!r}")
        if t[0] < 0:
            raise ParameterError(f"piecewise-linear drive: first time {t[0]!r} must be >= 0")
        object.__setattr__(self, "time_s", t)
        object.__setattr__(self, "voltage_V", v)

    def pwl(self, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        t, v = self.time_s, self.voltage_V
        if t[0] > 0:
            t, v = np.r_[0.0, t], np.r_[v[0], v]
        if t[-1] < duration_s:
            t, v = np.r_[t, duration_s], np.r_[v, v[-1]]
        return t, v

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return np.where(t < 0, 0.0, np.interp(t, self.time_s, self.voltage_V))

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, PiecewiseLinear) and np.array_equal(self.time_s, other.time_s)
                and np.array_equal(self.voltage_V, other.voltage_V))

    __hash__ = None  # type: ignore[assignment]

    def describe(self) -> str:
        return f"measured piecewise-linear drive, {self.time_s.size} samples"


_KINDS = {"square": SquareWave, "sine": SineWave, "step": StepWave}


def make_waveform(kind: str, amplitude_V: float, frequency_Hz: float | None = None,
                  offset_V: float = 0.0, rise_time_s: float = 1e-4) -> Waveform:
    """Build a waveform by name (``square``, ``sine``, ``step``), as the CLI does."""
    if kind not in _KINDS:
        raise ParameterError(f"wave = {kind!r}: unknown; allowed: {', '.join(_KINDS)}, or a measured CSV")
    if kind == "step":
        return StepWave(amplitude_V, rise_time_s=rise_time_s)
    if frequency_Hz is None:
        raise ParameterError(f"wave = {kind!r} needs a frequency (--frequency HZ)")
    if kind == "sine":
        return SineWave(amplitude_V, frequency_Hz, offset_V)
    return SquareWave(amplitude_V, frequency_Hz, offset_V, rise_time_s)
