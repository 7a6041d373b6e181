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
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pyactuator.errors import ParameterError, SimulationError

__all__ = ["PORTS", "PAPER_SHEET_RESISTANCE_OHM_SQ", "PowerModel", "DomainEnergy", "EnergyAnalysis",
           "analyse", "energy_time_grid", "with_breakpoints", "simulate_for_energy", "paper_case", "paper_comparison",
           "PAPER_VALUES", "plot_power_maps", "plot_total_powers", "plot_efficiencies", "INTEGRATIONS"]

#: Coupling ports: ``"mse"`` the paper's modulated effort source, ``"tf"`` the energy-consistent transformer.
from pyactuator.solvers import PORTS  # noqa: E402  (re-exported: the ports energy books)

INTEGRATIONS = ("auto", "exact", "mixed", "hermite", "trapezoid")

#: Sheet resistance of each electrode assumed for the paper's figures 13-15 [ohm/sq]. The paper
#: never gives it (its gold clamps removed it from the parameter measurement); figs. 11a and 13a
#: show that it is not zero.  An assumption, stated wherever it is used.
PAPER_SHEET_RESISTANCE_OHM_SQ = 20.0

#: Numbers the paper quotes in section 4.2 (figs. 13-15).
PAPER_VALUES = {
    "stored_cell_min_W": -1.11e-3,
    "dissipated_cell_max_W": 3.27e-3,
    "stored_total_after_switch_W": -2.8e-3,
    "stored_total_positive_again_s": 6.3,
    "max_efficiency_global": 1e-4,
    "max_efficiency_electrochemical": 0.07,
    "max_efficiency_mechanical": 0.75,
}

_EXACT_MAX_STATES = 200
_EXACT_MAX_CLASSES = 32
_CHUNK_ELEMENTS = 1_500_000      # states x samples per chunk of fields (~10 doubles per state)


