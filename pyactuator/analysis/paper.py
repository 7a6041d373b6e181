"""The paper's section 4.2 (figs. 13-15) beside the model: the case, its numbers, the comparison rows.

:func:`paper_case` simulates the paper's 9375 um sample under a +/-1.5 V square at 0.1 Hz,
N = 10, 20 s, and analyses its energy (:func:`pyactuator.analysis.power.analyse`);
:func:`paper_comparison` turns the analysis into rows ``(case, expected, obtained, tolerance,
passed)`` for ``pyactuator validate --case energy`` and ``pyactuator energy --compare-paper``.
The sheet resistance is an assumption (:data:`PAPER_SHEET_RESISTANCE_OHM_SQ`); docs/energy.md
section 4 explains why the numbers differ.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pyactuator.analysis.power import EnergyAnalysis, simulate_for_energy

__all__ = ["PAPER_SHEET_RESISTANCE_OHM_SQ", "PAPER_VALUES", "BALANCE_BOUNDS", "paper_case", "paper_numbers",
           "paper_comparison"]

#: Sheet resistance of each electrode assumed for the paper's figures 13-15 [ohm/sq]. The paper
#: never gives it (its gold clamps removed it from the parameter measurement); figs. 11a and 13a
#: show that it is not zero.  An assumption, stated wherever it is used.
PAPER_SHEET_RESISTANCE_OHM_SQ = 20.0

#: Numbers the paper quotes in section 4.2 (figs. 13-15) [W, s, or efficiency as a fraction].
PAPER_VALUES = {
    "stored_cell_min_W": -1.11e-3,
    "dissipated_cell_max_W": 3.27e-3,
    "stored_total_after_switch_W": -2.8e-3,
    "stored_total_positive_again_s": 6.3,
    "max_efficiency_global": 1e-4,
    "max_efficiency_electrochemical": 0.07,
    "max_efficiency_mechanical": 0.75,
}

#: Upper bounds of the relative energy-balance residuals on the paper's case with the native
#: solver (about 10x what is reached: 1.4e-13 electrical, 3.7e-10 mechanical; the mechanical
#: residual is rounding amplified by the beam's stiffness spread, docs/energy.md section 3).
BALANCE_BOUNDS = {"electrical": 2e-12, "mechanical": 4e-9}

#: Qualitative statements of the paper and the bounds that make them checks (any sheet resistance).
LOSS_RATIO_BOUND = 1e-3          # mechanical / electrical dissipated energy: "losses are electrochemical"
DAMPING_FRACTION_BOUND = 0.05    # mechanical dissipated / gross injected: "damping is minor at 0.1 Hz"

Row = tuple[str, Any, Any, "float | None", "bool | None"]


def paper_case(sheet_resistance_ohm_sq: float = PAPER_SHEET_RESISTANCE_OHM_SQ, cells: int = 10,
               duration_s: float = 20.0, step_s: float = 1e-3, port: str = "mse", solver: str = "native",
               coupling: str = "curvature", layout: str = "centred"):
    """The paper's figs. 13-15 case: 9375 um sample, +/-1.5 V square at 0.1 Hz, N = 10, 20 s.

    ``sheet_resistance_ohm_sq`` [ohm/sq] is an assumption (:data:`PAPER_SHEET_RESISTANCE_OHM_SQ`);
    ``duration_s``, ``step_s`` [s].  Returns ``(solution, analysis)``.
    """
    from pyactuator.model.parameters import preset
    from pyactuator.model.waveforms import SquareWave

    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=sheet_resistance_ohm_sq)
    return simulate_for_energy(params, SquareWave(1.5, 0.1), duration_s, step_s, cells, solver, port,
                               coupling, layout)


def paper_numbers(an: EnergyAnalysis) -> dict[str, float | None]:
    """The quantities the paper's section 4.2 quotes, read from an analysis of its case.

    Per-cell extremes of figs. 13c, e [W] with their x [m] and t [s]; the total dissipated power at
    t = 0+ [W]; the total stored power just after the 5 s switch [W] and when it is positive again
    [s] (fig. 14); maximum and final efficiencies (fig. 15); dissipated energies [J].
    """
    t = an.t_s
    e = an.electrical
    after = (t > 5.0) & (t < 5.5)
    stored_after = float(np.min(e.stored_W[after])) if np.any(after) else None
    back = np.flatnonzero((t > 5.0) & (e.stored_W > 0))
    s = an.summary()
    stored_min = s["cell_extremes"]["electrical_stored_min"]
    diss_max = s["cell_extremes"]["electrical_dissipated_max"]
    eff = s["efficiency"]
    return {
        "stored_cell_min_W": stored_min["value_W"],
        "stored_cell_min_x_m": stored_min["x_m"],
        "stored_cell_min_t_s": stored_min["t_s"],
        "dissipated_cell_max_W": diss_max["value_W"],
        "dissipated_cell_max_x_m": diss_max["x_m"],
        "dissipated_cell_max_t_s": diss_max["t_s"],
        "dissipated_total_t0_W": float(np.max(e.dissipated_W[t < 0.01])),
        "stored_total_after_switch_W": stored_after,
        "stored_total_positive_again_s": float(t[back[0]]) if back.size else None,
        "max_efficiency_global": eff["global"]["max"],
        "max_efficiency_electrochemical": eff["electrochemical"]["max"],
        "max_efficiency_mechanical": eff["mechanical"]["max"],
        "final_efficiency_global": eff["global"]["final"],
        "final_efficiency_electrochemical": eff["electrochemical"]["final"],
        "final_efficiency_mechanical": eff["mechanical"]["final"],
        "electrical_dissipated_J": float(e.dissipated_J[-1]),
        "mechanical_dissipated_J": float(an.mechanical.dissipated_J[-1]),
        "mechanical_injected_gross_J": an.mechanical.injected_gross_J,
    }


def _informational_rows(n: dict, tag: str) -> list[Row]:
    """Paper value vs model, no pass / fail (they depend on the unknown sheet resistance)."""
    pv = PAPER_VALUES
    pairs = [
        ("stored electrochemical power min per cell [W]", pv["stored_cell_min_W"], n["stored_cell_min_W"]),
        ("dissipated electrochemical power max per cell [W]", pv["dissipated_cell_max_W"],
         n["dissipated_cell_max_W"]),
        ("dissipated electrochemical power total at t=0 [W]", pv["dissipated_cell_max_W"], n["dissipated_total_t0_W"]),
        ("total stored power just after the 5 s switch [W]", pv["stored_total_after_switch_W"],
         n["stored_total_after_switch_W"]),
        ("total stored power positive again at [s]", pv["stored_total_positive_again_s"],
         n["stored_total_positive_again_s"]),
        ("max global efficiency", pv["max_efficiency_global"], n["max_efficiency_global"]),
        ("max electrochemical efficiency", pv["max_efficiency_electrochemical"], n["max_efficiency_electrochemical"]),
        ("electrochemical efficiency at the end of the run", pv["max_efficiency_electrochemical"],
         n["final_efficiency_electrochemical"]),
        ("max mechanical efficiency", pv["max_efficiency_mechanical"], n["max_efficiency_mechanical"]),
    ]
    return [(f"energy: {what} ({tag})", expected, obtained, None, None) for what, expected, obtained in pairs]


def _short(x: float) -> str:
    """A bound as written in the row labels: 0.05, 1e-3, 2e-12."""
    return f"{x:g}" if x >= 0.01 else f"{x:.0e}".replace("e-0", "e-")


def _bound_row(case: str, obtained: float | None, bound: float) -> Row:
    """A row like ``validation.Check.below``: expected 0, passes when ``obtained`` < ``bound``."""
    return (case, 0.0, obtained, bound, bool(obtained is not None and obtained < bound))


def _checked_rows(n: dict, balance: dict) -> list[Row]:
    """The paper's qualitative statements and the energy balance, as pass / fail rows."""
    after = n["stored_total_after_switch_W"]
    ratio = n["mechanical_dissipated_J"] / n["electrical_dissipated_J"] if n["electrical_dissipated_J"] else None
    damping = (n["mechanical_dissipated_J"] / n["mechanical_injected_gross_J"]
               if n["mechanical_injected_gross_J"] else None)
    rows = [
        _bound_row("energy: total stored power after the switch is negative [W] (bound: < 0)", after, 0.0),
        _bound_row(f"energy: losses mainly electrochemical (mechanical / electrical dissipated, bound "
                   f"{_short(LOSS_RATIO_BOUND)})", ratio, LOSS_RATIO_BOUND),
        _bound_row(f"energy: mechanical damping minor at 0.1 Hz (dissipated / gross injected, bound "
                   f"{_short(DAMPING_FRACTION_BOUND)})", damping, DAMPING_FRACTION_BOUND),
    ]
    for dom in ("electrical", "mechanical"):
        rel, bound = balance[dom]["relative"], BALANCE_BOUNDS[dom]
        rows.append((f"energy: {dom} balance closes (relative residual, bound {_short(bound)})", 0.0, rel, bound,
                     bool(rel <= bound)))
    return rows


