"""Measured signals: the CSV of docs/formats.md read into a :class:`Measurement`.

A :class:`Measurement` has the same signal interface as a :class:`pyactuator.solvers.solution.Solution`
(``t_s``, ``voltage_V``, ``current_A``, ``tip_displacement_m``, ``displacement_at(x_m)``,
``meta``, ``to_csv``, ``plot``), so model and data are handled alike.

File format (read by :func:`read_measurement`)::

    # key = value            <- metadata lines (any number), before the header
    time_s,voltage_V,current_A,tip_displacement_m,displacement_m@0.005
    0.0,0.0,0.0,0.0,0.0
    0.01,1.5,0.00455,,1.1e-06   <- an empty cell is a missing sample (NaN)

Columns and accepted units (the file's values are converted to SI on read and each
conversion is recorded in :attr:`Measurement.conversions`; nothing is printed):

=====================  =========================================  ====================
quantity               accepted headers                           missing cells
=====================  =========================================  ====================
time (required)        ``time_s``, ``time_ms``, ``time_us``       not allowed
voltage (required)     ``voltage_V``, ``voltage_mV``              not allowed
clamp current          ``current_A``, ``current_mA``, ``current_uA``  allowed (NaN)
tip displacement       ``tip_displacement_m``, ``_mm``, ``_um``   allowed (NaN)
displacement at X      ``displacement_m@X``, ``_mm@X``, ``_um@X`` allowed (NaN)
=====================  =========================================  ====================

``u`` may also be written ``µ`` or ``μ`` (``current_µA``).  The position X of a
``displacement_*@X`` column is in **metres** unless it carries its own unit suffix:
``displacement_um@5mm`` is the displacement in micrometres at 5 mm from the clamp
(``@0.005``, ``@0.005m``, ``@5mm`` and ``@5000um`` are the same position).  The
displacement unit (before ``@``) and the position unit (after ``@``) are independent.

The clamp current and the displacement columns may be absent (the attribute is then
None).  The literal text ``nan`` in those columns is a missing sample as well.  Comma is
the delimiter; a header with no comma but tabs or semicolons selects that delimiter.
Blank lines and ``#`` lines after the header are skipped.

Errors (:class:`pyactuator.errors.MeasurementError`) name the file, the line number and
the column: unknown column, unit not accepted (with the accepted ones), duplicated
quantity, non-numeric or non-finite cell, missing time or voltage, a row with the wrong
number of cells, time not strictly increasing (duplicated or decreasing), fewer than 3
samples.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from pyactuator.errors import MeasurementError, ParameterError

__all__ = ["Measurement", "read_measurement", "with_noise", "MIN_SAMPLES", "ForceDisplacement",
           "read_force_displacement"]

#: Fewest samples a measurement may have.
MIN_SAMPLES = 3

_MICRO = str.maketrans({"\u00b5": "u", "\u03bc": "u"})

# quantity -> (SI unit, {unit: factor to SI}, missing cells allowed)
_MEASUREMENT_QUANTITIES: dict[str, tuple[str, dict[str, float], bool]] = {
    "time": ("s", {"s": 1.0, "ms": 1e-3, "us": 1e-6}, False),
    "voltage": ("V", {"V": 1.0, "mV": 1e-3}, False),
    "current": ("A", {"A": 1.0, "mA": 1e-3, "uA": 1e-6}, True),
    "tip_displacement": ("m", {"m": 1.0, "mm": 1e-3, "um": 1e-6}, True),
    "displacement": ("m", {"m": 1.0, "mm": 1e-3, "um": 1e-6}, True),
}
_FORCE_QUANTITIES: dict[str, tuple[str, dict[str, float], bool]] = {
    "displacement": ("m", {"m": 1.0, "mm": 1e-3, "um": 1e-6}, False),
    "force": ("N", {"N": 1.0, "mN": 1e-3, "uN": 1e-6}, False),
}
_POSITION_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6}
_POSITION_RE = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(m|mm|um)?\s*$")


# ===================================================================== Measurement
@dataclass
class Measurement:
    """Measured (or simulated) signals on one time grid, SI units.

    Attributes
    ----------
    t_s : (T,) time [s], strictly increasing.
    voltage_V : (T,) drive at the clamp [V]; None only for purely mechanical records
        (``read_measurement(..., require_voltage=False)``, e.g. a free-decay laser record).
    current_A : (T,) clamp current [A] or None when not measured; NaN = missing sample.
    tip_displacement_m : (T,) v(L, t) [m] or None; NaN = missing sample.
    displacements_m : {x [m]: (T,) displacement at x metres from the clamp [m]}.
    meta : ``# key = value`` metadata of the file (strings).
    conversions : what was converted on read, e.g. ``"current_mA -> current_A (x 0.001)"``.
    source : the file it was read from ("" when built in memory).
    ignored : columns of the file that name no quantity pyactuator uses (skipped on read).
    """

    t_s: np.ndarray
    voltage_V: np.ndarray | None
    current_A: np.ndarray | None = None
    tip_displacement_m: np.ndarray | None = None
    displacements_m: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    conversions: list = field(default_factory=list)
    source: str = ""
    ignored: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.t_s = np.asarray(self.t_s, dtype=float).ravel()
        n = self.t_s.size
        where = self.source or "measurement"

        def arr(name, value):
            if value is None:
                return None
            a = np.asarray(value, dtype=float).ravel()
            if a.size != n:
                raise MeasurementError(f"{where}: {name} has {a.size} samples but time_s has {n}")
            return a

        self.voltage_V = arr("voltage_V", self.voltage_V)
        self.current_A = arr("current_A", self.current_A)
        self.tip_displacement_m = arr("tip_displacement_m", self.tip_displacement_m)
        self.displacements_m = {float(x): arr(f"displacement_m@{x}", v) for x, v in self.displacements_m.items()}
        if n < MIN_SAMPLES:
            raise MeasurementError(f"{where}: {n} samples; at least {MIN_SAMPLES} are needed")
        if not np.all(np.isfinite(self.t_s)) or np.any(np.diff(self.t_s) <= 0):
            raise MeasurementError(f"{where}: time_s must be finite and strictly increasing")
        if self.voltage_V is not None and not np.all(np.isfinite(self.voltage_V)):
            k = int(np.flatnonzero(~np.isfinite(self.voltage_V))[0])
            raise MeasurementError(f"{where}: voltage_V sample {k} (t = {self.t_s[k]!r} s) is missing or not finite")

    def describe(self) -> str:
        """One paragraph on what was read: samples, span and rate, the channels used, the unit
        conversions made, the columns ignored and the channels absent (printed by the CLI)."""
        dt = float(np.median(np.diff(self.t_s)))
        used = [n for n, a in (("voltage_V", self.voltage_V), ("current_A", self.current_A),
                               ("tip_displacement_m", self.tip_displacement_m)) if a is not None]
        used += [f"displacement_m@{x:.6g}" for x in self.displacements_m]
        lines = [f"{self.source or 'measurement'}: {self.t_s.size} samples, {self.t_s[0]:.6g} .. {self.t_s[-1]:.6g} s "
                 f"(median step {dt:.3g} s = {1 / dt:.4g} Hz); channels used: {', '.join(used)}"]
        lines += [f"  converted {c}" for c in self.conversions]
        if self.ignored:
            lines.append(f"  ignored column(s) {', '.join(self.ignored)} (not a quantity pyactuator uses)")
        absent = [n for n, a in (("current_A", self.current_A), ("tip_displacement_m", self.tip_displacement_m))
                  if a is None]
        if absent and self.voltage_V is not None:
            lines.append(f"  no {' or '.join(absent)} column: {'that channel is' if len(absent) == 1 else 'those are'} "
                         "not used")
        return "\n".join(lines)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_solution(cls, sol, displacement_at_m: Sequence[float] = ()) -> "Measurement":
        """The signals of a :class:`~pyactuator.solvers.solution.Solution` as a Measurement (copies)."""
        disp = {float(x): np.array(sol.displacement_at(float(x))) for x in displacement_at_m}
        return cls(np.array(sol.t_s), np.array(sol.voltage_V), np.array(sol.current_A),
                   np.array(sol.tip_displacement_m), disp, dict(sol.meta), [], "")

    # ------------------------------------------------------------------ signal interface
    @property
    def solver(self) -> str:
        """Label used by :func:`pyactuator.plotting.plot_signals` ("measurement")."""
        return "measurement"

    @property
    def duration_s(self) -> float:
        """Last time minus first time [s]."""
        return float(self.t_s[-1] - self.t_s[0])

    @property
    def sample_step_s(self) -> float:
        """Median sampling step [s]."""
        return float(np.median(np.diff(self.t_s)))

    @property
    def positions_m(self) -> list[float]:
        """Positions X [m] of the ``displacement_m@X`` columns."""
        return sorted(self.displacements_m)

    def displacement_at(self, x_m: float) -> np.ndarray:
        """Measured displacement [m] at ``x_m`` metres from the clamp (a ``displacement_m@X`` column).

        The tip displacement is returned for x equal to the ``length_m`` metadata when there
        is no column at that position.  Matching is to 1e-9 m.
        """
        x = float(x_m)
        for key, v in self.displacements_m.items():
            if abs(key - x) <= 1e-9:
                return v
        length = self.meta.get("length_m")
        if length is not None and self.tip_displacement_m is not None:
            try:
                if abs(float(length) - x) <= 1e-9:
                    return self.tip_displacement_m
            except ValueError:
                pass
        have = ", ".join(f"{k:g}" for k in self.positions_m) or "none"
        raise MeasurementError(f"{self.source or 'measurement'}: no displacement column at x = {x!r} m "
                               f"(displacement_m@X columns at: {have})")

    def channels(self) -> dict[str, np.ndarray]:
        """The measured output channels present, by model output name.

        Keys: ``current_A``, ``tip_displacement_m`` and ``displacement_m@X`` (X as written
        by :meth:`to_csv`), each only when the column exists and has at least one sample.
        """
        out = {}
        if self.current_A is not None and np.any(np.isfinite(self.current_A)):
            out["current_A"] = self.current_A
        if self.tip_displacement_m is not None and np.any(np.isfinite(self.tip_displacement_m)):
            out["tip_displacement_m"] = self.tip_displacement_m
        for x in self.positions_m:
            v = self.displacements_m[x]
            if np.any(np.isfinite(v)):
                out[f"displacement_m@{x:.6g}"] = v
        return out

    def drive(self):
        """The measured voltage as a :class:`~pyactuator.model.waveforms.PiecewiseLinear` drive.

        Linear between samples.  The model starts from rest at t = 0: when the file starts
        later, the first sample's voltage is held from t = 0; a non-zero first voltage is a
        step from 0 V at t = 0.  Negative times are refused (shift the time axis first).
        """
        from pyactuator.model.waveforms import PiecewiseLinear

        if self.voltage_V is None:
            raise MeasurementError(f"{self.source or 'measurement'}: no voltage_V column, so no drive")
        if self.t_s[0] < 0:
            raise MeasurementError(
                f"{self.source or 'measurement'}: time starts at {float(self.t_s[0]):.6g} s; the model's rest state is "
                "at t = 0, so shift the time axis to start at >= 0")
        try:
            return PiecewiseLinear(self.t_s, self.voltage_V)
        except ParameterError as exc:
            raise MeasurementError(f"{self.source or 'measurement'}: {exc}") from None

    @property
    def drive_hold(self) -> str | None:
        """The ``# drive_hold = zoh|linear`` metadata of the file, or None when absent."""
        hold = str(self.meta.get("drive_hold", "")).strip().lower()
        return hold or None

    def sampled_drive(self, hold: str | None = None):
        """The voltage column read as the drive that was applied
        (:func:`pyactuator.io.drive.reconstruct_drive`): ``hold`` overrides the file's
        ``drive_hold`` metadata; without either it is ``auto``."""
        from pyactuator.io.drive import reconstruct_drive

        self.drive()          # the same checks (voltage present, t >= 0)
        return reconstruct_drive(self.t_s, self.voltage_V, hold or self.drive_hold or "auto", self.source)

    def charge_C(self, leakage_resistance_ohm: float = math.inf) -> np.ndarray:
        """Charge delivered at the clamp since the first sample [C] (trapezoid rule).

        Missing current samples are bridged by linear interpolation.  With a finite
        ``leakage_resistance_ohm`` the leakage current V / R_cc is subtracted first, so that
        the result is the charge stored in the electrodes (the strain charge).
        """
        from scipy.integrate import cumulative_trapezoid

        if self.current_A is None:
            raise MeasurementError(f"{self.source or 'measurement'}: no current column, so no charge")
        i = _bridge_nan(self.t_s, self.current_A, "current_A", self.source)
        if math.isfinite(leakage_resistance_ohm) and self.voltage_V is not None:
            i = i - self.voltage_V / leakage_resistance_ohm
        return cumulative_trapezoid(i, self.t_s, initial=0.0)

    # ------------------------------------------------------------------ I/O
    def to_csv(self, path: str | Path) -> Path:
        """Write the CSV of docs/formats.md in SI columns (floats as repr; NaN -> empty)."""
        from pyactuator.io.csvout import write_signal_csv

        cols: dict[str, np.ndarray] = {"time_s": self.t_s}
        if self.voltage_V is not None:
            cols["voltage_V"] = self.voltage_V
        if self.current_A is not None:
            cols["current_A"] = self.current_A
        if self.tip_displacement_m is not None:
            cols["tip_displacement_m"] = self.tip_displacement_m
        for x in self.positions_m:
            cols[f"displacement_m@{x:.6g}"] = self.displacements_m[x]
        return write_signal_csv(path, cols, self.meta)