# ====================================================================== linear maps
class PowerModel:
    """Linear maps from the states of a discretisation to every power-carrying variable.

    ``PowerModel(disc, port)`` with port ``"mse"`` (states of :meth:`Discretisation.state_space`)
    or ``"tf"`` (states of :func:`pyactuator.solvers.transformer.tf_state_space`).  :meth:`fields`
    evaluates all linear fields (node voltages, resistor currents, capacitor currents, charge,
    active curvature, curvature, moments, accelerations, and dx/dt) for stacked columns
    ``Y = [x; V]``; powers are weighted products of two fields (:attr:`products`).
    """

    def __init__(self, disc, port: str = "mse"):
        from scipy.sparse import csc_matrix, csr_matrix
        from scipy.sparse.linalg import splu

        from pyactuator.model.beam import Beam
        from pyactuator.model.circuit import CLAMP, GROUND

        if port not in PORTS:
            raise ParameterError(f"port = {port!r}: unknown; allowed: {', '.join(PORTS)}")
        m = disc.model
        if not (m.has_linear_dynamics and disc.circuit.is_linear) or disc.deflection_effect is not None:
            raise SimulationError("energy analysis needs a linear model (linear state equations and readout); "
                                  "active effects: " + (", ".join(m.effect_names) or "none"))
        if not isinstance(disc.beam, Beam):
            raise ParameterError(f"energy analysis supports the Euler-Bernoulli beam only, not "
                                 f"{type(disc.beam).__name__} (effect timoshenko)")
        self.disc, self.port = disc, port
        if port == "tf":
            from pyactuator.solvers.transformer import tf_state_space

            self.A, self.B, self.state_names = tf_state_space(disc)
        else:
            self.A, self.B, self.state_names = disc.state_space()
        mna, ckt, beam = disc.mna, disc.circuit, disc.beam
        self.ns = ns = len(mna.state_nodes)
        self.N = N = disc.cells
        self.nb = nb = beam.cells
        self.lag_s = disc.strain_lag_s
        self.nl = nl = N if self.lag_s is not None else 0
        self.nx = ns + nl + 2 * nb
        if self.A.shape[0] != self.nx:
            raise SimulationError(f"state size {self.A.shape[0]} != expected {self.nx}")
        self.sw = slice(0, ns)
        self.sl = slice(ns, ns + nl)
        self.sv = slice(ns + nl, ns + nl + nb)
        self.svd = slice(ns + nl + nb, ns + nl + 2 * nb)

        # ---------------------------------------------------------- circuit
        nodes = list(mna.nodes)                   # state nodes first, then algebraic
        self.nodes = nodes
        self.n_alg = len(nodes) - ns
        ext = {n: i for i, n in enumerate(nodes)}
        ext[CLAMP] = len(nodes)
        ext[GROUND] = len(nodes) + 1
        self.resistors = list(ckt.resistors)
        self.R_ohm = np.array([r.R_ohm for r in self.resistors])
        self._r1 = np.array([ext[r.n1] for r in self.resistors], dtype=int)
        self._r2 = np.array([ext[r.n2] for r in self.resistors], dtype=int)
        nR = len(self.resistors)
        # KCL at capacitor nodes and at the clamp: current n1 -> n2 leaves n1, enters n2
        rows, cols, vals = [], [], []
        clamp_row = np.zeros(nR)
        for j, r in enumerate(self.resistors):
            if r.n2 in ext and ext[r.n2] < ns:
                rows.append(ext[r.n2]); cols.append(j); vals.append(1.0)
            if r.n1 in ext and ext[r.n1] < ns:
                rows.append(ext[r.n1]); cols.append(j); vals.append(-1.0)
            if r.n1 == CLAMP:
                clamp_row[j] += 1.0
            if r.n2 == CLAMP:
                clamp_row[j] -= 1.0
        self._kcl = csr_matrix((vals, (rows, cols)), shape=(ns, nR))
        self._clamp = clamp_row
        # algebraic node voltages: G_aa v_a = -G_as v_s + b_a V (sparse LU)
        if self.n_alg:
            rr, cc, gg = [], [], []
            b = np.zeros(len(nodes))
            for r in self.resistors:
                g = 1.0 / r.R_ohm
                for a, o in ((r.n1, r.n2), (r.n2, r.n1)):
                    if a in (CLAMP, GROUND):
                        continue
                    ia = ext[a]
                    rr.append(ia); cc.append(ia); gg.append(g)
                    if o == CLAMP:
                        b[ia] += g
                    elif o != GROUND:
                        rr.append(ia); cc.append(ext[o]); gg.append(-g)
            G = csc_matrix((gg, (rr, cc)), shape=(len(nodes), len(nodes)))
            self._lu = splu(G[ns:, ns:].tocsc())
            self._G_as = G[ns:, :ns].tocsr()
            self._b_a = b[ns:]
            # small circuits: the dense map v_a = X v_s + x_V V is cheaper than a sparse solve
            self._dense_alg = None
            if self.n_alg * ns <= 40_000:
                X = self._lu.solve(np.ascontiguousarray(-self._G_as.toarray()))
                self._dense_alg = (X, self._lu.solve(self._b_a))
        self.C_s = np.asarray(mna.C_s, dtype=float)

        # ---------------------------------------------------------- coupling and beam
        self.S = csr_matrix(disc.charge_map)                 # (N, ns) cell charge from capacitor voltage
        self.c = float(disc.curvature_per_charge)
        self.dx = beam.dx_m
        self.EI = beam.bending_stiffness_N_m2
        self.mass = np.asarray(beam.mass_diagonal, dtype=float)
        self.gamma = float(beam.decay_rate_1_s)
        self.wts = np.asarray(beam.weights, dtype=float)
        self.D = csr_matrix(beam.curvature_operator)
        self.Pp = csr_matrix(beam.cell_to_node @ disc.beam_map)   # (nb, N)
        self.K = csr_matrix(beam.stiffness)
        self.Fa = csr_matrix(beam.active_force_operator @ disc.beam_map)   # (nb, N) force from kappa_a
        if port == "tf":
            self.E_map = csr_matrix((disc.charge_map / self.C_s[None, :]).T)   # (ns, N)
            self.n_tf = csr_matrix(self.c * self.dx * self.wts[:, None] * (beam.cell_to_node @ disc.beam_map))
        self._build_positions()

    # ------------------------------------------------------------------ geometry of the cells
    def _build_positions(self) -> None:
        """Cell of every element and the series resistors crossing each cell boundary."""
        from collections import Counter

        from pyactuator.model.circuit import CLAMP

        d = self.disc
        ckt = d.circuit
        N, dx = self.N, ckt.dx_m
        xc = ckt.x_cells_m
        rail_count = Counter(ckt.rail)
        pos: dict[str, float] = {CLAMP: 0.0}
        node_cell: dict[str, int] = {}
        for k, n in enumerate(ckt.rail):
            if rail_count[n] == 1 and n != CLAMP:
                pos[n] = float(xc[k])
                node_cell[n] = k
        for el in list(ckt.resistors) + list(ckt.capacitors):
            if el.cell is None:
                continue
            for n in ((el.n1, el.n2) if hasattr(el, "n1") else (el.node,)):
                node_cell.setdefault(n, el.cell)
        self.merged_rail = any(v > 1 for v in rail_count.values())
        bounds = np.arange(N + 1) * dx
        self.x_boundaries_m = bounds[:-1]
        alloc_R = np.zeros((N, len(self.resistors)))
        crossing: list[tuple[int, int, float, int, int]] = []   # (boundary, resistor, alpha, left, right)
        for j, r in enumerate(self.resistors):
            if r.cell is not None and not (r.n1 in pos and r.n2 in pos):
                alloc_R[r.cell, j] = 1.0
                continue
            if r.n1 in pos and r.n2 in pos and pos[r.n1] != pos[r.n2]:
                left, right = (r.n1, r.n2) if pos[r.n1] < pos[r.n2] else (r.n2, r.n1)
                xl, xr = pos[left], pos[right]
                for k in range(N):
                    ov = max(0.0, min(xr, bounds[k + 1]) - max(xl, bounds[k]))
                    alloc_R[k, j] = ov / (xr - xl)
                for k in range(N):
                    X = bounds[k]
                    if xl <= X < xr:
                        crossing.append((k, j, (X - xl) / (xr - xl), left == r.n1, 0))
                continue
            cell = r.cell
            if cell is None:
                cell = node_cell.get(r.n1 if r.n1 != CLAMP else r.n2, node_cell.get(r.n2, 0))
            alloc_R[cell, j] = 1.0
        from scipy.sparse import csr_matrix

        self.alloc_R = csr_matrix(alloc_R)
        self._crossing = crossing
        # vectorised crossing data: current to the right at the crossing point, and u there
        ext_n = len(self.nodes) + 2
        ncr = len(crossing)
        self._cross_j = np.array([c[1] for c in crossing], dtype=int)
        self._cross_sign = np.array([1.0 if c[3] else -1.0 for c in crossing])
        rows, cols, vals = [], [], []
        for p, (k, j, alpha, n1_left, _) in enumerate(crossing):
            left, right = (self._r1[j], self._r2[j]) if n1_left else (self._r2[j], self._r1[j])
            rows += [p, p]; cols += [left, right]; vals += [1.0 - alpha, alpha]
        self._cross_u = csr_matrix((vals, (rows, cols)), shape=(ncr, ext_n))
        self._cross_sum = csr_matrix((np.ones(ncr), ([c[0] for c in crossing], np.arange(ncr))), shape=(N, ncr))
        self._clamp_crossed = any(c[0] == 0 for c in crossing)
        alloc_C = np.zeros((N, self.ns))
        for s, n in enumerate(d.mna.state_nodes):
            alloc_C[node_cell.get(n, 0), s] = 1.0
        self.alloc_C = csr_matrix(alloc_C)
        # merged rail: the power flux at a boundary inside a shared rail node is u_rail x (entry
        # currents of the cells beyond it)
        self._merged_terms: list[tuple[int, str, np.ndarray]] = []
        if self.merged_rail:
            ext = {n: i for i, n in enumerate(self.nodes)}
            for k in range(1, N):
                if ckt.rail[k] != ckt.rail[k - 1]:
                    continue
                sel = np.zeros(len(self.resistors))
                for j, r in enumerate(self.resistors):
                    if r.entry and r.cell is not None and r.cell >= k and ckt.rail[r.cell] == ckt.rail[k]:
                        sel[j] = 1.0 if r.n1 == ckt.rail[r.cell] else -1.0
                self._merged_terms.append((k, ckt.rail[k], sel))
            self._rail_index = {n: ext.get(n) for n in set(ckt.rail)}

    # ------------------------------------------------------------------ states from a solution
    def states(self, sol) -> np.ndarray:
        """The state matrix x (n_states, T) of a Solution computed with fields."""
        if not sol.has_fields or sol.state_V is None or sol.vdot_m_s is None:
            raise ParameterError("energy analysis needs the fields: solve with fields=True")
        if self.nb != self.N:
            raise ParameterError(f"energy analysis needs at least 2 cells (N = {self.N}: the Solution does "
                                 "not keep the inner node of the 2-segment beam)")
        T = sol.t_s.size
        x = np.empty((self.nx, T))
        if self.port == "tf":
            w = getattr(sol, "capacitor_V", None)
            if w is None:
                raise ParameterError("port 'tf' needs a TFSolution (pyactuator.solvers.transformer.TFCoupling.solve)")
            x[self.sw] = w
        else:
            if getattr(sol, "capacitor_V", None) is not None:
                raise ParameterError("this Solution comes from the TF-coupled model: analyse it with port='tf'")
            x[self.sw] = sol.state_V
        if self.nl:
            x[self.sl] = sol.kappa_1_m
        x[self.sv] = sol.v_m[1:]
        x[self.svd] = sol.vdot_m_s[1:]
        return x

    # ------------------------------------------------------------------ linear fields
    def fields(self, Y: np.ndarray) -> dict[str, np.ndarray]:
        """Every linear field for columns ``Y = [x; V]`` ((n_states + 1, T)); see the class doc."""
        Y = np.asarray(Y, dtype=float)
        x, V = Y[:self.nx], Y[self.nx]
        T = Y.shape[1]
        F: dict[str, np.ndarray] = {"V": V[None, :]}
        w = x[self.sw]
        F["w"] = w
        q = self.S @ w
        F["q"] = q
        ka = x[self.sl] if self.nl else self.c * q
        F["kappa_a"] = ka
        v, vd = x[self.sv], x[self.svd]
        F["v"], F["vdot"] = v, vd
        kan = self.Pp @ ka
        kappa = self.D @ v
        F["kappa"] = kappa
        F["kappa_dot"] = self.D @ vd
        F["M_active"] = self.EI * kan
        F["M"] = self.EI * (kappa - kan)
        if self.port == "tf":
            m_int = self.n_tf.T @ F["M"]                 # (N) sum_j n_jk M_j
            e = -(self.E_map @ m_int)
        else:
            e = np.zeros_like(w)
        F["e"] = e
        vs = w + e
        vext = np.empty((len(self.nodes) + 2, T))
        vext[:self.ns] = vs
        if self.n_alg and self._dense_alg is not None:
            Xa, xa = self._dense_alg
            vext[self.ns:len(self.nodes)] = Xa @ vs + xa[:, None] * V[None, :]
        elif self.n_alg:
            rhs = -(self._G_as @ vs) + self._b_a[:, None] * V[None, :]
            vext[self.ns:len(self.nodes)] = self._lu.solve(np.ascontiguousarray(rhs))
        vext[-2] = V
        vext[-1] = 0.0
        F["v_node"] = vext[:len(self.nodes)]
        iR = (vext[self._r1] - vext[self._r2]) / self.R_ohm[:, None]
        F["i_R"] = iR
        icap = self._kcl @ iR
        F["i_cap"] = icap
        F["i_clamp"] = (self._clamp @ iR)[None, :]
        wdot = icap / self.C_s[:, None]
        F["wdot"] = wdot
        qdot = self.S @ wdot
        if self.nl:
            ka_dot = (self.c * q - ka) / self.lag_s
        else:
            ka_dot = self.c * qdot
        F["kappa_a_dot"] = ka_dot
        kan_dot = self.Pp @ ka_dot
        F["kappa_a_node_dot"] = kan_dot
        F["kappa_e_dot"] = F["kappa_dot"] - kan_dot
        vdd = (self.Fa @ ka - self.K @ v) / self.mass[:, None] - 2.0 * self.gamma * vd
        F["vddot"] = vdd
        xdot = np.empty_like(x)
        xdot[self.sw] = wdot
        if self.nl:
            xdot[self.sl] = ka_dot
        xdot[self.sv] = vd
        xdot[self.svd] = vdd
        F["xdot"] = xdot
        # line power flux pieces: u at each crossing point, and the current to the right
        if self._crossing:
            F["flux_i"] = self._cross_sign[:, None] * iR[self._cross_j]
            F["flux_u"] = self._cross_u @ vext
        else:
            F["flux_i"] = F["flux_u"] = np.zeros((0, T))
        if self._merged_terms:
            mi = np.empty((len(self._merged_terms), T))
            mu = np.empty((len(self._merged_terms), T))
            for p, (k, node, sel) in enumerate(self._merged_terms):
                mi[p] = sel @ iR
                idx = self._rail_index[node]
                mu[p] = V if idx is None else vext[idx]
            F["merged_i"], F["merged_u"] = mi, mu
        else:
            F["merged_i"] = F["merged_u"] = np.zeros((0, T))
        return F

    # ------------------------------------------------------------------ products
    @property
    def products(self) -> dict[str, tuple[str, str, np.ndarray]]:
        """Power (and energy) densities as (field a, field b, weights): value = w * a * b per row."""
        if getattr(self, "_products", None) is None:
            self._products = self._make_products()
        return self._products

    def _make_products(self) -> dict[str, tuple[str, str, np.ndarray]]:
        dxw = self.dx * self.wts
        P = {
            "e_in": ("V", "i_clamp", np.ones(1)),
            "e_diss": ("i_R", "i_R", self.R_ohm),
            "e_stored": ("w", "wdot", self.C_s),
            "e_to_mech": ("e", "wdot", self.C_s),
            "m_kinetic": ("vdot", "vddot", self.mass),
            "m_diss": ("vdot", "vdot", 2.0 * self.gamma * self.mass),
            # stored energies
            "E_e_stored": ("w", "w", 0.5 * self.C_s),
            "E_m_kinetic": ("vdot", "vdot", 0.5 * self.mass),
        }
        if self.port == "mse":
            P["m_in"] = ("M_active", "kappa_dot", dxw)
            P["m_spring"] = ("kappa", "kappa_dot", self.EI * dxw)
            P["E_m_spring"] = ("kappa", "kappa", 0.5 * self.EI * dxw)
        else:
            P["m_in"] = ("M", "kappa_a_node_dot", -dxw)
            P["m_spring"] = ("M", "kappa_e_dot", dxw)
            P["E_m_spring"] = ("M", "M", 0.5 * dxw / self.EI)
        return P

    def value(self, F: dict, name: str) -> np.ndarray:
        """Per-row values w * a * b of product ``name`` for fields ``F``."""
        a, b, wt = self.products[name]
        return wt[:, None] * F[a] * F[b]

    def derivative(self, F: dict, Fd: dict, name: str) -> np.ndarray:
        """Per-row time derivative of product ``name`` given fields F and their derivative fields Fd."""
        a, b, wt = self.products[name]
        return wt[:, None] * (Fd[a] * F[b] + F[a] * Fd[b])

    def quadratic_form(self, name: str, L: dict | None = None) -> np.ndarray:
        """Symmetric Q ((n_states + 1)^2) with sum over rows of product ``name`` = y^T Q y, y = [x; V]."""
        if L is None:
            L = self.fields(np.eye(self.nx + 1))
        a, b, wt = self.products[name]
        Q = L[a].T @ (wt[:, None] * L[b])
        return 0.5 * (Q + Q.T)


