"""A throw-away Dask cluster of separate processes: ``dask scheduler`` + ``dask worker`` on this machine.

For tests, benchmarks and trying ``--scheduler`` without a real cluster::

    from pyactuator.batch.cluster import scheduler_processes
    with scheduler_processes(workers=2) as address:          # "tcp://127.0.0.1:PORT"
        table = run_sweep(..., scheduler=address)

It starts the ``dask`` command next to the running Python (the virtual environment's
``bin/``): one scheduler on a free port of ``host`` (no dashboard) and, at the same time,
``workers`` single-threaded worker processes (``--no-nanny``: one process each, BLAS limited to
one thread through the environment), waits until all have joined, and on exit stops exactly the
processes it started (terminate, then kill after a timeout).  The equivalent commands by hand::

    dask scheduler --host 127.0.0.1 --port 8786 --no-dashboard
    dask worker tcp://127.0.0.1:8786 --nthreads 1 --no-nanny --no-dashboard     # once per worker
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from pyactuator.errors import SimulationError

__all__ = ["scheduler_processes", "free_port", "dask_command"]

#: Seconds to wait for the scheduler to listen and for every worker to join.
START_TIMEOUT_S = 60.0


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def dask_command() -> str:
    """The ``dask`` executable of the running environment (``bin/dask`` next to Python)."""
    exe = Path(sys.executable).with_name("dask")
    if not exe.exists():
        raise SimulationError(f"{exe}: no dask command in this environment (install dask[distributed])")
    return str(exe)


def _wait_listening(host: str, port: int, proc: subprocess.Popen, deadline: float) -> None:
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SimulationError(f"dask scheduler exited with code {proc.returncode} before listening on {port}")
        with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.5):
            return
        time.sleep(0.1)
    raise SimulationError(f"dask scheduler: not listening on {host}:{port} after {START_TIMEOUT_S:g} s")


def _wait_workers(address: str, n: int, deadline: float) -> None:
    from distributed import Client

    with Client(address, timeout=max(1.0, deadline - time.monotonic()), set_as_default=False) as client:
        client.wait_for_workers(n, timeout=max(1.0, deadline - time.monotonic()))


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in reversed(procs):                       # workers first, the scheduler last
        if p.poll() is None:
            p.terminate()
    for p in reversed(procs):
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@contextlib.contextmanager
def scheduler_processes(workers: int = 2, host: str = "127.0.0.1") -> Iterator[str]:
    """Start a scheduler and ``workers`` worker processes; yield the scheduler address; stop them."""
    dask = dask_command()
    port = free_port(host)
    address = f"tcp://{host}:{port}"
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    procs: list[subprocess.Popen] = []
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        procs.append(subprocess.Popen([dask, "scheduler", "--host", host, "--port", str(port), "--no-dashboard"],
                                      **quiet))
        for _ in range(workers):            # started at once: a worker waits for its scheduler
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-nanny",
                                           "--no-dashboard"], **quiet))
        _wait_listening(host, port, procs[0], deadline)
        _wait_workers(address, workers, deadline)
        yield address
    finally:
        _stop(procs)
