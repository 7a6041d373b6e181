"""CLI command modules; each provides ``register(subparsers)``."""

from . import simulate

COMMAND_MODULES = [simulate]
