"""Power on every bond of one run: :func:`analyse` and its result :class:`EnergyAnalysis` (figs. 13-15).

:func:`analyse` takes a :class:`pyactuator.solvers.solution.Solution` computed with fields,
evaluates every bond's power through the model's linear maps
(:class:`pyactuator.analysis.power_model.PowerModel`), gathers them per cell / beam node and per
domain into injected, stored and dissipated powers [W], integrates them in time
(:mod:`pyactuator.analysis.integration`) and checks the energy balance
(:mod:`pyactuator.analysis.balance`).  The formulas are in :mod:`pyactuator.analysis.energy`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pyactuator.analysis.balance import (
    DomainEnergy,
    energy_balance,
    gross_injected_J,
    throughput_J,
)
from pyactuator.analysis.integration import (
    check_breakpoints,
    check_integration,
    cumulative,
    derivatives_needed,
    energy_time_grid,
    hermite_intervals,
    interval_energies,
    interval_steps,
    resolve_integration,
    trapezoid_intervals,
)
from pyactuator.analysis.power_model import PowerModel
from pyactuator.errors import ParameterError
from pyactuator.io.jsonout import write_json
from pyactuator.solvers import PORTS

__all__ = ["EnergyAnalysis", "analyse", "simulate_for_energy", "POWERS", "STORED_ENERGIES"]

#: Products of :attr:`PowerModel.products` summed per sample: the powers [W] of the bookkeeping.
POWERS = ("e_in", "e_diss", "e_stored", "e_to_mech", "m_in", "m_spring", "m_kinetic", "m_diss")
#: Stored energies [J] evaluated straight from the states.
STORED_ENERGIES = ("E_e_stored", "E_m_spring", "E_m_kinetic")

_CHUNK_ELEMENTS = 1_500_000      # states x samples per chunk of fields (~10 doubles per state)
_JUNCTION_SAMPLES = 400
_JUNCTION_MAX_CELLS = 50


# ====================================================================== result
@dataclass
class EnergyAnalysis:
    """Power bookkeeping of one run; build it with :func:`analyse`.

    Maps (rows along the actuator, columns = time): electrical per cell
    (``x_cells_m``): ``e_line_W`` (power flowing along the electrodes, P_i = u i, at the
    cell boundaries ``x_boundaries_m``; fig. 13a), ``e_injected_cells_W`` (net power entering
    cell k = line power at its left boundary minus at its right one), ``e_stored_cells_W``
    (fig. 13c), ``e_dissipated_cells_W`` (13e), ``e_to_mech_cells_W``; mechanical per beam
    node (``x_nodes_m``): ``m_injected_nodes_W`` (13b), ``m_stored_nodes_W`` (13d),
    ``m_dissipated_nodes_W`` (13f).  Totals per domain: :attr:`electrical`,
    :attr:`mechanical` (:class:`DomainEnergy`).  Values are per cell / node (W), not per length.
    """

    t_s: np.ndarray
    voltage_V: np.ndarray
    port: str
    x_cells_m: np.ndarray
    x_boundaries_m: np.ndarray
    x_nodes_m: np.ndarray
    electrical: DomainEnergy
    mechanical: DomainEnergy
    e_line_W: np.ndarray
    e_injected_cells_W: np.ndarray
    e_stored_cells_W: np.ndarray
    e_dissipated_cells_W: np.ndarray
    e_to_mech_cells_W: np.ndarray
    m_injected_nodes_W: np.ndarray
    m_stored_nodes_W: np.ndarray
    m_dissipated_nodes_W: np.ndarray
    e_dissipated_cells_J: np.ndarray
    m_dissipated_nodes_J: np.ndarray
    integration: str
    balance: dict
    meta: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ efficiencies (fig. 15)
    @staticmethod
    def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
        den = np.asarray(den, dtype=float)
        scale = np.max(np.abs(den)) if den.size else 0.0
        out = np.full(den.shape, np.nan)
        ok = np.abs(den) > 1e-12 * scale
        out[ok] = num[ok] / den[ok]
        return out

    @property
    def efficiency_electrochemical(self) -> np.ndarray:
        """eta_e(t) = E_e,st(t) / E_e,in(t) (fig. 15a; NaN while nothing is injected)."""
        e = self.electrical
        return self._ratio(e.stored_J - e.stored_J[0], e.injected_J)

    @property
    def efficiency_mechanical(self) -> np.ndarray:
        """eta_m(t) = E_m,st(t) / E_m,in(t) (fig. 15b)."""
        m = self.mechanical
        return self._ratio(m.stored_J - m.stored_J[0], m.injected_J)

    @property
    def efficiency_global(self) -> np.ndarray:
        """eta_g(t) = E_m,st(t) / E_e,in(t) (fig. 15c)."""
        return self._ratio(self.mechanical.stored_J - self.mechanical.stored_J[0], self.electrical.injected_J)

    @property
    def efficiency_conversion(self) -> np.ndarray:
        """eta_c(t) = E_m,in(t) / E_e,in(t): electrical energy converted to mechanical (TF port)."""
        return self._ratio(self.mechanical.injected_J, self.electrical.injected_J)

    # ------------------------------------------------------------------ summary
    def summary(self, period_s: float | None = None) -> dict[str, Any]:
        """Peak and mean powers [W], energies [J] (per cycle when ``period_s`` [s] is given), maximum
        efficiencies, where along the length the power is lost, and the balance residuals."""
        out: dict[str, Any] = {"case": dict(self.meta), "port": self.port, "integration": self.integration}
        for dom in (self.electrical, self.mechanical):
            out[dom.name] = self._domain_summary(dom, period_s)
        out["efficiency"] = self._efficiency_summary()
        out["loss_location"] = self._loss_location()
        out["cell_extremes"] = self._cell_extremes()
        out["balance"] = dict(self.balance)
        out["timing"] = dict(self.timing)
        return out

    def _domain_summary(self, dom: DomainEnergy, period_s: float | None) -> dict[str, Any]:
        t = self.t_s

        def last_cycle(E: np.ndarray) -> float | None:
            if period_s is None or t[-1] - t[0] < period_s * (1 - 1e-9):
                return None
            return float(E[-1] - np.interp(t[-1] - period_s, t, E))

        d: dict[str, Any] = {}
        for key, P in (("injected", dom.injected_W), ("stored", dom.stored_W), ("dissipated", dom.dissipated_W)):
            d[f"{key}_peak_W"] = float(np.max(P))
            d[f"{key}_min_W"] = float(np.min(P))
            d[f"{key}_mean_W"] = float(np.trapezoid(P, t) / (t[-1] - t[0]))
        d["injected_J"] = float(dom.injected_J[-1])
        d["dissipated_J"] = float(dom.dissipated_J[-1])
        d["stored_final_J"] = float(dom.stored_J[-1])
        d["stored_max_J"] = float(np.max(dom.stored_J))
        d["transferred_J"] = float(dom.transferred_J[-1])
        d["throughput_J"] = dom.throughput_J
        d["injected_gross_J"] = dom.injected_gross_J
        if period_s is not None:
            d["per_cycle"] = {"period_s": period_s, "injected_J": last_cycle(dom.injected_J),
                              "dissipated_J": last_cycle(dom.dissipated_J),
                              "transferred_J": last_cycle(dom.transferred_J)}
        return d

    def _efficiency_summary(self) -> dict[str, dict]:
        eff = {}
        for name, arr in (("electrochemical", self.efficiency_electrochemical),
                          ("mechanical", self.efficiency_mechanical),
                          ("global", self.efficiency_global),
                          ("conversion", self.efficiency_conversion)):
            ok = np.isfinite(arr)
            if np.any(ok):
                i = int(np.nanargmax(np.where(ok, arr, -np.inf)))
                eff[name] = {"max": float(arr[i]), "t_max_s": float(self.t_s[i]), "final": float(arr[-1])}
            else:
                eff[name] = {"max": None, "t_max_s": None, "final": None}
        return eff

    def _loss_location(self) -> dict[str, Any]:
        Ed = self.e_dissipated_cells_J
        tot = float(np.sum(Ed))
        frac = Ed / tot if tot > 0 else np.zeros_like(Ed)
        half = int(np.searchsorted(np.cumsum(frac), 0.5)) if tot > 0 else 0
        Md = self.m_dissipated_nodes_J
        xb = self.x_boundaries_m
        return {
            "x_cells_m": self.x_cells_m.tolist(),
            "electrical_dissipated_J": Ed.tolist(),
            "electrical_fraction": frac.tolist(),
            "electrical_first_cell_fraction": float(frac[0]) if frac.size else None,
            "electrical_half_loss_within_m": float((half + 1) * (xb[1] - xb[0]) if xb.size > 1
                                                   else self.x_cells_m[-1] * 2),
            "electrical_max_cell_x_m": float(self.x_cells_m[int(np.argmax(Ed))]),
            "x_nodes_m": self.x_nodes_m.tolist(),
            "mechanical_dissipated_J": Md.tolist(),
            "mechanical_max_node_x_m": float(self.x_nodes_m[int(np.argmax(Md))]) if float(np.sum(Md)) > 0 else None,
        }

    def _cell_extremes(self) -> dict[str, dict]:
        """Extremes of the per-cell maps (fig. 13 numbers) with where and when they occur."""
        def extreme(arr: np.ndarray, fn, x: np.ndarray) -> dict:
            i, j = np.unravel_index(int(fn(arr)), arr.shape)
            return {"value_W": float(arr[i, j]), "x_m": float(x[i]), "t_s": float(self.t_s[j])}

        return {
            "electrical_stored_min": extreme(self.e_stored_cells_W, np.argmin, self.x_cells_m),
            "electrical_stored_max": extreme(self.e_stored_cells_W, np.argmax, self.x_cells_m),
            "electrical_dissipated_max": extreme(self.e_dissipated_cells_W, np.argmax, self.x_cells_m),
            "electrical_line_max": extreme(self.e_line_W, np.argmax, self.x_boundaries_m),
            "mechanical_injected_max": extreme(self.m_injected_nodes_W, np.argmax, self.x_nodes_m),
            "mechanical_stored_min": extreme(self.m_stored_nodes_W, np.argmin, self.x_nodes_m),
            "mechanical_dissipated_max": extreme(self.m_dissipated_nodes_W, np.argmax, self.x_nodes_m),
        }

    def table(self, period_s: float | None = None) -> str:
        """Human-readable summary table (what ``pyactuator energy`` prints); ``period_s`` [s] for per-cycle rows."""
        s = self.summary(period_s)
        c = s["case"]
        lines = [f"energy analysis: {c.get('parameters', '')}, {c.get('cells', '')} cells, "
                 f"{c.get('drive', '')}, solver {c.get('solver', '')}, port {self.port}, "
                 f"integration {self.integration}"]
        for dom in ("electrical", "mechanical"):
            lines += _domain_lines(dom, s[dom])
        lines += ["", "efficiencies (ratios of energies since t = 0)"]
        for name, e in s["efficiency"].items():
            if e["max"] is not None:
                lines.append(f"  {name:16s} max {100 * e['max']:.4g} % at t = {e['t_max_s']:.4g} s, "
                             f"at the end {100 * e['final']:.4g} %")
        lines += _loss_lines(s["loss_location"], s["cell_extremes"])
        b = s["balance"]
        lines.append("")
        lines.append("energy balance |injected - stored - dissipated [- passed on]| / gross injected energy: "
                     f"electrical {b['electrical']['relative']:.3g}, mechanical {b['mechanical']['relative']:.3g}"
                     + (f", across the TF {b['coupling']['relative']:.3g}" if "coupling" in b else "")
                     + f"; pointwise max {b['pointwise_max_relative']:.3g}")
        return "\n".join(lines)

    def to_json(self, path: str | Path, period_s: float | None = None) -> Path:
        """Write :meth:`summary` (with the balance residuals) as JSON to ``path`` (non-finite -> null,
        written atomically); returns the path."""
        return write_json(path, self.summary(period_s))


def _domain_lines(name: str, d: dict) -> list[str]:
    """Rows of :meth:`EnergyAnalysis.table` for one domain."""
    lines = ["", f"{name} domain", f"{'':16s}{'peak [W]':>12s}{'min [W]':>12s}{'mean [W]':>12s}"]
    for key in ("injected", "stored", "dissipated"):
        lines.append(f"  {key:14s}{d[key + '_peak_W']:12.4g}{d[key + '_min_W']:12.4g}{d[key + '_mean_W']:12.4g}")
    lines.append(f"  energy over the run: injected {d['injected_J']:.5g} J, dissipated {d['dissipated_J']:.5g} J, "
                 f"stored at the end {d['stored_final_J']:.5g} J (max {d['stored_max_J']:.5g} J)"
                 + (f", passed on {d['transferred_J']:.5g} J" if d["transferred_J"] else ""))
    pc = d.get("per_cycle")
    if pc and pc["injected_J"] is not None:
        lines.append(f"  last cycle ({pc['period_s']:g} s): injected {pc['injected_J']:.5g} J, "
                     f"dissipated {pc['dissipated_J']:.5g} J")
    return lines


def _loss_lines(ll: dict, ce: dict) -> list[str]:
    """Rows of :meth:`EnergyAnalysis.table` on where the power is lost and the per-cell extremes."""
    lines = ["", f"where the electrical power is lost: {100 * ll['electrical_first_cell_fraction']:.3g} % in the "
                 f"first cell, half within x <= {1e3 * ll['electrical_half_loss_within_m']:.4g} mm, "
                 f"most in the cell at x = {1e3 * ll['electrical_max_cell_x_m']:.4g} mm"]
    if ll["mechanical_max_node_x_m"] is not None:
        lines.append(f"mechanical damping loss largest at the node x = {1e3 * ll['mechanical_max_node_x_m']:.4g} mm")
    st, di = ce["electrical_stored_min"], ce["electrical_dissipated_max"]
    lines.append(f"per cell: stored electrochemical power min {1e3 * st['value_W']:.4g} mW "
                 f"(x = {1e3 * st['x_m']:.3g} mm, t = {st['t_s']:.4g} s), "
                 f"dissipated max {1e3 * di['value_W']:.4g} mW "
                 f"(x = {1e3 * di['x_m']:.3g} mm, t = {di['t_s']:.4g} s)")
    return lines


# ====================================================================== bookkeeping
@dataclass
class _PowerSamples:
    """Powers of one run at every sample: totals (T,), their derivatives, and the maps over x."""

    totals: dict[str, np.ndarray]
    d_states: dict[str, np.ndarray]          # d(total)/dt through the states
    d_drive: dict[str, np.ndarray]           # d(total)/dt per unit dV/dt
    maps: dict[str, np.ndarray]
    clamp_current_A: np.ndarray
    cell_diss_d_states: np.ndarray | None
    cell_diss_d_drive: np.ndarray | None

    @classmethod
    def empty(cls, N: int, nb: int, T: int, derivatives: set[str]) -> "_PowerSamples":
        maps = {k: np.empty((N, T)) for k in ("e_line", "e_stored", "e_diss", "e_to_mech")}
        maps.update({k: np.zeros((nb + 1, T)) for k in ("m_in", "m_stored", "m_diss")})
        with_cells = "e_diss" in derivatives
        return cls({k: np.empty(T) for k in POWERS + STORED_ENERGIES}, {k: np.empty(T) for k in POWERS},
                   {k: np.empty(T) for k in POWERS}, maps, np.empty(T),
                   np.empty((N, T)) if with_cells else None, np.empty((N, T)) if with_cells else None)


def _book_chunk(pm: PowerModel, samples: _PowerSamples, cols: slice, F: dict, Fd: dict | None,
                F_unit_V: dict, derivatives: set[str]) -> None:
    """Fill the columns ``cols`` of ``samples`` from the fields F (and derivative fields Fd)."""
    totals, maps = samples.totals, samples.maps
    samples.clamp_current_A[cols] = F["i_clamp"][0]
    for k in POWERS:
        if k == "e_to_mech" and pm.port == "mse":          # no electrical port on the beam
            totals[k][cols] = samples.d_states[k][cols] = samples.d_drive[k][cols] = 0.0
            maps["e_to_mech"][:, cols] = 0.0
            continue
        P = pm.value(F, k)
        totals[k][cols] = P.sum(axis=0)
        if k in derivatives:
            dP_states = pm.derivative(F, Fd, k)
            a, b, wt = pm.products[k]
            dP_drive = wt[:, None] * (F_unit_V[a] * F[b] + F[a] * F_unit_V[b])
            samples.d_states[k][cols] = dP_states.sum(axis=0)
            samples.d_drive[k][cols] = dP_drive.sum(axis=0)
            if k == "e_diss":
                samples.cell_diss_d_states[:, cols] = pm.alloc_R @ dP_states
                samples.cell_diss_d_drive[:, cols] = pm.alloc_R @ dP_drive
        _map_power(pm, maps, k, P, cols)
    for k in STORED_ENERGIES:
        totals[k][cols] = pm.value(F, k).sum(axis=0)


def _map_power(pm: PowerModel, maps: dict, name: str, P: np.ndarray, cols: slice) -> None:
    """Gather the element powers ``P`` of product ``name`` per cell / beam node."""
    nb = pm.nb
    if name == "e_diss":
        maps["e_diss"][:, cols] = pm.alloc_R @ P
    elif name in ("e_stored", "e_to_mech"):
        maps[name][:, cols] = pm.alloc_C @ P
    elif name == "m_in":
        maps["m_in"][:nb, cols] = P
    elif name == "m_spring":
        maps["m_stored"][:nb, cols] += P
    elif name == "m_kinetic":
        maps["m_stored"][1:, cols] += P
    elif name == "m_diss":
        maps["m_diss"][1:, cols] = P


def _book_powers(pm: PowerModel, X: np.ndarray, V: np.ndarray, derivatives: set[str]) -> _PowerSamples:
    """Every power of the bookkeeping at every sample, in chunks of time (bounded memory)."""
    T = V.size
    samples = _PowerSamples.empty(pm.N, pm.nb, T, derivatives)
    unit_V = np.zeros((pm.nx + 1, 1))            # unit-V fields (constant): the V-slope part of derivatives
    unit_V[-1] = 1.0
    F_unit_V = pm.fields(unit_V)
    chunk = max(16, int(_CHUNK_ELEMENTS // max(pm.nx, 1)))
    for a in range(0, T, chunk):
        b = min(T, a + chunk)
        cols = slice(a, b)
        F = pm.fields(np.vstack([X[:, cols], V[None, cols]]))
        Fd = pm.fields(np.vstack([F["xdot"], np.zeros((1, b - a))])) if derivatives else None
        _book_chunk(pm, samples, cols, F, Fd, F_unit_V, derivatives)
        samples.maps["e_line"][:, cols] = pm.line_power(F, V[cols])
    return samples


def _domains(samples: _PowerSamples, energies: dict[str, np.ndarray], h: np.ndarray
             ) -> tuple[DomainEnergy, DomainEnergy]:
    """Totals of the electrical and the mechanical domain from the powers and interval energies."""
    tot = samples.totals
    E = {k: cumulative(v) for k, v in energies.items()}
    T = h.size + 1
    elec = DomainEnergy("electrical", tot["e_in"], tot["e_stored"], tot["e_diss"], tot["e_to_mech"],
                        E["e_in"], tot["E_e_stored"], E["e_diss"], E["e_to_mech"], throughput_J(tot["e_in"], h),
                        gross_injected_J(tot["e_in"], h))
    mech = DomainEnergy("mechanical", tot["m_in"], tot["m_spring"] + tot["m_kinetic"], tot["m_diss"], np.zeros(T),
                        E["m_in"], tot["E_m_spring"] + tot["E_m_kinetic"], E["m_diss"], np.zeros(T),
                        throughput_J(tot["m_in"], h), gross_injected_J(tot["m_in"], h))
    return elec, mech


def _located_losses(samples: _PowerSamples, h: np.ndarray, slope: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Energies [J] dissipated per cell and per beam node over the run.

    Trapezoid rule, or the corrected one for the cells when the derivatives are at hand (hermite,
    mixed); the domain totals are integrated by the chosen scheme.
    """
    maps = samples.maps
    if samples.cell_diss_d_states is not None:
        cells = hermite_intervals(maps["e_diss"], samples.cell_diss_d_states, samples.cell_diss_d_drive,
                                  h, slope).sum(axis=1)
    else:
        cells = np.sum(trapezoid_intervals(maps["e_diss"], h), axis=1)
    return cells, np.sum(trapezoid_intervals(maps["m_diss"], h), axis=1)


