"""Every row of `pyactuator validate` is a test: closed forms, cross-checks, convergence orders."""

from __future__ import annotations

import math

import pytest
from helpers import ngspice_available

from pyactuator.analysis.validation import (
    CASES,
    TOLERANCES,
    Check,
    case_rc,
    format_table,
    run_validation,
)


@pytest.mark.parametrize("case", list(CASES))
def test_validation_case(case):
    rows = run_validation([case], with_ngspice=ngspice_available())
    print("\n" + format_table(rows))
    if case in ("cross-check",) and not ngspice_available():
        pytest.skip("needs ngspice")
    assert rows, "a validation case must produce rows"
    failed = [r for r in rows if not r.passed]
    assert not failed, format_table(failed)


def test_rc_peak_row_compares_the_simulated_peak_with_the_closed_form():
    """The peak row checks the solver: obtained is the simulated peak, expected the closed form's."""
    rows = {r.case: r for r in case_rc(with_ngspice=False)}
    peak = rows["RC peak current, native, vs eq. 3.1 [mA]"]
    # +/-1.5 V square from rest: the largest current is just after the first reversal, 3 V / 645 ohm
    # minus what is left of the first charging, 1.5 V / 645 ohm e^(-5 s / RC) (edges of 0.1 ms)
    hand = 1e3 * (3.0 - 1.5 * math.exp(-5.0 / (645.0 * 2.09e-3))) / 645.0
    assert peak.expected == pytest.approx(hand, rel=1e-3)
    assert abs(peak.obtained - peak.expected) <= TOLERANCES["rc_peak"] * peak.expected
    assert peak.passed


def test_check_rows():
    assert Check.close("x", 2.0, 2.0 + 1e-9, 1e-8).passed
    assert not Check.close("x", 2.0, 2.1, 1e-3).passed
    assert not Check.close("x", 2.0, 2.1, 0.05, relative=False).passed
    assert Check.below("y", 1e-7, 1e-6).passed and not Check.below("y", 1e-5, 1e-6).passed
