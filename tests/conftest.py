"""Shared fixtures (test modules import helpers from ``helpers``, never from here)."""

from __future__ import annotations

import pytest

from pyactuator.model.parameters import preset


@pytest.fixture
def paper():
    """The paper's 9375 x 2000 x 200 um sample (Table 1)."""
    return preset("paper-9375x2000x200")


@pytest.fixture
def paper_sheet(paper):
    """The paper's sample with an assumed sheet resistance of 20 ohm/sq (not given by the paper)."""
    return paper.replace(sheet_resistance_ohm_sq=20.0)
