"""Command ``effects``: list the registered physical effects and their parameters."""

from __future__ import annotations

import argparse
import inspect


def register(sub) -> None:
    """Add the command to the CLI."""
    p = sub.add_parser("effects", help="list the physical effects that --add and diagnose know",
                       description="List every registered physical effect (built-in, entry point "
                       "'pyactuator.effects', or registered by user code) with its parameters, "
                       "bounds and what it looks like in residuals.")
    p.add_argument("--show", metavar="NAME", help="print one effect's full documentation")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``pyactuator effects``: list the registered effects; returns the exit code."""
    from pyactuator.model.effects import get_effect, registry

    if args.show:
        eff = get_effect(args.show)
        print(f"{eff.name} ({'linear' if eff.linear else 'non-linear'})\n")
        print(inspect.getdoc(type(eff)) or "")
        _print_parameters(eff)
        return 0
    for name, cls in sorted(registry().items()):
        eff = cls()
        doc = (inspect.getdoc(cls) or "").splitlines()
        print(f"{name:22s} {'linear' if eff.linear else 'non-linear':10s} {doc[0] if doc else ''}")
        _print_parameters(eff, indent="    ")
    return 0


def _print_parameters(eff, indent: str = "") -> None:
    for p in eff.parameters:
        print(f"{indent}  {p.name} = {p.default:g}  in [{p.lower:g}, {p.upper:g}]  {p.doc}")
    if eff.signature:
        print(f"{indent}  in residuals: {eff.signature}")
