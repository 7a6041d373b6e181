"""Strain-to-charge ratio alpha from charge and tip displacement (paper section 3.3, eqs. 3.2-3.3).

:func:`identify_coupling` integrates the clamp current to the charge density, turns the tip
displacement into the bending strain, and takes alpha = d(strain) / d(charge density)
[m^3/C] over the peak-to-peak swings between half-period ends (:class:`CouplingSwing`),
combined into a :class:`CouplingResult`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify.results import (
    format_uncertain,
    jsonable,
    sample_geometry,
    weighted_mean,
)
from pyactuator.inference.identify.signals import (
    HalfPeriod,
    Switch,
    bridge_missing,
    end_value,
    half_periods,
    record_ends_early,
)
from pyactuator.io.measurement import Measurement
from pyactuator.model.parameters import ActuatorParameters, Geometry

__all__ = ["identify_coupling", "CouplingResult", "CouplingSwing", "bending_strain"]

_BEFORE_FIRST_SWITCH = "before the first switch"


@dataclass
class CouplingSwing:
    """One peak-to-peak swing between the ends of two consecutive half periods (SI units)."""

    t_from_s: float
    t_to_s: float
    charge_C: float
    charge_density_C_m3: float
    tip_displacement_m: float
    strain: float
    alpha_m3_C: float
    alpha_uncertainty_m3_C: float

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        return jsonable(dict(self.__dict__))


@dataclass
class CouplingResult:
    """Strain-to-charge ratio alpha = dS / d(rho_c) [m^3/C] (paper eqs. 3.2-3.3).

    ``strain`` is how the bending strain was computed: "arc" (eq. 3.3 as a fraction,
    eps_b = h v / (L^2 + v^2), exact for a circular arc) or "linear" (h v / L^2, the
    small-deflection limit, which matches the package's linear beam exactly).
    ``series`` holds the sampled ``t_s`` [s], ``charge_density_C_m3`` and ``strain`` (for
    plots).
    """

    alpha_m3_C: float
    alpha_uncertainty_m3_C: float
    alpha_regression_m3_C: float
    strain: str
    swings: list[CouplingSwing]
    notes: list[str]
    source: str = ""
    measurement: Measurement | None = field(default=None, repr=False)
    series: dict = field(default_factory=dict, repr=False)

    def parameters(self) -> dict[str, float]:
        """The identified values under their parameter-file keys (m^3/C)."""
        return {"strain_to_charge_m3_C": self.alpha_m3_C}

    def to_dict(self) -> dict:
        """JSON-ready dict (inf / NaN written as null)."""
        d = {k: v for k, v in self.__dict__.items() if k not in ("swings", "measurement", "series")}
        d["method"] = "coupling"
        d["parameters"] = self.parameters()
        d["swings"] = [s.to_dict() for s in self.swings]
        return jsonable(d)

    def summary(self) -> str:
        """Human-readable report with values, uncertainties and notes."""
        lines = [f"coupling identification (eqs. 3.2-3.3){' of ' + self.source if self.source else ''}: "
                 f"{len(self.swings)} peak-to-peak swings, strain '{self.strain}'",
                 f"  alpha = {format_uncertain(self.alpha_m3_C, self.alpha_uncertainty_m3_C, 'm^3/C')}",
                 f"  (all-sample regression of strain on charge density: {self.alpha_regression_m3_C:.5g} m^3/C)",
                 "  swing  from[s]   to[s]    dQ[mC]     drho[C/m^3]   dv[um]     d eps      alpha[m^3/C]"]
        for k, s in enumerate(self.swings):
            lines.append(f"  {k:5d}  {s.t_from_s:7.4g}  {s.t_to_s:7.4g}  {s.charge_C * 1e3:+9.4g}  "
                         f"{s.charge_density_C_m3:+12.5g}  {s.tip_displacement_m * 1e6:+9.4g}  {s.strain:+.4e}  "
                         f"{s.alpha_m3_C:.5g}")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


class _HalfPeriodEnd(NamedTuple):
    """Charge [C] and tip displacement [m] at the end of a half period, with standard errors."""

    time_s: float
    charge_C: float
    charge_uncertainty_C: float
    tip_m: float
    tip_uncertainty_m: float
    where: str


def bending_strain(tip_m: np.ndarray | float, geometry: Geometry, strain: str = "arc"):
    """Bending strain of a tip displacement v [m] (a fraction): h v / (L^2 + v^2) (eq. 3.3, "arc") or h v / L^2."""
    L, h = geometry.length_m, geometry.thickness_m
    return h * tip_m / (L**2 + tip_m**2) if strain == "arc" else h * tip_m / L**2


def identify_coupling(measurement: Measurement, params: ActuatorParameters | Geometry, *,
                      leakage_resistance_ohm: float | None = None, strain: str = "arc", end_fraction: float = 0.1,
                      jump_fraction: float = 0.05) -> CouplingResult:
    """Strain-to-charge ratio alpha [m^3/C] from current and tip displacement under a square voltage.

    Paper section 3.3: alpha = dS / d(rho_c) (eq. 3.2), peak-to-peak.

    * Charge: the clamp current integrated from the first sample (trapezoid; missing
      samples bridged linearly), minus the leakage current V / R_cc when
      ``leakage_resistance_ohm`` (default: the parameter set's) is finite; charge
      density rho_c = Q / (L w h), the sample volume.
    * Strain: eps_b = h v / (L^2 + v^2) (eq. 3.3 as a fraction, not per cent; docs/formats.md
      section 2), or h v / L^2 with ``strain="linear"`` (:func:`bending_strain`).
    * Peaks: charge and displacement are extreme at the end of each half period (the
      beam is quasi-static there); each end value is a local linear fit over the last
      ``end_fraction`` of the half period's samples, evaluated at its last sample.
    * One alpha per swing between consecutive half-period ends; the result is their
      weighted mean, the uncertainty the larger of the propagated one and the spread
      over half periods.  With a single switch (a step), the swing from the state
      before the switch is used.
    * The charge moved during the sample interval that contains a switch is known only
      to |current jump| dt / sqrt(12) (the switch instant is unknown within dt); this
      systematic is added in quadrature.

    The "arc" reading (eq. 3.3) is exact for a circular arc; against the package's linear
    beam (tip v = kappa L^2 / 2) it is low by v^2 / L^2 (3e-4 for the paper's sample at
    +/-1.5 V), which ``strain="linear"`` avoids.

    ``params`` is an :class:`ActuatorParameters` (or a :class:`Geometry`).
    """
    m = measurement
    where = m.source or "measurement"
    if strain not in ("arc", "linear"):
        raise ParameterError(f"strain = {strain!r}: allowed: 'arc' (eq. 3.3), 'linear'")
    if m.current_A is None or m.tip_displacement_m is None or m.voltage_V is None:
        raise MeasurementError(f"{where}: identify coupling needs voltage_V, current_A and tip_displacement_m columns")
    g = sample_geometry(params)
    if leakage_resistance_ohm is None:
        leakage_resistance_ohm = (params.electrochemical.leakage_resistance_ohm
                                  if isinstance(params, ActuatorParameters) else math.inf)
    volume = g.length_m * g.width_m * g.thickness_m
    t, v = m.t_s, m.tip_displacement_m
    charge = m.charge_C(leakage_resistance_ohm)
    switches, halves = half_periods(t, m.voltage_V, jump_fraction)
    if not switches:
        raise MeasurementError(f"{where}: no voltage switch found (identify coupling needs a square or step voltage)")
    notes: list[str] = []
    if math.isfinite(leakage_resistance_ohm):
        notes.append(f"leakage current V / {leakage_resistance_ohm:.4g} ohm subtracted from the current")
    ends = _half_period_ends(t, charge, v, switches, halves, end_fraction, notes)
    swings = _swings(ends, g, strain)
    if not swings:
        raise MeasurementError(f"{where}: no complete half period to measure a peak-to-peak swing")
    alpha, u = _mean_alpha(swings)
    rel = _switch_timing_systematic(t, m.current_A, switches, swings)
    if rel > 0:
        u = math.hypot(u, abs(alpha) * rel)
        notes.append(f"switch instants known to one sample interval: systematic {100 * rel:.2g} % of the "
                     "transferred charge included in the uncertainty")
    if alpha < 0:
        notes.append("the tip moves against the charge (alpha < 0): check the sign of the displacement channel; "
                     "|alpha| reported")
        alpha = -alpha
    density = charge / volume
    slope = _all_sample_slope(density, v, g, strain)
    series = {"t_s": t, "charge_density_C_m3": density, "strain": bending_strain(v, g, strain)}
    return CouplingResult(alpha, u, abs(slope), strain, swings, notes, m.source, m, series)


def _half_period_ends(t: np.ndarray, charge: np.ndarray, v: np.ndarray, switches: list[Switch],
                      halves: list[HalfPeriod], end_fraction: float, notes: list[str]) -> list[_HalfPeriodEnd]:
    """Charge and tip at the end of each complete half period (and just before the first switch)."""
    def end_at(indices: np.ndarray, at_s: float, where: str) -> _HalfPeriodEnd:
        n_end = max(3, int(round(end_fraction * indices.size)))
        q, uq = end_value(t, charge, indices[-n_end:], at_s)
        tip, utip = end_value(t, v, indices[-n_end:], at_s)
        return _HalfPeriodEnd(at_s, q, uq, tip, utip, where)

    ends = []
    before_first = np.arange(0, switches[0].first + 1)
    if before_first.size:
        ends.append(end_at(before_first, float(t[switches[0].first]), _BEFORE_FIRST_SWITCH))
    for j, half in enumerate(halves):
        if record_ends_early(t, halves, j):
            notes.append(f"last half period (from {half.switch.time_s:.4g} s) ignored: the record ends after "
                         f"{half.duration_s(t):.3g} s")
            continue
        ends.append(end_at(np.arange(half.first, half.last + 1), float(t[half.last]), "end of half period"))
    return ends


def _swings(ends: list[_HalfPeriodEnd], g: Geometry, strain: str) -> list[CouplingSwing]:
    """alpha of every swing between consecutive ends (eq. 3.2), with its propagated uncertainty."""
    L, h = g.length_m, g.thickness_m
    volume = L * g.width_m * h
    pairs = list(zip(ends[:-1], ends[1:]))
    if len(pairs) > 1 and ends[0].where == _BEFORE_FIRST_SWITCH:
        pairs = pairs[1:]           # peak-to-peak swings only; the rise from rest is half a swing
    swings = []
    for e0, e1 in pairs:
        dQ = e1.charge_C - e0.charge_C
        drho = dQ / volume
        de = bending_strain(e1.tip_m, g, strain) - bending_strain(e0.tip_m, g, strain)
        if drho == 0 or not math.isfinite(drho) or not math.isfinite(de):
            continue
        alpha = de / drho
        # propagate: d eps / dv ~ h / L^2 (both readings to first order)
        u_de = h / L**2 * math.sqrt(np.nan_to_num(e0.tip_uncertainty_m) ** 2
                                    + np.nan_to_num(e1.tip_uncertainty_m) ** 2)
        u_drho = math.sqrt(np.nan_to_num(e0.charge_uncertainty_C) ** 2
                           + np.nan_to_num(e1.charge_uncertainty_C) ** 2) / volume
        u_alpha = abs(alpha) * math.hypot(u_de / de if de else 0.0, u_drho / drho)
        swings.append(CouplingSwing(e0.time_s, e1.time_s, dQ, drho, e1.tip_m - e0.tip_m, de, alpha, u_alpha))
    return swings


def _mean_alpha(swings: list[CouplingSwing]) -> tuple[float, float]:
    """Weighted mean of the swings' alpha [m^3/C] (plain mean when an uncertainty is zero)."""
    alphas = np.array([s.alpha_m3_C for s in swings])
    sigmas = np.array([s.alpha_uncertainty_m3_C for s in swings])
    if np.all(sigmas > 0):
        return weighted_mean(alphas, sigmas)
    u = float(alphas.std(ddof=1) / math.sqrt(alphas.size)) if alphas.size > 1 else math.nan
    return float(alphas.mean()), u


def _switch_timing_systematic(t: np.ndarray, current: np.ndarray, switches: list[Switch],
                              swings: list[CouplingSwing]) -> float:
    """Median relative uncertainty of the swings' charge from the unresolved switch instants.

    The charge moved within the sample interval of an (unresolved) switch is known only to
    |current jump| dt / sqrt(12): a systematic common to every swing.
    """
    i = bridge_missing(t, current)
    relative = []
    for swing in swings:
        u2 = 0.0
        for s in switches:
            if swing.t_from_s < s.time_s <= swing.t_to_s and not s.resolved:
                u2 += (abs(i[s.last + 1] - i[s.first]) * (t[s.first + 1] - t[s.first]) / math.sqrt(12.0)) ** 2
        relative.append(math.sqrt(u2) / abs(swing.charge_C))
    return float(np.median(relative))


def _all_sample_slope(density: np.ndarray, v: np.ndarray, g: Geometry, strain: str) -> float:
    """Least-squares slope of strain against charge density over every sample [m^3/C]."""
    ok = np.isfinite(v)
    strains = bending_strain(v[ok], g, strain)
    densities = density[ok]
    A = np.column_stack([densities, np.ones_like(densities)])
    return float(np.linalg.lstsq(A, strains, rcond=None)[0][0]) if densities.size > 2 else math.nan
