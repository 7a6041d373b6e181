"""SPICE backend on the ngspice shared library, through PySpice's ``NgSpiceShared``.

The shared library holds global state, so one process has exactly one ngspice: this module keeps a
single :class:`NgSpiceShared` instance (created by the first :class:`PySpiceBackend`) and every
backend object uses it.  Each run loads the deck with ``ngSpice_Circ``, issues ``run``, then removes
the circuit and destroys all plots, so that hundreds of runs neither grow memory nor slow down.

The results are taken during the run, from ngspice's ``SendData`` callback (one call per accepted
time point or frequency), not from ngspice's vectors afterwards: every deck carries ``.save none``,
which in shared ngspice (>= 36, checked with 39) means "no internal storage of the output data,
only the callback".  ngspice then holds one point per vector instead of the whole run (at 1000
cells 160 MB), and a consumer can reduce the data block by block as it arrives
(:meth:`PySpiceBackend.run`, ``consume.points``).  ngspice 39 never resets that flag once a deck
has set it, so the stored vectors could not be trusted after the first such run anyway: this
backend never reads them.  (An ngspice that ignores ``.save none`` stores the ``.save`` list as
before; the callback gives the same values either way.)

Quirks of PySpice 1.5 with ngspice >= 35 (Debian ships 39) handled here, without touching the
installed packages:

* Debian ships ``libngspice.so.0`` only; the library is looked up explicitly (argument,
  ``NGSPICE_LIBRARY_PATH``, ``ctypes.util.find_library``, known paths).
* "Unsupported Ngspice version 39" is dropped by a logging filter on PySpice's logger.
* PySpice turns every stderr line (notes such as "dc value used for op instead of transient
  time=0 value" or "Using SPARSE 1.3 as Direct Linear Solver") into ``NgSpiceCommandError``.  Our
  subclass only collects output; failure is decided by
  :func:`pyactuator.spice.common.find_error_lines`.
* PySpice's ``_load_library`` calls ``ffi.cdef`` on a module-global FFI each time, which fails
  the second time; ours declares the API once.
"""

from __future__ import annotations

import ctypes.util
import locale
import logging
import os
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from pyactuator.errors import NgspiceNotFoundError, ParameterError, SimulationError
from pyactuator.spice.common import (
    SCALE_NAMES,
    SpiceBackend,
    SpiceResult,
    clean_output,
    find_error_lines,
    normalize_vectors,
    prepare_deck,
    save_lines,
    simulation_error,
)

__all__ = ["PySpiceBackend", "find_ngspice_library"]

_PYSPICE_LOGGER = "PySpice.Spice.NgSpice.Shared.NgSpiceShared"

#: Where distributions put the library, tried after ``ctypes.util.find_library``.
_KNOWN_LIBRARY_PATHS = (
    "/usr/lib/x86_64-linux-gnu/libngspice.so.0",
    "/usr/lib/aarch64-linux-gnu/libngspice.so.0",
    "/usr/lib/x86_64-linux-gnu/libngspice.so",
    "/usr/lib64/libngspice.so.0",
    "/usr/lib/libngspice.so.0",
    "/usr/lib/libngspice.so",
    "/usr/local/lib/libngspice.so.0",
    "/usr/local/lib/libngspice.so",
    "/opt/homebrew/lib/libngspice.dylib",
    "/usr/local/lib/libngspice.dylib",
)

# The process-wide ngspice: (instance, resolved library path), created on first use.
_shared = None
_shared_path: str | None = None  # the name it was loaded by
_shared_file: str | None = None  # the real file
_shared_broken: str | None = None  # set when ngspice asked to exit: it cannot be used any more
_load_lock = threading.Lock()  # guards creating the instance
_run_lock = threading.Lock()  # one simulation at a time
_owner: int | None = None  # thread id running a simulation, to refuse re-entrant calls


