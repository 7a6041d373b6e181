"""The paper's section 4.2 beside the model (pyactuator.analysis.paper)."""

from __future__ import annotations

from pyactuator.analysis.paper import paper_case, paper_comparison


def test_paper_comparison_rows(paper_sheet):
    _, an = paper_case(duration_s=8.0)
    rows = paper_comparison(analysis=an)
    assert all(len(r) == 5 for r in rows)
    for case, expected, obtained, tol, passed in rows:
        assert case.startswith("energy: ")
        assert isinstance(expected, float) and isinstance(obtained, float)
        if tol is None:
            assert passed is None
        else:
            assert isinstance(passed, bool) and passed, case
    # the paper's "7 %" electrochemical efficiency is what remains after several cycles, not the maximum
    got = {r[0].split(" (")[0]: r[2] for r in rows}
    assert got["energy: max electrochemical efficiency"] > 0.4
