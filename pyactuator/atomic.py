"""Atomic file output: every file pyactuator writes goes through :func:`atomic_path`.

The content is written to a temporary file in the target's own directory (same file
system) and renamed over the target with :func:`os.replace` only when writing succeeded.
A reader therefore sees the previous file or the complete new one, never a truncated
one; a failing, interrupted (Ctrl-C) or terminated (SIGTERM, see
:func:`raise_on_sigterm`) command leaves an existing good file byte-identical and no
temporary file behind.

This module sits at the bottom of the package (it imports nothing of pyactuator), so
parameter files (model), CSV / JSON (io), netlists (spice), solutions (solvers) and
figures (plotting) all share one implementation.
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "write_text_atomic", "Terminated", "raise_on_sigterm"]


class Terminated(BaseException):
    """Raised in the main thread when the process receives SIGTERM (see :func:`raise_on_sigterm`).

    A ``BaseException`` like ``KeyboardInterrupt``, so that ``except Exception`` blocks do not
    swallow it while cleanup (``finally``, :func:`atomic_path`) still runs.
    """


def _terminate(signum, frame):  # noqa: ARG001 - signal handler signature
    raise Terminated(f"terminated by signal {signum}")


def raise_on_sigterm() -> None:
    """Turn SIGTERM into :class:`Terminated` in the main thread (the CLI calls this at start)."""
    with contextlib.suppress(ValueError):        # not in the main thread: leave the default
        signal.signal(signal.SIGTERM, _terminate)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` if the block succeeds.

    The temporary name keeps the target's suffix (``.name.XXXX.tmp.png``) so that writers
    which infer the format from the suffix (matplotlib, numpy's ``savez``) behave as for the
    target.  On any exception (including :class:`Terminated` and ``KeyboardInterrupt``) the
    temporary file is removed and the target is untouched.
    """
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".tmp{target.suffix}",
                               dir=target.parent if str(target.parent) else ".")
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        _keep_mode(target, tmp_path)
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def _keep_mode(target: Path, tmp: Path) -> None:
    """Give the new file the old file's permissions, or the umask default (mkstemp makes 0600)."""
    try:
        mode = target.stat().st_mode & 0o777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    os.chmod(tmp, mode)


def write_text_atomic(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`); returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding=encoding)
    return Path(path)
