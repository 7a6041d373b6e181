"""BLAS thread control for the solvers' small and medium dense linear algebra.

On this project's 2-core machines, multi-threaded OpenBLAS on matrices of a few hundred rows
is slower than one thread, and pathologically slower (10-20x measured for a 1000 x 1000
eigendecomposition) when the other core is busy. The solvers therefore run their linear
algebra with one BLAS thread (via threadpoolctl, a dependency); the caller's setting is
restored on exit.
"""

from __future__ import annotations

import contextlib

__all__ = ["single_blas_thread"]


def single_blas_thread():
    """Context manager limiting BLAS to one thread (no-op if threadpoolctl is missing)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
