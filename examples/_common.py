"""Helpers shared by the example scripts: an --out directory argument."""

from __future__ import annotations

import argparse
from pathlib import Path


def out_dir(argv, description: str) -> Path:
    """Parse ``--out DIR`` (default ``demo-output``), create it and return it."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default="demo-output", help="directory for the figures (default demo-output)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return out
