"""One exception hierarchy for pyactuator.

Every error subclasses a built-in so that callers can catch either the specific
pyactuator class or the usual ``ValueError`` / ``RuntimeError``.
"""

from __future__ import annotations


class PyActuatorError(Exception):
    """Base class of every error raised on purpose by pyactuator."""


class ParameterError(PyActuatorError, ValueError):
    """A parameter set, option or argument is invalid (names the key and what is allowed)."""


class MeasurementError(PyActuatorError, ValueError):
    """A measurement file is invalid (names the file, line and column)."""


class SimulationError(PyActuatorError, RuntimeError):
    """A simulation failed; carries the solver's own message where there is one."""


class NgspiceNotFoundError(SimulationError):
    """ngspice (program or shared library) is not installed."""

    INSTALL_HINT = (
        "install it with `apt-get install ngspice libngspice0` (Debian/Ubuntu, as root), "
        "or run `make demo` / `make test`, which install it when missing"
    )


class FitError(PyActuatorError, RuntimeError):
    """A fit could not be set up or run."""