def with_noise(meas: Measurement, current_A: float = 0.0, displacement_m: float = 0.0,
               seed: int | None = 0) -> Measurement:
    """A copy of ``meas`` with white Gaussian noise of the given standard deviations added.

    ``current_A`` [A] is added to the current, ``displacement_m`` [m] to the tip and every
    ``displacement_m@X`` column; ``seed`` fixes the generator (synthetic bench data).
    """
    rng = np.random.default_rng(seed)

    def noisy(a, s):
        if a is None or s == 0:
            return None if a is None else a.copy()
        return a + rng.normal(0.0, s, a.size)

    meta = dict(meas.meta)
    meta["noise"] = f"current {current_A:g} A, displacement {displacement_m:g} m (seed {seed})"
    return Measurement(meas.t_s.copy(), None if meas.voltage_V is None else meas.voltage_V.copy(),
                       noisy(meas.current_A, current_A), noisy(meas.tip_displacement_m, displacement_m),
                       {x: noisy(v, displacement_m) for x, v in meas.displacements_m.items()},
                       meta, list(meas.conversions), meas.source)


def _bridge_nan(t: np.ndarray, y: np.ndarray, name: str, source: str) -> np.ndarray:
    ok = np.isfinite(y)
    if ok.all():
        return y
    if ok.sum() < 2:
        raise MeasurementError(f"{source or 'measurement'}: {name} has fewer than 2 samples")
    return np.interp(t, t[ok], y[ok])


