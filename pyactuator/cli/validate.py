"""Command ``validate``: run the validation cases and print the table."""

from __future__ import annotations

import argparse
import shutil
import sys

from pyactuator.cli.common import check_outputs


def register(sub) -> None:
    """Add the command to the CLI."""
    from pyactuator.analysis.validation import CASES

    p = sub.add_parser("validate", help="check the solvers against closed forms and each other",
                       description="Run the validation cases (closed forms, cross-check of the two solvers, "
                       "convergence in N and time step) and print case, expected, obtained, tolerance, pass. "
                       "Exits 1 when any case fails.")
    p.add_argument("--case", action="append", choices=list(CASES), help="run only these cases (repeatable)")
    p.add_argument("--no-ngspice", action="store_true", help="skip the cases that need ngspice")
    p.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``pyactuator validate``: print the validation table; exit code 1 when a case fails."""
    from pyactuator.analysis.validation import format_table, run_validation

    check_outputs(args, ("json",))
    with_ngspice = not args.no_ngspice
    if with_ngspice and shutil.which("ngspice") is None:
        print("ngspice not found: skipping the cases that need it (install: apt-get install ngspice libngspice0)",
              file=sys.stderr)
        with_ngspice = False
    rows = run_validation(args.case, with_ngspice, progress=lambda n: print(f"running {n} ...", file=sys.stderr))
    print(format_table(rows))
    if args.json:
        from pyactuator.io.jsonout import write_json

        write_json(args.json, [r.__dict__ for r in rows])
    return 0 if all(r.passed for r in rows) else 1
