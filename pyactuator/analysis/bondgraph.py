"""Bond graph of the actuator: word bond graph (fig. 2), elementary cells (figs. 4-6), N cells.

A :class:`BondGraph` is a set of :class:`Element` (Se, Sf, MSe, C, I, R, TF, GY, 0- and
1-junctions, and "word" subsystems) joined by :class:`Bond` (half-arrow from ``tail`` to
``head``: power is positive in that direction; ``causality`` says which end receives the
effort, i.e. where the causal stroke is drawn).  :func:`build_bond_graph` assembles the graph
of a :class:`pyactuator.model.actuator.Discretisation`; it is the description of what is simulated,
not a picture: :meth:`BondGraph.equations` derives the state equations from the junction
structure and the constitutive laws alone, and the tests check them against
:meth:`Discretisation.state_space` for several N.

Assembly (systematic, one rule per circuit element and beam node):

Electrochemical (the ladder of :mod:`pyactuator.model.circuit`, fig. 4)
    ``Se:V`` (the drive) on the 0-junction of the clamp; one 0-junction per circuit node
    (common effort: the node voltage); a resistor between two nodes is a 1-junction (common
    flow: its current) carrying ``R:<name>`` between the two node junctions; a resistor to
    ground is ``R`` on its node's 0-junction; the capacitors of a node are one ``C:<node>``
    (energy variable: the charge q, effort q / C).
Mechanical (the finite-difference beam of :mod:`pyactuator.model.beam`, fig. 5)
    on the beam's own M segments (M = N up to 208 cells; above, each beam element's ``cell``
    is the cell that holds its node, and the coupling reads the cells through
    ``disc.node_curvature_map``).  Per beam node i: a 1-junction (common flow: the velocity
    vdot_i) with ``I:m<i>`` (lumped mass rho A dx, half at the tip; energy variable the
    momentum p = m vdot) and ``R:d<i>`` (viscous damping xi dx = 2 gamma m); the clamp is
    ``Sf:clamp`` (v_0 = 0) on node 0's 1-junction.  Per curvature node j (j = 0 .. M-1, the tip carries no moment): a
    0-junction (common effort: the bending moment M_j) driven through ``TF:j<j>v<i>`` from the
    velocities, modulus ``dx w_j D_ji`` (the curvature stencil with the clamp's ghost node,
    trapezoid weight w_0 = 1/2), so that its flow is the relative rotation rate
    dpsi_j/dt = dx w_j dkappa_j/dt; a spring ``C:k<j>`` of compliance dx w_j / (E I)
    (energy variable: the relative rotation psi_j).
Coupling (fig. 6)
    ``port="mse"`` (the paper's reading): the moment junction feeds a 1-junction whose other
    bonds are the spring and ``MSe:a<j>``, a modulated effort source of effort
    M_a,j = E I kappa_a,j, kappa_a = c q of the adjacent cells (mean of the two, as the
    beam does); modulated by the cell charges (signal bonds from the C elements, through a
    ``lag`` block when the strain_lag effect is active).  No power flows back to the
    electrical side.
    ``port="tf"`` (energy consistent, :mod:`pyactuator.solvers.transformer`): each strain capacitor
    sits on a 1-junction ``1:q<node>`` whose third bond goes through ``TF:c<node>j<j>``,
    modulus ``-c dx w_j P'_jk`` [rad/C] (negative: a charge flow lengthens the free
    curvature, which shortens the elastic one), into the moment 0-junction; the spring then
    stores the elastic rotation.

State coordinates of the bond graph are energy variables; :func:`energy_coordinates` gives
the matrix T with ``z = T x`` from the physical states x of :meth:`Discretisation.state_space`
(or :func:`pyactuator.solvers.transformer.tf_state_space`):
``q = C w`` (charge from capacitor voltage), [lag curvature unchanged],
``psi_j = dx w_j (D v)_j`` (MSe) or ``dx w_j (D v - P' c S w)_j`` (TF), ``p = m vdot``.
So ``A_bg = T A T^-1`` and ``B_bg = T B``.

The graph's building blocks (elements, bonds, state equations, causality, DOT export) are in
:mod:`pyactuator.analysis.bonds` (re-exported here).  Export: :meth:`BondGraph.to_dot` (Graphviz
DOT text, with positions for ``neato -n``; no Graphviz program needed here); drawings with
matplotlib: :func:`pyactuator.plotting.bondgraph.bond_graph_plot`.
"""