# ===================================================================== CSV parsing
@dataclass
class _Column:
    header: str         # as written in the file
    quantity: str       # time, voltage, current, tip_displacement, displacement, force
    factor: float       # to SI
    si_name: str        # e.g. current_A, displacement_m@0.005
    missing_ok: bool
    position_m: float | None = None


@dataclass
class _Table:
    path: str
    header_line: int
    columns: list[_Column]
    data: dict[str, np.ndarray]     # si_name -> values (SI)
    lines: np.ndarray               # file line of each row
    meta: dict[str, str]
    conversions: list[str]
    ignored: list[str] = field(default_factory=list)


def _fail(path: str, line: int, msg: str) -> MeasurementError:
    return MeasurementError(f"{path}:{line}: {msg}")


def _unquote(cell: str) -> str:
    """A cell without surrounding blanks and one pair of surrounding quotes ("time_s" -> time_s)."""
    s = cell.strip()
    if len(s) >= 2 and s[0] == s[-1] and s[0] in "\"'":
        s = s[1:-1].strip()
    return s


def _parse_header_cell(raw: str, quantities: dict, path: str, line: int, ignore_unknown: bool = False):
    """The column a header cell names; None for an unknown name when ``ignore_unknown`` (unless it is
    close to a known column, which is reported as a typo)."""
    name = _unquote(raw)
    norm = name.translate(_MICRO)
    base, at, pos_text = norm.partition("@")
    allowed = ", ".join(_allowed_headers(quantities))
    if not name:
        raise _fail(path, line, f"empty column name in the header; allowed columns: {allowed}")
    quantity = None
    for q in sorted(quantities, key=len, reverse=True):
        if base == q or base.startswith(q + "_"):
            quantity = q
            break
    if quantity is None:
        close = difflib.get_close_matches(norm, _allowed_headers(quantities), n=1)
        if ignore_unknown and not close:
            return None
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise _fail(path, line, f"column {name!r}: unknown column{hint}; allowed columns: {allowed}")
    si_unit, units, missing_ok = quantities[quantity]
    unit = base[len(quantity) + 1:]
    accepted = ", ".join(f"{quantity}_{u}" for u in units)
    if unit not in units:
        what = f"unit {unit!r} is not accepted" if unit else "the header gives no unit"
        raise _fail(path, line, f"column {name!r}: {what} for {quantity.replace('_', ' ')}; "
                                f"accepted: {accepted}" + (" (with @X)" if quantity == "displacement" and at else ""))
    position = None
    if at:
        if quantity != "displacement" or quantities is _FORCE_QUANTITIES:
            raise _fail(path, line, f"column {name!r}: only displacement columns take a position '@X'")
        m = _POSITION_RE.match(pos_text)
        if not m:
            raise _fail(path, line, f"column {name!r}: position {pos_text!r} after '@' must be a number of metres "
                                    "or a number with unit m, mm or um (e.g. @0.005 or @5mm)")
        position = float(m.group(1)) * _POSITION_UNITS[m.group(2) or "m"]
        if position < 0:
            raise _fail(path, line, f"column {name!r}: position {position!r} m must be >= 0")
        si_name = f"displacement_m@{position:.6g}"
    elif quantity == "displacement" and quantities is _MEASUREMENT_QUANTITIES:
        raise _fail(path, line, f"column {name!r}: a displacement column needs its position, "
                                f"e.g. displacement_m@0.005 (metres) or displacement_um@5mm; "
                                "for the tip use tip_displacement_m")
    else:
        si_name = f"{quantity}_{si_unit}"
    return _Column(name, quantity, units[unit], si_name, missing_ok, position)


