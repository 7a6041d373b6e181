"""Impedance CSV output (docs/formats.md, "Impedance CSV"), written atomically.

Columns ``frequency_Hz, z_real_ohm, z_imag_ohm`` and, when the response has a tip channel,
``tip_per_volt_real_m_V, tip_per_volt_imag_m_V``; ``# key = value`` metadata lines before the
header as in the signal CSV (:mod:`pyactuator.io.csvout`).  Z is V / I at the clamp with I the
current into the actuator, ``e^{j omega t}`` convention (Im Z < 0 for a capacitive response).
The reader is :mod:`pyactuator.io.impedance`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.io.csvout import write_signal_csv

__all__ = ["write_impedance_csv", "IMPEDANCE_COLUMNS", "TIP_COLUMNS", "SIGN_CONVENTION"]

#: Columns every impedance CSV has.
IMPEDANCE_COLUMNS = ("frequency_Hz", "z_real_ohm", "z_imag_ohm")
#: Columns of the optional tip displacement per volt.
TIP_COLUMNS = ("tip_per_volt_real_m_V", "tip_per_volt_imag_m_V")
#: The ``# convention`` metadata line written into every file.
SIGN_CONVENTION = "Z = V / I at the clamp, I into the actuator; exp(+j omega t), Im Z < 0 capacitive"


def write_impedance_csv(path: str | Path, response, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``response`` to ``path`` as an impedance CSV; returns the path.

    ``response``: any object with ``frequency_Hz`` [Hz], complex ``impedance_ohm`` [ohm] and
    optionally complex ``tip_per_volt_m_V`` [m/V] (None or absent: no tip columns), such as
    :class:`pyactuator.solvers.frequency.FrequencyResponse`.  ``metadata``: ``# key = value``
    lines, written after ``# convention = ...`` (values on one line each).  A NaN value is written
    as two empty cells (a missing value).
    """
    f = np.asarray(response.frequency_Hz, dtype=float)
    z = np.asarray(response.impedance_ohm, dtype=complex)
    if f.ndim != 1 or z.shape != f.shape:
        raise ParameterError(f"impedance CSV {path}: frequency_Hz {f.shape} and impedance_ohm {z.shape} "
                             "must be 1-D arrays of one length")
    cols = {"frequency_Hz": f, **dict(zip(IMPEDANCE_COLUMNS[1:], _parts(z)))}
    tip = getattr(response, "tip_per_volt_m_V", None)
    if tip is not None:
        tip = np.asarray(tip, dtype=complex)
        if tip.shape != f.shape:
            raise ParameterError(f"impedance CSV {path}: tip_per_volt_m_V {tip.shape} must match "
                                 f"frequency_Hz {f.shape}")
        cols.update(zip(TIP_COLUMNS, _parts(tip)))
    meta = {"convention": SIGN_CONVENTION}
    for k, v in (metadata or {}).items():
        text = str(v)
        if "\n" in text or "\r" in text:
            raise ParameterError(f"impedance CSV {path}: metadata {k!r} must be on one line")
        meta[str(k)] = text
    return write_signal_csv(path, cols, meta)


def _parts(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(real, imaginary) parts, both NaN (empty cells) where either is NaN: a missing value."""
    missing = np.isnan(values.real) | np.isnan(values.imag)
    return np.where(missing, np.nan, values.real), np.where(missing, np.nan, values.imag)
