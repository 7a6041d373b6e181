"""Command ``sweep`` (design sweeps), and the batch runs ``fit --each`` / ``diagnose --each``.

Every batch runs on the engine of :mod:`pyactuator.batch.engine`, chosen by the shared options
``--workers K`` (default one worker process per core; 1 = in-process, no Dask) or
``--scheduler tcp://HOST:PORT`` (a running Dask cluster).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pyactuator.cli.common import (
    add_model_args,
    add_wave_args,
    check_outputs,
    model_from_args,
    nonneg_int,
    wave_from_args,
)
from pyactuator.errors import ParameterError


def add_engine_args(p: argparse.ArgumentParser) -> None:
    """``--workers K`` | ``--scheduler ADDRESS``: where the batch runs."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="K",
                   help="local Dask cluster of K single-threaded worker processes (default: one per core); "
                   "1 runs in this process without Dask")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster at SCHEME://HOST:PORT, e.g. tcp://10.0.0.5:8786 "
                   "(schemes: tcp, as `dask scheduler` prints, tls, ws, wss, ucx; start one with "
                   "`dask scheduler` and `dask worker ADDRESS --nthreads 1`)")


def check_engine_args(args) -> None:
    """Refuse a --scheduler address Dask cannot use (scheme, HOST:PORT) before any work or connection."""
    if getattr(args, "scheduler", None) is not None:
        from pyactuator.batch.engine import check_scheduler_address

        check_scheduler_address(args.scheduler, f"--scheduler {args.scheduler}")


class Progress:
    """``NAME: done/total`` on stderr, at most 5 updates per second, and a final line."""

    def __init__(self, name: str, stream=None):
        self.name, self.stream = name, stream if stream is not None else sys.stderr
        self.last, self.t0 = 0.0, time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if done < total and now - self.last < 0.2:
            return
        self.last = now
        end = "\n" if done >= total else ""
        self.stream.write(f"\r{self.name}: {done}/{total} done, {now - self.t0:.1f} s\x1b[K{end}")
        self.stream.flush()