def paper_comparison(sheet_resistance_ohm_sq: float = PAPER_SHEET_RESISTANCE_OHM_SQ, cells: int = 10,
                     coupling: str = "curvature", layout: str = "centred", analysis: EnergyAnalysis | None = None
                     ) -> list[Row]:
    """Rows ``(case, expected, obtained, tolerance, passed)`` against the paper's section 4.2.

    The paper's power numbers [W] depend on a sheet resistance [ohm/sq] it never gives, on how its
    maps are normalised (per cell at N = 10 here) and on its coupling reading: they are reported
    with ``tolerance None`` and ``passed None`` (informational, not a pass/fail).  The last rows
    are qualitative statements of the paper that hold for any sheet resistance, and the energy
    balance (:data:`BALANCE_BOUNDS`, set for the native solver); they read like
    ``validation.Check.below``: expected 0, the tolerance is the upper bound of ``obtained``
    (0 for "negative"), and they pass or fail.  All values are floats.
    """
    if analysis is None:
        _, analysis = paper_case(sheet_resistance_ohm_sq, cells, coupling=coupling, layout=layout)
    n = paper_numbers(analysis)
    r_sq = analysis.meta.get("sheet_resistance_ohm_sq", sheet_resistance_ohm_sq)
    tag = f"R_sq={r_sq:g} ohm/sq, N={cells}, {coupling}"
    return _informational_rows(n, tag) + _checked_rows(n, analysis.balance)
