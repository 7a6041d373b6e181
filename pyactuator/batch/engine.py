"""The batch engine: run many independent tasks in-process or on Dask's distributed scheduler.

One function applied to many items (design points of a sweep, samples of a batch fit), with
the same results whatever runs them:

* ``workers=1``: in-process, one item after the other, no Dask (nothing to start);
* ``workers=K`` (default: one per core, :func:`os.cpu_count`): a
  :class:`dask.distributed.LocalCluster` of K single-threaded worker *processes* (no GIL
  contention; the Dask nanny sets ``OMP_NUM_THREADS=1`` etc. in each worker, and every item
  runs under :func:`pyactuator.solvers.threads.single_blas_thread`, in-process too);
* ``scheduler="tcp://HOST:PORT"``: a client of a running cluster (``dask scheduler`` and
  ``dask worker`` processes on a laptop, an HPC allocation or Kubernetes), unchanged.

Items are sent in *chunks* (:func:`chunk_size`: about four chunks per worker, at most
:data:`MAX_CHUNK` items), so that Dask's per-task overhead (about 1 ms: serialisation,
scheduling) is small against a 10-100 ms simulation and the work is still balanced.  A
failing item does not stop the run: :func:`run_batch` returns a :class:`Failure` (the item's
reason, ``"ExceptionType: message"``) in its place.  Results come back in the order of the
items, whatever order the chunks finish in.
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from pyactuator.errors import ParameterError, SimulationError

__all__ = ["Failure", "EngineInfo", "run_batch", "chunk_size", "default_workers", "MAX_CHUNK",
           "check_scheduler_address", "scheduler_schemes"]

#: Largest chunk of items sent as one Dask task.
MAX_CHUNK = 32
#: Chunks per worker aimed at (load balance against per-task overhead).
CHUNKS_PER_WORKER = 4
#: Seconds to wait for a scheduler to answer and for a first worker to join it.
CONNECT_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class Failure:
    """An item that raised: ``reason`` is ``"ExceptionType: message"``."""

    reason: str


@dataclass(frozen=True)
class EngineInfo:
    """Which engine ran a batch: ``kind`` "in-process" or "dask.distributed", the scheduler
    ``address`` (None in-process), the number of ``workers``, the ``chunk`` size used and
    ``start_s``, the seconds spent starting the cluster (or connecting to it) and loading the
    task's module on every worker (0 in-process)."""

    kind: str
    address: str | None
    workers: int
    chunk: int
    start_s: float = 0.0

    def describe(self) -> str:
        """The ``# engine = ...`` text: ``in-process`` or ``dask.distributed tcp://... (K workers)``."""
        if self.kind == "in-process":
            return "in-process"
        return f"dask.distributed {self.address} ({self.workers} worker{'s' if self.workers != 1 else ''})"


def default_workers() -> int:
    """One worker per core (at least 1)."""
    return max(1, os.cpu_count() or 1)


def chunk_size(n_items: int, workers: int) -> int:
    """Items per task: about :data:`CHUNKS_PER_WORKER` tasks per worker, between 1 and :data:`MAX_CHUNK`."""
    if n_items <= 0:
        return 1
    return max(1, min(MAX_CHUNK, math.ceil(n_items / (CHUNKS_PER_WORKER * max(1, workers)))))


