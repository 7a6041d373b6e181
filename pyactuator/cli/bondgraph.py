"""Command ``bondgraph``: the bond graph of the model as Graphviz DOT text or a drawing."""

from __future__ import annotations

import argparse
from pathlib import Path

from pyactuator.atomic import write_text_atomic
from pyactuator.cli.common import add_model_args, check_outputs, model_from_args

DRAW_SUFFIXES = (".png", ".pdf", ".svg")

from pyactuator.solvers import PORTS  # noqa: E402


def register(sub) -> None:
    """Add the command to the CLI."""
    p = sub.add_parser(
        "bondgraph", help="write the model's bond graph (DOT text, or a PNG/PDF/SVG drawing)",
        description="Assemble the bond graph of the N-cell model (paper figs. 2, 4-6: electrochemical ladder, "
        "finite-difference beam, coupling) and write it as Graphviz DOT text (FILE.dot; render with "
        "`neato -n2 -Tpng` to keep the layout) or draw it with matplotlib (FILE.png / .pdf / .svg). "
        "--check derives the state equations from the graph and compares them with the simulated ones.")
    add_model_args(p, required=False)
    p.add_argument("--port", choices=PORTS, default="mse",
                   help="coupling port: modulated effort source (the paper, default) or transformer")
    p.add_argument("--word", action="store_true", help="write the word bond graph (fig. 2) instead")
    p.add_argument("--cell", type=int, metavar="K", help="only the elementary cell K (figs. 4-6)")
    p.add_argument("--domain", choices=["electrochemical", "mechanical", "coupled"], default="coupled",
                   help="with --cell: which part of the cell (default coupled, fig. 6)")
    p.add_argument("--check", action="store_true",
                   help="derive the state equations from the graph and compare with the model's")
    p.add_argument("--out", "-o", required=True, metavar="FILE", help="FILE.dot, FILE.png, FILE.pdf or FILE.svg")
    p.set_defaults(func=run_bondgraph)


def run_bondgraph(args: argparse.Namespace) -> int:
    """Run ``pyactuator bondgraph``: write the bond graph as DOT or PNG; returns the exit code."""
    import numpy as np

    from pyactuator.analysis.bondgraph import (
        build_bond_graph,
        cell_bond_graph,
        energy_coordinates,
        word_bond_graph,
    )
    from pyactuator.errors import ParameterError

    check_outputs(args, ("out",), suffixes={"out": (".dot", *DRAW_SUFFIXES)})
    out = Path(args.out)
    suffix = out.suffix.lower()
    if args.word:
        bg = word_bond_graph()
    else:
        if not (args.preset or args.params):
            raise ParameterError("give the sample: --preset NAME or --params FILE (or --word)")
        disc = model_from_args(args).discretise(args.cells, args.layout)
        full = build_bond_graph(disc, args.port)
        causal = full.assign_causality()
        if args.check:
            eq = full.equations()
            if args.port == "tf":
                from pyactuator.solvers.transformer import tf_state_space

                A, B, _ = tf_state_space(disc)
            else:
                A, B, _ = disc.state_space()
            T = energy_coordinates(disc, args.port)
            At = T @ A @ np.linalg.inv(T)
            Bt = T @ B
            scale = np.maximum(np.max(np.abs(At), axis=1), 1e-300)
            errA = float(np.max(np.abs(eq.A - At) / scale[:, None]))
            errB = float(np.max(np.abs(eq.B[:, 0] - Bt) / np.maximum(np.max(np.abs(Bt)), 1e-300)))
            print(f"state equations from the bond graph: {len(eq.states)} states; max row-relative difference "
                  f"from the model's: A {errA:.3g}, B {errB:.3g}; storage in derivative causality: "
                  f"{', '.join(causal['derivative']) or 'none'}")
        if args.cell is not None:
            bg = cell_bond_graph(disc, args.cell, args.domain, args.port)
            # keep the causal strokes of the full graph
            strokes = {(b.tail, b.head): b.causality for b in full.bonds}
            for b in bg.bonds:
                b.causality = strokes.get((b.tail, b.head))
        else:
            bg = full
    if suffix == ".dot":
        write_text_atomic(out, bg.to_dot())
    else:
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.bondgraph import bond_graph_plot

        save_figure(bond_graph_plot(bg).figure, out)
    n_el = len(bg.elements)
    print(f"wrote {out}: {n_el} elements, {len(bg.bonds)} bonds ({bg.title})")
    return 0
