"""CLI command modules; each provides ``register(subparsers)``."""

from . import bondgraph, compare, diagnose, effects, energy, fit, identify, simulate, validate

COMMAND_MODULES = [simulate, validate, identify, fit, effects, energy, bondgraph, compare, diagnose]
