"""Command ``impedance``: clamp impedance Z(f) and tip displacement per volt, CSV and plot."""

from __future__ import annotations

import argparse

import numpy as np

from pyactuator.cli.common import (
    add_model_args,
    check_outputs,
    model_from_args,
    nonneg_float,
    positive_float,
    positive_int,
)
from pyactuator.errors import ParameterError
from pyactuator.solvers import PORTS
from pyactuator.solvers.frequency import FREQUENCY_SOLVERS
from pyactuator.spice import BACKENDS


def register(sub) -> None:
    """Add the command to the CLI."""
    p = sub.add_parser(
        "impedance", help="impedance spectrum Z(f) and tip displacement per volt (CSV, Nyquist/Bode plot)",
        description="Small-signal frequency response of the linear model: the impedance V / I at the clamp "
        "and the tip displacement per volt at --points frequencies spaced evenly in log from --fmin to --fmax, "
        "written as the impedance CSV of docs/formats.md.  native: exact linear algebra on the state "
        "equations the native solver steps (every linear effect); ngspice: the .ac analysis of the same "
        "netlist, the cell charges carried through the same beam.  Non-linear effects are refused.")
    add_model_args(p)
    p.add_argument("--fmin", type=positive_float, default=1e-3, metavar="HZ",
                   help="lowest frequency [Hz] (default 1e-3)")
    p.add_argument("--fmax", type=positive_float, default=1e3, metavar="HZ",
                   help="highest frequency [Hz] (default 1e3)")
    p.add_argument("--points", type=positive_int, default=61, metavar="K",
                   help="number of frequencies, log-spaced, both ends included (default 61: 10 per decade)")
    p.add_argument("--solver", choices=FREQUENCY_SOLVERS, default="native",
                   help="native (default, exact) or ngspice (.ac analysis of the netlist)")
    p.add_argument("--port", choices=PORTS, default="mse",
                   help="coupling port: mse (the paper's modulated source, default) or tf (energy-consistent "
                   "transformer: the beam's motion feeds back into Z; native only)")
    p.add_argument("--sensor-time", type=nonneg_float, default=0.0, metavar="S",
                   help="first-order displacement sensor lag applied to the tip columns [s] (default 0: none)")
    p.add_argument("--backend", choices=sorted(BACKENDS), default="subprocess",
                   help="ngspice backend for --solver ngspice (default subprocess: ngspice -b)")
    p.add_argument("--out", "-o", required=True, metavar="Z.csv", help="impedance CSV to write")
    p.add_argument("--plot", metavar="Z.png", help="also draw Nyquist and Bode diagrams")
    p.set_defaults(func=run_impedance)


def frequencies_from_args(args) -> np.ndarray:
    """The --points frequencies from --fmin to --fmax [Hz]; ParameterError names the option at fault."""
    from pyactuator.solvers.frequency import log_frequencies

    if args.points < 2:
        raise ParameterError(f"--points {args.points}: need at least 2 frequencies")
    if not args.fmax > args.fmin:
        raise ParameterError(f"--fmax {args.fmax!r} must be above --fmin {args.fmin!r} [Hz]")
    return log_frequencies(args.fmin, args.fmax, args.points)


def run_impedance(args: argparse.Namespace) -> int:
    """Run ``pyactuator impedance``: compute, write the CSV (and plot); returns the exit code."""
    check_outputs(args, names=("out", "plot"), suffixes={"out": (".csv",)})
    from pyactuator.io.impedance_csv import write_impedance_csv
    from pyactuator.solvers.frequency import frequency_response

    f = frequencies_from_args(args)
    model = model_from_args(args)
    resp = frequency_response(model, f, args.cells, args.layout, args.solver, backend=args.backend,
                              sensor_time_s=args.sensor_time, port=args.port)
    write_impedance_csv(args.out, resp, resp.meta)
    print(f"wrote {args.out}: {f.size} frequencies {f[0]:.4g} .. {f[-1]:.4g} Hz ({resp.solver}, {resp.cells} cells)")
    print("  " + summary(resp))
    if args.plot:
        from pyactuator.plotting.figures import save_figure
        from pyactuator.plotting.impedance import impedance_plot

        save_figure(impedance_plot(resp)[0].figure, args.plot)
        print(f"wrote {args.plot}")
    return 0


def summary(resp) -> str:
    """One line: |Z| at both ends, |tip / V| at the lowest frequency and its peak."""
    z, tip, f = resp.impedance_ohm, resp.tip_per_volt_m_V, resp.frequency_Hz
    k = int(np.argmax(np.abs(tip)))
    return (f"|Z| {abs(z[0]):.4g} ohm at {f[0]:.4g} Hz, {abs(z[-1]):.4g} ohm at {f[-1]:.4g} Hz; "
            f"|tip/V| {abs(tip[0]) * 1e6:.4g} um/V at {f[0]:.4g} Hz, peak {abs(tip[k]) * 1e6:.4g} um/V "
            f"at {f[k]:.4g} Hz")