# ====================================================================== results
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
        """eta_e(t) = E_e,st(t) / E_e,in(t) (NaN while nothing is injected)."""
        e = self.electrical
        return self._ratio(e.stored_J - e.stored_J[0], e.injected_J)

    @property
    def efficiency_mechanical(self) -> np.ndarray:
        """eta_m(t) = E_m,st(t) / E_m,in(t)."""
        m = self.mechanical
        return self._ratio(m.stored_J - m.stored_J[0], m.injected_J)

    @property
    def efficiency_global(self) -> np.ndarray:
        """eta_g(t) = E_m,st(t) / E_e,in(t)."""
        return self._ratio(self.mechanical.stored_J - self.mechanical.stored_J[0], self.electrical.injected_J)

    @property
    def efficiency_conversion(self) -> np.ndarray:
        """eta_c(t) = E_m,in(t) / E_e,in(t): electrical energy converted to mechanical (TF port)."""
        return self._ratio(self.mechanical.injected_J, self.electrical.injected_J)

    # ------------------------------------------------------------------ summary
    def summary(self, period_s: float | None = None) -> dict[str, Any]:
        """Peak and mean powers, energies (per cycle when ``period_s`` is given), maximum
        efficiencies, where along the length the power is lost, and the balance residuals."""
        t = self.t_s
        out: dict[str, Any] = {"case": dict(self.meta), "port": self.port, "integration": self.integration}

        def window(E: np.ndarray) -> float | None:
            if period_s is None or t[-1] - t[0] < period_s * (1 - 1e-9):
                return None
            return float(E[-1] - np.interp(t[-1] - period_s, t, E))

        for dom in (self.electrical, self.mechanical):
            d: dict[str, Any] = {}
            for key, P in (("injected", dom.injected_W), ("stored", dom.stored_W),
                           ("dissipated", dom.dissipated_W)):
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
                d["per_cycle"] = {"period_s": period_s, "injected_J": window(dom.injected_J),
                                  "dissipated_J": window(dom.dissipated_J),
                                  "transferred_J": window(dom.transferred_J)}
            out[dom.name] = d
        eff = {}
        for name, arr in (("electrochemical", self.efficiency_electrochemical),
                          ("mechanical", self.efficiency_mechanical),
                          ("global", self.efficiency_global),
                          ("conversion", self.efficiency_conversion)):
            ok = np.isfinite(arr)
            if np.any(ok):
                i = int(np.nanargmax(np.where(ok, arr, -np.inf)))
                eff[name] = {"max": float(arr[i]), "t_max_s": float(t[i]), "final": float(arr[-1])}
            else:
                eff[name] = {"max": None, "t_max_s": None, "final": None}
        out["efficiency"] = eff
        # where the power is lost along the length
        Ed = self.e_dissipated_cells_J
        tot = float(np.sum(Ed))
        frac = Ed / tot if tot > 0 else np.zeros_like(Ed)
        cum = np.cumsum(frac)
        half = int(np.searchsorted(cum, 0.5)) if tot > 0 else 0
        Md = self.m_dissipated_nodes_J
        mtot = float(np.sum(Md))
        out["loss_location"] = {
            "x_cells_m": self.x_cells_m.tolist(),
            "electrical_dissipated_J": Ed.tolist(),
            "electrical_fraction": frac.tolist(),
            "electrical_first_cell_fraction": float(frac[0]) if frac.size else None,
            "electrical_half_loss_within_m": float((half + 1) * (self.x_boundaries_m[1] - self.x_boundaries_m[0])
                                                   if self.x_boundaries_m.size > 1 else self.x_cells_m[-1] * 2),
            "electrical_max_cell_x_m": float(self.x_cells_m[int(np.argmax(Ed))]),
            "x_nodes_m": self.x_nodes_m.tolist(),
            "mechanical_dissipated_J": Md.tolist(),
            "mechanical_max_node_x_m": float(self.x_nodes_m[int(np.argmax(Md))]) if mtot > 0 else None,
        }
        # extremes of the per-cell maps (fig. 13 numbers)
        def extreme(arr: np.ndarray, fn, x: np.ndarray) -> dict:
            i, j = np.unravel_index(int(fn(arr)), arr.shape)
            return {"value_W": float(arr[i, j]), "x_m": float(x[i]), "t_s": float(t[j])}

        out["cell_extremes"] = {
            "electrical_stored_min": extreme(self.e_stored_cells_W, np.argmin, self.x_cells_m),
            "electrical_stored_max": extreme(self.e_stored_cells_W, np.argmax, self.x_cells_m),
            "electrical_dissipated_max": extreme(self.e_dissipated_cells_W, np.argmax, self.x_cells_m),
            "electrical_line_max": extreme(self.e_line_W, np.argmax, self.x_boundaries_m),
            "mechanical_injected_max": extreme(self.m_injected_nodes_W, np.argmax, self.x_nodes_m),
            "mechanical_stored_min": extreme(self.m_stored_nodes_W, np.argmin, self.x_nodes_m),
            "mechanical_dissipated_max": extreme(self.m_dissipated_nodes_W, np.argmax, self.x_nodes_m),
        }
        out["balance"] = dict(self.balance)
        out["timing"] = dict(self.timing)
        return out

    def table(self, period_s: float | None = None) -> str:
        """Human-readable summary table (what ``pyactuator energy`` prints)."""
        s = self.summary(period_s)
        lines = []
        c = s["case"]
        lines.append(f"energy analysis: {c.get('parameters', '')}, {c.get('cells', '')} cells, "
                     f"{c.get('drive', '')}, solver {c.get('solver', '')}, port {self.port}, "
                     f"integration {self.integration}")
        hdr = f"{'':16s}{'peak [W]':>12s}{'min [W]':>12s}{'mean [W]':>12s}"
        for dom in ("electrical", "mechanical"):
            d = s[dom]
            lines.append("")
            lines.append(f"{dom} domain")
            lines.append(hdr)
            for key in ("injected", "stored", "dissipated"):
                lines.append(f"  {key:14s}{d[key + '_peak_W']:12.4g}{d[key + '_min_W']:12.4g}{d[key + '_mean_W']:12.4g}")
            lines.append(f"  energy over the run: injected {d['injected_J']:.5g} J, dissipated {d['dissipated_J']:.5g} J, "
                         f"stored at the end {d['stored_final_J']:.5g} J (max {d['stored_max_J']:.5g} J)"
                         + (f", passed on {d['transferred_J']:.5g} J" if d["transferred_J"] else ""))
            pc = d.get("per_cycle")
            if pc and pc["injected_J"] is not None:
                lines.append(f"  last cycle ({pc['period_s']:g} s): injected {pc['injected_J']:.5g} J, "
                             f"dissipated {pc['dissipated_J']:.5g} J")
        lines.append("")
        lines.append("efficiencies (ratios of energies since t = 0)")
        for name, e in s["efficiency"].items():
            if e["max"] is None:
                continue
            lines.append(f"  {name:16s} max {100 * e['max']:.4g} % at t = {e['t_max_s']:.4g} s, "
                         f"at the end {100 * e['final']:.4g} %")
        ll = s["loss_location"]
        lines.append("")
        lines.append(f"where the electrical power is lost: {100 * ll['electrical_first_cell_fraction']:.3g} % in the "
                     f"first cell, half within x <= {1e3 * ll['electrical_half_loss_within_m']:.4g} mm, "
                     f"most in the cell at x = {1e3 * ll['electrical_max_cell_x_m']:.4g} mm")
        if ll["mechanical_max_node_x_m"] is not None:
            lines.append(f"mechanical damping loss largest at the node x = {1e3 * ll['mechanical_max_node_x_m']:.4g} mm")
        ce = s["cell_extremes"]
        lines.append(f"per cell: stored electrochemical power min {1e3 * ce['electrical_stored_min']['value_W']:.4g} mW "
                     f"(x = {1e3 * ce['electrical_stored_min']['x_m']:.3g} mm, t = {ce['electrical_stored_min']['t_s']:.4g} s), "
                     f"dissipated max {1e3 * ce['electrical_dissipated_max']['value_W']:.4g} mW "
                     f"(x = {1e3 * ce['electrical_dissipated_max']['x_m']:.3g} mm, t = {ce['electrical_dissipated_max']['t_s']:.4g} s)")
        b = s["balance"]
        lines.append("")
        lines.append("energy balance |injected - stored - dissipated [- passed on]| / gross injected energy: "
                     f"electrical {b['electrical']['relative']:.3g}, mechanical {b['mechanical']['relative']:.3g}"
                     + (f", across the TF {b['coupling']['relative']:.3g}" if "coupling" in b else "")
                     + f"; pointwise max {b['pointwise_max_relative']:.3g}")
        return "\n".join(lines)

    def to_json(self, path: str | Path, period_s: float | None = None) -> Path:
        """Write :meth:`summary` (with the balance residuals) as JSON."""
        p = Path(path)
        p.write_text(json.dumps(_jsonable(self.summary(period_s)), indent=2), encoding="utf-8")
        return p


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    return obj