from __future__ import annotations

import numpy as np

from pyactuator.analysis.bonds import (
    KINDS,
    Bond,
    BondGraph,
    Element,
    Signal,
    StateEquations,
)
from pyactuator.errors import ParameterError

__all__ = ["Element", "Bond", "Signal", "BondGraph", "StateEquations", "build_bond_graph",
           "word_bond_graph", "cell_bond_graph", "energy_coordinates", "KINDS", "CELL_DOMAINS"]

CELL_DOMAINS = ("electrochemical", "mechanical", "coupled")

CELL_WIDTH = 4.5          # drawing units per cell
LABEL_OFFSET = 1.4        # element label offset from its junction


def _fmt_si(v: float, unit: str) -> str:
    for f, p in ((1e9, "G"), (1e6, "M"), (1e3, "k"), (1.0, ""), (1e-3, "m"), (1e-6, "\u00b5"), (1e-9, "n"),
                 (1e-12, "p")):
        if abs(v) >= f:
            return f"{v / f:.3g} {p}{unit}"
    return f"{v:.3g} {unit}"


def _check_supported(disc, port: str) -> None:
    """Refuse ports and models the bond graph does not describe."""

    if port not in ("mse", "tf"):
        raise ParameterError(f"port = {port!r}: unknown; allowed: mse, tf")
    if disc.beam_effect is not None:
        raise ParameterError(f"the bond graph describes the Euler-Bernoulli beam; effect {disc.beam_effect.name} "
                             "replaces it")
    if not disc.circuit.is_linear:
        raise ParameterError("the bond graph has linear elements; the circuit has non-linear capacitors")
    if port == "tf":
        from pyactuator.solvers.transformer import check_tf_supported

        check_tf_supported(disc)


def _curvature_stencil(nb: int, dx: float) -> np.ndarray:
    """(nb, nb+1): curvature at nodes 0 .. nb-1 from v_0 .. v_nb (ghost v_-1 = v_1 at the clamp)."""
    D = np.zeros((nb, nb + 1))
    h2 = dx * dx
    D[0, 0], D[0, 1] = -2.0 / h2, 2.0 / h2
    for j in range(1, nb):
        D[j, j - 1], D[j, j], D[j, j + 1] = 1.0 / h2, -2.0 / h2, 1.0 / h2
    return D


def _xcell(k: float) -> float:
    """Drawing x of cell k."""
    return 2.0 + CELL_WIDTH * k


