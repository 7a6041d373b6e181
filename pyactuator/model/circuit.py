"""The N-section electrochemical ladder (paper fig. 3, eqs. 2.1-2.2; docs/model.md section 2).

One description of the circuit, :class:`Circuit`, feeds both backends: the netlist
writer (:mod:`pyactuator.spice.netlist`, for ngspice) and the native solver (through
:meth:`Circuit.mna`).  Effects that live in the circuit add elements to it.

Cell k (k = 0 .. N-1) of length dx = L / N has

* a series resistor along the electrodes, ``rs = 2 R_sq dx / w`` (both electrodes);
* a shunt branch ``2 R_e,t + (R_cc || (R_EHM + C_eq))`` to the other electrode (ground),
  whose resistances are the whole-sample values times N and whose capacitance is C / N.

Node names (probe any cell in ngspice with ``v(c3)`` etc.):

==========  ==============================================================================
``clamp``   the driven terminal at the gold clamp, x = 0 (``Vdrive clamp 0``)
``n{k}``    electrode rail at cell k, x = (k + 1/2) dx (cell-centred) or (k + 1) dx (forward)
``m{k}``    inside the shunt, after the electrode's through-thickness part 2 R_e,t
``c{k}``    top of the double-layer capacitor C{k}; its charge is the cell charge q_k
==========  ==============================================================================

Element names: ``Rs{k}`` series resistor feeding cell k, ``Ra{k}`` (2 R_e,t), ``Re{k}``
(R_EHM), ``Rcc{k}`` (leakage), ``C{k}``.  Zero resistances are not written: the nodes they
would join are the same node (``m{k}`` is ``n{k}`` when R_e,t = 0; every ``n{k}`` is ``n0``
when the sheet resistance is 0, and ``n0`` is ``clamp`` when the contact resistance is 0 too).

Layouts: ``"centred"`` (default) puts each node at its cell's centre, with half a series
resistor between the clamp and the first node (the free end's half resistor carries no
current and is omitted): the DC resistance error is R / (6 N^2), O(1/N^2).  ``"forward"``
is the paper's forward difference, a full resistor before every cell: error R / (2 N), O(1/N).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.parameters import ActuatorParameters

__all__ = ["Resistor", "Capacitor", "Circuit", "build_circuit", "LAYOUTS", "MNA"]

LAYOUTS = ("centred", "forward")
GROUND = "0"
CLAMP = "clamp"


@dataclass(frozen=True)
class Resistor:
    """A resistor ``R_ohm`` between nodes ``n1`` and ``n2``.

    ``cell`` tags the cell it belongs to (None for none); ``entry`` marks the resistors
    through which current leaves the rail into cell ``cell``'s shunt.
    """

    name: str
    n1: str
    n2: str
    R_ohm: float
    cell: int | None = None
    entry: bool = False


@dataclass(frozen=True)
class Capacitor:
    """A capacitor ``C_F`` from ``node`` to ground, initially uncharged.

    ``strain`` marks capacitors whose charge is ion transfer that strains the electrode
    (it is summed into the cell charge that drives the beam).

    ``voltage_coefficients`` ``(a_1, a_2, ...)`` [1/V, 1/V^2, ...] make it non-linear: the
    differential capacitance is C(v) = C_F (1 + a_1 v + a_2 v^2 + ...) and the charge
    Q(v) = C_F (v + a_1 v^2 / 2 + a_2 v^3 / 3 + ...) (the ``nonlinear_capacitance`` effect).
    Empty (the default) is the linear capacitor; the linearised circuit (``mna``) always
    uses C_F, the capacitance at 0 V.
    """

    name: str
    node: str
    C_F: float
    cell: int | None = None
    strain: bool = True
    voltage_coefficients: tuple[float, ...] = ()

    @property
    def is_linear(self) -> bool:
        """True when the capacitance does not depend on the voltage."""
        return not any(self.voltage_coefficients)

    def capacitance_F_at(self, v_V: np.ndarray | float) -> np.ndarray:
        """Differential capacitance dQ/dv [F] at the voltage ``v_V``."""
        v = np.asarray(v_V, dtype=float)
        poly = np.zeros_like(v)
        for a in reversed(self.voltage_coefficients):
            poly = (poly + a) * v
        return self.C_F * (1.0 + poly)

    def charge_C_at(self, v_V: np.ndarray | float) -> np.ndarray:
        """Charge Q(v) [C] at the voltage ``v_V`` (Q(0) = 0)."""
        v = np.asarray(v_V, dtype=float)
        poly = np.zeros_like(v)
        for k in range(len(self.voltage_coefficients), 0, -1):
            poly = (poly + self.voltage_coefficients[k - 1] / (k + 1)) * v
        return self.C_F * (1.0 + poly) * v

    def spice_line(self) -> str:
        """The SPICE element line (a behavioural ``C='expression'`` capacitor when non-linear)."""
        if self.is_linear:
            return f"{self.name} {self.node} {GROUND} {float(self.C_F)!r} ic=0"
        v = f"v({self.node})"
        poly = ""
        for a in reversed(self.voltage_coefficients):
            poly = f"({float(a)!r}{(' + ' + poly) if poly else ''})*{v}"
        return f"{self.name} {self.node} {GROUND} C='{float(self.C_F)!r}*(1 + {poly})'"


@dataclass
class Circuit:
    """A linear RC network driven by one voltage source at ``clamp``; see module doc."""

    title: str
    cells: int
    layout: str
    length_m: float
    resistors: list[Resistor] = field(default_factory=list)
    capacitors: list[Capacitor] = field(default_factory=list)
    rail: list[str] = field(default_factory=list)  # rail node of each cell

    @property
    def dx_m(self) -> float:
        """Cell length L / N [m]."""
        return self.length_m / self.cells

    @property
    def x_cells_m(self) -> np.ndarray:
        """Position of each cell's rail node [m] (centre, or end for the forward layout)."""
        k = np.arange(self.cells)
        return (k + (0.5 if self.layout == "centred" else 1.0)) * self.dx_m

    def add_resistor(self, name: str, n1: str, n2: str, R_ohm: float, cell: int | None = None,
                     entry: bool = False) -> None:
        """Add a resistor; infinite resistance adds nothing, zero is refused (merge nodes instead)."""
        if math.isinf(R_ohm):
            return
        if not R_ohm > 0:
            raise ParameterError(f"resistor {name}: R = {R_ohm!r} ohm must be > 0 (merge the nodes instead)")
        self.resistors.append(Resistor(name, n1, n2, float(R_ohm), cell, entry))

    def add_capacitor(self, name: str, node: str, C_F: float, cell: int | None = None,
                      strain: bool = True, voltage_coefficients: tuple[float, ...] = ()) -> None:
        """Add a capacitor from ``node`` to ground (see :class:`Capacitor` for the arguments)."""
        if not C_F > 0:
            raise ParameterError(f"capacitor {name}: C = {C_F!r} F must be > 0")
        coeffs = tuple(float(a) for a in voltage_coefficients)
        if not all(math.isfinite(a) for a in coeffs):
            raise ParameterError(f"capacitor {name}: voltage coefficients {coeffs!r} must be finite")
        self.capacitors.append(Capacitor(name, node, float(C_F), cell, strain, coeffs))

    def replace_capacitor(self, name: str, **changes) -> None:
        """Replace the fields of capacitor ``name`` (e.g. ``voltage_coefficients=(0, beta)``)."""
        for i, c in enumerate(self.capacitors):
            if c.name == name:
                self.capacitors[i] = dataclasses.replace(c, **changes)
                return
        raise ParameterError(f"capacitor {name!r}: not in the circuit; have "
                             + ", ".join(c.name for c in self.capacitors))

    def resistor(self, name: str) -> Resistor:
        """The resistor called ``name``."""
        for r in self.resistors:
            if r.name == name:
                return r
        raise ParameterError(f"resistor {name!r}: not in the circuit; have "
                             + ", ".join(r.name for r in self.resistors))

    def shunt_node(self, cell: int) -> str:
        """Node ``m{k}`` of cell ``cell``: where R_cc, R_EHM (and any parallel branch) start."""
        return self.resistor(f"Re{cell}").n1

    @property
    def is_linear(self) -> bool:
        """True when every element is linear (no voltage-dependent capacitor)."""
        return all(c.is_linear for c in self.capacitors)

    def nodes(self) -> list[str]:
        """All node names except ground and the clamp, in first-use order."""
        seen = dict.fromkeys(n for r in self.resistors for n in (r.n1, r.n2))
        seen.update(dict.fromkeys(c.node for c in self.capacitors))
        seen.pop(GROUND, None)
        seen.pop(CLAMP, None)
        return list(seen)

    def mna(self) -> "MNA":
        """Nodal matrices of the network for the native solver (see :class:`MNA`)."""
        return MNA.from_circuit(self)


