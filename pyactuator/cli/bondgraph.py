"""Command ``bondgraph``: the bond graph of the model as Graphviz DOT text or a drawing."""

from __future__ import annotations

import argparse
from pathlib import Path

from pyactuator.atomic import write_text_atomic
from pyactuator.cli.common import add_model_args, check_outputs, model_from_args

DRAW_SUFFIXES = (".png", ".pdf", ".svg")
#: Most cells of a drawing (N cells give 14 N + 3 elements; 100 cells took 12 s to draw here and the
#: picture is unreadable long before): larger graphs are written as DOT text.
MAX_DRAW_CELLS = 100
#: Most cells of any bond graph: the causality assignment (pyactuator.analysis.bonds) grows faster than
#: N^2 (200 cells: 8 s with --check; 400 cells: more than 2 minutes; 2000 cells: hours).
MAX_CELLS = 250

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
    p.add_argument("--word", action="store_true", help="write the word bond graph (fig. 2) instead "
                   "(takes no model option, --cell or --check)")
    p.add_argument("--cell", type=int, metavar="K", help="only the elementary cell K (figs. 4-6), 0 .. N-1")
    p.add_argument("--domain", choices=["electrochemical", "mechanical", "coupled"], default=None,
                   help="with --cell: which part of the cell (default coupled, fig. 6)")
    p.add_argument("--check", action="store_true",
                   help="derive the state equations from the graph and compare with the model's (linear "
                   "models only)")
    p.add_argument("--out", "-o", required=True, metavar="FILE",
                   help=f"FILE.dot, or a drawing FILE.png, FILE.pdf or FILE.svg (drawings: at most {MAX_DRAW_CELLS} "
                   f"cells, 14 N + 3 elements; write larger graphs as .dot). At most {MAX_CELLS} cells in all: "
                   "assigning the causality takes 8 s at 200 cells and minutes beyond")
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

    _check_options(args)
    check_outputs(args, ("out",), suffixes={"out": (".dot", *DRAW_SUFFIXES)})
    out = Path(args.out)
    suffix = out.suffix.lower()
    if args.word:
        bg = word_bond_graph()
    else:
        model = model_from_args(args)
        _check_model(args, model)
        disc = model.discretise(args.cells, args.layout)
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
            bg = cell_bond_graph(disc, args.cell, args.domain or "coupled", args.port)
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


def _check_options(args) -> None:
    """Refuse contradictory or ignored options and sizes that would run for minutes (exit 2)."""
    from pyactuator.errors import ParameterError

    if args.word:
        given = [o for o, v in (("--preset", args.preset), ("--params", args.params), ("--cell", args.cell is not None),
                                ("--check", args.check), ("--domain", args.domain), ("--set", args.set),
                                ("--add", args.add), ("--cells", args.cells != 10)) if v]
        if given:
            raise ParameterError(f"--word writes the word bond graph (fig. 2), which has no cells or model: "
                                 f"drop {', '.join(given)}")
        return
    if not (args.preset or args.params):
        raise ParameterError("give the sample: --preset NAME or --params FILE (or --word)")
    if args.domain is not None and args.cell is None:
        raise ParameterError(f"--domain {args.domain} selects a part of one cell: give --cell K too")
    if args.cell is not None and not 0 <= args.cell < args.cells:
        raise ParameterError(f"--cell {args.cell}: must be in 0 .. {args.cells - 1} (--cells {args.cells})")
    drawing = Path(args.out).suffix.lower() in DRAW_SUFFIXES
    if drawing and args.cell is None and args.cells > MAX_DRAW_CELLS:
        raise ParameterError(f"--cells {args.cells} --out {args.out}: a drawing of {14 * args.cells + 3} elements "
                             f"would take minutes and be unreadable; drawings take at most {MAX_DRAW_CELLS} cells: "
                             "write FILE.dot instead (or draw one cell with --cell K)")
    if args.cells > MAX_CELLS:
        raise ParameterError(f"--cells {args.cells}: the bond graph takes at most {MAX_CELLS} cells (assigning the "
                             "causality grows faster than N^2: 8 s at 200 cells, more than 2 minutes at 400)")


def _check_model(args, model) -> None:
    """The bond graph holds linear elements: refuse effects with non-linear dynamics, naming the fix;
    say so for an effect that only makes the readout non-linear (large_deflection)."""
    from pyactuator.errors import ParameterError

    nonlinear = [e.name for e in model.effects if not e.has_linear_dynamics]
    if nonlinear:
        raise ParameterError(f"effect(s) {', '.join(nonlinear)}: non-linear dynamics, and the bond graph holds "
                             f"linear elements only; drop {'it' if len(nonlinear) == 1 else 'them'} (--drop, or "
                             "without --add)")
    readout = [e.name for e in model.effects if not e.linear]
    if readout:
        print(f"note: {', '.join(readout)} makes only the displacement readout non-linear; the graph"
              f"{' and --check' if args.check else ''} show the linear dynamics, without it")
