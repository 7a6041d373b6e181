"""Batches: design sweeps and per-sample fits, run in-process or on Dask's distributed scheduler.

* :mod:`~pyactuator.batch.engine` -- :func:`run_batch`: one function over many items, in-process
  (``workers=1``), on a :class:`dask.distributed.LocalCluster` or on a running cluster
  (``scheduler="tcp://..."``), failures reported per item;
* :mod:`~pyactuator.batch.sweep` -- :func:`sweep`: a grid or a random sample of parameters and
  drives, simulated with the native solver, with metrics named with their units;
* :mod:`~pyactuator.batch.each` -- :func:`fit_each`, :func:`diagnose_each`: one fit or
  diagnosis per sample (a file, or the files a regular expression groups).

Dask is imported only when a Dask engine is used.
"""

from pyactuator.batch.each import diagnose_each, fit_each, group_files
from pyactuator.batch.engine import EngineInfo, Failure, run_batch
from pyactuator.batch.sweep import METRICS, SweepTable, read_sweep_csv, run_sweep, sweep

__all__ = ["EngineInfo", "Failure", "METRICS", "SweepTable", "diagnose_each", "fit_each", "group_files",
           "read_sweep_csv", "run_batch", "run_sweep", "sweep"]
