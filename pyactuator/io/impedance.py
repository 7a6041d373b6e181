"""Impedance spectra: the package's impedance CSV and potentiostat exports, read into an
:class:`ImpedanceRecord`.

The package's CSV (docs/formats.md, "Impedance CSV")::

    # key = value                      <- metadata lines (any number), before the header
    frequency_Hz,z_real_ohm,z_imag_ohm,tip_per_volt_real_m_V,tip_per_volt_imag_m_V
    0.01,650.2,-7610.0,2.1e-05,-3.0e-07
    ...

Z = z_real + j z_imag is the impedance at the clamp (V / I, a capacitive spectrum has
z_imag < 0); tip_per_volt = tip displacement per volt of drive, complex (optional, both
columns or neither).  Other columns (|Z|, phase, ...) are ignored with a note, unless their
name is close to a known one (then it is an error, as in the measurement CSV).  Accepted
units: ``frequency_Hz`` / ``_kHz``, ``z_*_ohm`` / ``_kohm``, ``tip_per_volt_*_m_V`` /
``_mm_V`` / ``_um_V``; values are converted to SI on read.  The tip columns may have empty
cells (missing samples); the impedance may not.  Any row order (potentiostats often sweep
down).

Potentiostat exports are read through the optional dependency impedance.py
(``pip install impedance``; its ``impedance.preprocessing`` readers), chosen by the file's
suffix (:data:`POTENTIOSTAT_SUFFIXES`) or by ``potentiostat=`` (CLI ``--potentiostat``),
one of :data:`POTENTIOSTATS`.  They give frequency and impedance only.

Errors (:class:`pyactuator.errors.MeasurementError`) name the file and the line (CSV) or the
point (exports) and column, and say what is allowed: unknown column, missing column, a
non-numeric or non-finite cell, a frequency <= 0, a frequency that appears twice, fewer
than :data:`MIN_POINTS` points, an export impedance.py cannot parse.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyactuator.errors import MeasurementError
from pyactuator.io.measurement import _fail, _read_table

__all__ = ["ImpedanceRecord", "read_impedance", "is_impedance_file", "POTENTIOSTATS", "POTENTIOSTAT_SUFFIXES",
           "MIN_POINTS", "IMPEDANCE_COLUMNS", "TIP_COLUMNS"]

#: Fewest frequencies an impedance record may have.
MIN_POINTS = 3
#: Required columns of the impedance CSV (SI spelling).
IMPEDANCE_COLUMNS = ("frequency_Hz", "z_real_ohm", "z_imag_ohm")
#: Optional columns: tip displacement per volt, real and imaginary parts.
TIP_COLUMNS = ("tip_per_volt_real_m_V", "tip_per_volt_imag_m_V")

#: Potentiostat export formats -> the impedance.py reader (``impedance.preprocessing``).
POTENTIOSTATS = {
    "gamry": "readGamry", "biologic": "readBioLogic", "autolab": "readAutolab", "zplot": "readZPlot",
    "parstat": "readParstat", "versastudio": "readVersaStudio", "chinstruments": "readCHInstruments",
    "powersuite": "readPowerSuite",
}
#: File suffixes (lower case) that select a potentiostat format without ``potentiostat=``.
POTENTIOSTAT_SUFFIXES = {".dta": "gamry", ".mpt": "biologic", ".z": "zplot", ".par": "versastudio"}

# quantity -> (SI unit, {unit: factor to SI}, missing cells allowed): the conventions of
# pyactuator.io.measurement (header ``quantity_unit``)
_IMPEDANCE_QUANTITIES: dict[str, tuple[str, dict[str, float], bool]] = {
    "frequency": ("Hz", {"Hz": 1.0, "kHz": 1e3}, False),
    "z_real": ("ohm", {"ohm": 1.0, "kohm": 1e3}, False),
    "z_imag": ("ohm", {"ohm": 1.0, "kohm": 1e3}, False),
    "tip_per_volt_real": ("m_V", {"m_V": 1.0, "mm_V": 1e-3, "um_V": 1e-6}, True),
    "tip_per_volt_imag": ("m_V", {"m_V": 1.0, "mm_V": 1e-3, "um_V": 1e-6}, True),
}


@dataclass
class ImpedanceRecord:
    """A measured (or computed) impedance spectrum, SI units.

    Attributes
    ----------
    frequency_Hz : (K,) frequencies [Hz], > 0, all different (any order).
    impedance_ohm : (K,) complex impedance at the clamp, V / I [ohm].
    tip_per_volt_m_V : (K,) complex tip displacement per volt [m/V], or None; NaN = missing.
    meta : ``# key = value`` metadata (strings).
    source : the file it was read from ("" when built in memory).
    reader : what read it ("csv" or a key of :data:`POTENTIOSTATS`).
    conversions : unit conversions made on read.
    lines : file line of each point (CSV), or None.
    ignored : columns of the file that name no quantity pyactuator uses (skipped on read).
    """

    frequency_Hz: np.ndarray
    impedance_ohm: np.ndarray
    tip_per_volt_m_V: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    source: str = ""
    reader: str = "csv"
    conversions: list = field(default_factory=list)
    lines: np.ndarray | None = field(default=None, repr=False)
    ignored: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self.frequency_Hz = np.asarray(self.frequency_Hz, dtype=float).ravel()
        self.impedance_ohm = np.asarray(self.impedance_ohm, dtype=complex).ravel()
        if self.tip_per_volt_m_V is not None:
            self.tip_per_volt_m_V = np.asarray(self.tip_per_volt_m_V, dtype=complex).ravel()
        _check_record(self)

    def describe(self) -> str:
        """One paragraph on what was read: points, frequency span, channels, reader, conversions,
        ignored columns (printed by the CLI)."""
        f = self.frequency_Hz
        lines = [f"{self.source or 'impedance record'}: impedance spectrum, {self.size} frequencies, "
                 f"{f.min():.4g} .. {f.max():.4g} Hz, read as {self.reader}; channels used: "
                 + ", ".join(self.channels())]
        lines += [f"  converted {c}" for c in self.conversions]
        if self.ignored:
            lines.append(f"  ignored column(s) {', '.join(self.ignored)} (not a quantity pyactuator uses)")
        return "\n".join(lines)

    @property
    def size(self) -> int:
        """Number of frequencies K."""
        return int(self.frequency_Hz.size)

    @property
    def omega_rad_s(self) -> np.ndarray:
        """Angular frequencies 2 pi f [rad/s]."""
        return 2.0 * np.pi * self.frequency_Hz

    def channels(self) -> dict[str, np.ndarray]:
        """The complex channels present: ``impedance_ohm`` and, when measured (at least one
        finite sample), ``tip_per_volt_m_V``."""
        out = {"impedance_ohm": self.impedance_ohm}
        if self.tip_per_volt_m_V is not None and np.any(np.isfinite(self.tip_per_volt_m_V)):
            out["tip_per_volt_m_V"] = self.tip_per_volt_m_V
        return out


def _check_record(rec: ImpedanceRecord) -> None:
    where = rec.source or "impedance record"
    f, z, h = rec.frequency_Hz, rec.impedance_ohm, rec.tip_per_volt_m_V
    if z.size != f.size or (h is not None and h.size != f.size):
        raise MeasurementError(f"{where}: {f.size} frequencies but {z.size} impedances"
                               + ("" if h is None else f" and {h.size} tip_per_volt values"))
    if f.size < MIN_POINTS:
        raise MeasurementError(f"{where}: {f.size} frequencies; at least {MIN_POINTS} are needed")

    def point(k: int) -> str:
        if rec.lines is not None:
            return f"{where}:{int(rec.lines[k])}"
        return f"{where}, point {k}"

    for k in np.flatnonzero(~np.isfinite(f) | (f <= 0))[:1]:
        raise MeasurementError(f"{point(k)}: frequency_Hz = {float(f[k])!r}: frequencies must be finite and > 0 Hz")
    for k in np.flatnonzero(~np.isfinite(z))[:1]:
        raise MeasurementError(f"{point(k)}: impedance {complex(z[k])!r} at {float(f[k])!r} Hz is not finite; "
                               "the impedance must be present at every frequency")
    order = np.argsort(f, kind="stable")
    same = np.flatnonzero(np.diff(f[order]) == 0)
    if same.size:
        a, b = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise MeasurementError(f"{point(b)}: frequency_Hz = {float(f[b])!r} Hz appears twice (first at {point(a)}); "
                               "every frequency must appear once (average repeated sweeps first)")


# ===================================================================== reading
def read_impedance(path: str | Path, potentiostat: str | None = None) -> ImpedanceRecord:
    """Read an impedance spectrum (see the module docstring).

    ``potentiostat``: one of :data:`POTENTIOSTATS` to read a potentiostat export through
    impedance.py, ``"csv"`` for the package's CSV, or None: by suffix
    (:data:`POTENTIOSTAT_SUFFIXES`), else the package's CSV.  Raises
    :class:`~pyactuator.errors.MeasurementError` naming file, line (or point) and column.
    """
    kind = _reader_of(path, potentiostat)
    if kind == "csv":
        return _read_csv(path)
    return _read_export(path, kind)


def _reader_of(path: str | Path, potentiostat: str | None) -> str:
    if potentiostat is None:
        kind = POTENTIOSTAT_SUFFIXES.get(Path(path).suffix.lower(), "csv")
        if kind != "csv":                  # the header wins over the suffix (a package CSV named *.mpt)
            cells = _header_cells(path)
            time_cols = [c for c in cells if c.startswith("time_")]
            if _is_time_header(cells):
                raise MeasurementError(f"{path}: a time record (column {time_cols[0]}), not an impedance spectrum, "
                                       "although the suffix is a potentiostat export's; read it as a measurement CSV")
            if any(c.startswith("frequency_") for c in cells):
                return "csv"
        return kind
    key = str(potentiostat).strip().lower()
    if key != "csv" and key not in POTENTIOSTATS:
        raise MeasurementError(f"{path}: potentiostat {potentiostat!r} is not supported; allowed: csv, "
                               + ", ".join(POTENTIOSTATS))
    return key


def _read_csv(path: str | Path) -> ImpedanceRecord:
    table = _read_table(path, _IMPEDANCE_QUANTITIES, ["frequency", "z_real", "z_imag"], ignore_unknown=True)
    d = table.data
    tip = [c for c in TIP_COLUMNS if c in d]
    if len(tip) == 1:
        other = next(c for c in TIP_COLUMNS if c not in d)
        raise _fail(table.path, table.header_line, f"column {tip[0]!r} needs its partner {other!r} (the tip "
                                                   "response is complex: give both columns or neither)")
    h = d["tip_per_volt_real_m_V"] + 1j * d["tip_per_volt_imag_m_V"] if tip else None
    if h is not None:
        bad = np.flatnonzero(np.isnan(d["tip_per_volt_real_m_V"]) != np.isnan(d["tip_per_volt_imag_m_V"]))
        if bad.size:
            raise _fail(table.path, int(table.lines[bad[0]]), "tip_per_volt: one of the real and imaginary parts "
                                                               "is missing; leave both empty or give both")
    return ImpedanceRecord(d["frequency_Hz"], d["z_real_ohm"] + 1j * d["z_imag_ohm"], h, table.meta, table.path,
                           "csv", table.conversions, table.lines, list(table.ignored))


def _preprocessing(path: str | Path):
    """impedance.py's ``impedance.preprocessing`` (optional dependency), imported on demand."""
    try:
        from impedance import preprocessing
    except ImportError:
        raise MeasurementError(f"{path}: reading potentiostat exports needs the optional dependency impedance.py: "
                               "`pip install impedance` (or `pip install pyactuator[eis]`), or convert the file "
                               "to the impedance CSV (frequency_Hz, z_real_ohm, z_imag_ohm)") from None
    return preprocessing


