"""A 400-point design sweep on the three engines of pyactuator.batch (issue 14).

The paper's sample, +/-1.5 V square wave at 0.1 Hz, 20 s at 1 ms output steps (20 005 samples),
native solver, default metrics (tip amplitude, peak current, 63 % rise time, charge per half
period, energy per cycle, first resonance); the grid is 20 lengths x 20 thicknesses.  Rows:

* in-process (``workers=1``, no Dask);
* a LocalCluster of 2 single-threaded worker processes (default chunks: 32 points per task),
  and the same with ``chunk=1`` (400 tasks) to show what chunking saves;
* 2 ``dask worker`` processes connected through ``--scheduler`` to a ``dask scheduler`` started
  here on 127.0.0.1 (:func:`pyactuator.batch.cluster.scheduler_processes`).

"total" includes starting the engine ("start": LocalCluster start, or the scheduler and worker
processes and their joining, plus the client's connection and the workers importing the task's
module); "sweep" is the rest: the points themselves, their transport and scheduling.  Every table is checked
to be identical to the in-process one.  ``--cells 50`` or ``--metrics all`` give each point
more work (the default point, about 6-10 ms, is too short for two workers to win back the
start of a cluster on a busy 2-core machine).  The machine has 2 cores and may be shared: a speed-up
near 2 needs both cores free.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from pyactuator.batch.cluster import scheduler_processes
from pyactuator.batch.sweep import run_sweep

GRID = ["length_m=5e-3:15e-3:20", "thickness_m=1e-4:4e-4:20"]


def _same(a, b) -> bool:
    return a.errors == b.errors and all(np.array_equal(a.columns[n], b.columns[n]) for n in a.keys + a.metrics)


def _timed(cells, metrics, **engine):
    t0 = time.perf_counter()
    table = run_sweep("paper-9375x2000x200", vary=GRID, cells=cells, metrics=metrics, **engine)
    return table, time.perf_counter() - t0


def main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="400-point sweep on the three engines")
    ap.add_argument("--cells", type=int, default=10, help="cells N per point (default 10; 50: about 5x the work)")
    ap.add_argument("--metrics", default="default", help="metrics (default; `all` adds the energy analysis)")
    opts = ap.parse_args(argv)
    run = {"cells": opts.cells, "metrics": opts.metrics}
    ref, t_ref = _timed(workers=1, **run)
    rows = [("in-process (workers=1)", t_ref, t_ref, True)]
    for label, engine in (("LocalCluster, 2 processes", {"workers": 2}),
                          ("LocalCluster, 2 processes, chunk=1", {"workers": 2, "chunk": 1})):
        table, total = _timed(**engine, **run)
        start = float(table.meta["engine_start_s"])
        rows.append((f"{label} (start {start:.1f} s)", total, total - start, _same(ref, table)))
    t0 = time.perf_counter()
    with scheduler_processes(workers=2) as address:
        t_procs = time.perf_counter() - t0
        sched, t_sched = _timed(scheduler=address, **run)
    start = t_procs + float(sched.meta["engine_start_s"])
    rows.append((f"scheduler + 2 dask workers (start {start:.1f} s)", t_procs + t_sched, t_procs + t_sched - start,
                 _same(ref, sched)))
    n = len(ref)
    print(f"{n}-point sweep, {ref.meta['drive']}, {ref.meta['duration_s']} s at {ref.meta['step_s']} s, "
          f"N = {opts.cells}, {len(ref.metrics)} metrics, {len(ref.failed)} failed")
    print(f"{'engine':46s} {'total s':>8s} {'sweep s':>8s} {'ms/point':>9s} {'speed-up':>9s} {'(sweep)':>8s}"
          "  identical")
    for name, total, alone, same in rows:
        print(f"{name:46s} {total:8.2f} {alone:8.2f} {1e3 * alone / n:9.1f} {t_ref / total:8.2f}x "
              f"{t_ref / alone:7.2f}x  {same}")
    print("speed-up = in-process time / total time (cluster start included); (sweep): against the sweep alone")
    return 0 if all(r[3] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