class _Assembly:
    """The steps of :func:`build_bond_graph`, sharing the graph, the layout and the coupling data."""

    def __init__(self, disc, port: str):
        self.disc, self.port = disc, port
        self.ckt, self.mna = disc.circuit, disc.mna
        self.N = N = disc.cells
        params = disc.params
        g, self.mech = params.geometry, params.mechanical
        self.geometry = g
        self.nb = disc.beam_segments                 # M beam segments (M = N up to 208 cells)
        self.dx = disc.beam.dx_m
        self.EI = self.mech.young_modulus_Pa * g.second_moment_m4
        self.c = disc.curvature_per_charge
        self.bg = BondGraph(f"{params.name}: {N} cell{'s' if N > 1 else ''}, coupling {disc.model.coupling}, "
                            f"port {port.upper()}")
        self.node_cell: dict[str, int] = {}
        self.npos: dict[str, tuple[float, float]] = {}
        self.strain_of_node: dict[str, dict[int, float]] = {}   # capacitor node -> {cell: share of C}
        self.weights = np.ones(self.nb)
        self.weights[0] = 0.5
        self.cell_to_node = disc.node_curvature_map     # P' (nb x N)

    def cell_of(self, position: int) -> int:
        """The cell that holds beam position ``position`` (node index from the clamp, 0 .. nb-1)."""
        return min(position * self.N // self.nb, self.N - 1)

    def xnode(self, j: int) -> float:
        """Drawing x of beam node j."""
        return _xcell(j * self.N / self.nb) - 0.5 * CELL_WIDTH * self.N / self.nb

    # ------------------------------------------------------------------ layout
    def _node_depths(self) -> dict[str, int]:
        """Distance of every circuit node from the rail (in resistors), the rail and clamp at 0."""
        from pyactuator.model.circuit import CLAMP, GROUND

        depth = {n: 0 for n in set(self.ckt.rail)}
        depth[CLAMP] = 0
        frontier = list(depth)
        while frontier:
            nxt = []
            for n in frontier:
                for r in self.ckt.resistors:
                    for a, o in ((r.n1, r.n2), (r.n2, r.n1)):
                        if a == n and o not in depth and o != GROUND:
                            depth[o] = depth[n] + 1
                            nxt.append(o)
            frontier = nxt
        return depth

    def place_nodes(self) -> None:
        """Cell of every circuit node and its drawing position: rail at y = 0, shunt nodes below."""
        from pyactuator.model.circuit import CLAMP

        ckt = self.ckt
        for el in list(ckt.resistors) + list(ckt.capacitors):
            if el.cell is not None:
                for n in ((el.n1, el.n2) if hasattr(el, "n1") else (el.node,)):
                    self.node_cell.setdefault(n, el.cell)
        for k, n in enumerate(ckt.rail):
            self.node_cell.setdefault(n, k)
        rail_set = set(ckt.rail)
        depth = self._node_depths()
        shared_rail = len(rail_set) < len(ckt.rail)
        self.npos = {CLAMP: (0.0, 0.0)}
        for n in self.mna.nodes:
            if n in rail_set and shared_rail:
                self.npos[n] = (1.0, 0.0)
            else:
                self.npos[n] = (_xcell(self.node_cell.get(n, 0)), -2.0 * depth.get(n, 1))

    # ------------------------------------------------------------------ electrochemical part (fig. 4)
    def add_circuit(self) -> None:
        """The drive, one 0-junction per node, and the resistors (1-junctions between nodes)."""
        from pyactuator.model.circuit import CLAMP

        bg = self.bg
        bg.add("Se:V", "Se", label="Se: V(t)", domain="electrical", cell=0, pos=(-1.5, 0.0))
        bg.add(f"0:{CLAMP}", "0", domain="electrical", cell=0, pos=self.npos[CLAMP])
        bg.bond("Se:V", f"0:{CLAMP}", "V", "i_clamp")
        for n in self.mna.nodes:
            bg.add(f"0:{n}", "0", domain="electrical", cell=self.node_cell.get(n), pos=self.npos[n])
        for r in self.ckt.resistors:
            self._add_resistor(r)

    def _add_resistor(self, r) -> None:
        from pyactuator.model.circuit import GROUND

        bg, npos = self.bg, self.npos
        cell = r.cell if r.cell is not None else self.node_cell.get(r.n2 if r.n2 != GROUND else r.n1, 0)
        ends = [n for n in (r.n1, r.n2) if n != GROUND]
        label = f"R: {_fmt_si(r.R_ohm, 'ohm')}"
        if len(ends) == 1:
            base = npos[ends[0]]
            bg.add(f"R:{r.name}", "R", value=r.R_ohm, unit="ohm", label=label, domain="electrical", cell=cell,
                   members=(r.name,), pos=(base[0] - LABEL_OFFSET, base[1] - 0.8))
            if r.n1 == GROUND:
                raise ParameterError(f"resistor {r.name}: ground as n1 is not supported; write it n -> 0")
            bg.bond(f"0:{r.n1}", f"R:{r.name}", f"u({r.n1})", f"i({r.name})")
            return
        p = np.mean([npos[n] for n in ends], axis=0)
        horizontal = abs(npos[r.n1][1] - npos[r.n2][1]) < 1e-9
        jp = (float(p[0]), float(p[1])) if not horizontal or npos[r.n1][0] != npos[r.n2][0] else (p[0], p[1] - 1)
        # a resistor from a node shared by many cells (the clamp without sheet resistance): its junction
        # sits above its cell, not half-way along the fan, and its label below-right, clear of the fan
        fan = not horizontal and abs(npos[r.n1][0] - npos[r.n2][0]) > 0.3
        if fan:
            jp = (float(npos[r.n2][0]), float(p[1]))
        bg.add(f"1:{r.name}", "1", domain="electrical", cell=cell, pos=jp)
        rp = ((jp[0], jp[1] + 0.9) if horizontal else
              (jp[0] + 0.75 * LABEL_OFFSET, jp[1] - 0.55) if fan else (jp[0] + LABEL_OFFSET, jp[1]))
        bg.add(f"R:{r.name}", "R", value=r.R_ohm, unit="ohm", label=label, domain="electrical", cell=cell,
               members=(r.name,), pos=rp)
        bg.bond(f"0:{r.n1}", f"1:{r.name}", f"u({r.n1})", f"i({r.name})")
        bg.bond(f"1:{r.name}", f"R:{r.name}", f"u_R({r.name})", f"i({r.name})")
        bg.bond(f"1:{r.name}", f"0:{r.n2}", f"u({r.n2})", f"i({r.name})")

    def add_capacitors(self) -> None:
        """One C per capacitor node (on a 1-junction with the TF bond for the TF port)."""
        bg = self.bg
        caps: dict[str, list] = {}
        for cp in self.ckt.capacitors:
            caps.setdefault(cp.node, []).append(cp)
        for node in self.mna.state_nodes:
            members = caps[node]
            C_tot = sum(cp.C_F for cp in members)
            share: dict[int, float] = {}
            for cp in members:
                if cp.strain and cp.cell is not None:
                    share[cp.cell] = share.get(cp.cell, 0.0) + cp.C_F / C_tot
            self.strain_of_node[node] = share
            x0, y0 = self.npos[node]
            cell = self.node_cell.get(node)
            kw = dict(value=C_tot, unit="F", label=f"C: {_fmt_si(C_tot, 'F')}", domain="electrical", cell=cell,
                      members=tuple(cp.name for cp in members))
            if self.port == "tf" and share:
                bg.add(f"1:q{node}", "1", domain="electrical", cell=cell, pos=(x0, y0 - 1.2))
                bg.add(f"C:{node}", "C", pos=(x0 + LABEL_OFFSET, y0 - 1.2), **kw)
                bg.bond(f"0:{node}", f"1:q{node}", f"u({node})", f"dq({node})/dt")
                bg.bond(f"1:q{node}", f"C:{node}", f"q/C({node})", f"dq({node})/dt")
            else:
                bg.add(f"C:{node}", "C", pos=(x0 + LABEL_OFFSET, y0 - 0.8), **kw)
                bg.bond(f"0:{node}", f"C:{node}", f"u({node})", f"dq({node})/dt")

    # ------------------------------------------------------------------ mechanical part (fig. 5)
    def add_masses(self, ym: float) -> None:
        """The clamp's flow source and, per beam node, a 1-junction with its mass and damper."""
        bg, nb, dx = self.bg, self.nb, self.dx
        rhoA = self.mech.density_kg_m3 * self.geometry.cross_section_m2
        xi = self.mech.damping_N_s_m2
        bg.add("Sf:clamp", "Sf", label="Sf: v0 = 0", domain="mechanical", cell=0, pos=(self.xnode(0) - 1.5, ym - 4))
        bg.add("1:v0", "1", domain="mechanical", cell=0, pos=(self.xnode(0), ym - 4))
        bg.bond("Sf:clamp", "1:v0", "F_clamp", "v0dot")
        for i in range(1, nb + 1):
            m_i = rhoA * dx * (0.5 if i == nb else 1.0)
            r_i = xi * dx * (0.5 if i == nb else 1.0)
            cell = self.cell_of(i - 1)
            x_i = self.xnode(i)
            bg.add(f"1:v{i}", "1", domain="mechanical", cell=cell, pos=(x_i, ym - 4))
            bg.add(f"I:m{i}", "I", value=m_i, unit="kg", label=f"I: {_fmt_si(m_i * 1e3, 'g')}", domain="mechanical",
                   cell=cell, pos=(x_i - 0.9, ym - 5.4))
            bg.add(f"R:d{i}", "R", value=r_i, unit="N s/m", label=f"R: {_fmt_si(r_i, 'N s/m')}", domain="mechanical",
                   cell=cell, pos=(x_i + 0.9, ym - 5.4))
            bg.bond(f"1:v{i}", f"I:m{i}", f"F_I{i}", f"v{i}dot")
            bg.bond(f"1:v{i}", f"R:d{i}", f"F_d{i}", f"v{i}dot")

    def add_curvature_nodes(self, ym: float) -> None:
        """Per curvature node: the moment 0-junction, its spring, the coupling (MSe) and the TFs from the velocities."""
        bg, nb, dx = self.bg, self.nb, self.dx
        rotation_rate = dx * self.weights[:, None] * _curvature_stencil(nb, dx)   # (nb, nb+1) from velocities
        lag_of_cell: dict[int, str] = {}
        for j in range(nb):
            cell = self.cell_of(j)
            xj = self.xnode(j)
            comp = dx * self.weights[j] / self.EI
            bg.add(f"0:M{j}", "0", domain="mechanical", cell=cell, pos=(xj, ym - 2))
            bg.add(f"C:k{j}", "C", value=comp, unit="rad/(N m)", label=f"C: {comp:.3g} rad/(N m)", domain="mechanical",
                   cell=cell, pos=(xj + LABEL_OFFSET, ym - (1 if self.port == "mse" else 2)))
            if self.port == "mse":
                self._add_effort_source(j, cell, xj, ym, lag_of_cell)
            else:
                bg.bond(f"0:M{j}", f"C:k{j}", f"M{j}", f"dpsi_e{j}/dt")
            for i in np.flatnonzero(rotation_rate[j]):
                i = int(i)
                name = f"TF:j{j}v{i}"
                n = float(rotation_rate[j, i])
                bg.add(name, "TF", value=n, unit="rad/m", label=f"TF: {rotation_rate[j, i]:.3g} rad/m",
                       domain="mechanical", cell=cell, pos=(0.5 * (xj + self.xnode(i)), ym - 3 - 0.45 * (i - j)))
                bg.bond(f"1:v{i}", name, f"F{i}<-M{j}", f"v{i}dot")
                bg.bond(name, f"0:M{j}", f"M{j}", f"dpsi{j}/dt part")

    def _add_effort_source(self, j: int, cell: int, xj: float, ym: float, lag_of_cell: dict[int, str]) -> None:
        """MSe port (fig. 6): spring and ``MSe: E I kappa_a,j`` on a 1-junction, modulated by the cell charges."""
        bg, EI, c = self.bg, self.EI, self.c
        bg.add(f"1:k{j}", "1", domain="mechanical", cell=cell, pos=(xj, ym - 1))
        bg.bond(f"0:M{j}", f"1:k{j}", f"M{j}", f"dpsi{j}/dt")
        bg.bond(f"1:k{j}", f"C:k{j}", f"E I kappa{j}", f"dpsi{j}/dt")
        lag = self.disc.strain_lag_s
        modulation: dict[str, float] = {}
        for k in np.flatnonzero(self.cell_to_node[j]):
            k = int(k)
            if lag is not None:
                if k not in lag_of_cell:
                    inputs = {f"C:{node}": c * share[k] for node, share in self.strain_of_node.items() if k in share}
                    lag_of_cell[k] = f"lag:{k}"
                    bg.add_signal(lag_of_cell[k], lag, inputs, pos=(_xcell(k), ym + 1.2), cell=k)
                modulation[lag_of_cell[k]] = modulation.get(lag_of_cell[k], 0.0) + EI * self.cell_to_node[j, k]
            else:
                for node, share in self.strain_of_node.items():
                    if k in share:
                        modulation[f"C:{node}"] = (modulation.get(f"C:{node}", 0.0)
                                                   + EI * c * self.cell_to_node[j, k] * share[k])
        bg.add(f"MSe:a{j}", "MSe", label="MSe", domain="coupling", cell=cell, modulation=modulation,
               pos=(xj, ym + 0.4))
        bg.bond(f"MSe:a{j}", f"1:k{j}", f"E I kappa_a{j}", f"dpsi{j}/dt")

    def add_transformer_coupling(self, ym: float) -> None:
        """TF port: a TF from each strain capacitor's 1-junction into the moment junctions it loads."""
        bg, c, dx = self.bg, self.c, self.dx
        for node, share in self.strain_of_node.items():
            for k in share:
                for j in np.flatnonzero(self.cell_to_node[:, k]):
                    j = int(j)
                    modulus = -c * dx * self.weights[j] * self.cell_to_node[j, k]
                    name = f"TF:c{node}j{j}"
                    xq = self.npos[node][0]
                    bg.add(name, "TF", value=modulus, unit="rad/C", label=f"TF: {modulus:.3g} rad/C", domain="coupling",
                           cell=k, pos=(0.5 * (xq + self.xnode(j)), ym + 0.6 - 0.5 * (j - k)))
                    bg.bond(f"1:q{node}", name, f"-n M{j}", f"dq({node})/dt")
                    bg.bond(name, f"0:M{j}", f"M{j}", f"-dpsi_a{j}/dt")


def build_bond_graph(disc, port: str = "mse") -> BondGraph:
    """The bond graph of an N-cell discretisation (module docstring; paper figs. 4-6), port "mse" or "tf"."""
    _check_supported(disc, port)
    asm = _Assembly(disc, port)
    asm.place_nodes()
    asm.add_circuit()
    asm.add_capacitors()
    ym = min(e.pos[1] for e in asm.bg.elements.values()) - 3.0      # the beam's row, below the circuit
    asm.add_masses(ym)
    asm.add_curvature_nodes(ym)
    if port == "tf":
        asm.add_transformer_coupling(ym)
    asm.bg.check()
    return asm.bg


def energy_coordinates(disc, port: str = "mse") -> np.ndarray:
    """T with z = T x: bond-graph energy variables from the physical states (module doc).

    Rows in :attr:`BondGraph.state_elements` order: capacitor node charges q = C w, [lag
    curvatures], relative rotations psi_j, momenta p_i.
    """
    mna, beam = disc.mna, disc.beam
    ns, nb, N = len(mna.state_nodes), beam.cells, disc.cells
    nl = N if disc.strain_lag_s is not None else 0
    nx = ns + nl + 2 * nb
    T = np.zeros((nx, nx))
    T[:ns, :ns] = np.diag(mna.C_s)
    if nl:
        T[ns:ns + nl, ns:ns + nl] = np.eye(nl)
    dxw = beam.dx_m * beam.weights
    iv = ns + nl
    T[iv:iv + nb, iv:iv + nb] = dxw[:, None] * beam.curvature_operator
    if port == "tf":
        node_from_cell = disc.node_curvature_map
        T[iv:iv + nb, :ns] = -dxw[:, None] * (node_from_cell @ (disc.curvature_per_charge * disc.charge_map))
    T[iv + nb:, iv + nb:] = np.diag(beam.mass_diagonal)
    return T


def word_bond_graph() -> BondGraph:
    """The word bond graph of fig. 2: source -> electrochemical -> coupling -> mechanical -> load."""
    bg = BondGraph("word bond graph (paper fig. 2)")
    bg.add("Se:E", "Se", label="Se: E", domain="electrical", pos=(0.0, 0.0))
    bg.add("Electrochemical", "word", label="Electrochemical\n(RC ladder)", domain="electrical", pos=(3.2, 0.0))
    bg.add("Coupling", "word", label="Coupling\n(eq. 2.13)", domain="coupling", pos=(6.6, 0.0))
    bg.add("Mechanical", "word", label="Mechanical\n(beam)", domain="mechanical", pos=(10.0, 0.0))
    bg.add("Load", "word", label="Environment\n(free tip)", domain="mechanical", pos=(13.4, 0.0))
    bg.bond("Se:E", "Electrochemical", "E", "I")
    bg.bond("Electrochemical", "Coupling", "u", "i")
    bg.bond("Coupling", "Mechanical", "sigma A", "eps_dot")
    bg.bond("Mechanical", "Load", "F", "v")
    return bg


def cell_bond_graph(disc, cell: int | None = None, domain: str = "coupled", port: str = "mse") -> BondGraph:
    """An elementary cell of the assembled graph (figs. 4-6): its elements and the bonds between them.

    ``domain``: "electrochemical" (fig. 4), "mechanical" (fig. 5) or "coupled" (fig. 6).
    ``cell`` defaults to an interior cell.
    """
    if domain not in CELL_DOMAINS:
        raise ParameterError(f"domain = {domain!r}: unknown; allowed: {', '.join(CELL_DOMAINS)}")
    N = disc.cells
    k = (N // 2 if N > 2 else 0) if cell is None else int(cell)
    if not 0 <= k < N:
        raise ParameterError(f"cell = {cell!r}: must be in 0 .. {N - 1}")
    full = build_bond_graph(disc, port)
    doms = {"electrochemical": ("electrical",), "mechanical": ("mechanical",),
            "coupled": ("electrical", "mechanical", "coupling")}[domain]
    g = full.subgraph(lambda e: e.cell == k and e.domain in doms)
    g.title = f"{domain} cell {k} of {N} (port {port.upper()})"
    return g
