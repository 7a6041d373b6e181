"""Command ``energy``: power and energy bookkeeping of one run (figs. 13-15)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pyactuator.analysis.integration import INTEGRATIONS
from pyactuator.cli.common import (
    PLOT_SUFFIXES,
    Progress,
    add_model_args,
    add_wave_args,
    check_outputs,
    model_from_args,
    wave_from_args,
)
from pyactuator.solvers import PORTS, SOLVERS
from pyactuator.spice import BACKENDS

#: Most cells for --integration exact (measured on a 2-core machine, 20 s square drive: analysis 0.8 s at
#: 65 cells, 2.2 s at 130, 24 s and 1.7 GB at 260; 2000 cells would take hours).
MAX_EXACT_CELLS = 300


def register(sub) -> None:
    """Add the command to the CLI."""
    p = sub.add_parser(
        "energy", help="where the energy goes: powers, energies, efficiencies and the energy balance",
        description="Simulate from rest on a grid that contains every breakpoint of the drive and print "
        "the power bookkeeping along the bond graph: peak and mean injected, stored and dissipated "
        "powers per domain, energies over the run and per cycle, maximum efficiencies (fig. 15), where "
        "along the length the power is lost, and the energy-balance residuals.  --json writes the same "
        "summary; --plot writes figs. 13 (power maps), 14 (totals) and 15 (efficiencies).")
    add_model_args(p)
    add_wave_args(p)
    p.add_argument("--solver", choices=[s for s in SOLVERS if s != "nonlinear"], default="native",
                   help="native exact modal solver (default) or ngspice co-simulation (port mse only)")
    p.add_argument("--backend", choices=sorted(BACKENDS), default="pyspice",
                   help="ngspice backend (default pyspice shared library)")
    p.add_argument("--port", choices=PORTS, default="mse",
                   help="coupling port: the paper's modulated effort source (default) or the "
                   "energy-consistent transformer (pyactuator.solvers.transformer)")
    p.add_argument("--integration", choices=INTEGRATIONS, default="auto",
                   help="time integration of the powers (default auto: exact up to 200 states, else mixed); "
                   f"exact is refused above {MAX_EXACT_CELLS} cells (its cost grows about as N^3.4: "
                   "260 cells took 24 s and 1.7 GB here)")
    p.add_argument("--json", metavar="FILE", help="write the summary and balance residuals as JSON")
    p.add_argument("--plot", metavar="DIR", help="write fig13_power_maps.png, fig14_total_power.png, "
                   "fig15_efficiency.png into the folder DIR (created inside an existing folder)")
    p.add_argument("--compare-paper", action="store_true",
                   help="also print this run's numbers beside the paper's section 4.2 values")
    p.set_defaults(func=run_energy)


def run_energy(args: argparse.Namespace) -> int:
    """Run ``pyactuator energy``: simulate, analyse power and energy, print the summary; returns the exit code."""
    import time

    from pyactuator.analysis.energy import analyse, paper_comparison, with_breakpoints
    from pyactuator.errors import ParameterError
    from pyactuator.solvers import make_solver

    if args.plot and Path(args.plot).suffix.lower() in PLOT_SUFFIXES:
        raise ParameterError(f"--plot {args.plot}: --plot takes a folder; it writes fig13_power_maps.png, "
                             "fig14_total_power.png and fig15_efficiency.png in it (give e.g. --plot figs)")
    if args.integration == "exact" and args.cells > MAX_EXACT_CELLS:
        raise ParameterError(f"--integration exact --cells {args.cells}: at most {MAX_EXACT_CELLS} cells (its cost "
                             "grows about as N^3.4: 260 cells took 24 s and 1.7 GB; this run would take hours); "
                             "use --integration mixed or auto")
    check_outputs(args, ("json", "plot"), folders=("plot",))
    model = model_from_args(args)
    nonlinear = [e.name for e in model.effects if not (e.linear and e.has_linear_dynamics)]
    if nonlinear:
        raise ParameterError(f"effect(s) {', '.join(nonlinear)}: the energy bookkeeping needs a linear model "
                             "(linear state equations and readout); drop the non-linear effect(s)")
    wave, t_out = wave_from_args(args)
    if args.port == "tf" and args.solver == "ngspice":
        raise ParameterError("--port tf is one linear system solved natively; use --solver native")
    t = with_breakpoints(t_out, wave)          # the drive is linear between samples
    period = None if args.drive else (1.0 / args.frequency if args.wave in ("square", "sine") else None)
    disc = model.discretise(args.cells, args.layout)
    t0 = time.perf_counter()
    with Progress(f"simulating with {args.solver}, {args.cells} cells, {t.size} output samples"):
        sol = make_solver(disc, solver=args.solver, port=args.port, backend=args.backend).solve(wave, t, fields=True)
    t_sim = time.perf_counter() - t0
    an = analyse(sol, port=args.port, integration=args.integration, wave=wave)
    an.timing["simulation_s"] = t_sim
    print(an.table(period))
    print(f"(simulation {t_sim:.3g} s, analysis {an.timing['total_s']:.3g} s)")
    if args.compare_paper:
        print("\nbeside the paper (section 4.2); tolerance '-' = informational, see docs/energy.md")
        for case, expected, obtained, _tol, passed in paper_comparison(cells=args.cells, coupling=args.coupling,
                                                                      layout=args.layout, analysis=an):
            ob = f"{obtained:.4g}" if isinstance(obtained, float) else str(obtained)
            ex = f"{expected:.4g}" if isinstance(expected, float) else str(expected)
            verdict = "-" if passed is None else ("pass" if passed else "FAIL")
            print(f"  {case}: paper {ex}, model {ob} [{verdict}]")
    if args.json:
        an.to_json(args.json, period)
        print(f"wrote {args.json}")
    if args.plot:
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.energy import (
            efficiencies_plot,
            power_maps_plot,
            total_powers_plot,
        )

        out = Path(args.plot)
        out.mkdir(parents=True, exist_ok=True)
        for plot, name in ((power_maps_plot, "fig13_power_maps.png"), (total_powers_plot, "fig14_total_power.png"),
                           (efficiencies_plot, "fig15_efficiency.png")):
            save_figure(plot(an).flat[0].figure, out / name)
        print(f"wrote fig13_power_maps.png, fig14_total_power.png, fig15_efficiency.png in {out}")
    return 0
