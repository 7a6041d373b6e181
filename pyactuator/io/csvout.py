"""CSV output: the signal file of docs/formats.md (``# key = value`` metadata, one header row,
the columns), written atomically (:mod:`pyactuator.atomic`) by solutions
(:meth:`pyactuator.solvers.solution.Solution.to_csv`) and measurements
(:meth:`pyactuator.io.measurement.Measurement.to_csv`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pyactuator.atomic import atomic_path

__all__ = ["write_signal_csv"]


def write_signal_csv(path: str | Path, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> Path:
    """Write ``# key = value`` metadata lines, one header row and the columns (%.17g; NaN -> empty)."""
    p = Path(path)
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    with atomic_path(p) as tmp, tmp.open("w", encoding="utf-8") as fh:
        for k, v in meta.items():
            fh.write(f"# {k} = {v}\n")
        fh.write(",".join(names) + "\n")
        for row in data:
            fh.write(",".join("" if np.isnan(x) else repr(float(x)) for x in row) + "\n")
    return p