def run_chunk(func: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
    """``[func(item) ...]`` with one BLAS thread; an item that raises gives a :class:`Failure`."""
    from pyactuator.solvers.threads import single_blas_thread

    out = []
    with single_blas_thread():
        for item in items:
            try:
                out.append(func(item))
            except Exception as exc:        # a failing point is reported in its row, not raised
                out.append(Failure(f"{type(exc).__name__}: {exc}"))
    return out


def _check_engine(workers: int | None, scheduler: str | None) -> int:
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ParameterError(f"workers = {workers!r}: must be an integer >= 1 (1 = in-process, no Dask)")
    if scheduler is not None:
        if workers is not None:
            raise ParameterError("give workers (a local engine) or scheduler (an existing cluster), not both")
        check_scheduler_address(scheduler)
    return default_workers() if workers is None else workers


#: Address schemes that take ``HOST:PORT`` (the others, ``inproc`` and plug-ins, are Dask's own).
HOST_PORT_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")


def scheduler_schemes() -> list[str]:
    """The address schemes this Dask installation knows (``distributed.comm.registry``: tcp, tls, ws,
    wss, inproc, ucx, and any plug-in)."""
    import distributed.comm  # noqa: F401  (registers the built-in backends)
    from distributed.comm import registry

    return sorted(registry.backends)


def check_scheduler_address(address, label: str | None = None) -> str:
    """``address`` if it is a scheduler address Dask can use (``SCHEME://HOST:PORT``, a scheme of
    :func:`scheduler_schemes`), else a ParameterError naming it (``label``, default
    ``scheduler = 'ADDRESS'``) and the allowed schemes.  Nothing is connected to."""
    label = label or f"scheduler = {address!r}"
    example = "expected an address like tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786"
    if not isinstance(address, str) or "://" not in address:
        raise ParameterError(f"{label}: {example}")
    scheme, _, location = address.partition("://")
    from distributed.comm import registry

    known = scheduler_schemes()
    try:
        registry.get_backend(scheme)
    except (ValueError, ImportError):
        raise ParameterError(f"{label}: unknown address scheme {scheme!r}; allowed: "
                             f"{', '.join(known)} ({example})") from None
    if scheme in HOST_PORT_SCHEMES:
        from distributed.comm.addressing import parse_host_port

        try:
            host, port = parse_host_port(location)
        except ValueError:
            host, port = "", 0
        if not host or not 1 <= port <= 65535 or "/" in location:
            raise ParameterError(f"{label}: {scheme}:// needs HOST:PORT with a port 1-65535 ({example})")
    return address


def run_batch(func: Callable[[Any], Any], items: Sequence[Any], workers: int | None = None,
              scheduler: str | None = None, chunk: int | None = None,
              progress: Callable[[int, int], Any] | None = None) -> tuple[list[Any], EngineInfo]:
    """Apply ``func`` to every item; returns (results in item order, :class:`EngineInfo`).

    ``func`` must be picklable (a module-level function, or a :func:`functools.partial` of
    one) when Dask runs it.  ``workers`` (default one per core; 1 = in-process) or
    ``scheduler`` (``tcp://HOST:PORT`` of a running cluster); ``chunk`` items per task
    (default :func:`chunk_size`); ``progress(done, total)`` is called as items finish.
    A result is a :class:`Failure` when ``func`` raised for that item.
    """
    items = list(items)
    n_workers = _check_engine(workers, scheduler)
    if scheduler is None and n_workers == 1:
        return _run_in_process(func, items, chunk, progress)
    return _run_dask(func, items, n_workers, scheduler, chunk, progress)


def _run_in_process(func, items, chunk, progress) -> tuple[list[Any], EngineInfo]:
    size = chunk or chunk_size(len(items), 1)
    out: list[Any] = []
    for start in range(0, len(items), size):
        out += run_chunk(func, items[start:start + size])
        if progress is not None:
            progress(len(out), len(items))
    return out, EngineInfo("in-process", None, 1, size)


def _run_dask(func, items, n_workers, scheduler, chunk, progress) -> tuple[list[Any], EngineInfo]:
    import logging
    import time

    from distributed import LocalCluster

    cluster = None
    t0 = time.perf_counter()
    try:
        if scheduler is None:
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.ERROR)
            client = _client(cluster)
        else:
            client = _connect(scheduler)
        with client:
            workers = len(client.nthreads())
            client.run(_warm_up, getattr(getattr(func, "func", func), "__module__", None))
            start_s = time.perf_counter() - t0
            size = chunk or chunk_size(len(items), workers)
            results = _map_chunks(client, func, items, size, progress)
            return results, EngineInfo("dask.distributed", str(client.scheduler.address), workers, size, start_s)
    finally:
        if cluster is not None:
            cluster.close()


