"""Helpers shared by the tests (imported as ``helpers``: ``pythonpath = ["tests"]`` in pyproject).

Fixtures stay in ``conftest.py``; what a test module imports by name lives here, so that no
test imports ``conftest``.
"""

from __future__ import annotations

import shutil

import pytest


def ngspice_available() -> bool:
    """True when the ngspice program is on PATH (the shared library comes with it on Debian)."""
    return shutil.which("ngspice") is not None


needs_ngspice = pytest.mark.skipif(not ngspice_available(), reason="ngspice not installed (make test installs it)")
