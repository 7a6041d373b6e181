"""The instrument model: what the recording adds to the physics, fitted per file.

Nuisance parameters of a recording, never proposed as a missing physical effect:

* ``current_offset_A`` — a constant offset of the current channel (potentiostat zero);
* ``displacement_offset_m`` — a constant offset of each displacement channel (the laser
  sensor's zero), reported per channel name;
* ``drive_delay_s`` — the sub-sample instant of the drive's switches: each step lies
  ``drive_delay_s`` after the last sample at the old level (0 .. dt;
  :mod:`pyactuator.io.drive`), one per file;
* ``sensor_time_s`` — an optional first-order lag of the displacement sensor (fixed, not
  fitted: give it with ``--sensor-time`` or an ``[instrument]`` table).

Offsets enter linearly, so they are *profiled*: for any physics, the offset that minimises
the (whitened) chi^2 is computed in closed form, o = -<W1, W(y_model - y)> / <W1, W1>
(generalised least squares with the noise model's whitening W), and the fit sees the
residual with that offset removed.  The delay is an extra bounded coordinate of the
optimiser.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.inference.fit.linear_nuisances import LinearNuisances

__all__ = ["Instrument", "InstrumentFit", "first_order_lag", "INSTRUMENT_KEYS"]

#: Keys of an ``[instrument]`` TOML table (values fix the nuisance; omit a key to fit it).
INSTRUMENT_KEYS = ("current_offset_A", "displacement_offset_m", "drive_delay_s", "sensor_time_s")


@dataclass(frozen=True)
class Instrument:
    """Which nuisances a fit determines, and the fixed values of the others.

    ``offsets``: fit a constant offset per channel (default True); ``drive_delay``: fit the
    switches' sub-sample instant when the drive has steps at unknown instants (default
    True); ``fixed``: values that are *given* instead (keys of :data:`INSTRUMENT_KEYS`);
    ``sensor_time_s``: first-order displacement-sensor lag [s] (0 = none).
    """

    offsets: bool = True
    drive_delay: bool = True
    sensor_time_s: float = 0.0
    fixed: Mapping[str, float] = field(default_factory=dict)
    #: Per-file drive delays [s]: fixed values (``fixed_delays``) or start values
    #: (``start_delays``) of files whose drive has unknown switch instants (NaN: none given).
    fixed_delays: tuple[float, ...] = ()
    start_delays: tuple[float, ...] = ()
    #: Mains lines and zero drifts per channel, profiled with the offsets
    #: (:mod:`pyactuator.inference.fit.linear_nuisances`; none by default).
    linear: LinearNuisances = field(default_factory=LinearNuisances)

    def __post_init__(self) -> None:
        unknown = [k for k in self.fixed if k not in INSTRUMENT_KEYS]
        if unknown:
            raise ParameterError(f"instrument: unknown key(s) {', '.join(unknown)}; allowed: "
                                 + ", ".join(INSTRUMENT_KEYS))
        tau = float(self.fixed.get("sensor_time_s", self.sensor_time_s))
        if not (math.isfinite(tau) and tau >= 0):
            raise ParameterError(f"instrument: sensor_time_s = {tau!r}: must be a finite number >= 0 [s]")
        object.__setattr__(self, "sensor_time_s", tau)

    @classmethod
    def none(cls) -> "Instrument":
        """No nuisance at all (the model is compared with the raw data)."""
        return cls(offsets=False, drive_delay=False)

    def given_delay(self, file_index: int) -> float | None:
        """The fixed drive delay of a file [s] (per-file value, else the table's), or None."""
        if file_index < len(self.fixed_delays) and math.isfinite(self.fixed_delays[file_index]):
            return float(self.fixed_delays[file_index])
        value = self.fixed.get("drive_delay_s")
        return None if value is None else float(value)

    def start_delay(self, file_index: int) -> float | None:
        """The start value of a file's fitted drive delay [s], or None (half a sample)."""
        if file_index < len(self.start_delays) and math.isfinite(self.start_delays[file_index]):
            return float(self.start_delays[file_index])
        return None

    def fits_offset(self, channel: str) -> bool:
        """True when the offset of ``channel`` is fitted (not fixed, offsets on)."""
        key = "current_offset_A" if channel == "current_A" else "displacement_offset_m"
        return self.offsets and key not in self.fixed

    def fixed_offset(self, channel: str) -> float:
        """The given offset of ``channel`` (0 when none is given) [A or m]."""
        key = "current_offset_A" if channel == "current_A" else "displacement_offset_m"
        return float(self.fixed.get(key, 0.0))


@dataclass
class InstrumentFit:
    """The nuisances fitted for one file, with standard uncertainties (NaN when fixed)."""

    source: str
    drive_hold: str
    offsets: dict[str, float]
    offset_uncertainties: dict[str, float]
    drive_delay_s: float
    drive_delay_uncertainty_s: float
    sensor_time_s: float
    #: Fitted linear terms per channel: {"labels", "values", "uncertainties", "text"}.
    terms: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The ``instrument`` block of one file (DESIGN section 5 keys, plus uncertainties)."""
        out: dict = {"drive_hold": self.drive_hold}
        for c, v in self.offsets.items():
            key = "current_offset_A" if c == "current_A" else (
                "displacement_offset_m" if c == "tip_displacement_m"
                else f"displacement_offset_m{c[len('displacement_m'):]}")
            out[key] = v
            out[key + "_uncertainty"] = self.offset_uncertainties.get(c, math.nan)
        out["drive_delay_s"] = self.drive_delay_s
        out["drive_delay_s_uncertainty"] = self.drive_delay_uncertainty_s
        out["sensor_time_s"] = self.sensor_time_s
        if self.terms:
            out["linear_terms"] = self.terms
        return out

    def describe(self) -> str:
        """One line for summaries."""
        parts = []
        for c, v in self.offsets.items():
            u = self.offset_uncertainties.get(c, math.nan)
            scale, unit = (1e6, "uA") if c == "current_A" else (1e6, "um")
            parts.append(f"{c} offset {v * scale:+.3g} {unit}" + (f" +/- {u * scale:.2g}" if math.isfinite(u) else ""))
        if math.isfinite(self.drive_delay_s):
            u = self.drive_delay_uncertainty_s
            parts.append(f"drive switches {self.drive_delay_s * 1e3:.3g} ms after the sample"
                         + (f" +/- {u * 1e3:.2g}" if math.isfinite(u) else ""))
        if self.sensor_time_s > 0:
            parts.append(f"sensor lag {self.sensor_time_s * 1e3:.3g} ms (given)")
        for c, term in self.terms.items():
            parts += [f"{c} {t}" for t in term.get("text", [])]
        return f"{self.source or 'measurement'} [{self.drive_hold}]: " + (", ".join(parts) or "nothing fitted")


def first_order_lag(t_s: np.ndarray, y: np.ndarray, tau_s: float) -> np.ndarray:
    """Output of a first-order sensor tau dy_s/dt = y - y_s from rest, for y linear between
    the samples (exact for piecewise-linear y; along axis -1).

    Uniform steps: one IIR filter (scipy.signal.lfilter).  A uniform grid with dropped
    samples is filled first (y interpolated linearly, as the hold assumes, and read back at
    the kept samples); any other grid is stepped by the blocked scan of the modal solver.
    """
    from pyactuator.solvers.modal import _affine_scan, on_filled_grid, uniform_fill

    if tau_s <= 0:
        return y
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size > 2 and (filled := uniform_fill(t)) is not None:
        full, idx = filled
        return first_order_lag(full, on_filled_grid(t, full, y), tau_s)[..., idx]
    dt = np.diff(t)
    a = np.exp(-dt / tau_s)
    b = 1.0 - tau_s / dt * (1.0 - a)          # weight of the new sample (first-order hold)
    out = np.empty_like(y)
    out[..., 0] = y[..., 0] if t[0] > 0 else 0.0 * y[..., 0]
    if t.size > 2 and np.ptp(dt) <= 1e-9 * float(np.mean(dt)):
        # uniform steps: the same recursion as one IIR filter (scipy.signal.lfilter), started
        # from out[0] (its initial condition zi); same arithmetic up to round-off
        from scipy.signal import lfilter

        a0, b0 = float(a[0]), float(b[0])
        c0 = 1.0 - a0 - b0
        zi = a0 * out[..., :1] + c0 * y[..., :1]          # the state before y[1] (transposed form II)
        out[..., 1:], _ = lfilter([b0, c0], [1.0, -a0], y[..., 1:], axis=-1, zi=zi)
        return out
    if t.size < 2:
        return out
    rows, first = y.reshape(-1, t.size), out.reshape(-1, t.size)[:, 0]
    f = (1 - a - b)[None, :] * rows[:, :-1] + b[None, :] * rows[:, 1:]
    f[:, 0] += a[0] * first
    scanned = _affine_scan(np.broadcast_to(a, f.shape), f)
    out[..., 1:] = scanned.reshape(y.shape[:-1] + (t.size - 1,))
    return out
