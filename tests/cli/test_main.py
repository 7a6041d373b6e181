"""`python -m pyactuator` is the command line (pyactuator/__main__.py)."""

from __future__ import annotations

import subprocess
import sys

from pyactuator.cli import build_parser


def test_python_m_pyactuator_help_lists_every_command():
    proc = subprocess.run([sys.executable, "-m", "pyactuator", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage: pyactuator")
    commands = build_parser()._subparsers._group_actions[0].choices
    assert commands and all(name in proc.stdout for name in commands)


def test_python_m_pyactuator_without_command_is_a_usage_error():
    proc = subprocess.run([sys.executable, "-m", "pyactuator"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "usage: pyactuator" in proc.stderr
