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
    per beam node i: a 1-junction (common flow: the velocity vdot_i) with ``I:m<i>`` (lumped
    mass rho A dx, half at the tip; energy variable the momentum p = m vdot) and ``R:d<i>``
    (viscous damping xi dx = 2 gamma m); the clamp is ``Sf:clamp`` (v_0 = 0) on node 0's
    1-junction.  Per curvature node j (j = 0 .. N-1, the tip carries no moment): a
    0-junction (common effort: the bending moment M_j) fed through ``TF:j<j>v<i>`` from the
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

Export: :meth:`BondGraph.to_dot` (Graphviz DOT text, with positions for ``neato -n``; no
Graphviz program needed here) and :meth:`BondGraph.draw` (matplotlib).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyactuator.errors import ParameterError, SimulationError

__all__ = ["Element", "Bond", "Signal", "BondGraph", "StateEquations", "build_bond_graph",
           "word_bond_graph", "cell_bond_graph", "energy_coordinates", "KINDS", "CELL_DOMAINS"]

#: Element kinds and their number of bonds (None: any number >= 1).
KINDS = {"Se": 1, "Sf": 1, "MSe": 1, "C": 1, "I": 1, "R": 1, "TF": 2, "GY": 2, "0": None, "1": None,
         "word": None}
CELL_DOMAINS = ("electrochemical", "mechanical", "coupled")


@dataclass
class Element:
    """One bond-graph element.

    ``value``: R [ohm or N s/m], C compliance [F or rad/(N m)], I inertance [kg], TF / GY
    modulus; ``modulation`` (MSe): ``{source: gain}`` with the effort = sum gain * (energy
    variable of the C source, or state of the lag signal); ``members``: the circuit elements
    it stands for; ``pos``: layout position (drawing units).
    """

    name: str
    kind: str
    value: float | None = None
    unit: str = ""
    domain: str = ""
    cell: int | None = None
    label: str = ""
    modulation: dict = field(default_factory=dict)
    members: tuple = ()
    pos: tuple | None = None

    def display(self) -> str:
        """Short label for drawings."""
        if self.label:
            return self.label
        if self.kind in ("0", "1"):
            return self.kind
        if self.value is None:
            return self.kind
        return f"{self.kind}: {self.value:.3g}{(' ' + self.unit) if self.unit else ''}"


@dataclass
class Bond:
    """A power bond ``tail -> head`` (half arrow at the head: positive power flows that way).

    ``causality``: ``"head"`` when the head element receives the effort (causal stroke at the
    head), ``"tail"`` when the tail does, None before :meth:`BondGraph.assign_causality`.
    """

    index: int
    tail: str
    head: str
    effort: str = ""
    flow: str = ""
    causality: str | None = None


@dataclass
class Signal:
    """A first-order lag block (signal, no power): ``tau ds/dt = sum gain * q_source - s``."""

    name: str
    tau_s: float
    inputs: dict
    pos: tuple | None = None
    cell: int | None = None


@dataclass
class StateEquations:
    """``dz/dt = A z + B u`` derived from a bond graph; z energy variables, u source values.

    ``effort_map`` / ``flow_map`` (bonds x (states + inputs)) give every bond's effort and
    flow from ``[z; u]``.
    """

    A: np.ndarray
    B: np.ndarray
    states: list[str]
    inputs: list[str]
    effort_map: np.ndarray
    flow_map: np.ndarray