def _junction_check(disc, port: str, X: np.ndarray, V: np.ndarray, e_in_W: np.ndarray, scale_W: float) -> dict:
    """Power sum at every junction of the bond graph [W] on up to 400 samples (and the peak input)."""
    from pyactuator.analysis.bondgraph import build_bond_graph, energy_coordinates

    bg = build_bond_graph(disc, port)
    Tm = energy_coordinates(disc, port)
    T = V.size
    pick = np.unique(np.r_[np.linspace(0, T - 1, min(T, _JUNCTION_SAMPLES)).astype(int), np.argmax(np.abs(e_in_W))])
    res = bg.junction_power_residuals(Tm @ X[:, pick], np.vstack([V[pick], np.zeros(pick.size)]))
    worst = float(np.max(np.abs(res))) if res.size else 0.0
    return {"junction_max_W": worst, "junction_max_relative": worst / scale_W}


def _checked_time(sol, wave) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and drive [V] of ``sol``, refusing fewer than 2 samples or a grid missing a breakpoint."""
    t = np.asarray(sol.t_s, dtype=float)
    if t.size < 2:
        raise ParameterError("energy analysis needs at least 2 time samples")
    if wave is not None:
        check_breakpoints(t, wave)
    return t, np.asarray(sol.voltage_V, dtype=float)


# ====================================================================== analysis
def analyse(sol, port: str | None = None, integration: str = "auto", wave=None,
            junctions: bool | str = "auto") -> EnergyAnalysis:
    """Power bookkeeping of a Solution computed with fields (see :mod:`pyactuator.analysis.energy`).

    Parameters
    ----------
    sol : Solution (native or co-simulation, port "mse") or TFSolution (port "tf").
    port : "mse" | "tf" | None (None: from the solution).
    integration : "exact", "hermite" (corrected trapezoid with exact derivatives), "trapezoid",
        "mixed" (hermite for the electrical domain, trapezoid for the beam, whose fast modes are
        not resolved by the samples of a large N) or "auto" (exact up to 200 states, else mixed).
    wave : the drive, optional: when given, the grid is checked to contain its breakpoints.
    junctions : also evaluate every bond of the bond graph and the power sum at every
        junction (``balance["junction_max_W"]``), on up to 400 samples spread over the run
        (and the one of peak input power); "auto" does it up to 50 cells.

    Powers in W, energies in J (per cell / node), times in s.
    """
    from pyactuator.solvers.threads import single_blas_thread

    with single_blas_thread():      # small dense algebra: one BLAS thread is faster on shared cores
        return _analyse(sol, port, integration, wave, junctions)


def _analyse(sol, port, integration, wave, junctions) -> EnergyAnalysis:
    t0 = time.perf_counter()
    disc = sol.disc
    if disc is None:
        raise ParameterError("energy analysis needs sol.disc (a Solution loaded from a file has none)")
    if port is None:
        port = sol.meta.get("coupling_port", "mse")
    check_integration(integration)
    pm = PowerModel(disc, port)
    t, V = _checked_time(sol, wave)
    X = pm.states(sol)
    h, slope = interval_steps(t, V)
    integration = resolve_integration(integration, pm.nx, h)
    derivatives = derivatives_needed(integration, POWERS)
    samples = _book_powers(pm, X, V, derivatives)
    t_fields = time.perf_counter() - t0

    t_int = time.perf_counter()
    energies = interval_energies(pm, integration, samples.totals, samples.d_states, samples.d_drive, X, V, t)
    t_int = time.perf_counter() - t_int
    elec, mech = _domains(samples, energies, h)
    e_diss_cells_J, m_diss_nodes_J = _located_losses(samples, h, slope)

    maps = samples.maps
    e_inj_cells = maps["e_line"] - np.vstack([maps["e_line"][1:], np.zeros((1, t.size))])
    cell_residual = e_inj_cells - maps["e_stored"] - maps["e_diss"] - maps["e_to_mech"]
    balance = energy_balance(elec, mech, cell_residual, samples.clamp_current_A, sol.current_A, port)
    t_junc = time.perf_counter()
    if (pm.N <= _JUNCTION_MAX_CELLS) if junctions == "auto" else junctions:
        balance.update(_junction_check(disc, port, X, V, elec.injected_W, np.max(np.abs(elec.injected_W)) or 1.0))
    meta = dict(sol.meta)
    meta["sheet_resistance_ohm_sq"] = disc.params.electrochemical.sheet_resistance_ohm_sq
    meta["duration_s"] = float(t[-1] - t[0])
    meta["samples"] = int(t.size)
    timing = {"fields_s": t_fields, "integration_s": t_int, "junctions_s": time.perf_counter() - t_junc,
              "total_s": time.perf_counter() - t0}
    return EnergyAnalysis(
        t_s=t, voltage_V=V, port=port, x_cells_m=disc.circuit.x_cells_m, x_boundaries_m=pm.x_boundaries_m,
        x_nodes_m=np.arange(pm.nb + 1) * pm.dx, electrical=elec, mechanical=mech, e_line_W=maps["e_line"],
        e_injected_cells_W=e_inj_cells, e_stored_cells_W=maps["e_stored"], e_dissipated_cells_W=maps["e_diss"],
        e_to_mech_cells_W=maps["e_to_mech"], m_injected_nodes_W=maps["m_in"], m_stored_nodes_W=maps["m_stored"],
        m_dissipated_nodes_W=maps["m_diss"], e_dissipated_cells_J=e_diss_cells_J,
        m_dissipated_nodes_J=m_diss_nodes_J, integration=integration, balance=balance, meta=meta, timing=timing)


def simulate_for_energy(params, wave, duration_s: float, step_s: float = 1e-3, cells: int = 10,
                        solver: str = "native", port: str = "mse", coupling: str = "curvature",
                        layout: str = "centred", effects=(), backend: str = "pyspice"):
    """Simulate on :func:`energy_time_grid` (``duration_s``, ``step_s`` [s]) and return ``(solution, analysis)``.

    ``solver`` "native" or "ngspice" (co-simulation) for port "mse"; port "tf" always uses
    :class:`pyactuator.solvers.transformer.TFCoupling` (it is one linear system, no ngspice path).
    """
    from pyactuator.model.actuator import ActuatorModel
    from pyactuator.solvers import make_solver

    if port not in PORTS:
        raise ParameterError(f"port = {port!r}: unknown; allowed: {', '.join(PORTS)}")
    model = ActuatorModel(params, tuple(effects), coupling)
    disc = model.discretise(cells, layout)
    t = energy_time_grid(wave, duration_s, step_s)
    t0 = time.perf_counter()
    sol = make_solver(disc, solver=solver, port=port, backend=backend).solve(wave, t, fields=True)
    t_sim = time.perf_counter() - t0
    an = analyse(sol, port=port, wave=wave)
    an.timing["simulation_s"] = t_sim
    return sol, an
