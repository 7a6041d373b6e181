"""CLI command modules; each provides ``register(subparsers)``."""

from . import simulate, validate

COMMAND_MODULES = [simulate, validate]
