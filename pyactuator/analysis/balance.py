"""Energy balance of one run: the totals of each domain and the residuals that check them.

At every sample the junction structure makes ``P_e,in = P_e,st + P_e,d + P_e,tf`` and
``P_m,in = P_m,st + P_m,d`` (and ``P_e,tf = P_m,in`` for the TF port) identities, to rounding
(the *pointwise* residuals).  Over the run ``E_in(T) = E_st(T) - E_st(0) + E_d(T)``: the stored
energies are exact, so the residual measures the time integration of the injected and
dissipated powers (:mod:`pyactuator.analysis.integration`).  Residuals are reported relative to
the gross injected energy ``int max(P_in, 0) dt`` of the domain (also relative to the net
E_in(T), which for the beam can be small when a run ends near rest, and to ``int |P_in| dt``).
Powers in W, energies in J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DomainEnergy", "domain_balance", "energy_balance", "throughput_J", "gross_injected_J"]


@dataclass
class DomainEnergy:
    """Totals of one domain against time: powers [W] and energies [J] (from t[0]).

    ``transferred_W`` is the power passed on to the next domain (the electrical side's TF
    draw in the TF reading; zero otherwise).  ``injected_gross_J`` is ``int max(P_in, 0) dt``,
    the energy that entered through the domain's port (what is returned is not subtracted):
    the scale of the balance residuals.  ``throughput_J`` is ``int |P_in| dt``.
    """

    name: str
    injected_W: np.ndarray
    stored_W: np.ndarray
    dissipated_W: np.ndarray
    transferred_W: np.ndarray
    injected_J: np.ndarray
    stored_J: np.ndarray
    dissipated_J: np.ndarray
    transferred_J: np.ndarray
    throughput_J: float
    injected_gross_J: float = float("nan")

    @property
    def balance_residual_J(self) -> float:
        """``E_in(T) - (E_st(T) - E_st(0)) - E_d(T) - E_tr(T)`` [J]."""
        return float(self.injected_J[-1] - (self.stored_J[-1] - self.stored_J[0])
                     - self.dissipated_J[-1] - self.transferred_J[-1])


def throughput_J(P: np.ndarray, h: np.ndarray) -> float:
    """``int |P| dt`` [J] by the trapezoid rule (P [W] at the samples, h the steps [s])."""
    return float(np.sum(0.5 * h * (np.abs(P[:-1]) + np.abs(P[1:]))))


def gross_injected_J(P: np.ndarray, h: np.ndarray) -> float:
    """``int max(P, 0) dt`` [J] by the trapezoid rule: what entered, not counting what was returned."""
    positive = np.maximum(P, 0.0)
    return float(np.sum(0.5 * h * (positive[:-1] + positive[1:])))


def _relative(residual: float, scale: float) -> float:
    return float(residual / scale) if scale > 0 else 0.0


def domain_balance(d: DomainEnergy) -> dict:
    """Balance residual of one domain [J], absolute and relative to its gross, net and throughput energy."""
    r = abs(d.balance_residual_J)
    return {"residual_J": d.balance_residual_J, "injected_gross_J": d.injected_gross_J,
            "injected_net_J": float(d.injected_J[-1]), "throughput_J": d.throughput_J,
            "relative": _relative(r, d.injected_gross_J),
            "relative_to_net": _relative(r, abs(float(d.injected_J[-1]))),
            "relative_to_throughput": _relative(r, d.throughput_J)}


def energy_balance(elec: DomainEnergy, mech: DomainEnergy, cell_residual_W: np.ndarray,
                   clamp_current_A: np.ndarray, solver_current_A: np.ndarray, port: str) -> dict:
    """Every balance residual of a run (the ``balance`` of an energy analysis).

    ``cell_residual_W`` (N, T): per cell, line-power difference - stored - dissipated - passed on;
    ``clamp_current_A`` the clamp current of the bookkeeping, ``solver_current_A`` the solver's.
    Pointwise residuals are relative to the peak injected power of the domain; over-the-run
    residuals as :func:`domain_balance`; with port "tf" also the balance across the transformer
    and of both domains together.
    """
    pointwise_e = elec.injected_W - elec.stored_W - elec.dissipated_W - elec.transferred_W
    pointwise_m = mech.injected_W - mech.stored_W - mech.dissipated_W
    scale_e = np.max(np.abs(elec.injected_W)) or 1.0
    scale_m = np.max(np.abs(mech.injected_W)) or 1.0
    balance = {
        "electrical": domain_balance(elec),
        "mechanical": domain_balance(mech),
        "pointwise_electrical_max_relative": float(np.max(np.abs(pointwise_e)) / scale_e),
        "pointwise_mechanical_max_relative": float(np.max(np.abs(pointwise_m)) / scale_m),
        "pointwise_cells_max_relative": float(np.max(np.abs(cell_residual_W)) / scale_e),
        "solver_current_mismatch_relative": float(np.max(np.abs(clamp_current_A - solver_current_A))
                                                  / (np.max(np.abs(solver_current_A)) or 1.0)),
    }
    balance["pointwise_max_relative"] = max(balance["pointwise_electrical_max_relative"],
                                            balance["pointwise_mechanical_max_relative"],
                                            balance["pointwise_cells_max_relative"])
    if port == "tf":
        r = float(elec.transferred_J[-1] - mech.injected_J[-1])
        balance["coupling"] = {"residual_J": r, "relative": _relative(abs(r), elec.injected_gross_J),
                               "pointwise_max_relative": float(np.max(np.abs(elec.transferred_W - mech.injected_W))
                                                               / scale_e)}
        total = float(elec.injected_J[-1] - (elec.stored_J[-1] - elec.stored_J[0]) - elec.dissipated_J[-1]
                      - (mech.stored_J[-1] - mech.stored_J[0]) - mech.dissipated_J[-1])
        balance["total"] = {"residual_J": total, "relative": _relative(abs(total), elec.injected_gross_J)}
    return balance
