"""Drawing of a bond graph (:class:`pyactuator.analysis.bonds.BondGraph`) with matplotlib (no Graphviz).

:func:`bond_graph_plot` draws the bonds as half arrows (one line per bond plus its barb, and a
causal stroke when assigned), the modulating signals as dashed arrows and the element labels at
the positions of the layout; it returns the axes, and the caller saves the figure
(:func:`pyactuator.plotting.save_figure`).
"""

from __future__ import annotations

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.plotting.figures import pyplot

__all__ = ["bond_graph_plot", "DOMAIN_COLOURS"]

#: Colour of the bonds and junction labels of each domain.
DOMAIN_COLOURS = {"electrical": "tab:blue", "mechanical": "tab:green", "coupling": "tab:purple"}

_GAP = 0.28          # distance kept between a bond's end and the element label (drawing units)


def _positions(bg) -> dict[str, tuple]:
    """Layout position of every element and signal; refuses a graph with an unplaced element."""
    pos = {n: e.pos for n, e in bg.elements.items() if e.pos is not None}
    pos.update({n: s.pos for n, s in bg.signals.items() if s.pos is not None})
    if len(pos) < len(bg.elements):
        raise ParameterError("bond_graph_plot: every element needs a layout position (pos)")
    return pos


def _signal_arrow(ax, p0, p1, gap) -> None:
    """Dashed grey arrow from ``p0`` to ``p1`` (a signal bond: no power)."""
    p0, p1 = np.array(p0, float), np.array(p1, float)
    d = p1 - p0
    L = np.hypot(*d)
    if L == 0:
        return
    u = d / L
    ax.annotate("", xy=p1 - gap * u, xytext=p0 + gap * u,
                arrowprops=dict(arrowstyle="->", ls="--", color="gray", lw=0.6))


def _draw_bond(ax, bg, b, pos, fontsize: float) -> None:
    """One bond: line, half arrow at the head, causal stroke, and effort / flow for word graphs."""
    p0, p1 = np.array(pos[b.tail], float), np.array(pos[b.head], float)
    d = p1 - p0
    L = np.hypot(*d)
    if L == 0:
        return
    u = d / L
    tail, head = bg.elements[b.tail], bg.elements[b.head]
    g0 = 1.2 if tail.kind == "word" else (0.6 if bg.is_word else _GAP)
    g1 = 1.2 if head.kind == "word" else _GAP
    a, c = p0 + g0 * u, p1 - g1 * u
    col = DOMAIN_COLOURS.get(head.domain, "k") if tail.domain == head.domain else "tab:purple"
    ax.plot([a[0], c[0]], [a[1], c[1]], "-", color=col, lw=0.8)
    nrm = np.array([-u[1], u[0]])
    barb = c - 0.18 * u + 0.12 * nrm                    # half arrow on one side
    ax.plot([c[0], barb[0]], [c[1], barb[1]], "-", color=col, lw=0.8)
    if b.causality in ("head", "tail"):
        e = c if b.causality == "head" else a
        s0, s1 = e - 0.12 * nrm, e + 0.12 * nrm
        ax.plot([s0[0], s1[0]], [s0[1], s1[1]], "-", color=col, lw=1.2)
    if bg.is_word and (b.effort or b.flow):            # effort above the bond, flow below
        mid = 0.5 * (a + c)
        ax.text(mid[0], mid[1] + 0.3, b.effort, fontsize=fontsize + 1, ha="center", va="bottom")
        ax.text(mid[0], mid[1] - 0.3, b.flow, fontsize=fontsize + 1, ha="center", va="top")


def _draw_labels(ax, bg, fontsize: float) -> None:
    """Element labels (junctions coloured by domain, word subsystems boxed) and lag blocks."""
    for el in bg.elements.values():
        # a white ground under every label: bonds that pass behind it do not cross its text
        box = (dict(boxstyle="round,pad=0.3", fc="white", ec="k") if el.kind == "word" else
               dict(boxstyle="round,pad=0.08", fc="white", ec="none", alpha=0.9))
        ax.text(el.pos[0], el.pos[1], el.display(), fontsize=fontsize if el.kind != "word" else fontsize + 3,
                ha="center", va="center", color=DOMAIN_COLOURS.get(el.domain, "k") if el.kind in ("0", "1") else "k",
                bbox=box, zorder=3)
    for s in bg.signals.values():
        ax.text(s.pos[0], s.pos[1], f"lag\n{s.tau_s:.2g} s", fontsize=fontsize, ha="center", va="center",
                bbox=dict(boxstyle="square,pad=0.2", fc="white", ec="gray", ls="--"))


def bond_graph_plot(bg, ax=None, fontsize: float = 6.5):
    """Draw the bond graph ``bg`` into ``ax`` (None: a new figure sized to the layout); returns the axes.

    Every bond is two line segments (the bond and its half-arrow barb) plus a third for its
    causal stroke when assigned; every element and lag block is one text label; signal bonds
    are dashed annotations.  Positions are in drawing units (``Element.pos``).
    """
    pos = _positions(bg)
    xs = np.array([p[0] for p in pos.values()])
    ys = np.array([p[1] for p in pos.values()])
    if ax is None:
        w = max(6.0, 0.55 * (xs.max() - xs.min() + 2))
        h = max(3.0, 0.55 * (ys.max() - ys.min() + 2))
        scale = min(1.0, 60.0 / max(w, h))
        _, ax = pyplot().subplots(figsize=(w * scale, h * scale))
    for b in bg.bonds:
        _draw_bond(ax, bg, b, pos, fontsize)
    for el in bg.elements.values():
        for src in el.modulation:
            if src in pos:
                _signal_arrow(ax, pos[src], el.pos, _GAP)
    for s in bg.signals.values():
        for src in s.inputs:
            if src in pos:
                _signal_arrow(ax, pos[src], s.pos, _GAP)
    _draw_labels(ax, bg, fontsize)
    ax.set_title(bg.title, fontsize=fontsize + 3)
    ax.set_aspect("equal")
    ax.set_xlim(xs.min() - 1, xs.max() + 1)
    ax.set_ylim(ys.min() - 1, ys.max() + 1)
    ax.axis("off")
    return ax