class _DropUnsupportedVersion(logging.Filter):
    """Drops PySpice's "Unsupported Ngspice version N" warning (we do not rely on its tables)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Unsupported Ngspice version")


def _install_log_filter() -> None:
    logger = logging.getLogger(_PYSPICE_LOGGER)
    if not any(isinstance(f, _DropUnsupportedVersion) for f in logger.filters):
        logger.addFilter(_DropUnsupportedVersion())


def find_ngspice_library() -> str | None:
    """Locate the ngspice shared library.

    Order: ``NGSPICE_LIBRARY_PATH`` (environment), ``ctypes.util.find_library("ngspice")``
    (finds Debian's ``libngspice.so.0`` through ldconfig), then well-known paths.

    Returns:
        A path or soname that ``dlopen`` accepts, or ``None`` if nothing was found.
    """
    env = os.environ.get("NGSPICE_LIBRARY_PATH")
    if env:
        return env
    found = ctypes.util.find_library("ngspice")
    if found:
        return found
    for path in _KNOWN_LIBRARY_PATHS:
        if os.path.exists(path):
            return path
    return None


def _not_found(detail: str) -> NgspiceNotFoundError:
    return NgspiceNotFoundError(
        f"the ngspice shared library is not available ({detail}); "
        f"{NgspiceNotFoundError.INSTALL_HINT}"
    )


def _make_shared_class():
    """Build the NgSpiceShared subclass (imports PySpice, so only on first use)."""
    try:
        import PySpice.Spice.NgSpice.Shared as shared_module
        from PySpice.Spice.NgSpice.Shared import NgSpiceShared, ffi
    except ImportError as exc:  # pragma: no cover - PySpice is a dependency
        raise SimulationError(f"PySpice is not installed: {exc}") from exc

    class QuietNgSpiceShared(NgSpiceShared):
        """NgSpiceShared that collects ngspice's output instead of treating stderr as errors."""

        def __init__(self, library_path: str) -> None:
            self._pa_library_path = library_path
            self._pa_output: list[str] = []
            self._pa_exit: tuple | None = None
            self._pa_collector = None  # the running simulation's _Collector
            super().__init__(ngspice_id=0, send_data=True, verbose=False)

        @property
        def library_path(self) -> str:  # overrides PySpice's LIBRARY_PATH template
            return self._pa_library_path

        def _load_library(self, verbose: bool) -> None:
            # ngspice parses numbers with the C library: decimal point required.
            locale.setlocale(locale.LC_NUMERIC, "C")
            try:  # PySpice's own loader would cdef again and fail ("duplicate declaration")
                ffi.typeof("pvector_info")
            except Exception:
                ffi.cdef((Path(shared_module.__file__).parent / "api.h").read_text())
            self._ngspice_shared = ffi.dlopen(self._pa_library_path)

        @staticmethod
        def _send_char(message_c, ngspice_id, user_data):
            try:
                self = ffi.from_handle(user_data)
                message = ffi.string(message_c).decode("utf-8", "replace")
                prefix, _, content = message.partition(" ")
                if prefix == "stderr":
                    self._stderr.append(content)
                elif prefix == "stdout":
                    self._stdout.append(content)  # PySpice's exec_command reads it (version)
                else:
                    content = message
                self._pa_output.append(content)
            except Exception:  # never let an exception cross into C
                pass
            return 0

        @staticmethod
        def _send_stat(message_c, ngspice_id, user_data):
            return 0

        @staticmethod
        def _send_init_data(data, ngspice_id, user_data):
            try:
                collector = ffi.from_handle(user_data)._pa_collector
                if collector is not None:
                    collector.new_plot()
            except Exception:
                pass
            return 0

        @staticmethod
        def _send_data(data, count, ngspice_id, user_data):
            collector = None
            try:
                collector = ffi.from_handle(user_data)._pa_collector
                if collector is not None:
                    collector.add(data, count)
            except Exception as exc:  # never let an exception cross into C
                if collector is not None and collector.error is None:
                    collector.error = exc
            return 0

        @staticmethod
        def _exit(exit_status, immediate_unloading, quit_exit, ngspice_id, user_data):
            try:
                ffi.from_handle(user_data)._pa_exit = (exit_status, immediate_unloading, quit_exit)
            except Exception:
                pass
            return exit_status

        # -- thin wrappers over the C API, no error heuristics ------------------------------
        def pa_command(self, command: str) -> int:
            return self._ngspice_shared.ngSpice_Command(command.encode("ascii"))

        def pa_circuit(self, lines: list[str]) -> int:
            keep = [ffi.new("char[]", line.encode("utf-8")) for line in lines]
            array = ffi.new("char *[]", keep + [ffi.NULL])
            return self._ngspice_shared.ngSpice_Circ(array)

        def pa_current_plot(self) -> str:
            return ffi.string(self._ngspice_shared.ngSpice_CurPlot()).decode("utf-8", "replace")

        def pa_clear(self) -> None:
            """Remove the circuit, destroy all plots and free ngspice's command history."""
            self.pa_command("remcirc")
            self.pa_command("destroy all")
            self._ngspice_shared.ngSpice_Command(ffi.NULL)
            self.clear_output()  # PySpice's own stdout/stderr lists

    return QuietNgSpiceShared


_shared_class = None


def _get_shared(library_path: str | os.PathLike | None):
    """Return the process-wide ngspice, loading it on first use.

    Raises:
        NgspiceNotFoundError: the library is missing or cannot be loaded.
        ParameterError: ``library_path`` names a different library than the one already loaded.
    """
    global _shared, _shared_path, _shared_file, _shared_class
    if library_path is not None:
        requested = os.fspath(library_path)
        if os.sep in requested and not os.path.exists(requested):
            raise _not_found(f"no file {requested!r}")
    else:
        requested = None
    with _load_lock:
        if _shared is not None:
            if requested is not None and not _same_library(requested, _shared_path, _shared_file):
                raise ParameterError(
                    f"library_path: ngspice is already loaded from {_shared_file!r} in this "
                    f"process; one shared ngspice per process (asked for {requested!r})"
                )
            return _shared
        path = requested or find_ngspice_library()
        if path is None:
            raise _not_found("libngspice not found by ctypes.util.find_library or in "
                             "/usr/lib, /usr/local/lib; set NGSPICE_LIBRARY_PATH")
        _install_log_filter()
        if _shared_class is None:
            _shared_class = _make_shared_class()
        try:
            instance = _shared_class(path)
        except OSError as exc:
            raise _not_found(f"cannot load {path!r}: {exc}") from exc
        instance.pa_clear()
        instance._pa_output = []
        _shared, _shared_path, _shared_file = instance, path, _loaded_file(path)
        return _shared


def _loaded_file(name: str) -> str:
    """The real file behind a loaded library name (a soname is looked up in /proc/self/maps)."""
    if os.sep in name and os.path.exists(name):
        return os.path.realpath(name)
    stem = os.path.basename(name).split(".so")[0].split(".dylib")[0]
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            for line in maps:
                path = line.split()[-1] if line.strip() else ""
                if path.startswith("/") and os.path.basename(path).startswith(stem + "."):
                    return os.path.realpath(path)
    except OSError:
        pass
    return name


def _same_library(requested: str, loaded_name: str | None, loaded_file: str | None) -> bool:
    if requested in (loaded_name, loaded_file):
        return True
    if os.sep not in requested:  # a soname such as "libngspice.so.0"
        return bool(loaded_file) and os.path.basename(loaded_file).startswith(requested)
    return os.path.realpath(requested) == loaded_file


@contextmanager
def _exclusive() -> Iterator[None]:
    """Serialise runs; a re-entrant call from the same thread raises SimulationError."""
    global _owner
    me = threading.get_ident()
    if _owner == me:
        raise SimulationError(
            "PySpiceBackend.run called re-entrantly (from inside a running simulation); "
            "the ngspice shared library runs one simulation at a time"
        )
    with _run_lock:
        _owner = me
        try:
            yield
        finally:
            _owner = None


class PySpiceBackend(SpiceBackend):
    """Runs decks in the ngspice shared library (``libngspice``) through PySpice.

    Args:
        library_path: path or soname of ``libngspice``; default: found automatically (see
            :func:`find_ngspice_library`).  The library is loaded once per process; a later
            backend asking for a different file raises ``ParameterError``.

    Raises:
        NgspiceNotFoundError: the library is missing or cannot be loaded (message has the
            install hint).
    """

    name = "pyspice"

    def __init__(self, library_path: str | os.PathLike | None = None) -> None:
        self._ngspice = _get_shared(library_path)

    @property
    def library_path(self) -> str:
        """The file this process's ngspice shared library was loaded from."""
        return _shared_file or _shared_path or ""

    @property
    def ngspice_version(self) -> int | None:
        """ngspice's major version, e.g. 39."""
        return self._ngspice.ngspice_version

    def run(self, deck: str, vectors: Iterable[str], consume=None) -> SpiceResult:
        """Simulate ``deck`` (see :meth:`SpiceBackend.run`) and return the requested vectors.

        The vectors of the result are rows of one array (views), collected from ngspice's
        ``SendData`` callback during the run; ngspice itself keeps no output data (``.save none``).

        ``consume``, when given, takes the data instead of the result:

        * if it has a method ``points(names, scale, block)``, that is called *during* the run with
          blocks of consecutive points: ``scale`` (k,) [s or Hz] and ``block`` (k, len(names)),
          the requested vectors in the order of ``names`` (the requested names, duplicates
          dropped); both are views of a reused buffer, valid during the call only.  Nothing but
          the scale is kept: the result has no vectors.
        * otherwise ``consume(name, values, scale)`` is called with each vector after the run; a
          vector for which it returns True is not kept in the result.

        Raises:
            ParameterError: malformed deck or vector name.
            SimulationError: ngspice reported an error or a vector is missing; the message
                quotes ngspice's error lines and its last output lines.
        """
        lines, analysis = prepare_deck(deck)
        names = normalize_vectors(vectors)
        with _exclusive():
            if _shared_broken:
                raise SimulationError(_shared_broken)
            ng = self._ngspice
            ng.pa_clear()  # in case an earlier run was interrupted
            ng._pa_output = []
            try:
                return self._run_loaded(ng, lines, analysis, names, consume)
            finally:
                ng._pa_collector = None
                if ng._pa_exit is None:
                    ng.pa_clear()

    def _run_loaded(self, ng, lines: list[str], analysis: str, names: list[str], consume=None) -> SpiceResult:
        deck = lines + [".save none"] + save_lines(names) + [".end", ""]  # an empty line after .end
        rc = ng.pa_circuit(deck)
        self._check_exit(ng)
        errors = find_error_lines(ng._pa_output)
        if rc or errors:
            raise simulation_error(
                "ngspice could not load the deck", clean_output(ng._pa_output), errors
            )
        scale_name = SCALE_NAMES[analysis]
        points = getattr(consume, "points", None)
        collector = _Collector(names, scale_name, analysis == "ac", points)
        ng._pa_collector = collector
        rc = ng.pa_command("run")
        ng._pa_collector = None
        self._check_exit(ng)
        output = clean_output(ng._pa_output)
        errors = find_error_lines(output)
        if rc or errors:
            raise simulation_error("ngspice simulation failed", output, errors)
        plot = ng.pa_current_plot()
        if not plot.lower().startswith(analysis):
            raise simulation_error(
                f"ngspice produced no {analysis} plot (current plot {plot!r})", output
            )
        scale, rows = collector.finish(output)
        data = {}
        for name, values in zip(names, rows):
            if points is not None or consume is None or not consume(name, values, scale):
                data[name] = values
        return SpiceResult(scale, scale_name, data if points is None else {}, output)

    @staticmethod
    def _check_exit(ng) -> None:
        global _shared_broken
        if ng._pa_exit is not None:
            status = ng._pa_exit[0]
            _shared_broken = (
                f"the ngspice shared library requested exit (status {status}) and cannot be "
                "used any more in this process; use the 'subprocess' backend or restart"
            )
            raise simulation_error(_shared_broken, clean_output(ng._pa_output))

    def __repr__(self) -> str:
        return f"PySpiceBackend(library_path={self.library_path!r})"



class _Collector:
    """The requested vectors of one run, taken from ngspice's ``SendData`` callback.

    Points are gathered BLOCK at a time into a (BLOCK, 1 + vectors) buffer (the scale first);
    full blocks are kept (or handed to ``points`` and the buffer reused).  ngspice sends the
    values of every vector of the plot on each accepted point; the wanted ones are read from
    fixed addresses (:class:`_Gather`).
    """

    BLOCK = 1024

    def __init__(self, names: list[str], scale_name: str, is_complex: bool, points=None):
        self.names = names
        self.keys = [scale_name] + [_plot_vector_name(n) for n in names]
        self.dtype = np.complex128 if is_complex else np.float64
        self.points = points
        self.error: Exception | None = None
        self.new_plot()

    def new_plot(self) -> None:
        """Forget everything: ngspice starts a new plot (its callback structures are new)."""
        self.vecsa, self.gather, self.available = None, None, []
        self.blocks: list[np.ndarray] = []
        self.scales: list[np.ndarray] = []
        self.buf = np.empty((self.BLOCK, len(self.keys)), dtype=self.dtype)
        self.k = 0

    def add(self, data, count: int) -> None:
        """One point: called by the callback with ngspice's ``vecvaluesall`` struct."""
        if self.error is not None:
            return
        if self.vecsa is None or data.vecsa != self.vecsa:
            if self.blocks or self.scales or self.k:
                raise SimulationError("ngspice changed its vectors during the run")
            self._resolve(data, count)
        if self.gather is not None:
            self.gather(self.buf[self.k])
            self.k += 1
            if self.k == self.BLOCK:
                self._flush()

    def _resolve(self, data, count: int) -> None:
        from PySpice.Spice.NgSpice.Shared import ffi

        self.vecsa = data.vecsa
        self.available = [ffi.string(data.vecsa[i].name).decode("utf-8", "replace") for i in range(count)]
        index = {name.lower(): i for i, name in enumerate(self.available)}
        if all(key in index for key in self.keys):
            self.gather = _Gather(data.vecsa, [index[key] for key in self.keys], self.dtype)

    def _flush(self) -> None:
        if not self.k:
            return
        block = self.buf[:self.k]
        if self.points is not None:
            self.scales.append(block[:, 0].real.astype(float))
            self.points(self.names, self.scales[-1], block[:, 1:])
        else:
            self.blocks.append(block.copy() if self.k < self.BLOCK else self.buf)
            if self.k == self.BLOCK:
                self.buf = np.empty_like(self.buf)
        self.k = 0

    def finish(self, output: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """(scale [s or Hz], one row per requested vector) once the run is over; the rows are
        empty when the data went to ``points``.

        Raises:
            SimulationError: a requested vector is missing, no point was sent, or the callback
                failed.
        """
        if self.error is not None:  # raised in the callback (a consumer's own error as it is)
            raise self.error
        if self.vecsa is None:
            raise simulation_error("ngspice sent no data points", output)
        available = {name.lower() for name in self.available}
        missing = [n for n, key in zip(self.names, self.keys[1:]) if key not in available]
        if self.keys[0] not in available:
            raise simulation_error(f"ngspice plot has no {self.keys[0]} vector", output)
        if missing:
            raise simulation_error(
                f"no vector {missing[0]!r} in the results; available: "
                + ", ".join(_user_vector_name(n) for n in self.available if n.lower() != self.keys[0]),
                output,
            )
        self._flush()
        if self.points is not None:
            return np.concatenate(self.scales), np.empty((len(self.names), 0))
        total = sum(b.shape[0] for b in self.blocks)
        out = np.empty((len(self.keys), total), dtype=self.dtype)
        start = 0
        while self.blocks:                      # freed block by block: ~1x the data at the peak
            block = self.blocks.pop(0)
            out[:, start:start + block.shape[0]] = block.T
            start += block.shape[0]
        return out[0].real.astype(float), out[1:]


class _Gather:
    """Reads the values of chosen vectors from ngspice's ``vecvalues`` structs in one numpy
    ``take``: the structs stay at their addresses for the whole plot, so one float64 view
    spanning them is indexed at their ``creal`` (and ``cimag``) fields.  Falls back to reading
    the structs one by one if a field is not 8-byte aligned."""

    def __init__(self, vecsa, indices: list[int], dtype):
        from PySpice.Spice.NgSpice.Shared import ffi

        self.vecsa, self.indices, self.complex = vecsa, indices, dtype == np.complex128
        addresses = np.array([int(ffi.cast("uintptr_t", vecsa[i])) for i in indices], dtype=np.int64)
        fields = [addresses + ffi.offsetof("vecvalues", "creal")]
        if self.complex:
            fields.append(addresses + ffi.offsetof("vecvalues", "cimag"))
        low = int(min(f.min() for f in fields))
        high = int(max(f.max() for f in fields)) + 8
        self.view = None
        if all(np.all((f - low) % 8 == 0) for f in fields):
            memory = ffi.buffer(ffi.cast("char *", low), high - low)
            self.view = np.frombuffer(memory, dtype=np.float64)
            self.offsets = [(f - low) // 8 for f in fields]

    def __call__(self, row: np.ndarray) -> None:
        """Fill ``row`` (one point, the chosen vectors in order)."""
        if self.view is None:
            values = [self.vecsa[i] for i in self.indices]
            row[:] = [complex(v.creal, v.cimag) for v in values] if self.complex else [v.creal for v in values]
        elif self.complex:
            row.real = self.view[self.offsets[0]]
            row.imag = self.view[self.offsets[1]]
        else:
            self.view.take(self.offsets[0], out=row, mode="clip")


def _plot_vector_name(name: str) -> str:
    """``v(c0)`` -> ``c0``, ``i(vdrive)`` -> ``vdrive#branch`` (ngspice's names in a plot)."""
    name = name.strip().lower()
    inner = name[2:-1]
    return inner + "#branch" if name.startswith("i(") else inner


def _user_vector_name(name: str) -> str:
    lower = name.lower()
    if lower.endswith("#branch"):
        return f"i({lower[:-7]})"
    if "#" in lower or "@" in lower or lower.startswith("v-sweep"):
        return lower
    return f"v({lower})"