# ====================================================================== analysis
def energy_time_grid(wave, duration_s: float, step_s: float) -> np.ndarray:
    """Uniform grid 0 .. duration (step ``step_s``) merged with the drive's breakpoints.

    On this grid the drive is linear between samples, which the exact energy integration needs.
    """
    from pyactuator.solvers.native import time_grid

    return with_breakpoints(time_grid(duration_s, step_s), wave)


def with_breakpoints(t_s: np.ndarray, wave) -> np.ndarray:
    """The times ``t_s`` [s] with every breakpoint of ``wave`` inside them added.

    A breakpoint closer than 1e-9 of the span to an output time replaces it (either side), so
    the grid has neither near-duplicate points (which would force a tiny step on ngspice) nor a
    missed kink of the drive.
    """
    t = np.asarray(t_s, dtype=float)
    bp = np.asarray(wave.breakpoints(float(t[-1])), dtype=float)
    bp = np.unique(bp[(bp > t[0]) & (bp < t[-1])])
    if bp.size == 0:
        return t
    tol = 1e-9 * (t[-1] - t[0])
    if bp.size > 1:
        bp = bp[np.r_[True, np.diff(bp) > tol]]
    j = np.clip(np.searchsorted(t, bp), 1, t.size - 1)
    near = np.where(np.abs(t[j - 1] - bp) < np.abs(t[j] - bp), j - 1, j)
    close = np.abs(t[near] - bp) <= tol
    keep = np.ones(t.size, dtype=bool)
    keep[near[close]] = False
    keep[0] = keep[-1] = True
    return np.unique(np.r_[t[keep], bp])


def _interval_data(t: np.ndarray, V: np.ndarray):
    h = np.diff(t)
    if np.any(h <= 0):
        raise ParameterError("energy analysis: time must be strictly increasing")
    slope = np.diff(V) / h
    return h, slope


