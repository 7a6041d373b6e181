"""Command ``diagnose``: which physical effect is the model missing (ranking by BIC, residual test)?"""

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
    positive_int,
    write_params,
)
from pyactuator.io.jsonout import write_json


def register(sub) -> None:
    """Add the ``diagnose`` command to the CLI."""
    p = sub.add_parser(
        "diagnose", help="find the physical effect the model is missing (BIC ranking of candidate effects)",
        description="Fit the baseline parameters (R and C with a current, alpha with a displacement) to the "
        "measurement CSVs jointly, then refit with each candidate effect added (every registered effect by "
        "default), rank the candidates by delta BIC (noise estimated from the data, the same for every fit; "
        "significant below -10 with identifiable parameters), describe the residual's features in words, and "
        "test whether the residual of the chosen model is consistent with the noise. --json writes the object "
        "of docs/formats.md (baseline, candidates, missing_effect, residual_explained, plus extra keys); "
        "--report a self-contained HTML report. Progress goes to stderr. Exit codes: 0 done, 2 bad input, "
        "1 the baseline could not be fitted, 130 interrupted.")
    p.add_argument("files", nargs="+", metavar="DATA.csv", help="measurement CSV file(s), fitted jointly")
    add_model_args(p)
    add_instrument_args(p)
    p.add_argument("--effects", default="all", metavar="all|NAME,...",
                   help="candidate effects: all (default: every registered effect not in the model) or a "
                   "comma-separated list")
    p.add_argument("--steps", type=positive_int, default=None, metavar="K",
                   help="add effects stepwise while one is decisive (delta BIC < -10 with determined parameters), "
                   "at most K (default 3); --steps 1 is a single step")
    p.add_argument("--max-nfev", type=positive_int, default=None, metavar="N",
                   help="hard model-evaluation budget of each linear fit (a fifth for non-linear fits); default: "
                   "300, and a fit that hits it while its BIC still falls goes on from where it stopped")
    p.add_argument("--out", metavar="FITTED.toml",
                   help="write the chosen model (fitted baseline + chosen effects at their fitted values, as "
                   "[effects.NAME] tables) for --params of compare, simulate, fit, ...")
    p.add_argument("--json", metavar="FILE", help="write the diagnosis as JSON (docs/formats.md)")
    p.add_argument("--report", metavar="FILE.html", help="write a self-contained HTML report")
    p.add_argument("--plot-steps", metavar="FILE.png", help="plot the error and BIC at each step")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    from pyactuator.cli.sweep import add_each_args

    add_each_args(p)                    # --each, --group-by, --table, --workers | --scheduler
    from pyactuator.cli.fit import add_impedance_args

    add_impedance_args(p, fit=True)     # impedance spectra: diagnosed by inference.diagnose.impedance
    p.set_defaults(func=run_diagnose)


