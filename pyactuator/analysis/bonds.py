"""Bond graphs in general: elements, bonds, signals, state equations, causality, DOT export.

A :class:`BondGraph` is a set of :class:`Element` (Se, Sf, MSe, C, I, R, TF, GY, 0- and
1-junctions, and "word" subsystems) joined by :class:`Bond` (half-arrow from ``tail`` to
``head``: power is positive in that direction; ``causality`` says which end receives the
effort, i.e. where the causal stroke is drawn).  :meth:`BondGraph.equations` derives the state
equations from the junction structure and the constitutive laws alone;
:meth:`BondGraph.assign_causality` is the sequential causality assignment;
:meth:`BondGraph.to_dot` writes Graphviz DOT text.  The actuator's graph is assembled in
:mod:`pyactuator.analysis.bondgraph`; drawings are in :mod:`pyactuator.plotting.bondgraph`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pyactuator.errors import ParameterError, SimulationError

__all__ = ["Element", "Bond", "Signal", "BondGraph", "StateEquations", "KINDS"]

#: Element kinds and their number of bonds (None: any number >= 1).
KINDS = {"Se": 1, "Sf": 1, "MSe": 1, "C": 1, "I": 1, "R": 1, "TF": 2, "GY": 2, "0": None, "1": None,
         "word": None}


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
        states, inputs = self.state_elements, self.input_elements
        rows, cols, vals, rhs = self._junction_system(states, inputs)
        if len(rhs) != 2 * nbnd:
            raise SimulationError(f"bond graph {self.title!r}: {len(rhs)} equations for {2 * nbnd} unknowns")
        M = csc_matrix((vals, (rows, cols)), shape=(2 * nbnd, 2 * nbnd))
        try:
            lu = splu(M)
        except RuntimeError as exc:
            raise SimulationError(f"bond graph {self.title!r}: junction structure is singular "
                                  f"(derivative causality or an algebraic conflict): {exc}") from None
        sol = lu.solve(np.array(rhs).reshape(2 * nbnd, len(states) + len(inputs)))
        emap, fmap = sol[:nbnd], sol[nbnd:]
        AB = self._state_derivatives(states, emap, fmap, len(inputs))
        return StateEquations(AB[:, :len(states)], AB[:, len(states):], states, inputs, emap, fmap)

    def _junction_system(self, states: list[str], inputs: list[str]):
        """Triplets (rows, cols, vals) of the bond equations and their right-hand sides over [z; u]."""
        nbnd = len(self.bonds)
        column = {n: i for i, n in enumerate(states)}
        column.update({n: len(states) + i for i, n in enumerate(inputs)})
        rows, cols, vals, rhs = [], [], [], []
        for el in self.elements.values():
            for terms, sources in self._element_equations(el, nbnd):
                r = len(rhs)
                for c, v in terms:
                    rows.append(r); cols.append(c); vals.append(v)
                line = np.zeros(len(states) + len(inputs))
                for name, g in sources:
                    line[column[name]] += g
                rhs.append(line)
        return rows, cols, vals, rhs

    def _element_equations(self, el: Element, nbnd: int) -> list[tuple[list, list]]:
        """The equations of one element: ([(unknown, coefficient)], [(state or input, gain)]).

        Unknown ``b.index`` is the effort of bond b, ``nbnd + b.index`` its flow.
        """
        bs = self.bonds_at(el.name)
        k = el.kind

        def effort(b):
            return b.index

        def flow(b):
            return nbnd + b.index

        if k in ("0", "1"):
            first = bs[0][0]
            same, summed = (effort, flow) if k == "0" else (flow, effort)
            eqs = [([(same(first), 1.0), (same(b), -1.0)], []) for b, _ in bs[1:]]
            return eqs + [([(summed(b), float(s)) for b, s in bs], [])]
        if k in ("TF", "GY"):
            (b1, _), (b2, _) = sorted(bs, key=lambda t: -t[1])      # b1 into, b2 out of the element
            n = float(el.value)
            if k == "TF":
                return [([(flow(b2), 1.0), (flow(b1), -n)], []), ([(effort(b1), 1.0), (effort(b2), -n)], [])]
            return [([(effort(b1), 1.0), (flow(b2), -n)], []), ([(effort(b2), 1.0), (flow(b1), -n)], [])]
        if k == "word":
            raise ParameterError("a word bond graph has no state equations")
        b, s = bs[0]
        if k == "R":
            return [([(effort(b), 1.0), (flow(b), -s * float(el.value))], [])]
        if k == "C":
            return [([(effort(b), 1.0)], [(el.name, 1.0 / float(el.value))])]
        if k == "I":
            return [([(flow(b), 1.0)], [(el.name, 1.0 / float(el.value))])]
        if k == "Se":
            return [([(effort(b), 1.0)], [(el.name, 1.0)])]
        if k == "Sf":
            return [([(flow(b), 1.0)], [(el.name, 1.0)])]
        return [([(effort(b), 1.0)], list(el.modulation.items()))]     # MSe: gains act on the source's state

    def _state_derivatives(self, states: list[str], emap: np.ndarray, fmap: np.ndarray, n_inputs: int
                           ) -> np.ndarray:
        """Rows ``[A | B]``: dq/dt = flow into each C, dp/dt = effort into each I, lag signal equations."""
        sidx = {n: i for i, n in enumerate(states)}
        AB = np.zeros((len(states), len(states) + n_inputs))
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
        return AB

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
        for el in self.of_kind("Se", "MSe", "Sf"):
            self._set_effort_into(self.bonds_at(el.name)[0][0], el.name, el.kind == "Sf", conflicts)
        self._propagate_causality(conflicts)
        derivative = []
        for el in self.of_kind("C", "I"):
            b = self.bonds_at(el.name)[0][0]
            if b.causality is None:
                self._set_effort_into(b, el.name, el.kind == "I", conflicts)
                self._propagate_causality(conflicts)
            elif self._effort_into(b, el.name) != (el.kind == "I"):
                derivative.append(el.name)
        for el in self.of_kind("R"):
            b = self.bonds_at(el.name)[0][0]
            if b.causality is None:
                self._set_effort_into(b, el.name, True, conflicts)
                self._propagate_causality(conflicts)
        for b in self.bonds:
            if b.causality is None:
                b.causality = "head"
                self._propagate_causality(conflicts)
        return {"derivative": derivative, "conflicts": conflicts}

    @staticmethod
    def _effort_into(b: Bond, name: str) -> bool | None:
        """True when element ``name`` receives the effort of bond ``b`` (None: not assigned yet)."""
        if b.causality is None:
            return None
        return (b.causality == "head") == (b.head == name)

    @staticmethod
    def _set_effort_into(b: Bond, name: str, into: bool, conflicts: list[str]) -> None:
        """Make element ``name`` receive (``into``) or give the effort of ``b``; record a conflict."""
        want = "head" if ((b.head == name) == into) else "tail"
        if b.causality is None:
            b.causality = want
        elif b.causality != want:
            conflicts.append(f"bond {b.index} ({b.tail} -> {b.head}) at {name}")

    def _propagate_causality(self, conflicts: list[str]) -> None:
        """Apply the junction, TF and GY rules until no bond changes."""
        changed = True
        while changed:
            changed = False
            for el in self.elements.values():
                if el.kind in ("0", "1", "TF", "GY"):
                    changed |= self._propagate_at(el, conflicts)

    def _propagate_at(self, el: Element, conflicts: list[str]) -> bool:
        """One causality rule at a junction, TF or GY; True when it assigned a bond."""
        bs = [b for b, _ in self.bonds_at(el.name)]
        into = [self._effort_into(b, el.name) for b in bs]
        unknown = [b for b, v in zip(bs, into) if v is None]
        if not unknown:
            return False
        if el.kind in ("0", "1"):
            special = el.kind == "0"        # 0: one effort in; 1: one effort out
            if any(v is special for v in into):
                for b in unknown:
                    self._set_effort_into(b, el.name, not special, conflicts)
                return True
            if len(unknown) == 1:
                self._set_effort_into(unknown[0], el.name, special, conflicts)
                return True
            return False
        known = [v for v in into if v is not None]
        if not known:
            return False
        self._set_effort_into(unknown[0], el.name, (not known[0]) if el.kind == "TF" else known[0], conflicts)
        return True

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
