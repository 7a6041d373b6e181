"""CLI command modules; each provides ``register(subparsers)``."""

from . import effects, fit, identify, simulate, validate

COMMAND_MODULES = [simulate, validate, identify, fit, effects]