def build_circuit(params: ActuatorParameters, cells: int, layout: str = "centred") -> Circuit:
    """Build the N-cell ladder of docs/model.md section 2 for ``params``.

    Raises ParameterError for a non-positive cell count or an unknown layout.
    """
    if isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or cells < 1:
        raise ParameterError(f"cells = {cells!r}: must be an integer >= 1")
    if layout not in LAYOUTS:
        raise ParameterError(f"layout = {layout!r}: unknown; allowed: {', '.join(LAYOUTS)}")
    cells = int(cells)
    g, e = params.geometry, params.electrochemical
    ckt = Circuit(title=f"{params.name}, {cells} cells, {layout}", cells=cells, layout=layout,
                  length_m=g.length_m)
    dx = g.length_m / cells
    rs = 2.0 * e.sheet_resistance_ohm_sq * dx / g.width_m
    first = rs * (0.5 if layout == "centred" else 1.0) + e.contact_resistance_ohm

    # rail nodes
    if rs > 0:
        ckt.rail = [f"n{k}" for k in range(cells)]
    else:
        ckt.rail = [("n0" if first > 0 else CLAMP)] * cells
    if first > 0:
        ckt.add_resistor("Rs0", CLAMP, ckt.rail[0], first)
    if rs > 0:
        for k in range(1, cells):
            ckt.add_resistor(f"Rs{k}", ckt.rail[k - 1], ckt.rail[k], rs)

    ra = e.electrode_through_resistance_ohm * cells
    rehm = e.ionic_resistance_ohm * cells
    rcc = e.leakage_resistance_ohm * cells
    for k in range(cells):
        n = ckt.rail[k]
        m = f"m{k}" if ra > 0 else n
        if ra > 0:
            ckt.add_resistor(f"Ra{k}", n, m, ra, cell=k, entry=True)
        ckt.add_resistor(f"Rcc{k}", m, GROUND, rcc, cell=k, entry=(ra == 0))
        ckt.add_resistor(f"Re{k}", m, f"c{k}", rehm, cell=k, entry=(ra == 0))
        ckt.add_capacitor(f"C{k}", f"c{k}", e.capacitance_F / cells, cell=k)
    return ckt