def _step_classes(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    key = np.round(h / h.max() * 1e9).astype(np.int64)
    classes, inv = np.unique(key, return_inverse=True)
    return classes, inv


def _quadratic_integrals(Abar: np.ndarray, Qs: dict[str, np.ndarray], Z: np.ndarray, h: np.ndarray
                         ) -> dict[str, np.ndarray]:
    """``int_0^h_n z^T Q z`` along ``dz/dt = Abar z`` from each column z_n of Z, for every Q.

    ``W(h) = int_0^h e^{Abar^T s} Q e^{Abar s} ds`` from a Taylor series on h / 2^k and k
    doublings ``W(2h) = W(h) + e^{Abar^T h} W(h) e^{Abar h}`` (plain matrix products), after a
    diagonal similarity that scales z to the data and balances Abar (small norm, few doublings).
    One W per distinct step length.
    """
    from scipy.linalg import matrix_balance

    n = Abar.shape[0]
    s = np.max(np.abs(Z), axis=1)
    s[s == 0] = 1.0
    _, (d, _) = matrix_balance(Abar * s[None, :] / s[:, None], permute=False, separate=True)
    s = s * d
    Zh = Z / s[:, None]
    Ah = Abar * s[None, :] / s[:, None]
    AhT = Ah.T
    Qn = {}
    for name, Q in Qs.items():
        Qh = Q * s[:, None] * s[None, :]
        qn = float(np.max(np.abs(Qh)))
        Qn[name] = (Qh / qn if qn > 0 else Qh, qn)
    classes, inv = _step_classes(h)
    names = list(Qn)
    Qst = np.stack([Qn[nm][0] for nm in names])                  # (q, n, n), each scaled to max 1
    qns = np.array([Qn[nm][1] for nm in names])
    out = {name: np.zeros(h.size) for name in names}
    norm = float(np.max(np.sum(np.abs(Ah), axis=1)))
    for c in range(classes.size):
        sel = np.flatnonzero(inv == c)
        hc = h[sel[0]]
        k = max(0, int(math.ceil(math.log2(max(norm * hc, 1e-300) / 0.25))))
        h0 = hc / 2.0 ** k
        # Taylor series on h0 (|Ah h0| <= 1/4: 14 terms reach rounding): Phi = e^{Ah h0},
        # W = sum_m C_m h0^(m+1) / (m+1)!, C_0 = Q, C_m = Ah^T C_(m-1) + C_(m-1) Ah
        Phi = np.eye(n)
        term = np.eye(n)
        Cm = Qst.copy()
        W = Cm * h0
        fac = h0
        for m in range(1, 14):
            term = term @ Ah * (h0 / m)
            Phi = Phi + term
            Cm = AhT @ Cm + Cm @ Ah                               # batched over the q forms
            fac = fac * h0 / (m + 1)
            W = W + Cm * fac
        P = Phi
        for _ in range(k):
            W = W + P.T @ W @ P
            P = P @ P
        W = 0.5 * (W + np.swapaxes(W, 1, 2)) * qns[:, None, None]
        z = Zh if sel.size == h.size else Zh[:, sel]
        vals = np.einsum("qit,it->qt", (W.reshape(-1, n) @ z).reshape(len(names), n, -1), z)
        for q, nm in enumerate(names):
            if sel.size == h.size:
                out[nm] = vals[q]
            else:
                out[nm][sel] = vals[q]
    return out


def _exact_energies(pm: PowerModel, names: list[str], X: np.ndarray, V: np.ndarray, t: np.ndarray,
                    method: str = "doubling") -> dict[str, np.ndarray]:
    """Exact interval energies (T-1,) of the summed products ``names`` along the model's trajectory.

    On each interval ``z = [x; V; dV/dt]`` obeys ``dz/dt = Abar z`` (the state equations with
    V linear), so the energy is ``z_n^T W(h) z_n`` with ``W(h) = int_0^h e^{Abar^T s} Q
    e^{Abar s} ds`` (Van Loan's integral): ``method="doubling"`` (:func:`_quadratic_integrals`)
    or ``"vanloan"`` (block exponential ``expm([[-Abar^T, Q], [0, Abar]] h)``, a slower check).
    """
    if method == "vanloan":
        return _vanloan_energies(pm, names, X, V, t)
    h, slope = _interval_data(t, V)
    n = pm.nx + 2
    Z = np.vstack([X[:, :-1], V[None, :-1], slope[None, :]])            # (n, T-1)
    Abar = np.zeros((n, n))
    Abar[:pm.nx, :pm.nx] = pm.A
    Abar[:pm.nx, pm.nx] = pm.B
    Abar[pm.nx, pm.nx + 1] = 1.0
    L = pm.fields(np.eye(pm.nx + 1))
    dep = np.abs(Abar) > 0
    groups: dict[tuple, dict[str, np.ndarray]] = {}
    for name in names:
        Q = np.zeros((n, n))
        Q[:pm.nx + 1, :pm.nx + 1] = pm.quadratic_form(name, L)
        # only the states that feed the ones Q reads matter (MSe: the electrical quantities do not
        # depend on the beam), so integrate on that closed subset
        need = np.any(Q != 0, axis=0) | np.any(Q != 0, axis=1)
        while True:
            more = need | np.any(dep[need], axis=0)
            if np.array_equal(more, need):
                break
            need = more
        key = tuple(np.flatnonzero(need))
        groups.setdefault(key, {})[name] = Q
    out: dict[str, np.ndarray] = {}
    for key, Qs in groups.items():
        idx = np.array(key, dtype=int)
        if idx.size == 0:
            out.update({nm: np.zeros(h.size) for nm in Qs})
            continue
        sub = np.ix_(idx, idx)
        out.update(_quadratic_integrals(Abar[sub], {nm: Q[sub] for nm, Q in Qs.items()}, Z[idx], h))
    return out


def _vanloan_energies(pm: PowerModel, names: list[str], X: np.ndarray, V: np.ndarray, t: np.ndarray
                      ) -> dict[str, np.ndarray]:
    """Exact interval energies by Van Loan's block exponential ``expm([[-A^T, Q], [0, A]] h)``."""
    from scipy.linalg import expm

    h, slope = _interval_data(t, V)
    n = pm.nx + 2
    Z = np.vstack([X[:, :-1], V[None, :-1], slope[None, :]])            # (n, T-1)
    s = np.max(np.abs(Z), axis=1)
    s[s == 0] = 1.0
    Zh = Z / s[:, None]
    Abar = np.zeros((n, n))
    Abar[:pm.nx, :pm.nx] = pm.A
    Abar[:pm.nx, pm.nx] = pm.B
    Abar[pm.nx, pm.nx + 1] = 1.0
    Ah = Abar * s[None, :] / s[:, None]
    L = pm.fields(np.eye(pm.nx + 1))
    classes, inv = _step_classes(h)
    out = {}
    for name in names:
        Q = np.zeros((n, n))
        Q[:pm.nx + 1, :pm.nx + 1] = pm.quadratic_form(name, L)
        Qh = Q * s[:, None] * s[None, :]
        qn = np.max(np.abs(Qh))
        e = np.zeros(h.size)
        if qn == 0:
            out[name] = e
            continue
        Qh = Qh / qn
        for c in range(classes.size):
            sel = np.flatnonzero(inv == c)
            hc = h[sel[0]]
            M = np.zeros((2 * n, 2 * n))
            M[:n, :n] = -Ah.T
            M[:n, n:] = Qh
            M[n:, n:] = Ah
            F = expm(M * hc)
            W = F[n:, n:].T @ F[:n, n:]
            W = 0.5 * (W + W.T)
            z = Zh[:, sel]
            e[sel] = qn * np.einsum("it,it->t", W @ z, z)
        out[name] = e
    return out


def _hermite(P: np.ndarray, dP_x: np.ndarray, dP_V: np.ndarray, h: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """Interval integrals (rows, T-1) by the corrected trapezoid rule with exact end derivatives.

    dP = dP_x + dV/dt * dP_V, with dV/dt the slope of the interval (one-sided at each end).
    """
    d0 = dP_x[:, :-1] + slope[None, :] * dP_V[:, :-1]
    d1 = dP_x[:, 1:] + slope[None, :] * dP_V[:, 1:]
    return 0.5 * h * (P[:, :-1] + P[:, 1:]) + h * h / 12.0 * (d0 - d1)


def _cumulative(e: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(e)])


def analyse(sol, port: str | None = None, integration: str = "auto", wave=None,
            junctions: bool | str = "auto") -> EnergyAnalysis:
    """Power bookkeeping of a Solution computed with fields (see the module doc for formulas).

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
    if integration not in INTEGRATIONS:
        raise ParameterError(f"integration = {integration!r}: unknown; allowed: {', '.join(INTEGRATIONS)}")
    pm = PowerModel(disc, port)
    t = np.asarray(sol.t_s, dtype=float)
    if t.size < 2:
        raise ParameterError("energy analysis needs at least 2 time samples")
    V = np.asarray(sol.voltage_V, dtype=float)
    if wave is not None:
        bp = np.asarray(wave.breakpoints(float(t[-1])))
        bp = bp[(bp > t[0]) & (bp < t[-1])]
        if bp.size:
            gap = np.min(np.abs(t[np.clip(np.searchsorted(t, bp), 0, t.size - 1)] - bp))
            missing = bp[np.abs(t[np.clip(np.searchsorted(t, bp), 0, t.size - 1)] - bp) > 1e-9 * t[-1]]
            if missing.size:
                raise ParameterError(f"the time grid misses {missing.size} breakpoint(s) of the drive (first at "
                                     f"{missing[0]!r} s, gap {gap:.3g} s); build it with energy_time_grid(wave, ...)")
    X = pm.states(sol)
    h, slope = _interval_data(t, V)
    T = t.size
    N, nb = pm.N, pm.nb
    # unit-V fields (constant) for the V-slope part of the derivatives
    eV = np.zeros((pm.nx + 1, 1))
    eV[-1] = 1.0
    FV = pm.fields(eV)
    prods = pm.products
    per_elem = ["e_in", "e_diss", "e_stored", "e_to_mech", "m_in", "m_spring", "m_kinetic", "m_diss"]
    energies_pt = ["E_e_stored", "E_m_spring", "E_m_kinetic"]
    totals = {k: np.empty(T) for k in per_elem + energies_pt}
    dtot_x = {k: np.empty(T) for k in per_elem}
    dtot_V = {k: np.empty(T) for k in per_elem}
    maps = {k: np.empty((N, T)) for k in ("e_line", "e_stored", "e_diss", "e_to_mech")}
    maps.update({k: np.zeros((nb + 1, T)) for k in ("m_in", "m_stored", "m_diss")})
    clamp_current = np.empty(T)
    if integration == "auto":
        classes, _ = _step_classes(h)
        integration = "exact" if (pm.nx <= _EXACT_MAX_STATES and classes.size <= _EXACT_MAX_CLASSES) else "mixed"
    # exact derivatives of the powers for the corrected trapezoid rule (not needed otherwise)
    deriv = {"hermite": set(per_elem), "mixed": {"e_in", "e_diss", "e_to_mech"}}.get(integration, set())
    cell_dx, cell_dV = (np.empty((N, T)), np.empty((N, T))) if "e_diss" in deriv else (None, None)
    chunk = max(16, int(_CHUNK_ELEMENTS // max(pm.nx, 1)))
    for a in range(0, T, chunk):
        b = min(T, a + chunk)
        Y = np.vstack([X[:, a:b], V[None, a:b]])
        F = pm.fields(Y)
        Fd = pm.fields(np.vstack([F["xdot"], np.zeros((1, b - a))])) if deriv else None
        clamp_current[a:b] = F["i_clamp"][0]
        for k in per_elem:
            if k == "e_to_mech" and port == "mse":          # no electrical port on the beam
                totals[k][a:b] = dtot_x[k][a:b] = dtot_V[k][a:b] = 0.0
                maps["e_to_mech"][:, a:b] = 0.0
                continue
            P = pm.value(F, k)
            totals[k][a:b] = P.sum(axis=0)
            if k in deriv:
                dx_ = pm.derivative(F, Fd, k)
                aa, bb, wt = prods[k]
                dV_ = wt[:, None] * (FV[aa] * F[bb] + F[aa] * FV[bb])
                dtot_x[k][a:b] = dx_.sum(axis=0)
                dtot_V[k][a:b] = dV_.sum(axis=0)
            if k == "e_diss":
                maps["e_diss"][:, a:b] = pm.alloc_R @ P
                if k in deriv:
                    cell_dx[:, a:b] = pm.alloc_R @ dx_
                    cell_dV[:, a:b] = pm.alloc_R @ dV_
            elif k == "e_stored":
                maps["e_stored"][:, a:b] = pm.alloc_C @ P
            elif k == "e_to_mech":
                maps["e_to_mech"][:, a:b] = pm.alloc_C @ P
            elif k == "m_in":
                maps["m_in"][:nb, a:b] = P
            elif k == "m_spring":
                maps["m_stored"][:nb, a:b] += P
            elif k == "m_kinetic":
                maps["m_stored"][1:, a:b] += P
            elif k == "m_diss":
                maps["m_diss"][1:, a:b] = P
        for k in energies_pt:
            totals[k][a:b] = pm.value(F, k).sum(axis=0)
        # line power at the cell boundaries
        line = pm._cross_sum @ (F["flux_i"] * F["flux_u"]) if pm._crossing else np.zeros((N, b - a))
        for p, (k, node, sel) in enumerate(pm._merged_terms):
            line[k] += F["merged_i"][p] * F["merged_u"][p]
        if not pm._clamp_crossed:   # no series element at the clamp
            line[0] = V[a:b] * F["i_clamp"][0]
        maps["e_line"][:, a:b] = line
    t_fields = time.perf_counter() - t0

    # ------------------------------------------------------------ time integration
    t_int = time.perf_counter()
    integ_names = ["e_in", "e_diss", "e_to_mech", "m_in", "m_diss"]
    if integration == "exact":
        ex = _exact_energies(pm, [k for k in integ_names if not (k == "e_to_mech" and port == "mse")], X, V, t)
        ex.setdefault("e_to_mech", np.zeros(T - 1))
    elif integration in ("hermite", "mixed"):
        ex = {k: _hermite(totals[k][None], dtot_x[k][None], dtot_V[k][None], h, slope)[0] for k in integ_names}
        if integration == "mixed":   # the beam's unresolved fast modes make derivative corrections noise
            ex.update({k: 0.5 * h * (totals[k][:-1] + totals[k][1:]) for k in ("m_in", "m_diss")})
    else:
        ex = {k: 0.5 * h * (totals[k][:-1] + totals[k][1:]) for k in integ_names}
    E = {k: _cumulative(v) for k, v in ex.items()}
    t_int = time.perf_counter() - t_int
    # energies per cell / node (where the losses are): trapezoid rule, or the corrected one for the
    # cells when the derivatives are at hand (hermite, mixed); the domain totals above are exact
    if "e_diss" in deriv:
        e_diss_cells_J = _hermite(maps["e_diss"], cell_dx, cell_dV, h, slope).sum(axis=1)
    else:
        e_diss_cells_J = np.sum(0.5 * h * (maps["e_diss"][:, :-1] + maps["e_diss"][:, 1:]), axis=1)
    m_diss_nodes_J = np.sum(0.5 * h * (maps["m_diss"][:, :-1] + maps["m_diss"][:, 1:]), axis=1)

    def throughput(P):
        return float(np.sum(0.5 * h * (np.abs(P[:-1]) + np.abs(P[1:]))))

    def gross(P):
        Pp = np.maximum(P, 0.0)
        return float(np.sum(0.5 * h * (Pp[:-1] + Pp[1:])))

    e_stored_W = totals["e_stored"]
    m_stored_W = totals["m_spring"] + totals["m_kinetic"]
    elec = DomainEnergy("electrical", totals["e_in"], e_stored_W, totals["e_diss"], totals["e_to_mech"],
                        E["e_in"], totals["E_e_stored"], E["e_diss"], E["e_to_mech"], throughput(totals["e_in"]),
                        gross(totals["e_in"]))
    mech = DomainEnergy("mechanical", totals["m_in"], m_stored_W, totals["m_diss"], np.zeros(T),
                        E["m_in"], totals["E_m_spring"] + totals["E_m_kinetic"], E["m_diss"], np.zeros(T),
                        throughput(totals["m_in"]), gross(totals["m_in"]))

    # ------------------------------------------------------------ balances
    def rel(r, scale):
        return float(r / scale) if scale > 0 else 0.0

    pe = totals["e_in"] - e_stored_W - totals["e_diss"] - totals["e_to_mech"]
    pmr = totals["m_in"] - m_stored_W - totals["m_diss"]
    e_inj_cells = maps["e_line"] - np.vstack([maps["e_line"][1:], np.zeros((1, T))])
    pc = e_inj_cells - maps["e_stored"] - maps["e_diss"] - maps["e_to_mech"]
    scale_e = np.max(np.abs(totals["e_in"])) or 1.0
    scale_m = np.max(np.abs(totals["m_in"])) or 1.0

    def dom_balance(d: DomainEnergy) -> dict:
        r = abs(d.balance_residual_J)
        return {"residual_J": d.balance_residual_J, "injected_gross_J": d.injected_gross_J,
                "injected_net_J": float(d.injected_J[-1]), "throughput_J": d.throughput_J,
                "relative": rel(r, d.injected_gross_J), "relative_to_net": rel(r, abs(float(d.injected_J[-1]))),
                "relative_to_throughput": rel(r, d.throughput_J)}

    balance = {
        "electrical": dom_balance(elec),
        "mechanical": dom_balance(mech),
        "pointwise_electrical_max_relative": float(np.max(np.abs(pe)) / scale_e),
        "pointwise_mechanical_max_relative": float(np.max(np.abs(pmr)) / scale_m),
        "pointwise_cells_max_relative": float(np.max(np.abs(pc)) / scale_e),
        "solver_current_mismatch_relative": float(np.max(np.abs(clamp_current - sol.current_A))
                                                  / (np.max(np.abs(sol.current_A)) or 1.0)),
    }
    balance["pointwise_max_relative"] = max(balance["pointwise_electrical_max_relative"],
                                            balance["pointwise_mechanical_max_relative"],
                                            balance["pointwise_cells_max_relative"])
    if port == "tf":
        r = float(elec.transferred_J[-1] - mech.injected_J[-1])
        balance["coupling"] = {"residual_J": r, "relative": rel(abs(r), elec.injected_gross_J),
                               "pointwise_max_relative": float(np.max(np.abs(totals["e_to_mech"] - totals["m_in"]))
                                                               / scale_e)}
        tot_r = float(elec.injected_J[-1] - (elec.stored_J[-1] - elec.stored_J[0]) - elec.dissipated_J[-1]
                      - (mech.stored_J[-1] - mech.stored_J[0]) - mech.dissipated_J[-1])
        balance["total"] = {"residual_J": tot_r, "relative": rel(abs(tot_r), elec.injected_gross_J)}
    if junctions == "auto":
        junctions = N <= 50
    t_junc = time.perf_counter()
    if junctions:
        from pyactuator.analysis.bondgraph import build_bond_graph, energy_coordinates

        bg = build_bond_graph(disc, port)
        Tm = energy_coordinates(disc, port)
        pick = np.unique(np.r_[np.linspace(0, T - 1, min(T, 400)).astype(int), np.argmax(np.abs(totals["e_in"]))])
        res = bg.junction_power_residuals(Tm @ X[:, pick], np.vstack([V[pick], np.zeros(pick.size)]))
        balance["junction_max_W"] = float(np.max(np.abs(res))) if res.size else 0.0
        balance["junction_max_relative"] = balance["junction_max_W"] / scale_e
    x_nodes = np.arange(nb + 1) * pm.dx
    meta = dict(sol.meta)
    meta["sheet_resistance_ohm_sq"] = disc.params.electrochemical.sheet_resistance_ohm_sq
    meta["duration_s"] = float(t[-1] - t[0])
    meta["samples"] = int(T)
    timing = {"fields_s": t_fields, "integration_s": t_int, "junctions_s": time.perf_counter() - t_junc,
              "total_s": time.perf_counter() - t0}
    return EnergyAnalysis(
        t_s=t, voltage_V=V, port=port, x_cells_m=disc.circuit.x_cells_m, x_boundaries_m=pm.x_boundaries_m,
        x_nodes_m=x_nodes, electrical=elec, mechanical=mech, e_line_W=maps["e_line"],
        e_injected_cells_W=e_inj_cells, e_stored_cells_W=maps["e_stored"], e_dissipated_cells_W=maps["e_diss"],
        e_to_mech_cells_W=maps["e_to_mech"], m_injected_nodes_W=maps["m_in"], m_stored_nodes_W=maps["m_stored"],
        m_dissipated_nodes_W=maps["m_diss"], e_dissipated_cells_J=e_diss_cells_J,
        m_dissipated_nodes_J=m_diss_nodes_J, integration=integration, balance=balance, meta=meta, timing=timing)


# ====================================================================== convenience
def simulate_for_energy(params, wave, duration_s: float, step_s: float = 1e-3, cells: int = 10,
                        solver: str = "native", port: str = "mse", coupling: str = "curvature",
                        layout: str = "centred", effects=(), backend: str = "pyspice"):
    """Simulate on :func:`energy_time_grid` and return ``(solution, analysis)``.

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


def paper_case(sheet_resistance_ohm_sq: float = PAPER_SHEET_RESISTANCE_OHM_SQ, cells: int = 10,
               duration_s: float = 20.0, step_s: float = 1e-3, port: str = "mse", solver: str = "native",
               coupling: str = "curvature", layout: str = "centred"):
    """The paper's figs. 13-15 case: 9375 um sample, +/-1.5 V square at 0.1 Hz, N = 10, 20 s.

    The sheet resistance is an assumption (:data:`PAPER_SHEET_RESISTANCE_OHM_SQ`).  Returns
    ``(solution, analysis)``.
    """
    from pyactuator.model.parameters import preset
    from pyactuator.model.waveforms import SquareWave

    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=sheet_resistance_ohm_sq)
    return simulate_for_energy(params, SquareWave(1.5, 0.1), duration_s, step_s, cells, solver, port,
                               coupling, layout)