class _Progress:
    """One line on stderr per stage (baseline, each candidate as it ends with its own
    evaluations and time), with the evaluations and time of the whole diagnosis so far."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()

    def __call__(self, info: dict) -> None:
        stage = info.get("stage")
        if stage == "baseline":
            msg = f"baseline fit ({', '.join(info.get('free', []))})"
        elif stage == "candidate":
            msg = (f"step {info['step']}: candidate {info['index']}/{info['total']} {info['effect']} done "
                   f"({info['candidate_nfev']} evaluations, {info['candidate_s']:.1f} s); total")
        elif stage == "done":
            msg = "done"
        else:
            return
        self.stream.write(f"diagnose: {msg}  [{info.get('nfev', 0)} evaluations, {info.get('elapsed_s', 0.0):.1f} s]\n")
        self.stream.flush()


def _diagnose_spectra(args: argparse.Namespace, model, inputs, effects: str) -> int:
    """diagnose on impedance spectra (pyactuator.inference.diagnose.impedance); exit 0."""
    from pyactuator.errors import ParameterError
    from pyactuator.inference.diagnose.impedance import diagnose_impedance
    from pyactuator.io.impedance import ImpedanceRecord

    spectra = [m for m in inputs if isinstance(m, ImpedanceRecord)]
    if len(spectra) != len(inputs) or args.each or args.report or args.plot_steps:
        raise ParameterError("diagnose of impedance spectra takes spectra only (no time records in the same run) "
                             "and no --each, --report or --plot-steps")
    if args.drive_hold is not None:
        raise ParameterError(f"--drive-hold {args.drive_hold}: reads the voltage of time records, and every file is "
                             "an impedance spectrum (drop --drive-hold)")
    res = diagnose_impedance(spectra, model, effects=effects, cells=args.cells,
                             steps=args.steps if args.steps is not None else 3, layout=args.layout,
                             impedance_noise=args.z_noise, max_nfev=min(args.max_nfev or 100, 100))
    print(res.summary())
    _write_model_and_json(res.final.model, res, args)
    return 0


def _write_model_and_json(model, res, args) -> None:
    """--out: the chosen model as a parameter file; --json: the diagnosis (docs/formats.md)."""
    if args.out:
        write_params(model, args.out, args)
        print(f"wrote {args.out} (model: {', '.join(model.effect_names) or 'no effects'})")
    if args.json:
        write_json(args.json, res.to_dict())
        print(f"wrote {args.json}")


def run_diagnose(args: argparse.Namespace) -> int:
    """Diagnose; print the summary; write JSON / HTML / plot when asked.  Ctrl-C stops the
    whole diagnosis (exit 130) before any output is written."""
    try:
        return _run_diagnose(args)
    except KeyboardInterrupt:
        print("pyactuator diagnose: interrupted (Ctrl-C): the diagnosis stopped; no output file was written",
              file=sys.stderr)
        return 130


def _run_diagnose(args: argparse.Namespace) -> int:
    check_outputs(args, suffixes={"out": (".toml",)})
    from pyactuator.inference.diagnose import diagnose
    model = model_from_args(args)
    from pyactuator.cli.fit import read_inputs
    from pyactuator.io.impedance import ImpedanceRecord

    meas = read_inputs(args.files, args.potentiostat)
    effects = args.effects.strip()
    if not [e for e in effects.split(",") if e.strip()]:
        from pyactuator.errors import ParameterError
        from pyactuator.model.effects import registry

        raise ParameterError(f"--effects {args.effects!r}: names no candidate effect; allowed: all (the default) or a "
                             "comma-separated list of " + ", ".join(sorted(registry())))
    if any(isinstance(m, ImpedanceRecord) for m in meas):
        return _diagnose_spectra(args, model, meas, effects)
    if args.z_noise is not None:
        from pyactuator.errors import ParameterError

        raise ParameterError(f"--z-noise {args.z_noise:g}: weights impedance spectra, and none of the files is one "
                             "(time records get their noise from the data; drop --z-noise)")
    from pyactuator.cli.sweep import check_each_args, run_diagnose_each

    check_each_args(args)
    if args.each:                       # one diagnosis per sample, on the batch engine
        return run_diagnose_each(args, model, meas, effects=effects if effects == "all" else
                                 [e.strip() for e in effects.split(",") if e.strip()], cells=args.cells,
                                 steps=args.steps, layout=args.layout, max_nfev=args.max_nfev,
                                 drive_hold=args.drive_hold, instrument=instrument_from_args(args))
    res = diagnose(meas, model, effects=effects if effects == "all" else [e.strip() for e in effects.split(",")
                                                                           if e.strip()],
                   cells=args.cells, steps=args.steps, progress=None if args.quiet else _Progress(),
                   layout=args.layout, max_nfev=args.max_nfev, drive_hold=args.drive_hold,
                   instrument=instrument_from_args(args))
    print(res.summary())
    model, why = res.output_model()
    if args.out and why:
        print(f"--out: {why}")
    _write_model_and_json(model, res, args)
    if args.plot_steps:
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.diagnose import steps_plot

        save_figure(steps_plot(res)[0].figure, args.plot_steps)
        print(f"wrote {args.plot_steps}")
    if args.report:
        from pyactuator.plotting.report import write_report

        write_report(res, args.report)
        print(f"wrote {args.report}")
    print(_next_commands(args))
    return 0


def _next_commands(args: argparse.Namespace) -> str:
    """The commands to run next: compare the chosen model, from the file --out wrote."""
    import shlex

    data = " ".join(shlex.quote(f) for f in args.files)
    model_opts = f" --cells {args.cells}" if args.cells != 10 else ""
    if args.layout != "centred":
        model_opts += f" --layout {args.layout}"
    if args.coupling != "curvature":
        model_opts += f" --coupling {args.coupling}"
    if args.out:
        return ("next: see the chosen model against the data (its effects are in the file, no --add needed):\n"
                f"  pyactuator compare {data} --params {shlex.quote(args.out)}{model_opts} --plot compare.png")
    again = " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["diagnose"] else "diagnose ..."
    return ("next: write the chosen model with --out, then compare it with the data:\n"
            f"  pyactuator {again} --out fitted.toml\n"
            f"  pyactuator compare {data} --params fitted.toml{model_opts} --plot compare.png")
