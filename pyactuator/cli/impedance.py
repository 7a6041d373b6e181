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

#: Most frequencies one spectrum may have: 1e5 log-spaced points over 12 decades are ~8000 per
#: decade, far finer than any measured spectrum; more only cost memory (cells x points complex
#: arrays), time and a CSV of tens of MB.
MAX_POINTS = 100_000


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
                   help=f"number of frequencies, log-spaced, both ends included (default 61: 10 per decade; "
                   f"at most {MAX_POINTS})")
    p.add_argument("--solver", choices=FREQUENCY_SOLVERS, default="native",
                   help="native (default, exact) or ngspice (.ac analysis of the netlist)")
    p.add_argument("--port", choices=PORTS, default="mse",
                   help="coupling port: mse (the paper's modulated source, default) or tf (energy-consistent "
                   "transformer: the beam's motion feeds back into Z; native only)")
    p.add_argument("--sensor-time", type=nonneg_float, default=None, metavar="S",
                   help="first-order lag of the displacement sensor applied to the tip columns [s] (default 0: "
                   "none, or the parameter file's [instrument] sensor_time_s, as fit and compare use it)")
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
    if args.points > MAX_POINTS:
        raise ParameterError(f"--points {args.points}: at most {MAX_POINTS} frequencies (about 8000 per decade "
                             f"over 12 decades, finer than any measured spectrum; the memory grows as cells x "
                             f"points and the CSV by ~100 bytes a point)")
    if not args.fmax > args.fmin:
        raise ParameterError(f"--fmax {args.fmax!r} must be above --fmin {args.fmin!r} [Hz]")
    return log_frequencies(args.fmin, args.fmax, args.points)


def spectrum_memory_bytes(cells: int, points: int, port: str = "mse") -> int:
    """Conservative peak memory [bytes] of one spectrum: the state matrices
    (:func:`pyactuator.cli.common.estimate_memory_bytes`) plus four complex (points x cells) arrays
    (modal coordinates, mode factors and their products; measured 3.3 such arrays at N = 300, 20000
    points); port ``tf`` adds three complex n x n matrices per frequency solve (n the state size)."""
    from pyactuator.cli.common import estimate_memory_bytes

    n = int(cells) + 2 * (max(int(cells), 2) + 1)
    extra = 3 * 16 * n * n if port == "tf" else 0
    return estimate_memory_bytes(cells) + 4 * 16 * int(points) * int(cells) + extra


def check_spectrum_memory(cells: int, points: int, port: str = "mse") -> None:
    """Refuse, before building anything, a spectrum whose estimate exceeds 80 % of the available
    memory, naming --cells and --points (cells x frequencies)."""
    from pyactuator.cli.common import available_memory_bytes

    need, have = spectrum_memory_bytes(cells, points, port), int(0.8 * available_memory_bytes())
    if need <= have:
        return
    fits = [n for n in (20000, 10000, 5000, 3000, 2000, 1000, 500, 200, 100, 50, 20, 10, 5, 2, 1)
            if spectrum_memory_bytes(n, points, port) <= have]
    advice = f"use --cells {fits[0]} or fewer, or fewer --points" if fits else "use fewer --points"
    raise ParameterError(f"--cells {cells} with --points {points}: the spectrum would need about "
                         f"{need / 2**30:.3g} GiB ({cells} cells x {points} frequencies, complex, plus the state "
                         f"matrices), more than the {have / 2**30:.3g} GiB this machine can give (80 % of the "
                         f"memory available); {advice} (the model converges as 1/N^2: docs/model.md)")


def sensor_time_from_args(args) -> float:
    """The displacement sensor lag [s]: --sensor-time, else the parameter file's ``[instrument]``
    ``sensor_time_s`` (read and checked as fit and compare read it), else 0."""
    from pyactuator.cli.common import instrument_from_args

    return float(instrument_from_args(args).sensor_time_s)


def run_impedance(args: argparse.Namespace) -> int:
    """Run ``pyactuator impedance``: compute, write the CSV (and plot); returns the exit code."""
    check_outputs(args, names=("out", "plot"), suffixes={"out": (".csv",)})
    from pyactuator.io.impedance_csv import write_impedance_csv
    from pyactuator.solvers.frequency import frequency_response

    f = frequencies_from_args(args)
    check_spectrum_memory(args.cells, f.size, args.port)
    model = model_from_args(args)
    sensor_time_s = sensor_time_from_args(args)
    resp = frequency_response(model, f, args.cells, args.layout, args.solver, backend=args.backend,
                              sensor_time_s=sensor_time_s, port=args.port)
    write_impedance_csv(args.out, resp, resp.meta)
    lag = f", sensor lag {sensor_time_s:g} s on the tip" if sensor_time_s > 0 else ""
    print(f"wrote {args.out}: {f.size} frequencies {f[0]:.4g} .. {f[-1]:.4g} Hz ({resp.solver}, {resp.cells} cells"
          f"{lag})")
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