def _paper_numbers(an: EnergyAnalysis) -> dict[str, float | None]:
    t = an.t_s
    e = an.electrical
    after = (t > 5.0) & (t < 5.5)
    stored_after = float(np.min(e.stored_W[after])) if np.any(after) else None
    back = np.flatnonzero((t > 5.0) & (e.stored_W > 0))
    t_pos = float(t[back[0]]) if back.size else None
    s = an.summary()
    return {
        "stored_cell_min_W": s["cell_extremes"]["electrical_stored_min"]["value_W"],
        "stored_cell_min_x_m": s["cell_extremes"]["electrical_stored_min"]["x_m"],
        "stored_cell_min_t_s": s["cell_extremes"]["electrical_stored_min"]["t_s"],
        "dissipated_cell_max_W": s["cell_extremes"]["electrical_dissipated_max"]["value_W"],
        "dissipated_cell_max_x_m": s["cell_extremes"]["electrical_dissipated_max"]["x_m"],
        "dissipated_cell_max_t_s": s["cell_extremes"]["electrical_dissipated_max"]["t_s"],
        "dissipated_total_t0_W": float(np.max(e.dissipated_W[t < 0.01])),
        "stored_total_after_switch_W": stored_after,
        "stored_total_positive_again_s": t_pos,
        "max_efficiency_global": s["efficiency"]["global"]["max"],
        "max_efficiency_electrochemical": s["efficiency"]["electrochemical"]["max"],
        "max_efficiency_mechanical": s["efficiency"]["mechanical"]["max"],
        "final_efficiency_global": s["efficiency"]["global"]["final"],
        "final_efficiency_electrochemical": s["efficiency"]["electrochemical"]["final"],
        "final_efficiency_mechanical": s["efficiency"]["mechanical"]["final"],
        "electrical_dissipated_J": float(e.dissipated_J[-1]),
        "mechanical_dissipated_J": float(an.mechanical.dissipated_J[-1]),
        "mechanical_injected_gross_J": an.mechanical.injected_gross_J,
    }


