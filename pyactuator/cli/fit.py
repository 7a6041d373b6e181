"""Command ``fit``: least-squares fit of the full model to one or several measurement CSVs
and impedance spectra (jointly)."""

from __future__ import annotations

import argparse
import sys
import time

from pyactuator.cli.common import (
    add_instrument_args,
    add_model_args,
    check_outputs,
    instrument_from_args,
    model_from_args,
    positive_float,
    positive_int,
    read_records,
    write_params,
)
from pyactuator.errors import ParameterError
from pyactuator.io.jsonout import write_json


def register(sub) -> None:
    """Add the ``fit`` command to the CLI."""
    p = sub.add_parser(
        "fit", help="fit model parameters to measurements (current and displacement)",
        description="Fit chosen parameters of the model to one or several measurement CSVs jointly "
        "(docs/formats.md: time_s, voltage_V, current_A, tip_displacement_m, displacement_m@X). The "
        "measured voltage drives the native solver from rest at t = 0; residuals are weighted by each "
        "channel's noise (estimated from the data); parameters are fitted in log space within "
        "[1e-3, 1e3] x their start. Prints values with standard uncertainties, correlations, NRMSE and "
        "identifiability warnings; progress goes to stderr. Exit codes: 0 converged, 1 not converged "
        "(the best point is still written), 2 bad input, 130 interrupted (Ctrl-C; best point printed, no file "
        "written). "
        "Impedance spectra (frequency_Hz, z_real_ohm, z_imag_ohm CSV or potentiostat exports) join the same "
        "least-squares problem: real and imaginary parts weighted by a proportional noise (--z-noise).")
    p.add_argument("files", nargs="+", metavar="DATA.csv", help="measurement CSV file(s) and impedance spectra, "
                   "fitted jointly")
    add_model_args(p)
    add_instrument_args(p)
    p.add_argument("--free", required=True, metavar="KEYS",
                   help="comma-separated parameters to fit: flat parameter keys (e.g. through_resistance_ohm,"
                   "capacitance_F,strain_to_charge_m3_C) or EFFECT.PARAM of an --add'ed effect")
    p.add_argument("--bounds", metavar="KEY=LO:HI", action="append", default=[],
                   help="bounds of one free parameter in SI, e.g. capacitance_F=1e-3:5e-3 (repeatable)")
    p.add_argument("--channels", metavar="NAMES",
                   help="comma-separated channels to fit (default all present: current_A,tip_displacement_m,"
                   "displacement_m@X)")
    p.add_argument("--max-nfev", type=positive_int, default=500, metavar="N",
                   help="budget of model evaluations (default 500)")
    p.add_argument("--out", metavar="FITTED.toml",
                   help="write the fitted model: parameters and active effects as [effects.NAME] tables "
                   "(for --params of simulate, compare, ...)")
    p.add_argument("--json", metavar="FILE", help="write the fit result as JSON")
    p.add_argument("--plot", metavar="FILE.png", help="plot model against measurement with residuals")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    add_impedance_args(p, fit=True)
    from pyactuator.cli.sweep import add_each_args

    add_each_args(p)                    # --each, --group-by, --table, --workers | --scheduler
    p.set_defaults(func=run_fit)


def add_impedance_args(p: argparse.ArgumentParser, fit: bool = False) -> None:
    """--potentiostat (and, for fits, --z-noise): how impedance spectra are read and weighted."""
    from pyactuator.io.impedance import POTENTIOSTATS

    p.add_argument("--potentiostat", choices=["csv", *POTENTIOSTATS], default=None,
                   help="format of impedance exports that their suffix does not tell (.DTA gamry, .mpt biologic, "
                   ".z zplot, .par versastudio; others need this), read through the optional impedance.py; "
                   "files with a time_ column stay time records")
    if fit:
        p.add_argument("--z-noise", type=positive_float, default=None, metavar="REL",
                       help="relative noise of impedance spectra: sigma = REL |Z| on each of Re and Im "
                       "(default: estimated from the residual of a first fit)")


def read_inputs(paths, potentiostat: str | None = None) -> list:
    """Time records (:func:`read_records`, described on stdout) and impedance spectra
    (:func:`pyactuator.io.impedance.is_impedance_file`), in the order given."""
    from pyactuator.io.impedance import is_impedance_file, read_impedance

    out = []
    for path in paths:
        if is_impedance_file(path, potentiostat):
            rec = read_impedance(path, potentiostat)
            print(rec.describe())
            out.append(rec)
        else:
            out += read_records([path])
    return out


def write_impedance_plots(model, fits, path: str, cells: int, layout: str, alone: bool) -> list[str]:
    """Nyquist and Bode of ``model`` (a line over each spectrum's span) with each measured spectrum
    (markers) and the relative residual (``fits``: :class:`~pyactuator.inference.fit.impedance.ImpedanceFit`
    of a fit or comparison): to ``path`` when ``alone`` and there is one spectrum, else beside it as
    ``STEM-zK.SUFFIX``.  Returns the paths written."""
    from pathlib import Path

    import numpy as np

    from pyactuator.plotting import save_figure
    from pyactuator.plotting.impedance_fit import impedance_residual_plot
    from pyactuator.solvers.frequency import frequency_response, log_frequencies

    out = []
    for k, fit in enumerate(fits, start=1):
        f = fit.frequency_Hz
        resp = frequency_response(model, log_frequencies(float(np.min(f)), float(np.max(f)), 200), cells, layout)
        target = path if (alone and len(fits) == 1) else str(Path(path).with_name(
            f"{Path(path).stem}-z{k}{Path(path).suffix}"))
        save_figure(impedance_residual_plot(fit, resp)[0].figure, target)
        out.append(target)
    return out


