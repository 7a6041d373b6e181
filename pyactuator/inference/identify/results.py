"""What the bench methods share in their results: JSON sanitising, combining half periods, text.

* :func:`jsonable` turns a result's fields into JSON-ready values (an infinite or
  undefined number becomes ``null``; it is :func:`pyactuator.io.jsonout.jsonable`);
* :func:`weighted_mean` combines the per-half-period values of a method: the
  inverse-variance weighted mean, with the larger of the internal and the external
  (Birge) uncertainty;
* :func:`format_uncertain` writes "value +/- u unit (relative %)" for the summaries;
* :func:`sample_geometry` accepts a parameter set or a bare geometry.
"""

from __future__ import annotations

import math

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.io.jsonout import json_number, jsonable
from pyactuator.model.parameters import ActuatorParameters, Geometry

__all__ = ["jsonable", "json_number", "weighted_mean", "format_uncertain", "sample_geometry"]


def weighted_mean(values: np.ndarray, sigmas: np.ndarray) -> tuple[float, float]:
    """Inverse-variance weighted mean of ``values`` and its standard uncertainty (same unit).

    The uncertainty is the larger of the internal one, 1 / sqrt(sum w) with w = 1 / sigma^2,
    and the external one from the scatter, sqrt(sum w (v - mean)^2 / ((n - 1) sum w)) (the
    Birge ratio times the internal one).  Values without a finite positive sigma are
    dropped; when none has one, the plain mean and its standard error are returned.
    """
    v = np.asarray(values, dtype=float)
    s = np.asarray(sigmas, dtype=float)
    ok = np.isfinite(v) & np.isfinite(s) & (s > 0)
    if not ok.any():
        return _plain_mean(v)
    v, s = v[ok], s[ok]
    w = 1.0 / s**2
    mean = float(np.sum(w * v) / np.sum(w))
    internal = 1.0 / math.sqrt(np.sum(w))
    if v.size > 1:
        external = math.sqrt(float(np.sum(w * (v - mean) ** 2)) / ((v.size - 1) * np.sum(w)))
    else:
        external = 0.0
    return mean, max(internal, external)


def _plain_mean(values: np.ndarray) -> tuple[float, float]:
    """Mean of the finite values and its standard error (NaN for a single value)."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return math.nan, math.nan
    error = float(finite.std(ddof=1) / math.sqrt(finite.size)) if finite.size > 1 else math.nan
    return float(finite.mean()), error


def format_uncertain(value: float, uncertainty: float, unit: str, scale: float = 1.0) -> str:
    """"value +/- uncertainty unit (relative %)", both multiplied by ``scale`` (e.g. 1e3 for F -> mF)."""
    if not math.isfinite(value):
        return f"{value} {unit}"
    if not (math.isfinite(uncertainty) and uncertainty > 0):
        return f"{value * scale:.5g} {unit}"
    return (f"{value * scale:.5g} +/- {uncertainty * scale:.2g} {unit} "
            f"({100 * uncertainty / abs(value):.2g} %)")


def sample_geometry(params: ActuatorParameters | Geometry) -> Geometry:
    """The sample geometry (lengths in m) of a parameter set, or the geometry itself."""
    if isinstance(params, ActuatorParameters):
        return params.geometry
    if isinstance(params, Geometry):
        return params
    raise ParameterError("expected ActuatorParameters or Geometry for the sample geometry, "
                         f"got {type(params).__name__}")
