"""SPICE backend that runs the ``ngspice`` program in batch mode, one process per run.

The deck is written to a temporary directory with a ``.control`` block appended before ``.end``::

    .control
    set filetype=binary
    set noaskquit
    run
    write result.raw <vectors>
    quit 0
    .endc

``quit 0`` is needed: without it ``ngspice -b`` exits with status 1 ("no simulations run").
The binary raw file holds IEEE doubles, so the numbers are bit-for-bit those ngspice computed.
Failure is read from ngspice's output (it exits 0 after e.g. "Timestep too small" and even writes
a partial raw file), from a non-zero exit status, and from a missing raw file or vector.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Iterable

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

__all__ = ["SubprocessBackend", "read_raw"]

_DECK_NAME = "deck.cir"
_RAW_NAME = "result.raw"


class SubprocessBackend(SpiceBackend):
    """Runs each deck with ``ngspice -b`` in a fresh process.

    Args:
        executable: program name (looked up on ``PATH``) or path; default ``"ngspice"``.
        timeout: seconds one run may take, ``None`` for no limit.

    Raises:
        NgspiceNotFoundError: the executable is not found (message has the install hint).
        ParameterError: ``timeout`` is not a positive number.
    """

    name = "subprocess"

    def __init__(self, executable: str | os.PathLike = "ngspice", timeout: float | None = None):
        found = shutil.which(os.fspath(executable))
        if found is None:
            raise NgspiceNotFoundError(
                f"the ngspice program {os.fspath(executable)!r} was not found; "
                f"{NgspiceNotFoundError.INSTALL_HINT}"
            )
        if timeout is not None and not (isinstance(timeout, (int, float)) and timeout > 0):
            raise ParameterError(
                f"timeout: must be a positive number of seconds or None, not {timeout!r}"
            )
        self.executable = found
        self.timeout = timeout

    def run(self, deck: str, vectors: Iterable[str], consume=None) -> SpiceResult:
        """Simulate ``deck`` (see :meth:`SpiceBackend.run`) and return the requested vectors.

        ``consume(name, values, scale)``, when given, is called with each vector as it is read
        (raw files one at a time); a vector for which it returns True is not kept in the result.

        Raises:
            ParameterError: malformed deck or vector name.
            SimulationError: ngspice failed, timed out, or a vector is missing; the message
                quotes ngspice's error lines and its last ~20 output lines.
            NgspiceNotFoundError: the executable disappeared since the backend was made.
        """
        lines, analysis = prepare_deck(deck)
        names = normalize_vectors(vectors)
        control = [
            ".control",
            "set filetype=binary",
            "set noaskquit",
            "run",
            # ngspice's `write` takes a limited number of arguments: one file per chunk
            *(f"write {_chunk_name(k)} " + " ".join(n.lower() for n in names[k:k + _WRITE_CHUNK])
              for k in range(0, len(names), _WRITE_CHUNK)),
            "quit 0",
            ".endc",
            ".end",
            "",
        ]
        env = dict(os.environ)
        # Relative .include paths keep resolving against the caller's directory.
        env.setdefault("NGSPICE_INPUT_DIR", os.getcwd())
        with tempfile.TemporaryDirectory(prefix="pyactuator-ngspice-") as tmp:
            work = Path(tmp)
            (work / _DECK_NAME).write_text("\n".join(lines + save_lines(names) + control), encoding="utf-8")
            try:
                proc = subprocess.run(
                    [self.executable, "-b", _DECK_NAME],
                    cwd=work,
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    timeout=self.timeout,
                    check=False,
                )
            except FileNotFoundError as exc:
                raise NgspiceNotFoundError(
                    f"cannot run {self.executable!r}: {exc}; {NgspiceNotFoundError.INSTALL_HINT}"
                ) from exc
            except subprocess.TimeoutExpired as exc:
                text = (exc.stdout or b"").decode("utf-8", "replace")
                raise simulation_error(
                    f"ngspice timed out after {self.timeout} s", clean_output(text.splitlines())
                ) from None
            output = clean_output(proc.stdout.decode("utf-8", "replace").splitlines())
            errors = find_error_lines(output)
            if proc.returncode != 0 or errors:
                raise simulation_error(
                    f"ngspice simulation failed (exit status {proc.returncode})", output, errors
                )
            expected = SCALE_NAMES[analysis]
            scale = None
            vectors_out = {}
            for k in range(0, len(names), _WRITE_CHUNK):      # one raw file at a time (memory)
                raw_path = work / _chunk_name(k)
                if not raw_path.exists():
                    raise simulation_error("ngspice wrote no results", output)
                scale_name, variables, data = read_raw(raw_path.read_bytes())
                if scale_name != expected:
                    raise simulation_error(f"ngspice produced a {scale_name} scale, not {expected}", output)
                if scale is None:
                    scale = data[:, 0].real.astype(float)
                by_lower = {name.lower(): index for index, name in enumerate(variables)}
                for name in names[k:k + _WRITE_CHUNK]:
                    index = by_lower.get(name.lower())
                    if index is None:
                        raise simulation_error(
                            f"no vector {name!r} in the results; have {variables[1:]}", output
                        )
                    column = data[:, index]
                    values = column.copy() if analysis == "ac" else column.real.copy()
                    if consume is None or not consume(name, values, scale):
                        vectors_out[name] = values
                del data
        return SpiceResult(scale, scale_name, vectors_out, output)

    def __repr__(self) -> str:  # noqa: D105
        return f"SubprocessBackend(executable={self.executable!r}, timeout={self.timeout!r})"


_WRITE_CHUNK = 200


def _chunk_name(start: int) -> str:
    return _RAW_NAME if start == 0 else f"result{start}.raw"


def read_raw(content: bytes) -> tuple[str, list[str], np.ndarray]:
    """Parse the first plot of an ngspice binary raw file.

    Returns:
        ``(scale_name, variable_names, data)``: ``data`` has one row per point and one column per
        variable (column 0 is the scale); float64 for real plots, complex128 for complex ones; a
        read-only view of ``content`` (no copy) on little-endian machines.

    Raises:
        SimulationError: the file is not a binary raw file or is truncated.
    """
    marker = b"Binary:\n"
    end = content.find(marker)
    if end < 0:
        raise SimulationError("ngspice raw file: no 'Binary:' section (ascii is not supported)")
    header = content[:end].decode("utf-8", "replace").splitlines()
    fields: dict[str, str] = {}
    variables: list[str] = []
    in_variables = False
    for line in header:
        if in_variables and line[:1] in ("\t", " "):
            parts = line.split()
            if len(parts) >= 2:
                variables.append(parts[1])
            continue
        in_variables = False
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key = key.strip().lower()
        fields[key] = value.strip()
        if key == "variables":
            in_variables = True
    try:
        n_vars = int(fields["no. variables"])
        n_points = int(fields["no. points"])
    except (KeyError, ValueError) as exc:
        raise SimulationError(f"ngspice raw file: bad header ({exc})") from None
    if len(variables) != n_vars:
        raise SimulationError(
            f"ngspice raw file: {len(variables)} variable lines, header says {n_vars}"
        )
    complex_data = "complex" in fields.get("flags", "").lower()
    dtype = np.dtype("<c16") if complex_data else np.dtype("<f8")
    start = end + len(marker)
    size = n_points * n_vars * dtype.itemsize
    if len(content) - start < size:
        raise SimulationError(
            f"ngspice raw file truncated: {len(content) - start} data bytes, need {size}"
        )
    data = np.frombuffer(content, dtype=dtype, count=n_points * n_vars, offset=start)
    data = data.reshape(n_points, n_vars).astype(dtype.newbyteorder("="), copy=False)
    return variables[0].lower(), variables, data