@dataclass
class MNA:
    """Nodal analysis of a :class:`Circuit` with the clamp voltage V as input.

    Unknowns are the node voltages, split into state nodes ``s`` (those with a capacitor)
    and algebraic nodes ``a``.  With G the nodal conductance matrix and b the
    conductances to the clamp,

        C_s dv_s/dt = -(G_ss v_s + G_sa v_a) + b_s V,   0 = -(G_as v_s + G_aa v_a) + b_a V.

    Eliminating v_a gives ``C_s dv_s/dt = -G_eff v_s + b_eff V`` (G_eff symmetric positive
    definite) and every node voltage as ``v = P_s v_s + p_V V``.
    """

    nodes: list[str]
    state_nodes: list[str]
    C_s: np.ndarray          # (ns,) capacitance of each state node [F]
    G_eff: np.ndarray        # (ns, ns) [S]
    b_eff: np.ndarray        # (ns,) [S]
    P_s: np.ndarray          # (n_nodes, ns) node voltages from state voltages
    p_V: np.ndarray          # (n_nodes,) node voltages from V
    index: dict[str, int]    # node name -> row of P_s

    @classmethod
    def from_circuit(cls, ckt: Circuit) -> "MNA":
        import scipy.sparse as sp
        import scipy.sparse.linalg as spla

        nodes = ckt.nodes()
        cap_nodes: dict[str, float] = {}
        for c in ckt.capacitors:
            if c.node in (GROUND, CLAMP):
                raise ParameterError(f"capacitor {c.name} must not sit on node {c.node}")
            cap_nodes[c.node] = cap_nodes.get(c.node, 0.0) + c.C_F
        state = [n for n in nodes if n in cap_nodes]
        alg = [n for n in nodes if n not in cap_nodes]
        order = state + alg
        idx = {n: i for i, n in enumerate(order)}
        n_all = len(order)
        rows, cols, vals = [], [], []
        b = np.zeros(n_all)
        for r in ckt.resistors:
            g = 1.0 / r.R_ohm
            ends = [(r.n1, r.n2), (r.n2, r.n1)]
            for a, other in ends:
                if a in idx:
                    ia = idx[a]
                    rows.append(ia); cols.append(ia); vals.append(g)
                    if other in idx:
                        rows.append(ia); cols.append(idx[other]); vals.append(-g)
                    elif other == CLAMP:
                        b[ia] += g
        G = sp.csc_matrix((vals, (rows, cols)), shape=(n_all, n_all))
        ns = len(state)
        G_ss = G[:ns, :ns].toarray()
        P_s = np.zeros((n_all, ns))
        p_V = np.zeros(n_all)
        P_s[:ns, :ns] = np.eye(ns)
        if alg:
            G_aa = G[ns:, ns:].tocsc()
            G_as = G[ns:, :ns].toarray()
            lu = spla.splu(G_aa)
            X = lu.solve(-G_as)                     # v_a = X v_s + x_V V
            x_V = lu.solve(b[ns:])
            G_sa = G[:ns, ns:]
            G_eff = G_ss + G_sa @ X
            b_eff = b[:ns] - G_sa @ x_V
            P_s[ns:, :] = X
            p_V[ns:] = x_V
        else:
            G_eff, b_eff = G_ss, b[:ns].copy()
        G_eff = 0.5 * (G_eff + G_eff.T)
        C_s = np.array([cap_nodes[n] for n in state])
        return cls(order, state, C_s, np.asarray(G_eff), np.asarray(b_eff), P_s, p_V, idx)

    def node_voltage_map(self, node: str) -> tuple[np.ndarray, float]:
        """(row over state voltages, coefficient of V) giving the voltage of ``node``."""
        if node == CLAMP:
            return np.zeros(len(self.state_nodes)), 1.0
        if node == GROUND:
            return np.zeros(len(self.state_nodes)), 0.0
        i = self.index[node]
        return self.P_s[i], float(self.p_V[i])

    def resistor_current_map(self, r: Resistor) -> tuple[np.ndarray, float]:
        """Current from n1 to n2 through ``r`` as (row over state voltages, coefficient of V)."""
        a, av = self.node_voltage_map(r.n1)
        c, cv = self.node_voltage_map(r.n2)
        return (a - c) / r.R_ohm, (av - cv) / r.R_ohm