def _parse_bounds(items: list[str]) -> dict[str, tuple[float, float]]:
    out = {}
    for item in items:
        key, eq, rng = item.partition("=")
        lo, colon, hi = rng.partition(":")
        if not (eq and colon):
            raise ParameterError(f"--bounds {item!r}: expected KEY=LO:HI, e.g. capacitance_F=1e-3:5e-3")
        try:
            lo_v, hi_v = float(lo), float(hi)
        except ValueError:
            raise ParameterError(f"--bounds {item!r}: LO and HI must be numbers") from None
        if not lo_v < hi_v:
            raise ParameterError(f"--bounds {item!r}: LO must be < HI (e.g. --bounds {key.strip()}="
                                 f"{min(lo_v, hi_v):g}:{max(lo_v, hi_v):g})")
        out[key.strip()] = (lo_v, hi_v)
    return out


class _Progress:
    """Progress line on stderr, at most 5 updates per second."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.last = 0.0
        self.shown = False

    def __call__(self, info: dict) -> None:
        now = time.perf_counter()
        if now - self.last < 0.2:
            return
        self.last = now
        vals = ", ".join(f"{k}={v:.5g}" for k, v in info["values"].items())
        self.stream.write(f"\rfit: {info['nfev']:4d} evaluations, best cost {info['best_cost']:.6g}, "
                          f"{info['elapsed_s']:.1f} s  [{vals}]\x1b[K")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """End the progress line."""
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()


def run_fit(args: argparse.Namespace) -> int:
    """Fit the model to the files; exit 0 converged, 1 not converged, 130 interrupted."""
    check_outputs(args, suffixes={"out": (".toml",)})
    from pyactuator.inference.fit import fit_model
    model = model_from_args(args)
    meas = read_inputs(args.files, args.potentiostat)
    free = [s.strip() for s in args.free.split(",") if s.strip()]
    if not free:
        raise ParameterError(f"--free {args.free!r}: names no parameter; give comma-separated flat parameter keys "
                             "(e.g. --free capacitance_F,through_resistance_ohm; `pyactuator presets --show NAME` "
                             "lists them) or EFFECT.PARAM of an --add'ed effect")
    channels = [s.strip() for s in args.channels.split(",")] if args.channels else None
    from pyactuator.cli.sweep import check_each_args, run_fit_each

    check_each_args(args)
    from pyactuator.io.impedance import ImpedanceRecord

    spectra = [m for m in meas if isinstance(m, ImpedanceRecord)]
    if args.z_noise is not None and not spectra:
        raise ParameterError(f"--z-noise {args.z_noise:g}: weights impedance spectra, and none of the files is one "
                             "(time records get their noise from the data; drop --z-noise)")
    if args.each and spectra:
        raise ParameterError(f"--each fits time records one sample at a time; {spectra[0].source} is an impedance "
                             "spectrum (fit it without --each)")
    if args.each:                       # one fit per sample, on the batch engine
        return run_fit_each(args, model, meas, free, cells=args.cells, bounds=_parse_bounds(args.bounds),
                            max_nfev=args.max_nfev, channels=channels, layout=args.layout,
                            drive_hold=args.drive_hold, instrument=instrument_from_args(args))
    progress = None if args.quiet else _Progress()
    try:
        res = fit_model(meas, model, free, cells=args.cells, bounds=_parse_bounds(args.bounds),
                        progress=progress, max_nfev=args.max_nfev, channels=channels, layout=args.layout,
                        drive_hold=args.drive_hold, instrument=instrument_from_args(args),
                        impedance_noise=args.z_noise)
    finally:
        if progress is not None:
            progress.close()
    print(res.summary())
    if res.status == "interrupted":
        asked = [o for o in (args.out, args.json, args.plot) if o]
        print("fit interrupted (Ctrl-C): the best point so far is printed above, unconverged; "
              + ("no file was written (" + ", ".join(asked) + " left as they were)" if asked else "no file written"),
              file=sys.stderr)
        return 130
    if args.out:
        write_params(res.model, args.out, args)
        print(f"wrote {args.out}")
    if args.json:
        write_json(args.json, res.to_dict())
        print(f"wrote {args.json}")
    if args.plot:
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.fit import fit_plot

        if res.measurements:
            save_figure(fit_plot(res).flat[0].figure, args.plot)
            print(f"wrote {args.plot}")
        for path in write_impedance_plots(res.model, res.impedance, args.plot, args.cells, args.layout,
                                          alone=not res.measurements):
            print(f"wrote {path}")
    return 0 if res.success else 1

