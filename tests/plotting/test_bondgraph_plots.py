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
