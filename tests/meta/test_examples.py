"""Every example script runs (as `make demo` runs it) and writes its figure."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
SCRIPTS = sorted(p for p in EXAMPLES.glob("*.py") if not p.name.startswith("_") and p.name != "run_all.py")


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_example_runs(script, tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    monkeypatch.chdir(tmp_path)
    mod = runpy.run_path(str(script), run_name="example")
    assert mod["main"](["--out", str(tmp_path / "out")]) == 0
    produced = list((tmp_path / "out").iterdir())
    assert produced, f"{script.name} wrote nothing"


def test_run_all_lists_every_script():
    sys.path.insert(0, str(EXAMPLES))
    mod = runpy.run_path(str(EXAMPLES / "run_all.py"), run_name="example")
    assert [p.name for p in mod["scripts"]()] == [p.name for p in SCRIPTS]
