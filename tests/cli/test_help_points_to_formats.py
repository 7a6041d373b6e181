"""Every command's --help names the formats document, every input error points to a document,
and the repository refers to no file outside itself (issue 11 item 3)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from pyactuator.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]
# the paths a file of the repository must not name (spelled in pieces, so this file does not name them)
OUTSIDE = ("../" + "shared", "DESIGN" + ".md")


def _all_parsers(parser, path=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*path, name), sub
                yield from _all_parsers(sub, (*path, name))


def test_every_command_help_names_docs_formats_md():
    found = list(_all_parsers(build_parser()))
    assert len(found) >= 12
    for path, parser in found:
        assert "docs/formats.md" in parser.format_help(), path
    assert (ROOT / "docs" / "formats.md").is_file()


def test_input_errors_point_to_a_document(capsys, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,voltage_V\n0,0\n")
    assert main(["compare", str(bad), "--preset", "paper-9375x2000x200"]) == 2
    assert "docs/formats.md" in capsys.readouterr().err


def test_the_repository_refers_to_no_file_outside_itself_and_its_docs_exist():
    texts = [p for p in ROOT.rglob("*") if p.suffix in (".py", ".md", ".toml", ".cir") and ".venv" not in p.parts
             and "demo-output" not in p.parts and ".git" not in p.parts]
    for p in texts:
        text = p.read_text(encoding="utf-8", errors="replace")
        assert not [o for o in OUTSIDE if o in text], p
        for doc in set(re.findall(r"\bdocs/([\w-]+\.md)", text)):
            assert (ROOT / "docs" / doc).is_file(), (p, doc)
