"""What the bond-graph drawing draws (pyactuator.plotting.bondgraph): one line and one barb per bond,
a stroke per assigned causality, one label per element."""

from __future__ import annotations

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.analysis.bondgraph import (
    BondGraph,
    build_bond_graph,
    cell_bond_graph,
    word_bond_graph,
)
from pyactuator.errors import ParameterError
from pyactuator.plotting import pyplot
from pyactuator.plotting.bondgraph import bond_graph_plot


@pytest.fixture(autouse=True)
def close_figures():
    yield
    pyplot().close("all")


def test_word_graph_drawing():
    w = word_bond_graph()
    ax = bond_graph_plot(w)
    assert ax.get_title() == w.title and not ax.axison
    assert len(ax.get_lines()) == 2 * len(w.bonds)                 # bond + half arrow, no causality yet
    texts = [t.get_text() for t in ax.texts]
    assert len(texts) == len(w.elements) + 2 * len(w.bonds)        # labels, effort above and flow below
    assert {"E", "I", "u", "i", "sigma A", "eps_dot", "F", "v"} <= set(texts)
    xs = np.array([e.pos[0] for e in w.elements.values()])
    assert ax.get_xlim() == (xs.min() - 1, xs.max() + 1)


def test_cell_graph_drawing_with_causality(paper_sheet):
    disc = pa.ActuatorModel(paper_sheet).discretise(5)
    full = build_bond_graph(disc, "tf")
    full.assign_causality()
    g = cell_bond_graph(disc, 2, "coupled", "tf")
    strokes = {(b.tail, b.head): b.causality for b in full.bonds}
    for b in g.bonds:
        b.causality = strokes.get((b.tail, b.head))
    ax = bond_graph_plot(g)
    assigned = sum(b.causality is not None for b in g.bonds)
    assert assigned == len(g.bonds)
    assert len(ax.get_lines()) == 3 * len(g.bonds)                 # bond, barb, causal stroke
    assert len(ax.texts) == len(g.elements) + len(g.signals)
    assert {t.get_text() for t in ax.texts} >= {e.display() for e in g.elements.values()}


def test_modulation_signals_are_dashed_arrows(paper_sheet):
    disc = pa.ActuatorModel(paper_sheet).discretise(3)
    bg = build_bond_graph(disc)
    fig, ax = pyplot().subplots()
    assert bond_graph_plot(bg, ax=ax) is ax
    n_signals = sum(len(e.modulation) for e in bg.elements.values())
    assert n_signals > 0
    arrows = [c for c in ax.get_children() if type(c).__name__ == "Annotation" and c.get_text() == ""]
    assert len(arrows) == n_signals


def test_refuses_a_graph_without_layout():
    bg = BondGraph("no positions")
    bg.add("Se", "Se")
    with pytest.raises(ParameterError, match="layout position"):
        bond_graph_plot(bg)


def _distance_to_segment(p, a, b) -> float:
    p, a, b = (np.asarray(v, float) for v in (p, a, b))
    d = b - a
    s = np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0) if np.dot(d, d) else 0.0
    return float(np.hypot(*(p - (a + s * d))))


def test_paper_graph_at_ten_cells_is_readable():
    """Every element label carries its unit; no electrical R or C label sits on a bond that does not
    end at it (the fan of bonds from the clamp passes above the cells' junctions)."""
    disc = pa.ActuatorModel(pa.preset("paper-9375x2000x200")).discretise(10)
    bg = build_bond_graph(disc)
    units = {"R": ("ohm", "N s/m"), "C": ("F", "rad/(N m)"), "I": ("g",), "TF": ("rad/m", "rad/C")}
    for el in bg.elements.values():
        if el.kind in units:
            assert el.display().endswith(units[el.kind]), el.display()
    for name, el in bg.elements.items():
        if el.domain != "electrical" or el.kind not in ("R", "C"):
            continue
        for b in bg.bonds:
            if name in (b.tail, b.head):
                continue
            gap = _distance_to_segment(el.pos, bg.elements[b.tail].pos, bg.elements[b.head].pos)
            assert gap > 0.3, (el.display(), b.tail, b.head, gap)