def _client(target, timeout: float = CONNECT_TIMEOUT_S):
    """``distributed.Client(target)``; when the constructor fails, the half-made client it leaves
    is closed here and its event-loop thread stopped (left to the garbage collector at exit, its
    ``__del__`` can wait twice the timeout: the "hang" after a bad address)."""
    from distributed import Client

    try:
        return Client(target, timeout=timeout, set_as_default=False)
    except BaseException as exc:
        tb = exc.__traceback__
        while tb is not None:
            obj = tb.tb_frame.f_locals.get("self")
            if isinstance(obj, Client):
                with contextlib.suppress(Exception):
                    obj.close(timeout=2)
                runner = getattr(obj, "_loop_runner", None)      # a failed start leaves its loop thread
                with contextlib.suppress(Exception):
                    if runner is not None:
                        runner.stop()
                break
            tb = tb.tb_next
        del tb
        raise


def _warm_up(module: str | None) -> None:
    """Import the task's module (and the solvers, scipy.linalg) on a worker before the batch's clock starts."""
    import importlib

    for name in (module, "pyactuator.solvers.native", "scipy.linalg"):
        if name and name != "__main__":
            importlib.import_module(name)


def _connect(address: str):
    """A client of the scheduler at ``address`` with at least one worker.

    The address is first asked who it is (:func:`_probe`, bounded by :data:`CONNECT_TIMEOUT_S`):
    a Client's own handshake waits forever on a server that accepts the connection but does not
    speak Dask (an HTTP server, say).  Every failure closes what was opened and raises
    SimulationError naming the address."""
    check_scheduler_address(address)
    _probe(address, CONNECT_TIMEOUT_S)
    try:
        client = _client(address)
    except (OSError, TimeoutError) as exc:
        raise SimulationError(f"scheduler {address}: cannot connect ({exc})") from None
    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except TimeoutError:
        client.close()
        raise SimulationError(f"scheduler {address}: no worker joined within {CONNECT_TIMEOUT_S:g} s") from None
    except BaseException:
        client.close()
        raise
    return client


def _probe(address: str, timeout_s: float) -> None:
    """Connect to ``address`` in a private event loop and ask its identity; SimulationError unless a
    Dask scheduler answers (connection within ``timeout_s`` [s], then at most ``min(timeout_s, 5)``
    more for the answer; ``inproc`` addresses are not probed)."""
    import asyncio

    if address.startswith("inproc://"):
        return
    whole_s = timeout_s + min(timeout_s, 5.0)      # connecting may take timeout_s, then the handshake
    try:
        kind = asyncio.run(asyncio.wait_for(_identity(address, timeout_s), whole_s))
    except (asyncio.TimeoutError, TimeoutError):
        raise SimulationError(f"scheduler {address}: no Dask scheduler answered within {whole_s:g} s "
                              "(is it the scheduler's address and port?)") from None
    except Exception as exc:            # refused, reset, not Dask (a web server on a ws:// address), ...
        raise SimulationError(f"scheduler {address}: cannot connect ({type(exc).__name__}: {exc})") from None
    if kind != "Scheduler":
        raise SimulationError(f"scheduler {address}: answered as a Dask {kind}, not a scheduler "
                              "(give the scheduler's address, e.g. tcp://HOST:8786)")


async def _identity(address: str, timeout_s: float) -> str:
    """The ``type`` a Dask server at ``address`` gives for itself ("Scheduler", "Worker", ...)."""
    from distributed.comm import connect
    from distributed.security import Security

    comm = await connect(address, timeout=timeout_s, **Security().get_connection_args("client"))
    try:
        await comm.write({"op": "identity", "reply": True})
        reply = await comm.read()
    finally:
        await comm.close()
    return str(reply.get("type", "?")) if isinstance(reply, dict) else "?"


def _map_chunks(client, func, items, size, progress) -> list[Any]:
    from distributed import as_completed

    starts = list(range(0, len(items), size))
    futures = {client.submit(run_chunk, func, items[s:s + size], pure=False): s for s in starts}
    out: list[Any] = [None] * len(items)
    done = 0
    for fut in as_completed(list(futures), loop=client.loop):
        start = futures[fut]
        n = min(size, len(items) - start)
        try:
            chunk_results = fut.result()
        except Exception as exc:            # the task itself failed (e.g. its worker died)
            chunk_results = [Failure(f"{type(exc).__name__}: {exc}")] * n
        out[start:start + len(chunk_results)] = chunk_results
        done += len(chunk_results)
        if progress is not None:
            progress(done, len(items))
    return out
