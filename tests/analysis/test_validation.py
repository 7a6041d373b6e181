"""Every row of `pyactuator validate` is a test: closed forms, cross-checks, convergence orders."""

from __future__ import annotations

import pytest
from conftest import ngspice_available

from pyactuator.analysis.validation import CASES, format_table, run_validation


@pytest.mark.parametrize("case", list(CASES))
def test_validation_case(case):
    rows = run_validation([case], with_ngspice=ngspice_available())
    print("\n" + format_table(rows))
    if case in ("cross-check",) and not ngspice_available():
        pytest.skip("needs ngspice")
    assert rows, "a validation case must produce rows"
    failed = [r for r in rows if not r.passed]
    assert not failed, format_table(failed)