def _read_export(path: str | Path, kind: str) -> ImpedanceRecord:
    p = Path(path)
    if not p.is_file():
        raise MeasurementError(f"{p}: cannot read the file: no such file")
    reader = getattr(_preprocessing(p), POTENTIOSTATS[kind])
    try:
        f, z = reader(str(p))
    except (AssertionError, IndexError, ValueError, UnboundLocalError, KeyError, UnicodeDecodeError) as exc:
        # impedance.py's readers signal a foreign layout with these (assert on missing headers,
        # unbound start line, short rows)
        raise MeasurementError(f"{p}: not a readable {kind} impedance export (impedance.py's "
                               f"{POTENTIOSTATS[kind]} failed: {type(exc).__name__}: {exc}); choose the format "
                               "with --potentiostat (" + ", ".join(POTENTIOSTATS) + ") or use the impedance CSV"
                               ) from None
    return ImpedanceRecord(np.asarray(f, dtype=float), np.asarray(z, dtype=complex), None,
                           {"potentiostat": kind}, str(p), kind)


def is_impedance_file(path: str | Path, potentiostat: str | None = None) -> bool:
    """True when ``path`` is an impedance spectrum rather than a time record.

    The header (the first line that is neither blank nor ``#``) decides first: a ``time_``
    column without a ``z_real_`` / ``z_imag_`` column makes it a time record (whatever the suffix,
    and even with a ``frequency_`` column);
    a ``frequency_`` column, or a column name close to an impedance column (a typo such as
    ``frequncy_Hz``, which the impedance reader then reports), makes it a spectrum.  Otherwise
    the suffix of a potentiostat export (:data:`POTENTIOSTAT_SUFFIXES`) or ``potentiostat``
    (not ``"csv"``) makes it a spectrum.  Unreadable files give False (unless a suffix or
    ``potentiostat`` says otherwise: the reader then reports why)."""
    cells = _header_cells(path)
    if _is_time_header(cells):
        return False
    if Path(path).suffix.lower() in POTENTIOSTAT_SUFFIXES:
        return True
    if any(c.startswith("frequency_") or _close_to_impedance(c) for c in cells):
        return True
    return potentiostat is not None and str(potentiostat).lower() != "csv" and not any(
        c.startswith("time_") for c in cells)


def _is_time_header(cells: list[str]) -> bool:
    """A time record's header: a ``time_`` column and no impedance (``z_real_``, ``z_imag_``) column."""
    return any(c.startswith("time_") for c in cells) and not any(c.startswith(("z_real_", "z_imag_")) for c in cells)


def _close_to_impedance(cell: str) -> bool:
    """True for a header cell that looks like a misspelt impedance column (``frequncy_Hz``)."""
    import difflib

    names = [f"{q}_{u}" for q, (_, units, _) in _IMPEDANCE_QUANTITIES.items() for u in units]
    return bool(difflib.get_close_matches(cell, names, n=1, cutoff=0.8))


def _header_cells(path: str | Path) -> list[str]:
    """The cells of the first line that is neither blank nor ``#`` (unquoted), [] if unreadable."""
    try:
        with open(path, encoding="utf-8-sig") as fh:
            for raw in fh:
                s = raw.strip()
                if s and not s.startswith("#"):
                    delim = "," if "," in s else ("\t" if "\t" in s else (";" if ";" in s else ","))
                    return [c.strip().strip("\"'").strip() for c in s.split(delim)]
    except (OSError, UnicodeDecodeError):
        return []
    return []
