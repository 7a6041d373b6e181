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


def energy_example_args(argv, description: str):
    """``--out DIR`` and ``--sheet-resistance OHM_SQ`` of the energy figure examples: (out, R_sq)."""
    from pyactuator.analysis.energy import PAPER_SHEET_RESISTANCE_OHM_SQ

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", default="demo-output", help="directory for the figure (default demo-output)")
    p.add_argument("--sheet-resistance", type=float, default=PAPER_SHEET_RESISTANCE_OHM_SQ, metavar="OHM_SQ",
                   help=f"assumed sheet resistance (default {PAPER_SHEET_RESISTANCE_OHM_SQ:g} ohm/sq)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return out, args.sheet_resistance
