"""BLAS thread control for the solvers' small and medium dense linear algebra.

On this project's 2-core machines, multi-threaded OpenBLAS on matrices of a few hundred rows
is slower than one thread, and pathologically slower (10-20x measured for a 1000 x 1000
eigendecomposition) when the other core is busy. The solvers therefore run their linear
algebra with one BLAS thread (via threadpoolctl, a dependency); the caller's setting is
restored on exit.
"""

from __future__ import annotations

import contextlib

__all__ = ["single_blas_thread", "one_blas_thread"]


_CONTROLLER = None


def _controller():
    """One threadpoolctl controller per process: building one scans every loaded library
    (about 14 ms), which a fit that builds a solver per evaluation cannot afford."""
    global _CONTROLLER
    if _CONTROLLER is None:
        import scipy.linalg  # noqa: F401  scipy's own OpenBLAS must be loaded to be seen and limited
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


def single_blas_thread():
    """Context manager limiting BLAS to one thread (no-op if threadpoolctl is missing)."""
    try:
        controller = _controller()
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return contextlib.nullcontext()
    return controller.limit(limits=1, user_api="blas")


def one_blas_thread(function):
    """Decorator: run ``function`` with :func:`single_blas_thread` (fits and diagnoses: their
    noise estimates, residual products and small solves lose 2x with two BLAS threads on
    two cores, more when the other core is busy)."""
    import functools

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with single_blas_thread():
            return function(*args, **kwargs)

    return wrapper