class BondGraph:
    """Elements, bonds and signals; see the module docstring."""

    def __init__(self, title: str = "bond graph"):
        self.title = title
        self.elements: dict[str, Element] = {}
        self.bonds: list[Bond] = []
        self.signals: dict[str, Signal] = {}

    # ------------------------------------------------------------------ building
    def add(self, name: str, kind: str, **kw) -> Element:
        """Add an element (names are unique)."""
        if kind not in KINDS:
            raise ParameterError(f"element {name!r}: kind {kind!r} unknown; allowed: {', '.join(KINDS)}")
        if name in self.elements or name in self.signals:
            raise ParameterError(f"element {name!r} exists already")
        el = Element(name, kind, **kw)
        self.elements[name] = el
        return el

    def bond(self, tail: str, head: str, effort: str = "", flow: str = "") -> Bond:
        """Add a bond from ``tail`` to ``head``."""
        for n in (tail, head):
            if n not in self.elements:
                raise ParameterError(f"bond {tail} -> {head}: no element {n!r}")
        b = Bond(len(self.bonds), tail, head, effort, flow)
        self.bonds.append(b)
        return b

    def add_signal(self, name: str, tau_s: float, inputs: dict, pos=None, cell=None) -> Signal:
        """Add a lag signal block."""
        if name in self.elements or name in self.signals:
            raise ParameterError(f"signal {name!r} exists already")
        s = Signal(name, float(tau_s), dict(inputs), pos, cell)
        self.signals[name] = s
        return s

    # ------------------------------------------------------------------ queries
    def bonds_at(self, name: str) -> list[tuple[Bond, int]]:
        """Bonds of element ``name`` with sign +1 (power into it) or -1 (out of it)."""
        if not hasattr(self, "_adj") or self._adj_n != len(self.bonds):
            adj: dict[str, list] = {n: [] for n in self.elements}
            for b in self.bonds:
                adj[b.tail].append((b, -1))
                adj[b.head].append((b, +1))
            self._adj, self._adj_n = adj, len(self.bonds)
        return self._adj[name]

    def of_kind(self, *kinds: str) -> list[Element]:
        """Elements of the given kinds, in insertion order."""
        return [e for e in self.elements.values() if e.kind in kinds]

    def check(self) -> None:
        """Raise ParameterError when an element has the wrong number or direction of bonds."""
        for el in self.elements.values():
            bs = self.bonds_at(el.name)
            want = KINDS[el.kind]
            if want is not None and len(bs) != want:
                raise ParameterError(f"{el.name}: a {el.kind} element needs {want} bond(s), has {len(bs)}")
            if want is None and not bs and el.kind != "word":
                raise ParameterError(f"{el.name}: junction without bonds")
            if el.kind in ("TF", "GY") and sorted(s for _, s in bs) != [-1, 1]:
                raise ParameterError(f"{el.name}: a {el.kind} needs one bond in and one out")
            for src in el.modulation:
                if src not in self.elements and src not in self.signals:
                    raise ParameterError(f"{el.name}: modulated by unknown {src!r}")

    @property
    def state_elements(self) -> list[str]:
        """Storage elements and lag signals in state order: electrical C, lags, mechanical C, I."""
        ce = [e.name for e in self.elements.values() if e.kind == "C" and e.domain != "mechanical"]
        cm = [e.name for e in self.elements.values() if e.kind == "C" and e.domain == "mechanical"]
        ii = [e.name for e in self.elements.values() if e.kind == "I"]
        return ce + list(self.signals) + cm + ii

    @property
    def input_elements(self) -> list[str]:
        """Se and Sf elements (inputs), in insertion order."""
        return [e.name for e in self.elements.values() if e.kind in ("Se", "Sf")]

    # ------------------------------------------------------------------ state equations
    def equations(self) -> StateEquations:
        """State equations from the junction structure and the constitutive laws.

        Unknowns: effort and flow of every bond (2 per bond).  Equations: one per element
        port -- 0-junction (efforts equal, signed flows sum to 0), 1-junction (flows equal,
        signed efforts sum to 0), TF (f_out = n f_in, e_in = n e_out), GY (e_in = r f_out,
        e_out = r f_in), R (e = R f along the bond into R), C (e = q / C), I (f = p / I),
        Se / Sf (source value), MSe (sum of gains x modulating variables).  Solved as one
        sparse linear system for given states and inputs; then dq/dt = flow into each C,
        dp/dt = effort into each I, and each lag s obeys its signal equation.  A structurally
        singular system (derivative causality) raises SimulationError.
        """
        from scipy.sparse import csc_matrix
        from scipy.sparse.linalg import splu

        self.check()
        nbnd = len(self.bonds)
        states = self.state_elements
        inputs = self.input_elements
        sidx = {n: i for i, n in enumerate(states)}
        uidx = {n: len(states) + i for i, n in enumerate(inputs)}
        ncol = len(states) + len(inputs)
        rows, cols, vals = [], [], []
        rhs = np.zeros((2 * nbnd, ncol))
        r = 0

        def E(b):
            return b.index

        def Fl(b):
            return nbnd + b.index

        def put(row, col, val):
            rows.append(row); cols.append(col); vals.append(val)

        for el in self.elements.values():
            bs = self.bonds_at(el.name)
            k = el.kind
            if k in ("0", "1"):
                first = bs[0][0]
                same = E if k == "0" else Fl
                summed = Fl if k == "0" else E
                for b, _ in bs[1:]:
                    put(r, same(first), 1.0); put(r, same(b), -1.0); r += 1
                for b, s in bs:
                    put(r, summed(b), float(s))
                r += 1
            elif k in ("TF", "GY"):
                (b1, _), (b2, _) = sorted(bs, key=lambda t: -t[1])      # b1 into, b2 out of the element
                n = float(el.value)
                if k == "TF":
                    put(r, Fl(b2), 1.0); put(r, Fl(b1), -n); r += 1
                    put(r, E(b1), 1.0); put(r, E(b2), -n); r += 1
                else:
                    put(r, E(b1), 1.0); put(r, Fl(b2), -n); r += 1
                    put(r, E(b2), 1.0); put(r, Fl(b1), -n); r += 1
            elif k == "word":
                raise ParameterError("a word bond graph has no state equations")
            else:
                b, s = bs[0]
                if k == "R":
                    put(r, E(b), 1.0); put(r, Fl(b), -s * float(el.value))
                elif k == "C":
                    put(r, E(b), 1.0); rhs[r, sidx[el.name]] = 1.0 / float(el.value)
                elif k == "I":
                    put(r, Fl(b), 1.0); rhs[r, sidx[el.name]] = 1.0 / float(el.value)
                elif k == "Se":
                    put(r, E(b), 1.0); rhs[r, uidx[el.name]] = 1.0
                elif k == "Sf":
                    put(r, Fl(b), 1.0); rhs[r, uidx[el.name]] = 1.0
                elif k == "MSe":
                    put(r, E(b), 1.0)
                    for src, g in el.modulation.items():     # gains act on the source's state
                        rhs[r, sidx[src]] += g
                r += 1
        if r != 2 * nbnd:
            raise SimulationError(f"bond graph {self.title!r}: {r} equations for {2 * nbnd} unknowns")
        M = csc_matrix((vals, (rows, cols)), shape=(2 * nbnd, 2 * nbnd))
        try:
            lu = splu(M)
        except RuntimeError as exc:
            raise SimulationError(f"bond graph {self.title!r}: junction structure is singular "
                                  f"(derivative causality or an algebraic conflict): {exc}") from None
        sol = lu.solve(rhs)
        emap, fmap = sol[:nbnd], sol[nbnd:]
        AB = np.zeros((len(states), ncol))
        for i, name in enumerate(states):
            if name in self.signals:
                sg = self.signals[name]
                for src, g in sg.inputs.items():
                    AB[i, sidx[src]] += g / sg.tau_s
                AB[i, i] -= 1.0 / sg.tau_s
                continue
            el = self.elements[name]
            b, s = self.bonds_at(name)[0]
            AB[i] = s * (fmap[b.index] if el.kind == "C" else emap[b.index])
        return StateEquations(AB[:, :len(states)], AB[:, len(states):], states, inputs, emap, fmap)

    def bond_variables(self, z: np.ndarray, u: np.ndarray, eq: StateEquations | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """(efforts, flows) of every bond (bonds x T) for states ``z`` and inputs ``u``."""
        eq = eq or self.equations()
        y = np.vstack([np.atleast_2d(z), np.atleast_2d(u)])
        return eq.effort_map @ y, eq.flow_map @ y

    def junction_power_residuals(self, z: np.ndarray, u: np.ndarray, eq: StateEquations | None = None
                                 ) -> np.ndarray:
        """Net power into every junction, TF and GY (should be 0) [W], (elements x T)."""
        from scipy.sparse import csr_matrix

        e, f = self.bond_variables(z, u, eq)
        rows, cols, vals = [], [], []
        r = 0
        for el in self.elements.values():
            if el.kind in ("0", "1", "TF", "GY"):
                for b, s in self.bonds_at(el.name):
                    rows.append(r); cols.append(b.index); vals.append(float(s))
                r += 1
        inc = csr_matrix((vals, (rows, cols)), shape=(r, len(self.bonds)))
        return inc @ (e * f)

    # ------------------------------------------------------------------ causality (SCAP)
    def assign_causality(self) -> dict:
        """Sequential causality assignment; sets every bond's ``causality``.

        Order: sources, storage elements in integral causality (C gives effort, I gives flow),
        resistors, then any bond left; each choice is propagated through the junctions
        (a 0-junction receives its effort from exactly one bond, a 1-junction its flow),
        TF (effort passes through) and GY (effort in on both or out on both).  Returns
        ``{"derivative": [storage elements left in derivative causality], "conflicts": [...]}``.
        """
        self.check()
        for b in self.bonds:
            b.causality = None
        conflicts: list[str] = []

        def into(b: Bond, name: str):
            if b.causality is None:
                return None
            return (b.causality == "head") == (b.head == name)

        def set_into(b: Bond, name: str, val: bool) -> None:
            want = "head" if ((b.head == name) == val) else "tail"
            if b.causality is None:
                b.causality = want
            elif b.causality != want:
                conflicts.append(f"bond {b.index} ({b.tail} -> {b.head}) at {name}")

        def propagate() -> None:
            changed = True
            while changed:
                changed = False
                for el in self.elements.values():
                    if el.kind not in ("0", "1", "TF", "GY"):
                        continue
                    bs = [b for b, _ in self.bonds_at(el.name)]
                    st = [into(b, el.name) for b in bs]
                    unknown = [b for b, v in zip(bs, st) if v is None]
                    if not unknown:
                        continue
                    if el.kind in ("0", "1"):
                        special = True if el.kind == "0" else False   # 0: one effort in; 1: one effort out
                        n_special = sum(1 for v in st if v is special)
                        if n_special >= 1:
                            for b in unknown:
                                set_into(b, el.name, not special)
                            changed = True
                        elif len(unknown) == 1:
                            set_into(unknown[0], el.name, special)
                            changed = True
                    elif el.kind == "TF":
                        known = [v for v in st if v is not None]
                        if known:
                            set_into(unknown[0], el.name, not known[0])
                            changed = True
                    else:
                        known = [v for v in st if v is not None]
                        if known:
                            set_into(unknown[0], el.name, known[0])
                            changed = True

        for el in self.of_kind("Se", "MSe", "Sf"):
            b = self.bonds_at(el.name)[0][0]
            set_into(b, el.name, el.kind == "Sf")
        propagate()
        derivative = []
        for el in self.of_kind("C", "I"):
            b = self.bonds_at(el.name)[0][0]
            if b.causality is None:
                set_into(b, el.name, el.kind == "I")
                propagate()
            elif into(b, el.name) != (el.kind == "I"):
                derivative.append(el.name)
        for el in self.of_kind("R"):
            b = self.bonds_at(el.name)[0][0]
            if b.causality is None:
                set_into(b, el.name, True)
                propagate()
        for b in self.bonds:
            if b.causality is None:
                b.causality = "head"
                propagate()
        return {"derivative": derivative, "conflicts": conflicts}

    # ------------------------------------------------------------------ sub-graphs
    def subgraph(self, keep) -> "BondGraph":
        """The elements for which ``keep(element)`` is true and the bonds between them."""
        g = BondGraph(self.title)
        for el in self.elements.values():
            if keep(el):
                g.elements[el.name] = el
        for b in self.bonds:
            if b.tail in g.elements and b.head in g.elements:
                g.bonds.append(Bond(len(g.bonds), b.tail, b.head, b.effort, b.flow, b.causality))
        for s in self.signals.values():
            if any(src in g.elements for src in s.inputs):
                g.signals[s.name] = s
        return g

    # ------------------------------------------------------------------ export
    def to_dot(self) -> str:
        """Graphviz DOT text: half arrows for bonds, ``tee`` for causal strokes, dashed signals.

        Node positions (``pos="x,y!"``, inches) come from the layout: render with
        ``neato -n2 -Tpng`` to keep them, or ``dot`` to let Graphviz lay it out.
        """
        def q(s: str) -> str:
            return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'

        lines = [f"digraph {q(self.title)} {{",
                 '  graph [rankdir=LR, splines=true, overlap=false, fontname="Helvetica", label='
                 + q(self.title) + "];",
                 '  node [shape=plaintext, fontname="Helvetica", fontsize=10];',
                 '  edge [arrowhead=lvee, fontname="Helvetica", fontsize=7];']
        for el in self.elements.values():
            attrs = [f"label={q(el.display())}"]
            if el.kind == "word":
                attrs.append("shape=box")
            if el.pos is not None:
                attrs.append(f'pos="{el.pos[0] * 0.8:.3f},{el.pos[1] * 0.8:.3f}!"')
            lines.append(f"  {q(el.name)} [{', '.join(attrs)}];")
        for s in self.signals.values():
            attrs = [f"label={q(f'lag {s.tau_s:.3g} s')}", "shape=box", "style=dashed"]
            if s.pos is not None:
                attrs.append(f'pos="{s.pos[0] * 0.8:.3f},{s.pos[1] * 0.8:.3f}!"')
            lines.append(f"  {q(s.name)} [{', '.join(attrs)}];")
        for b in self.bonds:
            lab = str(b.index)
            if b.effort or b.flow:
                lab = f"{b.effort} / {b.flow}" if self.is_word else f"{b.index}"
            attrs = [f"label={q(lab)}"]
            if b.causality == "head":
                attrs.append("arrowhead=teelvee")
            elif b.causality == "tail":
                attrs += ["dir=both", "arrowtail=tee"]
            lines.append(f"  {q(b.tail)} -> {q(b.head)} [{', '.join(attrs)}];")
        known = set(self.elements) | set(self.signals)
        for el in self.elements.values():
            for src in el.modulation:
                if src in known:
                    lines.append(f"  {q(src)} -> {q(el.name)} [style=dashed, arrowhead=normal, color=gray40];")
        for s in self.signals.values():
            for src in s.inputs:
                if src in known:
                    lines.append(f"  {q(src)} -> {q(s.name)} [style=dashed, arrowhead=normal, color=gray40];")
        lines.append("}")
        return "\n".join(lines) + "\n"

    @property
    def is_word(self) -> bool:
        """True for a word bond graph (subsystems only)."""
        return any(e.kind == "word" for e in self.elements.values())

    def draw(self, path: str | Path | None = None, ax=None, fontsize: float = 6.5):
        """Draw with matplotlib (no Graphviz): half arrows, causal strokes, dashed signals.

        Returns the axes; with ``path`` the figure is saved (PNG).
        """
        from pyactuator.plotting import pyplot, save_figure

        plt = pyplot()
        pos = {n: e.pos for n, e in self.elements.items() if e.pos is not None}
        pos.update({n: s.pos for n, s in self.signals.items() if s.pos is not None})
        if len(pos) < len(self.elements):
            raise ParameterError("draw: every element needs a layout position (pos)")
        xs = np.array([p[0] for p in pos.values()])
        ys = np.array([p[1] for p in pos.values()])
        if ax is None:
            w = max(6.0, 0.55 * (xs.max() - xs.min() + 2))
            h = max(3.0, 0.55 * (ys.max() - ys.min() + 2))
            scale = min(1.0, 60.0 / max(w, h))
            fig, ax = plt.subplots(figsize=(w * scale, h * scale))
        else:
            fig = ax.figure
        colors = {"electrical": "tab:blue", "mechanical": "tab:green", "coupling": "tab:purple"}
        gap = 0.28
        for b in self.bonds:
            p0, p1 = np.array(pos[b.tail], float), np.array(pos[b.head], float)
            d = p1 - p0
            L = np.hypot(*d)
            if L == 0:
                continue
            u = d / L
            g0 = 1.2 if self.elements[b.tail].kind == "word" else (0.6 if self.is_word else gap)
            g1 = 1.2 if self.elements[b.head].kind == "word" else gap
            a, c = p0 + g0 * u, p1 - g1 * u
            col = colors.get(self.elements[b.head].domain, "k") if self.elements[b.tail].domain == \
                self.elements[b.head].domain else "tab:purple"
            ax.plot([a[0], c[0]], [a[1], c[1]], "-", color=col, lw=0.8)
            nrm = np.array([-u[1], u[0]])
            barb = c - 0.18 * u + 0.12 * nrm                    # half arrow on one side
            ax.plot([c[0], barb[0]], [c[1], barb[1]], "-", color=col, lw=0.8)
            if b.causality in ("head", "tail"):
                e = c if b.causality == "head" else a
                s0, s1 = e - 0.12 * nrm, e + 0.12 * nrm
                ax.plot([s0[0], s1[0]], [s0[1], s1[1]], "-", color=col, lw=1.2)
            if self.is_word and (b.effort or b.flow):            # effort above the bond, flow below
                mid = 0.5 * (a + c)
                ax.text(mid[0], mid[1] + 0.3, b.effort, fontsize=fontsize + 1, ha="center", va="bottom")
                ax.text(mid[0], mid[1] - 0.3, b.flow, fontsize=fontsize + 1, ha="center", va="top")
        for el in self.elements.values():
            for src in el.modulation:
                if src in pos:
                    self._signal_arrow(ax, pos[src], el.pos, gap)
        for s in self.signals.values():
            for src in s.inputs:
                if src in pos:
                    self._signal_arrow(ax, pos[src], s.pos, gap)
        for el in self.elements.values():
            box = dict(boxstyle="round,pad=0.3", fc="white", ec="k") if el.kind == "word" else None
            ax.text(el.pos[0], el.pos[1], el.display(), fontsize=fontsize if el.kind != "word" else fontsize + 3,
                    ha="center", va="center", color=colors.get(el.domain, "k") if el.kind in ("0", "1") else "k",
                    bbox=box)
        for s in self.signals.values():
            ax.text(s.pos[0], s.pos[1], f"lag\n{s.tau_s:.2g} s", fontsize=fontsize, ha="center", va="center",
                    bbox=dict(boxstyle="square,pad=0.2", fc="white", ec="gray", ls="--"))
        ax.set_title(self.title, fontsize=fontsize + 3)
        ax.set_aspect("equal")
        ax.set_xlim(xs.min() - 1, xs.max() + 1)
        ax.set_ylim(ys.min() - 1, ys.max() + 1)
        ax.axis("off")
        if path is not None:
            save_figure(fig, path)
        return ax

    @staticmethod
    def _signal_arrow(ax, p0, p1, gap) -> None:
        p0, p1 = np.array(p0, float), np.array(p1, float)
        d = p1 - p0
        L = np.hypot(*d)
        if L == 0:
            return
        u = d / L
        ax.annotate("", xy=p1 - gap * u, xytext=p0 + gap * u,
                    arrowprops=dict(arrowstyle="->", ls="--", color="gray", lw=0.6))


# ====================================================================== assembly
def _curvature_stencil(nb: int, dx: float) -> np.ndarray:
    """(nb, nb+1): curvature at nodes 0 .. nb-1 from v_0 .. v_nb (ghost v_-1 = v_1 at the clamp)."""
    D = np.zeros((nb, nb + 1))
    h2 = dx * dx
    D[0, 0], D[0, 1] = -2.0 / h2, 2.0 / h2
    for j in range(1, nb):
        D[j, j - 1], D[j, j], D[j, j + 1] = 1.0 / h2, -2.0 / h2, 1.0 / h2
    return D


def _node_averaging(nb: int, cells: int) -> np.ndarray:
    """P' (nb x cells): active curvature at curvature nodes from the cells (mean of the adjacent segments)."""
    seg = np.zeros((nb, cells))
    for s in range(nb):
        seg[s, s if nb == cells else 0] = 1.0
    P = np.zeros((nb, cells))
    P[0] = seg[0]
    for j in range(1, nb):
        P[j] = 0.5 * (seg[j - 1] + seg[j])
    return P


def _fmt_si(v: float, unit: str) -> str:
    for f, p in ((1e9, "G"), (1e6, "M"), (1e3, "k"), (1.0, ""), (1e-3, "m"), (1e-6, "u"), (1e-9, "n"), (1e-12, "p")):
        if abs(v) >= f:
            return f"{v / f:.3g} {p}{unit}"
    return f"{v:.3g} {unit}"


def build_bond_graph(disc, port: str = "mse") -> BondGraph:
    """The bond graph of an N-cell discretisation (module docstring), port "mse" or "tf"."""
    from pyactuator.model.beam import Beam
    from pyactuator.model.circuit import CLAMP, GROUND

    if port not in ("mse", "tf"):
        raise ParameterError(f"port = {port!r}: unknown; allowed: mse, tf")
    if not isinstance(disc.beam, Beam):
        raise ParameterError(f"the bond graph describes the Euler-Bernoulli beam; got {type(disc.beam).__name__}")
    if not disc.circuit.is_linear:
        raise ParameterError("the bond graph has linear elements; the circuit has non-linear capacitors")
    if port == "tf":
        from pyactuator.solvers.transformer import check_tf_supported

        check_tf_supported(disc)
    ckt, mna = disc.circuit, disc.mna
    N = disc.cells
    params = disc.params
    g, mech = params.geometry, params.mechanical
    L = g.length_m
    nb = max(N, 2)
    dx = L / nb
    EI = mech.young_modulus_Pa * g.second_moment_m4
    c = disc.curvature_per_charge
    bg = BondGraph(f"{params.name}: {N} cell{'s' if N > 1 else ''}, coupling {disc.model.coupling}, "
                   f"port {port.upper()}")

    # ---------------------------------------------------------- layout helpers
    W = 4.5                                   # drawing units per cell
    off = 1.4                                 # element label offset from its junction

    def xcell(k: float) -> float:
        return 2.0 + W * k

    # node positions: rail at y = 0, shunt nodes below by depth from the rail
    node_cell: dict[str, int] = {}
    for el in list(ckt.resistors) + list(ckt.capacitors):
        if el.cell is not None:
            for n in ((el.n1, el.n2) if hasattr(el, "n1") else (el.node,)):
                node_cell.setdefault(n, el.cell)
    for k, n in enumerate(ckt.rail):
        node_cell.setdefault(n, k)
    rail_set = set(ckt.rail)
    depth = {n: 0 for n in rail_set}
    depth[CLAMP] = 0
    frontier = list(depth)
    while frontier:
        nxt = []
        for n in frontier:
            for r in ckt.resistors:
                for a, o in ((r.n1, r.n2), (r.n2, r.n1)):
                    if a == n and o not in depth and o != GROUND:
                        depth[o] = depth[n] + 1
                        nxt.append(o)
        frontier = nxt
    shared_rail = len(rail_set) < len(ckt.rail)
    npos: dict[str, tuple[float, float]] = {CLAMP: (0.0, 0.0)}
    for n in mna.nodes:
        if n in rail_set and shared_rail:
            npos[n] = (1.0, 0.0)
        else:
            k = node_cell.get(n, 0)
            npos[n] = (xcell(k), -2.0 * depth.get(n, 1))

    # ---------------------------------------------------------- electrochemical part
    bg.add("Se:V", "Se", label="Se: V(t)", domain="electrical", cell=0, pos=(-1.5, 0.0))
    bg.add(f"0:{CLAMP}", "0", domain="electrical", cell=0, pos=npos[CLAMP])
    bg.bond("Se:V", f"0:{CLAMP}", "V", "i_clamp")
    for n in mna.nodes:
        bg.add(f"0:{n}", "0", domain="electrical", cell=node_cell.get(n), pos=npos[n])
    for r in ckt.resistors:
        cell = r.cell if r.cell is not None else node_cell.get(r.n2 if r.n2 != GROUND else r.n1, 0)
        ends = [n for n in (r.n1, r.n2) if n != GROUND]
        p = np.mean([npos[n] for n in ends], axis=0)
        if len(ends) == 1:
            base = npos[ends[0]]
            bg.add(f"R:{r.name}", "R", value=r.R_ohm, unit="ohm", label=f"R: {_fmt_si(r.R_ohm, 'ohm')}",
                   domain="electrical", cell=cell, members=(r.name,), pos=(base[0] - off, base[1] - 0.8))
            if r.n1 == GROUND:
                raise ParameterError(f"resistor {r.name}: ground as n1 is not supported; write it n -> 0")
            bg.bond(f"0:{r.n1}", f"R:{r.name}", f"u({r.n1})", f"i({r.name})")
            continue
        horizontal = abs(npos[r.n1][1] - npos[r.n2][1]) < 1e-9
        jp = (float(p[0]), float(p[1])) if not horizontal or npos[r.n1][0] != npos[r.n2][0] else (p[0], p[1] - 1)
        bg.add(f"1:{r.name}", "1", domain="electrical", cell=cell, pos=jp)
        rp = (jp[0], jp[1] + 0.9) if horizontal else (jp[0] + off, jp[1])
        bg.add(f"R:{r.name}", "R", value=r.R_ohm, unit="ohm", label=f"R: {_fmt_si(r.R_ohm, 'ohm')}",
               domain="electrical", cell=cell, members=(r.name,), pos=rp)
        bg.bond(f"0:{r.n1}", f"1:{r.name}", f"u({r.n1})", f"i({r.name})")
        bg.bond(f"1:{r.name}", f"R:{r.name}", f"u_R({r.name})", f"i({r.name})")
        bg.bond(f"1:{r.name}", f"0:{r.n2}", f"u({r.n2})", f"i({r.name})")
    caps: dict[str, list] = {}
    for cp in ckt.capacitors:
        caps.setdefault(cp.node, []).append(cp)
    strain_of_node: dict[str, dict[int, float]] = {}
    for node in mna.state_nodes:
        members = caps[node]
        C_tot = sum(cp.C_F for cp in members)
        strain_of_node[node] = {}
        for cp in members:
            if cp.strain and cp.cell is not None:
                strain_of_node[node][cp.cell] = strain_of_node[node].get(cp.cell, 0.0) + cp.C_F / C_tot
        x0, y0 = npos[node]
        cell = node_cell.get(node)
        if port == "tf" and strain_of_node[node]:
            bg.add(f"1:q{node}", "1", domain="electrical", cell=cell, pos=(x0, y0 - 1.2))
            bg.add(f"C:{node}", "C", value=C_tot, unit="F", label=f"C: {_fmt_si(C_tot, 'F')}",
                   domain="electrical", cell=cell, members=tuple(cp.name for cp in members), pos=(x0 + off, y0 - 1.2))
            bg.bond(f"0:{node}", f"1:q{node}", f"u({node})", f"dq({node})/dt")
            bg.bond(f"1:q{node}", f"C:{node}", f"q/C({node})", f"dq({node})/dt")
        else:
            bg.add(f"C:{node}", "C", value=C_tot, unit="F", label=f"C: {_fmt_si(C_tot, 'F')}",
                   domain="electrical", cell=cell, members=tuple(cp.name for cp in members), pos=(x0 + off, y0 - 0.8))
            bg.bond(f"0:{node}", f"C:{node}", f"u({node})", f"dq({node})/dt")

    # ---------------------------------------------------------- mechanical part
    ymin = min(e.pos[1] for e in bg.elements.values())
    ym = ymin - 3.0
    D = _curvature_stencil(nb, dx)
    wts = np.ones(nb)
    wts[0] = 0.5
    T = dx * wts[:, None] * D                            # (nb, nb+1): rotation rate from velocities
    P = _node_averaging(nb, N)
    rhoA = mech.density_kg_m3 * g.cross_section_m2
    xi = mech.damping_N_s_m2

    def xnode(j: int) -> float:
        return xcell(j * N / nb) - 0.5 * W * N / nb

    bg.add("Sf:clamp", "Sf", label="Sf: v0 = 0", domain="mechanical", cell=0, pos=(xnode(0) - 1.5, ym - 4))
    bg.add("1:v0", "1", domain="mechanical", cell=0, pos=(xnode(0), ym - 4))
    bg.bond("Sf:clamp", "1:v0", "F_clamp", "v0dot")
    for i in range(1, nb + 1):
        m_i = rhoA * dx * (0.5 if i == nb else 1.0)
        r_i = xi * dx * (0.5 if i == nb else 1.0)
        cell = min(i - 1, N - 1) if nb == N else 0
        xi_ = xnode(i)
        bg.add(f"1:v{i}", "1", domain="mechanical", cell=cell, pos=(xi_, ym - 4))
        bg.add(f"I:m{i}", "I", value=m_i, unit="kg", label=f"I: {_fmt_si(m_i * 1e3, 'g')}", domain="mechanical",
               cell=cell, pos=(xi_ - 0.9, ym - 5.4))
        bg.add(f"R:d{i}", "R", value=r_i, unit="N s/m", label=f"R: {r_i:.3g}", domain="mechanical",
               cell=cell, pos=(xi_ + 0.9, ym - 5.4))
        bg.bond(f"1:v{i}", f"I:m{i}", f"F_I{i}", f"v{i}dot")
        bg.bond(f"1:v{i}", f"R:d{i}", f"F_d{i}", f"v{i}dot")
    signal_of_cell: dict[int, str] = {}
    lag = disc.strain_lag_s
    for j in range(nb):
        cell = min(j, N - 1) if nb == N else 0
        xj = xnode(j)
        comp = dx * wts[j] / EI
        bg.add(f"0:M{j}", "0", domain="mechanical", cell=cell, pos=(xj, ym - 2))
        bg.add(f"C:k{j}", "C", value=comp, unit="rad/(N m)", label=f"C: {comp:.3g}", domain="mechanical",
               cell=cell, pos=(xj + off, ym - (1 if port == "mse" else 2)))
        if port == "mse":
            bg.add(f"1:k{j}", "1", domain="mechanical", cell=cell, pos=(xj, ym - 1))
            bg.bond(f"0:M{j}", f"1:k{j}", f"M{j}", f"dpsi{j}/dt")
            bg.bond(f"1:k{j}", f"C:k{j}", f"E I kappa{j}", f"dpsi{j}/dt")
            mod: dict[str, float] = {}
            for k in np.flatnonzero(P[j]):
                k = int(k)
                if lag is not None:
                    if k not in signal_of_cell:
                        inputs = {f"C:{node}": c * frac[k] for node, frac in strain_of_node.items() if k in frac}
                        name = f"lag:{k}"
                        bg.add_signal(name, lag, inputs, pos=(xcell(k), ym + 1.2), cell=k)
                        signal_of_cell[k] = name
                    mod[signal_of_cell[k]] = mod.get(signal_of_cell[k], 0.0) + EI * P[j, k]
                else:
                    for node, frac in strain_of_node.items():
                        if k in frac:
                            mod[f"C:{node}"] = mod.get(f"C:{node}", 0.0) + EI * c * P[j, k] * frac[k]
            bg.add(f"MSe:a{j}", "MSe", label="MSe", domain="coupling", cell=cell, modulation=mod,
                   pos=(xj, ym + 0.4))
            bg.bond(f"MSe:a{j}", f"1:k{j}", f"E I kappa_a{j}", f"dpsi{j}/dt")
        else:
            bg.bond(f"0:M{j}", f"C:k{j}", f"M{j}", f"dpsi_e{j}/dt")
        for i in np.flatnonzero(T[j]):
            i = int(i)
            name = f"TF:j{j}v{i}"
            bg.add(name, "TF", value=float(T[j, i]), unit="rad/m", label=f"TF: {T[j, i]:.3g}", domain="mechanical",
                   cell=cell, pos=(0.5 * (xj + xnode(i)), ym - 3 - 0.45 * (i - j)))
            bg.bond(f"1:v{i}", name, f"F{i}<-M{j}", f"v{i}dot")
            bg.bond(name, f"0:M{j}", f"M{j}", f"dpsi{j}/dt part")
    if port == "tf":
        for node, frac in strain_of_node.items():
            for k, fr in frac.items():
                for j in np.flatnonzero(P[:, k]):
                    j = int(j)
                    mod_ = -c * dx * wts[j] * P[j, k]
                    name = f"TF:c{node}j{j}"
                    xq = npos[node][0]
                    bg.add(name, "TF", value=mod_, unit="rad/C", label=f"TF: {mod_:.3g}", domain="coupling",
                           cell=k, pos=(0.5 * (xq + xnode(j)), ym + 0.6 - 0.5 * (j - k)))
                    bg.bond(f"1:q{node}", name, f"-n M{j}", f"dq({node})/dt")
                    bg.bond(name, f"0:M{j}", f"M{j}", f"-dpsi_a{j}/dt")
    bg.check()
    return bg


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
        Pp = beam.cell_to_node @ disc.beam_map
        T[iv:iv + nb, :ns] = -dxw[:, None] * (Pp @ (disc.curvature_per_charge * disc.charge_map))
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