def _allowed_headers(quantities: dict) -> list[str]:
    out = []
    for q, (_, units, _) in quantities.items():
        suffix = "@X" if (q == "displacement" and quantities is _MEASUREMENT_QUANTITIES) else ""
        out += [f"{q}_{u}{suffix}" for u in units]
    return out


def _read_table(path: str | Path, quantities: dict, required: Sequence[str], ignore_unknown: bool = False) -> _Table:
    p = Path(path)
    where = str(p)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise MeasurementError(f"{where}: cannot read the file: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise MeasurementError(f"{where}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    lines = text.splitlines()
    meta: dict[str, str] = {}
    header_line = 0
    for n, raw in enumerate(lines, start=1):
        s = raw.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, eq, value = s[1:].partition("=")
            if eq and key.strip():
                meta[key.strip()] = value.strip()
            continue
        header_line = n
        break
    if not text.strip():
        raise MeasurementError(f"{where}: the file has no text (empty, or only blanks or a byte-order mark); "
                               f"expected a header row such as {','.join(_allowed_headers(quantities)[:2])},...")
    if header_line == 0:
        raise MeasurementError(f"{where}: no header row found, only # metadata lines (expected e.g. "
                               f"{','.join(_allowed_headers(quantities)[:1] + ['...'])} after the # metadata lines)")
    header = lines[header_line - 1]
    delim = "," if "," in header else ("\t" if "\t" in header else (";" if ";" in header else ","))
    parsed = [_parse_header_cell(c, quantities, where, header_line, ignore_unknown) for c in header.split(delim)]
    ignored = [_unquote(c) for c, col in zip(header.split(delim), parsed) if col is None]
    keep = [j for j, col in enumerate(parsed) if col is not None]
    cols = [parsed[j] for j in keep]
    seen: dict[str, _Column] = {}
    for c in cols:
        key = c.si_name if c.position_m is not None else c.quantity
        if key in seen:
            raise _fail(where, header_line, f"column {c.header!r}: the same quantity is already given by column "
                                            f"{seen[key].header!r}")
        seen[key] = c
    for q in required:
        if q not in seen:
            _, units, _ = quantities[q]
            raise _fail(where, header_line, f"missing column {q}_{next(iter(units))} (or "
                                            + ", ".join(f"{q}_{u}" for u in list(units)[1:]) + ")")
    ncol = len(parsed)
    values = [[] for _ in cols]
    line_no: list[int] = []
    for n in range(header_line + 1, len(lines) + 1):
        s = lines[n - 1].strip()
        if not s or s.startswith("#"):
            continue
        cells = s.split(delim)
        if len(cells) != ncol:
            raise _fail(where, n, f"{len(cells)} cells but the header (line {header_line}) has {ncol} columns "
                                  f"({', '.join(_unquote(c) for c in header.split(delim))})")
        for j, c in enumerate(cols):
            cell = _unquote(cells[keep[j]])
            if cell == "" or cell.lower() == "nan":
                if not c.missing_ok:
                    raise _fail(where, n, f"column {c.header!r}: missing value "
                                          f"({'empty cell' if cell == '' else 'NaN'}); "
                                          f"{c.quantity} must be present on every line")
                values[j].append(math.nan)
                continue
            try:
                v = float(cell)
            except ValueError:
                raise _fail(where, n, f"column {c.header!r}: {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise _fail(where, n, f"column {c.header!r}: {cell!r} is not a finite number")
            values[j].append(v)
        line_no.append(n)
    nrows = len(line_no)
    if nrows < MIN_SAMPLES:
        raise _fail(where, header_line, f"{nrows} data row(s) after the header; at least {MIN_SAMPLES} samples "
                                        "are needed")
    data: dict[str, np.ndarray] = {}
    conversions: list[str] = []
    for c, vals in zip(cols, values):
        a = np.asarray(vals, dtype=float)
        if c.factor != 1.0:
            a = a * c.factor
            conversions.append(f"{c.header} -> {c.si_name} (x {c.factor:g})")
        elif c.position_m is not None and c.header.translate(_MICRO) != c.si_name:
            conversions.append(f"{c.header} -> {c.si_name}")
        data[c.si_name] = a
    return _Table(where, header_line, cols, data, np.asarray(line_no), meta, conversions, ignored)


def _check_increasing(table: _Table, name: str) -> None:
    t = table.data[name]
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        col = next(c.header for c in table.columns if c.si_name == name)
        kind = "duplicated time" if d[k - 1] == 0 else "time goes backwards"
        raise _fail(table.path, int(table.lines[k]),
                    f"column {col!r}: {kind}: {float(t[k])!r} s follows {float(t[k - 1])!r} s "
                    f"on line {int(table.lines[k - 1])}; "
                    "time must be strictly increasing")


def read_measurement(path: str | Path, require_voltage: bool = True) -> Measurement:
    """Read a measurement / result CSV (docs/formats.md; see the module docstring).

    Values are converted to SI; conversions are listed in ``Measurement.conversions``.
    ``require_voltage=False`` accepts a purely mechanical record (time and displacement,
    e.g. a laser free decay); its ``voltage_V`` is then None.  Raises
    :class:`~pyactuator.errors.MeasurementError` naming the file, line and column.
    """
    required = ["time", "voltage"] if require_voltage else ["time"]
    table = _read_table(path, _MEASUREMENT_QUANTITIES, required, ignore_unknown=True)
    _check_increasing(table, "time_s")
    _check_sampling(table)
    _check_magnitudes(table)
    d = table.data
    disp = {c.position_m: d[c.si_name] for c in table.columns if c.position_m is not None}
    if not require_voltage and "voltage_V" not in d and "tip_displacement_m" not in d and not disp:
        raise _fail(table.path, table.header_line, "no displacement column (tip_displacement_m or displacement_m@X)")
    return Measurement(d["time_s"], d.get("voltage_V"), d.get("current_A"), d.get("tip_displacement_m"),
                       disp, table.meta, table.conversions, table.path, table.ignored)


#: Plausible sampling of a bench recording (DAQ at 10-1000 Hz, and simulated results down to 1 us).
MAX_MEDIAN_STEP_S = 1.0
#: A step longer than this many median steps is a gap (the drive would be bridged by a ramp).
GAP_FACTOR = 20.0
#: Largest plausible magnitude of each channel, SI (a larger value is a unit error or garbage).
PLAUSIBLE_MAGNITUDE = {"voltage_V": 1e3, "current_A": 1e3, "tip_displacement_m": 1.0, "displacement_m": 1.0}


def _check_sampling(table: _Table) -> None:
    """Refuse a time column whose step is implausible for a bench recording (e.g. milliseconds
    under a ``time_s`` header) or that has a gap (a missing stretch the drive would bridge)."""
    t = table.data["time_s"]
    d = np.diff(t)
    col = next(c.header for c in table.columns if c.si_name == "time_s")
    median = float(np.median(d))
    if median > MAX_MEDIAN_STEP_S:
        raise _fail(table.path, table.header_line,
                    f"column {col!r}: median time step {median:.4g} s ({t[-1] - t[0]:.6g} s in all) is implausible "
                    f"for a bench recording (at most {MAX_MEDIAN_STEP_S:g} s); if the times are in milliseconds, "
                    "name the column time_ms (docs/formats.md)")
    k = int(np.argmax(d))
    if d[k] > GAP_FACTOR * median:
        raise _fail(table.path, int(table.lines[k + 1]),
                    f"column {col!r}: a gap of {d[k]:.4g} s between t = {t[k]:.6g} s (line {int(table.lines[k])}) and "
                    f"{t[k + 1]:.6g} s, {d[k] / median:.0f} x the median step {median:.3g} s; the drive would be "
                    "bridged by a straight ramp there: split the record at the gap or fill it")


def _check_magnitudes(table: _Table) -> None:
    """Refuse a value beyond the plausible range of its channel (a unit error or a broken file)."""
    for c in table.columns:
        limit = PLAUSIBLE_MAGNITUDE.get(c.si_name.partition("@")[0])
        if limit is None:
            continue
        a = np.abs(table.data[c.si_name])
        bad = np.flatnonzero(a > limit)
        if bad.size:
            k = int(bad[0])
            unit = c.si_name.partition("@")[0].rpartition("_")[2]
            raise _fail(table.path, int(table.lines[k]),
                        f"column {c.header!r}: {table.data[c.si_name][k]:.4g} {unit} is beyond the plausible range "
                        f"+/-{limit:g} {unit} for this channel; check the unit in the header (docs/formats.md)")


@dataclass
class ForceDisplacement:
    """A force-displacement ramp of the flexure test (paper section 3.4, fig. 9b), SI.

    ``displacement_m`` is the probe's displacement (the beam's deflection at the probe),
    ``force_N`` the force it reads.
    """

    displacement_m: np.ndarray
    force_N: np.ndarray
    meta: dict = field(default_factory=dict)
    conversions: list = field(default_factory=list)
    source: str = ""


def read_force_displacement(path: str | Path) -> ForceDisplacement:
    """Read a flexure-test CSV: columns ``displacement_m`` (or ``_mm``, ``_um``) and ``force_N``
    (or ``_mN``, ``_uN``), ``# key = value`` metadata before the header; no missing cells.

    Raises :class:`~pyactuator.errors.MeasurementError` naming file, line and column.
    """
    table = _read_table(path, _FORCE_QUANTITIES, ["displacement", "force"])
    return ForceDisplacement(table.data["displacement_m"], table.data["force_N"], table.meta,
                             table.conversions, table.path)