def paper_comparison(sheet_resistance_ohm_sq: float = PAPER_SHEET_RESISTANCE_OHM_SQ, cells: int = 10,
                     coupling: str = "curvature", layout: str = "centred", analysis: EnergyAnalysis | None = None
                     ) -> list[tuple[str, float, float, float | None, bool | None]]:
    """Rows ``(case, expected, obtained, tolerance, passed)`` against the paper's section 4.2.

    The paper's power numbers depend on a sheet resistance it never gives, on how its maps are
    normalised (per cell at N = 10 here) and on its coupling reading: they are reported with
    ``tolerance None`` and ``passed None`` (informational, not a pass/fail).  The last rows are
    qualitative statements of the paper that hold for any sheet resistance, and the energy
    balance; they read like ``validation.Check.below``: expected 0, the tolerance is the upper
    bound of ``obtained`` (0 for "negative"), and they pass or fail.  All values are floats.
    """
    if analysis is None:
        _, analysis = paper_case(sheet_resistance_ohm_sq, cells, coupling=coupling, layout=layout)
    n = _paper_numbers(analysis)
    tag = f"R_sq={analysis.meta.get('sheet_resistance_ohm_sq', sheet_resistance_ohm_sq):g} ohm/sq, N={cells}, {coupling}"
    rows: list[tuple[str, Any, Any, float | None, bool | None]] = [
        (f"energy: stored electrochemical power min per cell [W] ({tag})", PAPER_VALUES["stored_cell_min_W"],
         n["stored_cell_min_W"], None, None),
        (f"energy: dissipated electrochemical power max per cell [W] ({tag})", PAPER_VALUES["dissipated_cell_max_W"],
         n["dissipated_cell_max_W"], None, None),
        (f"energy: dissipated electrochemical power total at t=0 [W] ({tag})", PAPER_VALUES["dissipated_cell_max_W"],
         n["dissipated_total_t0_W"], None, None),
        (f"energy: total stored power just after the 5 s switch [W] ({tag})",
         PAPER_VALUES["stored_total_after_switch_W"], n["stored_total_after_switch_W"], None, None),
        (f"energy: total stored power positive again at [s] ({tag})", PAPER_VALUES["stored_total_positive_again_s"],
         n["stored_total_positive_again_s"], None, None),
        (f"energy: max global efficiency ({tag})", PAPER_VALUES["max_efficiency_global"],
         n["max_efficiency_global"], None, None),
        (f"energy: max electrochemical efficiency ({tag})", PAPER_VALUES["max_efficiency_electrochemical"],
         n["max_efficiency_electrochemical"], None, None),
        (f"energy: electrochemical efficiency at the end of the run ({tag})",
         PAPER_VALUES["max_efficiency_electrochemical"], n["final_efficiency_electrochemical"], None, None),
        (f"energy: max mechanical efficiency ({tag})", PAPER_VALUES["max_efficiency_mechanical"],
         n["max_efficiency_mechanical"], None, None),
    ]
    after = n["stored_total_after_switch_W"]
    rows.append(("energy: total stored power after the switch is negative [W] (bound: < 0)", 0.0, after, 0.0,
                 bool(after is not None and after < 0)))
    ratio = n["mechanical_dissipated_J"] / n["electrical_dissipated_J"] if n["electrical_dissipated_J"] else None
    rows.append(("energy: losses mainly electrochemical (mechanical / electrical dissipated, bound 1e-3)", 0.0,
                 ratio, 1e-3, bool(ratio is not None and ratio < 1e-3)))
    mr = n["mechanical_dissipated_J"] / n["mechanical_injected_gross_J"] if n["mechanical_injected_gross_J"] else None
    rows.append(("energy: mechanical damping minor at 0.1 Hz (dissipated / gross injected, bound 0.05)", 0.0, mr,
                 0.05, bool(mr is not None and mr < 0.05)))
    eb = analysis.balance
    rows.append(("energy: electrical balance closes (relative residual, bound 1e-6)", 0.0,
                 eb["electrical"]["relative"], 1e-6, bool(eb["electrical"]["relative"] <= 1e-6)))
    rows.append(("energy: mechanical balance closes (relative residual, bound 1e-6)", 0.0,
                 eb["mechanical"]["relative"], 1e-6, bool(eb["mechanical"]["relative"] <= 1e-6)))
    return rows


