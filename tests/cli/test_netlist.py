"""`make netlists`: the Makefile's recipe is a real command and rewrites netlists/ unchanged."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

from pyactuator.cli.simulate import PAPER_NETLISTS

ROOT = Path(__file__).resolve().parents[2]


def netlists_recipe() -> list[str]:
    """The command of the Makefile's ``netlists`` target, split into words."""
    m = re.search(r"^netlists:[^\n]*\n\t([^\n]+)", (ROOT / "Makefile").read_text(), re.MULTILINE)
    assert m, "Makefile has no netlists target"
    return shlex.split(m.group(1))


def test_make_netlists_recipe_rewrites_the_committed_files_unchanged(tmp_path):
    words = netlists_recipe()
    assert words[0] == "$(PY)" and words[-1] == "netlists", words
    proc = subprocess.run([sys.executable, *words[1:-1], str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == sorted(PAPER_NETLISTS) == sorted(p.name for p in (ROOT / "netlists").glob("*.cir"))
    # text equality is right here: the element values are correctly rounded scalar arithmetic on
    # the parameters (products and quotients, no BLAS, LAPACK or libm) written with repr
    for name in written:
        assert (tmp_path / name).read_text() == (ROOT / "netlists" / name).read_text(), name
