"""Linear maps from the states of a discretisation to every power-carrying variable.

:class:`PowerModel` is the part of the energy analysis (:mod:`pyactuator.analysis.energy`) that
knows the model: for stacked columns ``Y = [x; V]`` (states x, drive V [V]) it evaluates every
linear field -- node voltages [V], resistor and capacitor currents [A], cell charges [C], active
and total curvatures [1/m], bending moments [N m], accelerations [m/s^2] and ``dx/dt`` from the
state equations -- and names each power as a weighted product of two fields
(:attr:`PowerModel.products`).  The node voltages come from the circuit's own nodal analysis
(:attr:`pyactuator.model.circuit.MNA.P_s`, ``v = P_s v_s + p_V V``), not from a second solve.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix

from pyactuator.errors import ParameterError, SimulationError
from pyactuator.solvers import PORTS

__all__ = ["PowerModel", "BoundaryCrossing"]


@dataclass(frozen=True)
class BoundaryCrossing:
    """A series resistor ``resistor`` that crosses the left boundary of cell ``cell``.

    The boundary lies at the fraction ``alpha`` of the resistor's length from its left end;
    ``n1_left`` tells whether the resistor's node n1 is the left one (so its n1 -> n2 current
    flows to the right).
    """

    cell: int
    resistor: int
    alpha: float
    n1_left: bool


class PowerModel:
    """Linear maps from the states of a discretisation to every power-carrying variable.

    ``PowerModel(disc, port)`` with port ``"mse"`` (states of :meth:`Discretisation.state_space`)
    or ``"tf"`` (states of :func:`pyactuator.solvers.transformer.tf_state_space`).  :meth:`fields`
    evaluates all linear fields (node voltages, resistor currents, capacitor currents, charge,
    active curvature, curvature, moments, accelerations, and dx/dt) for stacked columns
    ``Y = [x; V]``; powers are weighted products of two fields (:attr:`products`).

    The state vector is ``[capacitor voltages | strain-lag curvatures | beam displacements |
    beam velocities]``, sliced by :attr:`voltages`, :attr:`lag`, :attr:`displacements` and
    :attr:`velocities`.  Electrical fields are per cell (N), mechanical ones on the beam's own
    nodes (M = :attr:`nb` segments, which may differ from N; the cells' curvature reaches the
    nodes through ``disc.node_curvature_map``).
    """

    def __init__(self, disc, port: str = "mse"):
        self._check_supported(disc, port)
        self.disc, self.port = disc, port
        if port == "tf":
            from pyactuator.solvers.transformer import tf_state_space

            self.A, self.B, self.state_names = tf_state_space(disc)
        else:
            self.A, self.B, self.state_names = disc.state_space()
        self._set_state_layout(disc)
        self._build_circuit_maps(disc)
        self._build_beam_maps(disc)
        self._build_cell_allocation()
        self._build_line_power_terms()

    # ------------------------------------------------------------------ construction steps
    @staticmethod
    def _check_supported(disc, port: str) -> None:
        """Refuse ports, non-linear models and beams the bookkeeping does not describe."""

        if port not in PORTS:
            raise ParameterError(f"port = {port!r}: unknown; allowed: {', '.join(PORTS)}")
        m = disc.model
        if not (m.has_linear_dynamics and disc.circuit.is_linear) or disc.deflection_effect is not None:
            raise SimulationError("energy analysis needs a linear model (linear state equations and readout); "
                                  "active effects: " + (", ".join(m.effect_names) or "none"))
        if disc.beam_effect is not None:
            raise ParameterError(f"energy analysis supports the Euler-Bernoulli beam only; effect "
                                 f"{disc.beam_effect.name} replaces it")

    def _set_state_layout(self, disc) -> None:
        """Sizes and named slices of the state vector."""
        self.ns = ns = len(disc.mna.state_nodes)
        self.N = disc.cells
        self.nb = nb = disc.beam.cells
        self.lag_s = disc.strain_lag_s
        self.nl = nl = self.N if self.lag_s is not None else 0
        self.nx = ns + nl + 2 * nb
        if self.A.shape[0] != self.nx:
            raise SimulationError(f"state size {self.A.shape[0]} != expected {self.nx}")
        layout = disc.state_layout
        self.voltages, self.lag = layout.electrical, layout.lag
        self.displacements, self.velocities = layout.displacements, layout.velocities

    def _build_circuit_maps(self, disc) -> None:
        """Resistor incidence, KCL at the capacitor nodes and the clamp, node voltages from the MNA."""
        from pyactuator.model.circuit import CLAMP, GROUND

        mna, ckt = disc.mna, disc.circuit
        ns = self.ns
        self.nodes = nodes = list(mna.nodes)                # state nodes first, then algebraic
        # extended node index: the circuit's nodes, then the clamp (V) and ground (0)
        self.node_index = {n: i for i, n in enumerate(nodes)}
        self.node_index[CLAMP] = len(nodes)
        self.node_index[GROUND] = len(nodes) + 1
        self.resistors = list(ckt.resistors)
        self.R_ohm = np.array([r.R_ohm for r in self.resistors])
        self._r1 = np.array([self.node_index[r.n1] for r in self.resistors], dtype=int)
        self._r2 = np.array([self.node_index[r.n2] for r in self.resistors], dtype=int)
        # KCL at capacitor nodes and at the clamp: current n1 -> n2 leaves n1, enters n2
        rows, cols, vals = [], [], []
        clamp_row = np.zeros(len(self.resistors))
        for j, r in enumerate(self.resistors):
            for node, sign in ((r.n2, 1.0), (r.n1, -1.0)):
                if self.node_index[node] < ns:
                    rows.append(self.node_index[node]); cols.append(j); vals.append(sign)
            clamp_row[j] = (r.n1 == CLAMP) - (r.n2 == CLAMP)
        self._kcl = csr_matrix((vals, (rows, cols)), shape=(ns, len(self.resistors)))
        self._clamp = clamp_row
        # algebraic node voltages v_a = P_s[a] v_s + p_V[a] V: the circuit's own nodal analysis
        self._alg_from_states = mna.P_s[ns:]
        self._alg_from_drive = mna.p_V[ns:]
        self.C_s = np.asarray(mna.C_s, dtype=float)

    def _build_beam_maps(self, disc) -> None:
        """Coupling and beam operators (charge map, curvature stencil, masses, stiffness)."""
        beam = disc.beam
        self.S = csr_matrix(disc.charge_map)                 # (N, ns) cell charge from capacitor voltage
        self.c = float(disc.curvature_per_charge)
        self.dx = beam.dx_m
        self.EI = beam.bending_stiffness_N_m2
        self.mass = np.asarray(beam.mass_diagonal, dtype=float)
        self.gamma = float(beam.decay_rate_1_s)
        self.wts = np.asarray(beam.weights, dtype=float)
        self.D = csr_matrix(beam.curvature_operator)
        self.cell_to_node = csr_matrix(disc.node_curvature_map)   # (nb, N) beam node from cell values
        self.K = csr_matrix(beam.stiffness)
        self.Fa = csr_matrix(disc.active_force_map)   # (nb, N) force from kappa_a
        if self.port == "tf":
            self.E_map = csr_matrix((disc.charge_map / self.C_s[None, :]).T)   # (ns, N)
            self.n_tf = csr_matrix(self.c * self.dx * self.wts[:, None] * disc.node_curvature_map)

    # ------------------------------------------------------------------ geometry of the cells
    def _node_positions(self) -> tuple[dict[str, float], dict[str, int], Counter]:
        """x [m] of the rail nodes of one cell, the cell of every node, and the rail's multiplicity."""
        from pyactuator.model.circuit import CLAMP

        ckt = self.disc.circuit
        rail_count = Counter(ckt.rail)
        pos: dict[str, float] = {CLAMP: 0.0}
        node_cell: dict[str, int] = {}
        for k, n in enumerate(ckt.rail):
            if rail_count[n] == 1 and n != CLAMP:
                pos[n] = float(ckt.x_cells_m[k])
                node_cell[n] = k
        for el in list(ckt.resistors) + list(ckt.capacitors):
            if el.cell is None:
                continue
            for n in ((el.n1, el.n2) if hasattr(el, "n1") else (el.node,)):
                node_cell.setdefault(n, el.cell)
        return pos, node_cell, rail_count

    def _build_cell_allocation(self) -> None:
        """Share of every resistor and capacitor per cell, and the resistors crossing each boundary."""
        from pyactuator.model.circuit import CLAMP

        N = self.N
        pos, node_cell, _ = self._node_positions()
        bounds = np.arange(N + 1) * self.disc.circuit.dx_m
        self.x_boundaries_m = bounds[:-1]
        alloc_R = np.zeros((N, len(self.resistors)))
        crossings: list[BoundaryCrossing] = []
        for j, r in enumerate(self.resistors):
            spans = r.n1 in pos and r.n2 in pos
            if r.cell is not None and not spans:
                alloc_R[r.cell, j] = 1.0
            elif spans and pos[r.n1] != pos[r.n2]:
                left = r.n1 if pos[r.n1] < pos[r.n2] else r.n2
                xl, xr = sorted((pos[r.n1], pos[r.n2]))
                for k in range(N):
                    overlap = max(0.0, min(xr, bounds[k + 1]) - max(xl, bounds[k]))
                    alloc_R[k, j] = overlap / (xr - xl)
                    if xl <= bounds[k] < xr:
                        crossings.append(BoundaryCrossing(k, j, (bounds[k] - xl) / (xr - xl), left == r.n1))
            else:
                cell = r.cell
                if cell is None:
                    cell = node_cell.get(r.n1 if r.n1 != CLAMP else r.n2, node_cell.get(r.n2, 0))
                alloc_R[cell, j] = 1.0
        self.alloc_R = csr_matrix(alloc_R)
        alloc_C = np.zeros((N, self.ns))
        for s, n in enumerate(self.disc.mna.state_nodes):
            alloc_C[node_cell.get(n, 0), s] = 1.0
        self.alloc_C = csr_matrix(alloc_C)
        self.crossings = crossings

    def _build_line_power_terms(self) -> None:
        """Maps for the line power u i at the cell boundaries (fig. 13a)."""
        ckt = self.disc.circuit
        N, crossings = self.N, self.crossings
        n_ext = len(self.nodes) + 2
        self._cross_resistor = np.array([c.resistor for c in crossings], dtype=int)
        self._cross_sign = np.array([1.0 if c.n1_left else -1.0 for c in crossings])
        rows, cols, vals = [], [], []
        for p, c in enumerate(crossings):
            j = c.resistor
            left, right = (self._r1[j], self._r2[j]) if c.n1_left else (self._r2[j], self._r1[j])
            rows += [p, p]; cols += [left, right]; vals += [1.0 - c.alpha, c.alpha]
        self._cross_u = csr_matrix((vals, (rows, cols)), shape=(len(crossings), n_ext))
        self.crossing_to_cell = csr_matrix((np.ones(len(crossings)), ([c.cell for c in crossings],
                                                                       np.arange(len(crossings)))),
                                           shape=(N, len(crossings)))
        self.clamp_crossed = any(c.cell == 0 for c in crossings)
        # merged rail: the power flux at a boundary inside a shared rail node is u_rail x (entry
        # currents of the cells beyond it)
        self.merged_terms: list[tuple[int, str, np.ndarray]] = []
        self._rail_index: dict[str, int | None] = {}
        if any(v > 1 for v in Counter(ckt.rail).values()):
            for k in range(1, N):
                if ckt.rail[k] != ckt.rail[k - 1]:
                    continue
                sel = np.zeros(len(self.resistors))
                for j, r in enumerate(self.resistors):
                    if r.entry and r.cell is not None and r.cell >= k and ckt.rail[r.cell] == ckt.rail[k]:
                        sel[j] = 1.0 if r.n1 == ckt.rail[r.cell] else -1.0
                self.merged_terms.append((k, ckt.rail[k], sel))
            index = {n: i for i, n in enumerate(self.nodes)}
            self._rail_index = {n: index.get(n) for n in set(ckt.rail)}

    # ------------------------------------------------------------------ states from a solution
    def states(self, sol) -> np.ndarray:
        """The state matrix x (n_states, T) of a Solution computed with fields (V, 1/m, m, m/s rows)."""
        if not sol.has_fields or sol.state_V is None or sol.vdot_m_s is None:
            raise ParameterError("energy analysis needs the fields: solve with fields=True")
        if sol.v_m.shape[0] != self.nb + 1:
            raise ParameterError(f"energy analysis needs at least 2 cells (N = {self.N}: the Solution does "
                                 "not keep the inner node of the 2-segment beam)")
        x = np.empty((self.nx, sol.t_s.size))
        if self.port == "tf":
            w = getattr(sol, "capacitor_V", None)
            if w is None:
                raise ParameterError("port 'tf' needs a TFSolution (pyactuator.solvers.transformer.TFCoupling.solve)")
            x[self.voltages] = w
        else:
            if getattr(sol, "capacitor_V", None) is not None:
                raise ParameterError("this Solution comes from the TF-coupled model: analyse it with port='tf'")
            x[self.voltages] = sol.state_V
        if self.nl:
            x[self.lag] = sol.kappa_1_m
        x[self.displacements] = sol.v_m[1:]
        x[self.velocities] = sol.vdot_m_s[1:]
        return x

    # ------------------------------------------------------------------ linear fields
    def fields(self, Y: np.ndarray) -> dict[str, np.ndarray]:
        """Every linear field for columns ``Y = [x; V]`` ((n_states + 1, T)); see the class doc.

        Units: voltages V, currents A, charges C, curvatures 1/m, moments N m, displacements m,
        velocities m/s, accelerations m/s^2; ``xdot`` is dx/dt of the state equations.
        """
        Y = np.asarray(Y, dtype=float)
        x, V = Y[:self.nx], Y[self.nx]
        F: dict[str, np.ndarray] = {"V": V[None, :]}
        self._mechanical_fields(x, F)
        vext = self._electrical_fields(x, V, F)
        self._rates(x, F)
        self._line_power_fields(V, vext, F)
        return F

    def _mechanical_fields(self, x: np.ndarray, F: dict) -> None:
        """Charge, active curvature (eq. 2.13), curvature, moments and the TF effort."""
        w = x[self.voltages]
        F["w"] = w
        F["q"] = q = self.S @ w
        F["kappa_a"] = ka = x[self.lag] if self.nl else self.c * q
        F["v"], F["vdot"] = v, vd = x[self.displacements], x[self.velocities]
        ka_node = self.cell_to_node @ ka
        F["kappa"] = kappa = self.D @ v
        F["kappa_dot"] = self.D @ vd
        F["M_active"] = self.EI * ka_node
        F["M"] = self.EI * (kappa - ka_node)
        if self.port == "tf":
            m_int = self.n_tf.T @ F["M"]                 # (N) sum_j n_jk M_j
            F["e"] = -(self.E_map @ m_int)
        else:
            F["e"] = np.zeros_like(w)

    def _electrical_fields(self, x: np.ndarray, V: np.ndarray, F: dict) -> np.ndarray:
        """Node voltages (eqs. 2.1-2.2 eliminated by the MNA) and resistor / capacitor / clamp currents."""
        T = V.size
        n = len(self.nodes)
        vs = F["w"] + F["e"]
        vext = np.empty((n + 2, T))
        vext[:self.ns] = vs
        if n > self.ns:
            vext[self.ns:n] = self._alg_from_states @ vs + self._alg_from_drive[:, None] * V[None, :]
        vext[-2] = V
        vext[-1] = 0.0
        F["v_node"] = vext[:n]
        F["i_R"] = iR = (vext[self._r1] - vext[self._r2]) / self.R_ohm[:, None]
        F["i_cap"] = self._kcl @ iR
        F["i_clamp"] = (self._clamp @ iR)[None, :]
        return vext

    def _rates(self, x: np.ndarray, F: dict) -> None:
        """Time derivatives from the state equations (never from differencing), and ``xdot``."""
        F["wdot"] = wdot = F["i_cap"] / self.C_s[:, None]
        qdot = self.S @ wdot
        if self.nl:
            ka_dot = (self.c * F["q"] - F["kappa_a"]) / self.lag_s
        else:
            ka_dot = self.c * qdot
        F["kappa_a_dot"] = ka_dot
        F["kappa_a_node_dot"] = ka_node_dot = self.cell_to_node @ ka_dot
        F["kappa_e_dot"] = F["kappa_dot"] - ka_node_dot
        vd = F["vdot"]
        F["vddot"] = vdd = (self.Fa @ F["kappa_a"] - self.K @ F["v"]) / self.mass[:, None] - 2.0 * self.gamma * vd
        xdot = np.empty_like(x)
        xdot[self.voltages] = wdot
        if self.nl:
            xdot[self.lag] = ka_dot
        xdot[self.displacements] = vd
        xdot[self.velocities] = vdd
        F["xdot"] = xdot

    def _line_power_fields(self, V: np.ndarray, vext: np.ndarray, F: dict) -> None:
        """Pieces of the line power: u at each crossing point and the current to the right."""
        T = V.size
        iR = F["i_R"]
        if self.crossings:
            F["flux_i"] = self._cross_sign[:, None] * iR[self._cross_resistor]
            F["flux_u"] = self._cross_u @ vext
        else:
            F["flux_i"] = F["flux_u"] = np.zeros((0, T))
        if self.merged_terms:
            mi = np.empty((len(self.merged_terms), T))
            mu = np.empty((len(self.merged_terms), T))
            for p, (_, node, sel) in enumerate(self.merged_terms):
                mi[p] = sel @ iR
                idx = self._rail_index[node]
                mu[p] = V if idx is None else vext[idx]
            F["merged_i"], F["merged_u"] = mi, mu
        else:
            F["merged_i"] = F["merged_u"] = np.zeros((0, T))

    def line_power(self, F: dict, V: np.ndarray) -> np.ndarray:
        """Line power ``P_i = u i`` [W] at the cell boundaries x = k dx (fig. 13a), (N, T)."""
        T = V.size
        line = self.crossing_to_cell @ (F["flux_i"] * F["flux_u"]) if self.crossings else np.zeros((self.N, T))
        for p, (k, _, _) in enumerate(self.merged_terms):
            line[k] += F["merged_i"][p] * F["merged_u"][p]
        if not self.clamp_crossed:   # no series element at the clamp
            line[0] = V * F["i_clamp"][0]
        return line

    # ------------------------------------------------------------------ products
    @property
    def products(self) -> dict[str, tuple[str, str, np.ndarray]]:
        """Power [W] (and energy [J]) densities as (field a, field b, weights): value = w * a * b per row."""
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
        """Per-row values w * a * b [W or J] of product ``name`` for fields ``F``."""
        a, b, wt = self.products[name]
        return wt[:, None] * F[a] * F[b]

    def derivative(self, F: dict, Fd: dict, name: str) -> np.ndarray:
        """Per-row time derivative [W/s] of product ``name`` given fields F and their derivative fields Fd."""
        a, b, wt = self.products[name]
        return wt[:, None] * (Fd[a] * F[b] + F[a] * Fd[b])

    def quadratic_form(self, name: str, L: dict | None = None) -> np.ndarray:
        """Symmetric Q ((n_states + 1)^2) with sum over rows of product ``name`` = y^T Q y, y = [x; V]."""
        if L is None:
            L = self.fields(np.eye(self.nx + 1))
        a, b, wt = self.products[name]
        Q = L[a].T @ (wt[:, None] * L[b])
        return 0.5 * (Q + Q.T)
