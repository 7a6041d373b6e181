"""Commands ``simulate``, ``netlist`` and ``presets``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from pyactuator.cli.common import (
    Progress,
    add_model_args,
    add_wave_args,
    check_memory,
    check_outputs,
    model_from_args,
    wave_from_args,
)
from pyactuator.errors import ParameterError

PAPER_NETLISTS = {
    "paper-9375x2000x200_N10.cir": "paper-9375x2000x200",
    "paper-10000x3000x200_N10.cir": "paper-10000x3000x200",
}

from pyactuator.solvers import SOLVERS  # noqa: E402
from pyactuator.spice import BACKENDS  # noqa: E402


def register(sub) -> None:
    """Add the commands to the CLI."""
    p = sub.add_parser("simulate", help="simulate an actuator and write the result CSV",
                       description="Simulate from rest and write time, voltage, clamp current and tip "
                       "displacement as the result CSV of docs/formats.md.  The rows are the uniform grid "
                       "plus every breakpoint of a piecewise-linear drive (square, step: the start and end "
                       "of each ramp), with `# drive_hold = linear`, so the voltage column read back "
                       "linearly is exactly the drive that was simulated.")
    add_model_args(p)
    add_wave_args(p)
    p.add_argument("--solver", choices=SOLVERS, default="native",
                   help="native (default: exact modal, the non-linear integrator when an effect needs it), "
                   "nonlinear (force the integrator, also for a linear model: the result's solver is "
                   "nonlinear-radau) or ngspice co-simulation")
    p.add_argument("--backend", choices=sorted(BACKENDS), default="pyspice",
                   help="ngspice backend (default pyspice shared library)")
    p.add_argument("--out", "-o", required=True, metavar="FILE.csv", help="result CSV")
    p.add_argument("--at", metavar="X_M", type=float, action="append", default=[],
                   help="also write displacement_m@X at X metres from the clamp (repeatable)")
    p.add_argument("--fields", metavar="FILE.npz", help="also save every field (lossless .npz)")
    p.add_argument("--plot", metavar="FILE.png", help="plot voltage, current and tip displacement")
    p.set_defaults(func=run_simulate)

    n = sub.add_parser("netlist", help="write a self-contained ngspice netlist (.cir) or a library element (.lib)",
                       description="Write the N-cell ladder with the drive, a transient analysis and a "
                       ".control block that saves the clamp current and every cell's charge; run it "
                       "with `ngspice -b FILE.cir` (results in FILE.out.txt).  --dialect spice3: plain "
                       ".tran and .print instead.  --subckt NAME: the actuator as a SPICE library element "
                       "`.subckt NAME clamp ret tip` (V(tip) = tip displacement, 1 V = 1 um); docs/netlist.md.")
    add_model_args(n, effects=True, required=False)
    add_wave_args(n)
    n.add_argument("--out", "-o", metavar="FILE.cir", help="netlist file to write")
    n.add_argument("--refresh-paper", metavar="DIR",
                   help="instead, (re)write the paper samples' netlists (N = 10) into DIR")
    n.add_argument("--dialect", choices=("ngspice", "spice3"), default="ngspice",
                   help="deck dialect: ngspice (default: .control block, wrdata) or spice3 (plain .tran and "
                   ".print, no .control); see docs/netlist.md")
    n.add_argument("--subckt", metavar="NAME",
                   help="instead, write the library element `.subckt NAME clamp ret tip` (V(tip) = tip "
                   "displacement, 1 V = 1 um; standard R, C, L, E, G elements) to --out FILE.lib")
    n.add_argument("--modes", metavar="K", type=int,
                   help="with --subckt: keep the lowest K beam modes dynamically (default: those below 10x the first)")
    n.add_argument("--mode-cutoff", metavar="HZ", type=float,
                   help="with --subckt: keep the beam modes below HZ dynamically")
    n.set_defaults(func=run_netlist)

    pr = sub.add_parser("presets", help="list the built-in parameter sets",
                        description="List the built-in parameter sets (paper Table 1 and fig. 12).")
    pr.add_argument("--show", metavar="NAME", help="print one preset as TOML")
    pr.set_defaults(func=run_presets)


def run_simulate(args: argparse.Namespace) -> int:
    """Run ``pyactuator simulate``: simulate and write the result CSV (and plot); returns the exit code."""
    check_outputs(args, suffixes={"out": (".csv",)})
    from pyactuator.simulation import Simulation, output_grid_with_breakpoints

    model = model_from_args(args)
    length_m = model.params.geometry.length_m
    for x in args.at:
        if not (math.isfinite(x) and 0 <= x <= length_m):
            raise ParameterError(f"--at {x:g}: outside the beam; allowed 0 <= X_M <= {length_m:.6g} m (the sample "
                                 "length, positions in metres from the clamp)")
    wave, t_s = wave_from_args(args)
    sim = Simulation(model, args.cells, args.solver, layout=args.layout, backend=args.backend)
    fields = True if (args.at or args.fields) else "auto"
    t_out = output_grid_with_breakpoints(wave, t_s)
    check_memory(args.cells, t_out.size if fields is True else 0)
    solver = sim.solver
    if args.solver == "nonlinear":              # really integrate, even when the modal solver would be exact
        from pyactuator.solvers import make_solver

        solver = make_solver(sim.discretisation, solver="nonlinear", options={"method": "ivp"})
    with Progress(f"simulating with {args.solver}, {args.cells} cells, {t_out.size} output samples"):
        sol = solver.solve(wave, t_out, fields=fields)
    _warn_large_deflection(sol, model)
    sol.meta["drive_hold"] = "linear"
    sol.to_csv(args.out, displacement_at_m=args.at)
    print(f"wrote {args.out}: {sol.t_s.size} samples, peak current {abs(sol.current_A).max() * 1e3:.4g} mA, "
          f"tip displacement {sol.tip_displacement_m.min() * 1e6:.4g} .. {sol.tip_displacement_m.max() * 1e6:.4g} um "
          f"({sol.solver}, {args.cells} cells)")
    if args.fields:
        sol.save(args.fields)
        print(f"wrote {args.fields}")
    if args.plot:
        from pyactuator.plotting import plot_signals, save_figure

        save_figure(plot_signals(sol)[0].figure, args.plot)
        print(f"wrote {args.plot}")
    return 0


#: Largest tip deflection, as a share of the length, inside the small-deflection beam model.
SMALL_DEFLECTION_SHARE = 0.1


def _warn_large_deflection(sol, model) -> None:
    """Warn (stderr) when the tip moves more than 10 % of the length without the large_deflection effect."""
    if "large_deflection" in [getattr(e, "name", e) for e in model.effects]:
        return
    length_m = model.params.geometry.length_m
    tip = float(np.nanmax(np.abs(sol.tip_displacement_m)))
    if tip > SMALL_DEFLECTION_SHARE * length_m:
        print(f"pyactuator simulate: warning: the tip moves up to {tip * 1e3:.3g} mm on a {length_m * 1e3:.3g} mm "
              f"beam ({tip / length_m:.0%} of the length), beyond the small-deflection beam model (valid to about "
              f"{SMALL_DEFLECTION_SHARE:.0%}); add --add large_deflection", file=sys.stderr)


def paper_netlist(filename: str) -> str:
    """Text of one of the netlists kept in ``netlists/`` (paper samples, N = 10, +/-1.5 V 0.1 Hz)."""
    from pyactuator.model.circuit import build_circuit
    from pyactuator.model.parameters import preset
    from pyactuator.model.waveforms import SquareWave
    from pyactuator.spice.netlist import standalone_netlist

    ckt = build_circuit(preset(PAPER_NETLISTS[filename]), 10)
    return standalone_netlist(ckt, SquareWave(1.5, 0.1), 20.0, 1e-3, Path(filename).stem + ".out.txt")


#: Text of a standalone netlist per cell [bytes] (measured 100-120 B; 100000 cells: 10 MB in 1.4 s).
NETLIST_BYTES_PER_CELL = 130
#: Largest standalone netlist written [bytes] (about 8 million cells).
MAX_NETLIST_BYTES = 1 << 30
#: The wave options and their defaults (a value other than the default means the option was given).
WAVE_DEFAULTS = {"wave": "square", "amplitude": 1.5, "frequency": 0.1, "offset": 0.0, "rise_time": 1e-4,
                 "drive": None, "duration": None, "step": None}
#: The model options and their defaults.
MODEL_DEFAULTS = {"preset": None, "params": None, "set": [], "cells": 10, "layout": "centred",
                  "coupling": "curvature", "add": [], "drop": []}


def _given(args, defaults: dict) -> list[str]:
    """The options of ``defaults`` that ``args`` sets to something else, as the user types them."""
    return ["--" + k.replace("_", "-") for k, v in defaults.items() if getattr(args, k, v) != v]


def _check_netlist_options(args) -> None:
    """Refuse option combinations of ``netlist`` where one option would be silently ignored (exit 2)."""
    if args.refresh_paper is not None:
        extra = _given(args, {**MODEL_DEFAULTS, **WAVE_DEFAULTS, "out": None, "subckt": None, "dialect": "ngspice",
                              "modes": None, "mode_cutoff": None})
        if extra:
            raise ParameterError(f"--refresh-paper writes the two paper netlists (N = 10, +/-1.5 V 0.1 Hz square) "
                                 f"and takes no other option; drop {', '.join(extra)}")
        return
    if not args.out:
        raise ParameterError("--out FILE.cir is required (or --refresh-paper DIR)")
    if args.subckt is None:
        if args.modes is not None or args.mode_cutoff is not None:
            raise ParameterError("--modes / --mode-cutoff apply to the library element only (give --subckt NAME)")
        return
    if args.modes is not None and args.mode_cutoff is not None:
        raise ParameterError(f"--modes {args.modes} and --mode-cutoff {args.mode_cutoff:g}: give one of them")
    if args.modes is not None and args.modes < 0:
        raise ParameterError(f"--modes {args.modes}: must be an integer >= 0 (beam modes kept dynamically)")
    if args.mode_cutoff is not None and not (math.isfinite(args.mode_cutoff) and args.mode_cutoff > 0):
        raise ParameterError(f"--mode-cutoff {args.mode_cutoff:g}: must be a finite frequency > 0 Hz")
    extra = _given(args, {**WAVE_DEFAULTS, "dialect": "ngspice"})
    if extra:
        raise ParameterError(f"--subckt {args.subckt} writes a library element without a drive or analysis; "
                             f"{', '.join(extra)} would be ignored: drop {'it' if len(extra) == 1 else 'them'}")


def _refresh_paper(args) -> int:
    check_outputs(args, names=("refresh_paper",), folders=("refresh_paper",))
    from pyactuator.atomic import write_text_atomic

    out = Path(args.refresh_paper)
    out.mkdir(exist_ok=True)
    for name in PAPER_NETLISTS:
        write_text_atomic(out / name, paper_netlist(name))
        print(f"wrote {out / name}")
    return 0


def _library(args, disc, out: Path) -> int:
    from pyactuator.spice.library import library_text
    from pyactuator.spice.netlist import write_netlist

    try:
        text = library_text(disc, args.subckt, modes=args.modes, cutoff_Hz=args.mode_cutoff)
    except ParameterError as exc:
        msg = str(exc)
        for prefix, option in (("modes = ", "--modes "), ("subckt name ", "--subckt ")):
            if msg.startswith(prefix):
                msg = option + msg[len(prefix):]
        raise ParameterError(msg) from None
    write_netlist(out, text)
    print(f"wrote {out}: .subckt {args.subckt} clamp ret tip ({args.cells} cells; V(tip) in um)")
    return 0


def run_netlist(args: argparse.Namespace) -> int:
    """Run ``pyactuator netlist``: write a standalone netlist (or refresh netlists/); returns the exit code."""
    from pyactuator.spice.library import check_subckt_name
    from pyactuator.spice.netlist import standalone_netlist, write_netlist

    _check_netlist_options(args)
    if args.refresh_paper is not None:
        return _refresh_paper(args)
    if args.subckt is not None:
        check_subckt_name(args.subckt, "--subckt ")
    check_outputs(args, names=("out",))
    size = NETLIST_BYTES_PER_CELL * args.cells
    if args.subckt is None and size > MAX_NETLIST_BYTES:
        raise ParameterError(f"--cells {args.cells}: the netlist would be about {size / 2**30:.3g} GiB of text, more "
                             f"than the {MAX_NETLIST_BYTES / 2**30:g} GiB written at most; use --cells "
                             f"{MAX_NETLIST_BYTES // NETLIST_BYTES_PER_CELL} or fewer (the model converges as 1/N^2: "
                             "docs/model.md)")
    model = model_from_args(args, memory=args.subckt is not None)   # the library element diagonalises the beam
    disc = model.discretise(args.cells, args.layout)
    out = Path(args.out)
    if args.subckt is not None:
        return _library(args, disc, out)
    wave, t_s = wave_from_args(args)
    text = standalone_netlist(disc.circuit, wave, float(t_s[-1]), float(t_s[1] - t_s[0]), out.stem + ".out.txt",
                              dialect=args.dialect)
    write_netlist(out, text)
    where = f"-> {out.stem}.out.txt" if args.dialect == "ngspice" else "(prints the table)"
    print(f"wrote {out} ({args.cells} cells, {args.dialect}); run: ngspice -b {out}  {where}")
    return 0


def run_presets(args: argparse.Namespace) -> int:
    """Run ``pyactuator presets``: list the presets or print one as TOML; returns the exit code."""
    from pyactuator.model.parameters import preset, preset_names

    if args.show:
        sys.stdout.write(preset(args.show).to_toml())
        return 0
    for name in preset_names():
        g = preset(name).geometry
        print(f"{name:34s} {g.length_m * 1e6:.0f} x {g.width_m * 1e6:.0f} x {g.thickness_m * 1e6:.0f} um")
    return 0
