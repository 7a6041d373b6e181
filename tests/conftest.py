"""Shared fixtures and skips."""

from __future__ import annotations

import shutil

import pytest

from pyactuator.model.parameters import preset


def ngspice_available() -> bool:
    """True when the ngspice program is on PATH (the shared library comes with it on Debian)."""
    return shutil.which("ngspice") is not None


needs_ngspice = pytest.mark.skipif(not ngspice_available(), reason="ngspice not installed (make test installs it)")


@pytest.fixture
def paper():
    """The paper's 9375 x 2000 x 200 um sample (Table 1)."""
    return preset("paper-9375x2000x200")


@pytest.fixture
def paper_sheet(paper):
    """The paper's sample with an assumed sheet resistance of 20 ohm/sq (not given by the paper)."""
    return paper.replace(sheet_resistance_ohm_sq=20.0)