def register(sub) -> None:
    """Add the ``sweep`` command to the CLI."""
    from pyactuator.batch.metrics import METRICS

    p = sub.add_parser(
        "sweep", help="design sweep: metrics over a grid or a random sample of parameters (Dask)",
        description="Simulate every point of a grid (the product of the --vary axes) or of a random sample "
        "(--sample distributions, --samples K, --seed S) with the native solver from rest, and write one row "
        "per point: the varied keys, then the metrics (unit in each name), then `error` (why a point failed; "
        "the others go on). Keys: flat parameter keys (length_m, capacitance_F, ...), EFFECT.KEY of an active "
        "effect, and the drive's amplitude_V, frequency_Hz, offset_V, rise_time_s. Metrics: "
        + ", ".join(METRICS) + " (docs/formats.md). The table is the same whatever the engine.")
    add_model_args(p)
    add_wave_args(p)
    p.add_argument("--vary", metavar="KEY=START:STOP:N[:log]", action="append", default=[],
                   help="grid axis: N values from START to STOP (ends included), evenly or geometrically (:log) "
                   "spaced (repeatable; the first axis varies slowest)")
    p.add_argument("--sample", metavar="KEY=normal(MEAN,SD)|uniform(LO,HI)", action="append", default=[],
                   help="random key (repeatable): draws --samples values from this distribution")
    p.add_argument("--samples", type=int, metavar="K", help="number of random points (with --sample)")
    p.add_argument("--seed", type=nonneg_int, default=0, metavar="S",
                   help="seed of the random sample, an integer >= 0 (default 0)")
    p.add_argument("--metrics", default="default", metavar="LIST",
                   help="comma-separated metrics, `default` (all but the efficiencies, which need the energy "
                   "analysis: about 3x slower) or `all`")
    add_engine_args(p)
    p.add_argument("--out", "-o", required=True, metavar="FILE.csv", help="sweep table CSV (docs/formats.md)")
    p.add_argument("--plot", metavar="FILE.png", help="plot a metric against the varied keys")
    p.add_argument("--plot-metric", metavar="NAME", help="the metric to plot (default the first)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=run_sweep)


def _run_of(args, t_s) -> tuple[float, float]:
    """(duration, step) [s] of the run from the drive options' output times."""
    import numpy as np

    if not args.drive:
        return float(args.duration or 20.0), float(args.step or 1e-3)
    duration = float(t_s[-1])
    step = float(np.median(np.diff(t_s))) if len(t_s) > 1 else duration
    return duration, step


def _check_csv(option: str, value: str | None) -> None:
    if value and Path(value).suffix.lower() != ".csv":
        raise ParameterError(f"{option} {value}: the table is a CSV file; give a name ending in .csv")


def run_sweep(args: argparse.Namespace) -> int:
    """Run ``pyactuator sweep``: compute the table, write the CSV (and plot); returns the exit code."""
    check_outputs(args, ("out", "plot"))
    _check_csv("--out", args.out)
    check_engine_args(args)
    from pyactuator.batch.metrics import check_metrics
    from pyactuator.batch.sweep import run_sweep as sweep_table

    model = model_from_args(args)
    wave, t_s = wave_from_args(args)
    duration, step = _run_of(args, t_s)
    metrics = check_metrics(args.metrics, option="--metrics")
    if args.plot_metric and args.plot_metric not in metrics:
        raise ParameterError(f"--plot-metric {args.plot_metric}: not among the metrics computed "
                             f"({', '.join(metrics)})")
    table = sweep_table(model, vary=args.vary, sample=args.sample, samples=args.samples, seed=args.seed,
                        wave=wave, duration_s=duration, step_s=step, metrics=metrics, cells=args.cells,
                        layout=args.layout, workers=args.workers, scheduler=args.scheduler,
                        progress=None if args.quiet else Progress("sweep"))
    table.to_csv(args.out)
    failed = table.failed
    print(f"wrote {args.out}: {len(table)} points, {len(failed)} failed, on {table.meta['engine']} "
          f"in {table.meta['elapsed_s']} s (of which {table.meta['engine_start_s']} s starting the engine)")
    for k in failed[:5]:
        where = ", ".join(f"{key} = {table.columns[key][k]:.6g}" for key in table.keys)
        print(f"  point {k} ({where}): {table.errors[k]}")
    if len(failed) > 5:
        print(f"  ... and {len(failed) - 5} more (see the error column)")
    if args.plot:
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.batch import sweep_plot

        save_figure(sweep_plot(table, args.plot_metric or metrics[0]).figure, args.plot)
        print(f"wrote {args.plot}")
    return 0


# ---------------------------------------------------------------------- fit --each, diagnose --each
def add_each_args(p: argparse.ArgumentParser) -> None:
    """``--each``, ``--group-by REGEX``, ``--table FILE.csv`` and the engine options."""
    p.add_argument("--each", action="store_true",
                   help="fit each file (or each group of files, --group-by) separately, in parallel; "
                   "writes a table per sample (--table CSV, --json) instead of one fitted model")
    p.add_argument("--group-by", metavar="REGEX",
                   help="with --each: files whose names give the same match (the first group if any) are one "
                   "sample, fitted jointly, e.g. 'S\\d+'")
    p.add_argument("--table", metavar="FILE.csv", help="with --each: the per-sample table (CSV)")
    add_engine_args(p)


def check_each_args(args) -> None:
    """Refuse each-only options without ``--each`` and single-run outputs with it."""
    each_only = [o for o, v in (("--group-by", args.group_by), ("--table", args.table),
                                ("--workers", args.workers), ("--scheduler", args.scheduler)) if v is not None]
    if not args.each:
        if each_only:
            raise ParameterError(f"{each_only[0]} needs --each (one fit or diagnosis per sample)")
        return
    single = [o for o, n in (("--out", "out"), ("--report", "report"), ("--plot-steps", "plot_steps"))
              if getattr(args, n, None)]
    if single:
        raise ParameterError(f"{single[0]} writes one result; with --each use --table FILE.csv, --json FILE "
                             "(and --plot FILE.png for the spread)")
    check_outputs(args, ("table",))
    _check_csv("--table", args.table)
    check_engine_args(args)


def _finish_each(args, table) -> int:
    from pyactuator.io.jsonout import write_json

    print(table.summary())
    if args.table:
        table.to_csv(args.table)
        print(f"wrote {args.table}")
    if args.json:
        write_json(args.json, table.to_dict())
        print(f"wrote {args.json}")
    if getattr(args, "plot", None):
        from pyactuator.plotting import save_figure
        from pyactuator.plotting.batch import fit_each_plot

        save_figure(fit_each_plot(table).figure, args.plot)
        print(f"wrote {args.plot}")
    return 1 if any(table.errors) else 0


def _each_samples(args, measurements) -> dict:
    from pyactuator.batch.each import group_files

    by_path = dict(zip(args.files, measurements))
    return {k: [by_path[f] for f in v] for k, v in group_files(args.files, args.group_by).items()}


def run_fit_each(args, model, measurements, free, **fit_kwargs) -> int:
    """``fit --each``: one fit per sample; exit 0 when every sample was fitted, 1 when one failed."""
    from pyactuator.batch.each import fit_each

    check_each_args(args)
    table = fit_each(_each_samples(args, measurements), model, free, workers=args.workers,
                     scheduler=args.scheduler, progress=None if args.quiet else Progress("fit --each"),
                     meta={"free": ",".join(free)}, **fit_kwargs)
    return _finish_each(args, table)


def run_diagnose_each(args, model, measurements, **diagnose_kwargs) -> int:
    """``diagnose --each``: one diagnosis per sample; exit 0 when every sample was diagnosed, 1 when one failed."""
    from pyactuator.batch.each import diagnose_each

    check_each_args(args)
    table = diagnose_each(_each_samples(args, measurements), model, workers=args.workers,
                          scheduler=args.scheduler, progress=None if args.quiet else Progress("diagnose --each"),
                          **diagnose_kwargs)
    return _finish_each(args, table)
