"""Power and energy along the bond graph: where the energy goes, in space and time (figs. 13-15).

:func:`analyse` takes a :class:`pyactuator.solvers.solution.Solution` computed with fields and
returns an :class:`EnergyAnalysis`: for every bond of the model (:mod:`pyactuator.analysis.bondgraph`)
effort x flow, gathered per cell / beam node and per domain into injected, stored and
dissipated powers, their time integrals, the efficiencies of fig. 15 and the balance
residuals.  Everything is computed from the states of the solution (capacitor voltages,
[strain-lag curvatures], beam displacements and velocities) through the model's own linear
maps; time derivatives come from the state equations ``dx/dt = A x + B V``, never from
differencing.  Formulas (units: W, J; ``sum`` over the elements named):

Electrochemical domain (per cell k: its shunt elements, its share of the series resistors)
    injected  ``P_e,in = V i_clamp`` (the clamp input; along the line ``P_i(x, t) = u i``,
    fig. 13a, evaluated at the cell boundaries x = k dx, where it equals V i_clamp at x = 0)
    stored    ``P_e,st = sum_C C w dw/dt``             energy ``E_e,st = sum_C C w^2 / 2``
    dissipated ``P_e,d = sum_R R i_R^2``
    to the beam ``P_e,tf = sum_C e C dw/dt`` (TF port only: e the transformer's effort)

Mechanical domain (beam curvature nodes j = 0 .. N-1 with trapezoid weights w_j, mass nodes
i = 1 .. N; kappa = D v, M_a = E I kappa_a the active moment of the coupling source)
    injected  MSe port (the paper's reading): ``P_m,in = sum_j M_a,j dx w_j dkappa_j/dt``,
              the work of the active curvature on the beam;
              TF port: ``P_m,in = -sum_j M_j dx w_j dkappa_a,j/dt``, M = E I (kappa - kappa_a)
    stored    kinetic ``sum_i m_i vdot_i vddot_i`` + strain, MSe ``sum_j E I dx w_j kappa_j
              dkappa_j/dt`` (energy ``v^T K v / 2``), TF ``sum_j M_j dx w_j d(kappa - kappa_a)_j/dt``
              (energy ``sum_j E I dx w_j (kappa - kappa_a)_j^2 / 2``)
    dissipated ``P_m,d = sum_i 2 gamma m_i vdot_i^2`` (viscous damping xi dx per node)

Energies are ``E(t) = int_0^t P dt`` (stored energies directly from the states).  The
instantaneous efficiencies of fig. 15 are ratios of energies since t = 0:

    eta_e(t) = E_e,st(t) / E_e,in(t)        electrochemical
    eta_m(t) = E_m,st(t) / E_m,in(t)        mechanical
    eta_g(t) = E_m,st(t) / E_e,in(t)        global
    eta_c(t) = E_m,in(t) / E_e,in(t)        conversion (a true ratio only for the TF port)

**Balance and exactness.**  At every sample the junction structure makes
``P_e,in = P_e,st + P_e,d + P_e,tf`` and ``P_m,in = P_m,st + P_m,d`` (and
``P_e,tf = P_m,in`` for the TF port) identities, to rounding.  Over the run,
``E_in(T) = E_st(T) - E_st(0) + E_d(T)``: the stored energies are exact, so the residual
measures the time integration of the injected and dissipated powers.  With
``integration="exact"`` (the default up to 200 states, N <= 65) each interval's energy is the
exact integral of the quadratic power form along the exact trajectory from the sample's state,
for a drive linear between samples (Van Loan's integral), so the residual only measures how well
the solution itself obeys the state equations: rounding for the native solver (it grows with
the beam's stiffness spread, about (omega_max / omega_1)^2 eps ~ N^4 eps: 3e-10 at N = 10,
1e-6 at N = 100), ngspice's own integration and the co-simulation's interpolation of the
charge that drives the beam (O(step)) for the co-simulation.  ``"hermite"`` is the corrected
trapezoid rule with exact derivatives (fourth order), ``"mixed"`` (default for larger N) uses it
for the electrical domain and the trapezoid rule for the beam, whose fast modes are not resolved
by the samples.  All need the output grid to contain every breakpoint of the drive
(:func:`energy_time_grid`), so that the drive is linear between samples.  Residuals are reported
relative to the gross injected energy ``int max(P_in, 0) dt`` of the domain (also relative to the
net E_in(T), which for the beam can be small when a run ends near rest, and to ``int |P_in|``).

The code lives in one module per role; this module keeps the public names together
(``from pyactuator.analysis.energy import analyse, ...`` and ``energy.X``):

* :mod:`pyactuator.analysis.power_model` -- :class:`PowerModel`, the linear maps from the states
  to every power-carrying variable;
* :mod:`pyactuator.analysis.power` -- :func:`analyse`, :class:`EnergyAnalysis`,
  :func:`simulate_for_energy`;
* :mod:`pyactuator.analysis.integration` -- time grids and integration schemes (exact, hermite,
  mixed, trapezoid);
* :mod:`pyactuator.analysis.balance` -- :class:`DomainEnergy` and the balance residuals;
* :mod:`pyactuator.analysis.paper` -- the paper's section 4.2 case and comparison rows.

Plots of an :class:`EnergyAnalysis` are in :mod:`pyactuator.plotting.energy`.
"""

from __future__ import annotations

from pyactuator.analysis.balance import DomainEnergy
from pyactuator.analysis.integration import (
    INTEGRATIONS,
    energy_time_grid,
    exact_interval_energies,
    with_breakpoints,
)
from pyactuator.analysis.paper import (
    PAPER_SHEET_RESISTANCE_OHM_SQ,
    PAPER_VALUES,
    paper_case,
    paper_comparison,
    paper_numbers,
)
from pyactuator.analysis.power import EnergyAnalysis, analyse, simulate_for_energy
from pyactuator.analysis.power_model import PowerModel
from pyactuator.solvers import PORTS

__all__ = ["PORTS", "PAPER_SHEET_RESISTANCE_OHM_SQ", "PowerModel", "DomainEnergy", "EnergyAnalysis",
           "analyse", "energy_time_grid", "with_breakpoints", "simulate_for_energy", "paper_case", "paper_comparison",
           "paper_numbers", "PAPER_VALUES", "INTEGRATIONS", "exact_interval_energies"]
