"""Command-line interface: ``pyactuator COMMAND ...`` (a thin layer over the library).

Each command lives in a module of this package that provides
``register(subparsers)``; every command has ``--help``.  Exit codes: 0 success,
2 usage or input errors (bad option, bad parameter or data file), 1 failures
(simulation or fit failed, a validation case did not pass).
"""

from __future__ import annotations

import argparse
import sys

from pyactuator.errors import MeasurementError, ParameterError, PyActuatorError

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered command."""
    from pyactuator import __version__
    from pyactuator.cli import (
        bondgraph,
        compare,
        diagnose,
        effects,
        energy,
        fit,
        identify,
        impedance,
        simulate,
        sweep,
        validate,
    )

    parser = argparse.ArgumentParser(
        prog="pyactuator",
        description="Simulate, identify and diagnose ionic polymer trilayer bending actuators.",
    )
    parser.add_argument("--version", action="version", version=f"pyactuator {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in (simulate, validate, identify, fit, effects, energy, bondgraph, compare, diagnose, impedance, sweep):
        mod.register(sub)
    _add_formats_epilog(sub)
    return parser


#: Where every command's help and input errors point for the file formats.
FORMATS_DOC = "docs/formats.md"
_EPILOG = (f"File formats (measurement and impedance CSV, parameter TOML with [effects.NAME] and "
           f"[instrument] tables, JSON outputs, netlists, sweep tables): {FORMATS_DOC} in the pyactuator "
           "repository. Exit codes: 0 success, 1 failure, 2 bad input.")


def _add_formats_epilog(subparsers) -> None:
    """Give every command (and sub-command) an epilog naming the formats document."""
    for parser in subparsers.choices.values():
        parser.epilog = ((parser.epilog + "\n\n") if parser.epilog else "") + _EPILOG
        for action in parser._actions:                      # nested commands (identify rc, ...)
            if isinstance(action, argparse._SubParsersAction):
                _add_formats_epilog(action)


def _with_formats_hint(message: str) -> str:
    """An input error that does not point to a document yet gets the formats document appended."""
    return message if "docs/" in message else f"{message} (see {FORMATS_DOC})"


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1 failure, 2 usage / input error)."""
    from pyactuator.atomic import Terminated, raise_on_sigterm

    parser = build_parser()
    args = parser.parse_args(argv)
    raise_on_sigterm()
    try:
        code = args.func(args)
    except (ParameterError, MeasurementError) as exc:
        print(f"pyactuator {args.command}: error: {_with_formats_hint(str(exc))}", file=sys.stderr)
        return 2
    except PyActuatorError as exc:
        print(f"pyactuator {args.command}: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"pyactuator {args.command}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"pyactuator {args.command}: terminated (SIGTERM); no output file was replaced", file=sys.stderr)
        return 143
    except BrokenPipeError:  # output piped into e.g. `head`, which closed early
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return int(code or 0)