# ====================================================================== plots
def _mesh(ax, x_mm, t, Z, label, cmap="RdBu_r", symmetric=True):
    plt_ = ax.figure
    vmax = np.nanmax(np.abs(Z)) if symmetric else None
    kw = {"vmin": -vmax, "vmax": vmax} if symmetric and vmax else {}
    im = ax.pcolormesh(t, x_mm, Z, shading="auto", cmap=cmap, rasterized=True, **kw)
    cb = plt_.colorbar(im, ax=ax)
    cb.set_label(label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("x [mm]")
    return im


def _decimate(t: np.ndarray, max_cols: int = 1500) -> int:
    return max(1, int(math.ceil(t.size / max_cols)))


def _peaks(Z: np.ndarray, step: int) -> np.ndarray:
    """Columns reduced by ``step``: in each block the value of largest magnitude (keeps the peaks)."""
    if step == 1:
        return Z
    n = (Z.shape[1] // step) * step
    Zb = Z[:, :n].reshape(Z.shape[0], -1, step)
    idx = np.argmax(np.abs(Zb), axis=2)[..., None]
    return np.take_along_axis(Zb, idx, axis=2)[..., 0]


def plot_power_maps(an: EnergyAnalysis, path: str | Path | None = None):
    """Fig. 13 a-f: power maps over x and t (per cell / node). Returns the figure's axes."""
    from pyactuator.plotting import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), constrained_layout=True)
    step = _decimate(an.t_s)
    t = an.t_s[:(an.t_s.size // step) * step:step] if step > 1 else an.t_s
    xb, xc, xn = 1e3 * an.x_boundaries_m, 1e3 * an.x_cells_m, 1e3 * an.x_nodes_m
    mw, nw = 1e3, 1e9
    panels = [
        (axes[0, 0], xb, mw * _peaks(an.e_line_W, step), "(a) injected electrical, line power P_i = u i", "mW", False),
        (axes[0, 1], xn, nw * _peaks(an.m_injected_nodes_W, step), "(b) injected mechanical (coupling source)", "nW", True),
        (axes[1, 0], xc, mw * _peaks(an.e_stored_cells_W, step), "(c) stored electrochemical", "mW", True),
        (axes[1, 1], xn, nw * _peaks(an.m_stored_nodes_W, step), "(d) stored mechanical (strain + kinetic)", "nW", True),
        (axes[2, 0], xc, mw * _peaks(an.e_dissipated_cells_W, step), "(e) dissipated electrochemical", "mW", False),
        (axes[2, 1], xn, nw * _peaks(an.m_dissipated_nodes_W, step), "(f) dissipated mechanical (damping)", "nW", False),
    ]
    for ax, x, Z, title, unit, sym in panels:
        _mesh(ax, x, t, Z, ("line power" if ax is axes[0, 0] else f"power per {'cell' if unit == 'mW' else 'node'}") + f" [{unit}]",
              cmap="RdBu_r" if sym else "viridis", symmetric=sym)
        ax.set_title(title, fontsize=10)
    c = an.meta
    fig.suptitle(f"Power maps per cell/node ({an.port} port): {c.get('parameters', '')}, {c.get('cells', '')} cells, "
                 f"R_sq = {c.get('sheet_resistance_ohm_sq', '')} ohm/sq, {c.get('drive', '')}", fontsize=10)
    if path is not None:
        save_figure(fig, path)
    return axes


def plot_total_powers(an: EnergyAnalysis, path: str | Path | None = None):
    """Fig. 14 a-d: total injected, stored, dissipated powers and energies per domain."""
    from pyactuator.plotting import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8), sharex=True, constrained_layout=True)
    t = an.t_s
    for col, dom, scale, unit in ((0, an.electrical, 1e3, "m"), (1, an.mechanical, 1e9, "n")):
        ax = axes[0, col]
        ax.plot(t, scale * dom.injected_W, "b", label="injected")
        ax.plot(t, scale * dom.stored_W, "g", label="stored")
        ax.plot(t, scale * dom.dissipated_W, "r", label="dissipated")
        if np.any(dom.transferred_W):
            ax.plot(t, scale * dom.transferred_W, "m--", label="passed to the beam (TF)")
        ax.set_ylabel(f"power [{unit}W]")
        ax.set_title(f"({'ab'[col]}) {dom.name} powers", fontsize=10)
        ax.legend(fontsize=8)
        ax = axes[1, col]
        ax.plot(t, scale * dom.injected_J, "b", label="injected")
        ax.plot(t, scale * dom.stored_J, "g", label="stored")
        ax.plot(t, scale * dom.dissipated_J, "r", label="dissipated")
        if np.any(dom.transferred_J):
            ax.plot(t, scale * dom.transferred_J, "m--", label="passed to the beam (TF)")
        ax.set_ylabel(f"energy [{unit}J]")
        ax.set_xlabel("time [s]")
        ax.set_title(f"({'cd'[col]}) {dom.name} energies", fontsize=10)
        ax.legend(fontsize=8)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"Total powers and energies ({an.port} port), R_sq = {an.meta.get('sheet_resistance_ohm_sq', '')} ohm/sq",
                 fontsize=10)
    if path is not None:
        save_figure(fig, path)
    return axes


def plot_efficiencies(an: EnergyAnalysis, path: str | Path | None = None):
    """Fig. 15 a-c: instantaneous efficiencies (ratios of energies since t = 0) [%]."""
    from pyactuator.plotting import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    t = an.t_s
    data = [("(a) electrochemical  E_e,st / E_e,in", an.efficiency_electrochemical),
            ("(b) mechanical  E_m,st / E_m,in", an.efficiency_mechanical),
            ("(c) global  E_m,st / E_e,in", an.efficiency_global)]
    for ax, (title, eta) in zip(axes, data):
        ax.plot(t, 100 * eta, "k")
        ax.set_ylabel("efficiency [%]")
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
    if an.port == "tf":
        axes[2].plot(t, 100 * an.efficiency_conversion, "m--", label="conversion E_m,in / E_e,in")
        axes[2].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Instantaneous efficiencies ({an.port} port)", fontsize=10)
    if path is not None:
        save_figure(fig, path)
    return axes
