"""Stiffness and Young's modulus from a flexure test (paper section 3.4, eqs. 3.4-3.5).

:func:`identify_stiffness` fits F = k v + F_0 to a force-displacement ramp, checks its
linearity and turns k [N/m] into E = 4 k l^3 / (w h^3) [Pa] (:class:`StiffnessResult`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify.results import (
    format_uncertain,
    jsonable,
    sample_geometry,
)
from pyactuator.io.measurement import ForceDisplacement
from pyactuator.model.parameters import Geometry

__all__ = ["identify_stiffness", "StiffnessResult"]


@dataclass
class StiffnessResult:
    """Flexure-test stiffness and Young's modulus (paper eqs. 3.4-3.5).

    E = 4 k l^3 / (w h^3) is the cantilever stiffness k = 3 E I / l^3 solved for E, with
    l the distance from the clamp to the probe.  ``displacement_m`` and ``force_N`` are
    the points fitted (for plots).
    """

    stiffness_N_m: float
    stiffness_uncertainty_N_m: float
    intercept_N: float
    intercept_uncertainty_N: float
    r_squared: float
    curvature_t: float
    linear: bool
    young_modulus_Pa: float
    young_modulus_uncertainty_Pa: float
    load_position_m: float
    samples: int
    notes: list[str]
    source: str = ""
    displacement_m: np.ndarray | None = field(default=None, repr=False)
    force_N: np.ndarray | None = field(default=None, repr=False)

    def parameters(self) -> dict[str, float]:
        """The identified values under their parameter-file keys (Pa)."""
        return {"young_modulus_Pa": self.young_modulus_Pa}

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("displacement_m", "force_N")}
        d["method"] = "stiffness"
        d["parameters"] = self.parameters()
        return jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        lines = [f"stiffness identification (eqs. 3.4-3.5){' of ' + self.source if self.source else ''}: "
                 f"{self.samples} points, load at {self.load_position_m * 1e3:.4g} mm",
                 f"  k = {format_uncertain(self.stiffness_N_m, self.stiffness_uncertainty_N_m, 'N/m')}",
                 f"  E = {format_uncertain(self.young_modulus_Pa, self.young_modulus_uncertainty_Pa, 'MPa', 1e-6)}",
                 f"  intercept {self.intercept_N * 1e6:.3g} +/- {self.intercept_uncertainty_N * 1e6:.2g} uN, "
                 f"R^2 = {self.r_squared:.6f}, curvature t = {self.curvature_t:.2f} "
                 f"({'linear' if self.linear else 'NOT linear'})"]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def identify_stiffness(force_N, displacement_m=None, geometry=None, *, load_position_m: float | None = None,
                       geometry_uncertainty_m: Sequence[float] | None = None,
                       fit_intercept: bool = True) -> StiffnessResult:
    """Stiffness k [N/m] and Young's modulus E [Pa] from a force-displacement ramp (paper section 3.4).

    ``force_N`` and ``displacement_m`` are arrays (or pass a :class:`ForceDisplacement`
    as the first argument).  F = k v + F_0 is fitted by linear least squares (the
    intercept absorbs the probe's contact offset; ``fit_intercept=False`` forces F_0 = 0),
    with the standard error of k from the residuals.  Linearity: R^2, and the t-statistic
    of a quadratic term added to the fit (|t| > 3 means a significant curvature: beyond
    the linear range, or the probe slipping).  E = 4 k l^3 / (w h^3) (eq. 3.5) with l =
    ``load_position_m`` (default: the sample length) and w, h from ``geometry`` (a
    :class:`Geometry` or :class:`ActuatorParameters`); its uncertainty propagates the
    uncertainty of k and, optionally, ``geometry_uncertainty_m`` = (u_l, u_w, u_h):
    (u_E/E)^2 = (u_k/k)^2 + (3 u_l/l)^2 + (u_w/w)^2 + (3 u_h/h)^2.
    """
    source = ""
    if isinstance(force_N, ForceDisplacement):
        record = force_N
        if geometry is None and displacement_m is not None:
            geometry = displacement_m
        force_N, displacement_m, source = record.force_N, record.displacement_m, record.source
    if geometry is None:
        raise ParameterError("identify_stiffness needs the sample geometry (Geometry or ActuatorParameters)")
    g = sample_geometry(geometry)
    F, x = _ramp_points(force_N, displacement_m, fit_intercept)
    n = F.size
    A = np.column_stack([x, np.ones_like(x)]) if fit_intercept else x[:, None]
    coef, *_ = np.linalg.lstsq(A, F, rcond=None)
    res = F - A @ coef
    dof = n - A.shape[1]
    notes: list[str] = []
    s2 = float(res @ res) / dof if dof > 0 else 0.0
    cov = s2 * np.linalg.inv(A.T @ A)
    k, uk = float(coef[0]), math.sqrt(max(cov[0, 0], 0.0))
    F0, uF0 = (float(coef[1]), math.sqrt(max(cov[1, 1], 0.0))) if fit_intercept else (0.0, 0.0)
    ss_tot = float(np.sum((F - F.mean()) ** 2)) if fit_intercept else float(np.sum(F**2))
    r2 = 1.0 - float(res @ res) / ss_tot if ss_tot > 0 else math.nan
    curvature_t = 0.0
    if n >= A.shape[1] + 2:
        curvature_t = _quadratic_term_t(x, F, A)
    else:
        notes.append("too few points to test the linearity with a quadratic term")
    linear = bool(abs(curvature_t) <= 3.0 and (not math.isfinite(r2) or r2 >= 0.99))
    if not linear:
        notes.append(f"the force-displacement curve is not linear (quadratic-term t = {curvature_t:.3g}, "
                     f"R^2 = {r2:.5f}): use the initial, linear part of the ramp")
    if k <= 0:
        notes.append("the stiffness is not positive: check the signs of force and displacement")
    load_m = float(load_position_m) if load_position_m is not None else g.length_m
    if not (0 < load_m <= g.length_m * (1 + 1e-9)):
        raise ParameterError(f"load_position_m = {load_m!r}: must be in (0, length_m = {g.length_m!r}]")
    E, uE = _young_modulus(k, uk, load_m, g, geometry_uncertainty_m)
    return StiffnessResult(k, uk, F0, uF0, r2, curvature_t, linear, E, uE, load_m, n, notes, source, x, F)


def _ramp_points(force_N, displacement_m, fit_intercept: bool) -> tuple[np.ndarray, np.ndarray]:
    """The finite (force [N], displacement [m]) pairs, refused when too few or all at one displacement."""
    F = np.asarray(force_N, dtype=float).ravel()
    x = np.asarray(displacement_m, dtype=float).ravel()
    if F.size != x.size:
        raise MeasurementError(f"force has {F.size} samples but displacement has {x.size}")
    ok = np.isfinite(F) & np.isfinite(x)
    F, x = F[ok], x[ok]
    needed = 3 if fit_intercept else 2
    if F.size < needed:
        raise MeasurementError(f"identify stiffness needs at least {needed} force-displacement points, got {F.size}")
    if np.ptp(x) == 0:
        raise MeasurementError("identify stiffness: all displacements are equal")
    return F, x


def _quadratic_term_t(x: np.ndarray, F: np.ndarray, A: np.ndarray) -> float:
    """t-statistic of a quadratic term ((x - mean) / range)^2 added to the line fit's design matrix ``A``."""
    xc = (x - x.mean()) / np.ptp(x)
    A2 = np.column_stack([A, xc**2])
    c2, *_ = np.linalg.lstsq(A2, F, rcond=None)
    res = F - A2 @ c2
    s2 = float(res @ res) / (F.size - A2.shape[1])
    cov = s2 * np.linalg.inv(A2.T @ A2)
    if cov[-1, -1] > 0:
        return float(c2[-1] / math.sqrt(cov[-1, -1]))
    return 0.0 if c2[-1] == 0 else math.inf


def _young_modulus(k: float, uk: float, load_m: float, g: Geometry,
                   geometry_uncertainty_m: Sequence[float] | None) -> tuple[float, float]:
    """E = 4 k l^3 / (w h^3) [Pa] (eq. 3.5) and its standard uncertainty."""
    w, h = g.width_m, g.thickness_m
    E = 4.0 * k * load_m**3 / (w * h**3)
    rel2 = (uk / k) ** 2 if k else math.inf
    if geometry_uncertainty_m is not None:
        ul, uw, uh = (float(v) for v in geometry_uncertainty_m)
        rel2 += (3 * ul / load_m) ** 2 + (uw / w) ** 2 + (3 * uh / h) ** 2
    return E, abs(E) * math.sqrt(rel2)
