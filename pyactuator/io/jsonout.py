"""JSON output: one sanitiser and one atomic writer for every result that is saved as JSON.

* :func:`jsonable` turns dicts, lists, tuples, numpy arrays and numpy scalars into plain
  Python values; a non-finite number (inf, NaN) becomes ``None`` (``null``), so the file
  is strict JSON (``allow_nan=False``);
* :func:`write_json` writes such a value to a temporary file in the target's directory
  and renames it over the target (``os.replace``): a reader sees the old file or the
  new one, never half of one.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pyactuator.atomic import write_text_atomic

__all__ = ["json_number", "jsonable", "write_json"]


def json_number(x: Any) -> Any:
    """JSON-ready number: bool, int or float, and None for None, inf and NaN."""
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


def jsonable(obj: Any) -> Any:
    """``obj`` with every dict, list, tuple and array made JSON-ready (non-finite numbers -> None).

    Dict keys become strings; strings and None pass unchanged; any other leaf goes
    through :func:`json_number`.
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [jsonable(v) for v in obj.tolist()]
    if isinstance(obj, str) or obj is None:
        return obj
    return json_number(obj)


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Write ``jsonable(obj)`` as strict JSON (and a final newline) to ``path``, atomically; returns the path."""
    p = Path(path)
    text = json.dumps(jsonable(obj), indent=indent, allow_nan=False) + "\n"
    return write_text_atomic(p, text)
