"""Shared fixtures (test modules import helpers from ``helpers``, never from here)."""

from __future__ import annotations

import pytest

from pyactuator.model.parameters import preset


def pytest_report_header(config):
    """numpy / scipy versions and every BLAS threadpoolctl sees (library, version, kernel
    architecture, threads): the numbers of the suite depend on them (README.md, "Where the test
    suite is known to pass")."""
    import numpy
    import scipy
    import scipy.linalg  # noqa: F401 -- loads scipy's own OpenBLAS, so that threadpoolctl lists it
    from threadpoolctl import threadpool_info

    lines = [f"numpy {numpy.__version__}, scipy {scipy.__version__}"]
    for lib in threadpool_info():
        lines.append(f"{lib.get('user_api')}: {lib.get('internal_api')} {lib.get('version')}, architecture "
                     f"{lib.get('architecture', '?')}, {lib.get('num_threads')} threads ({lib.get('prefix')})")
    return lines


@pytest.fixture
def paper():
    """The paper's 9375 x 2000 x 200 um sample (Table 1)."""
    return preset("paper-9375x2000x200")


@pytest.fixture
def paper_sheet(paper):
    """The paper's sample with an assumed sheet resistance of 20 ohm/sq (not given by the paper)."""
    return paper.replace(sheet_resistance_ohm_sq=20.0)
