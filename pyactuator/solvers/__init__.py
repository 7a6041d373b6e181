"""Stage 3, solvers: a discretised model plus a drive -> outputs or a :class:`Solution`.

Every solver answers the same two calls (:class:`Solver`): ``response(wave, t_s, outputs)``
returns the named outputs a fit needs (``current_A``, ``tip_displacement_m``, ``v_m`` ...)
on the times ``t_s``; ``solve(wave, t_s, fields=...)`` returns a full :class:`Solution`.
:func:`make_solver` is the one place where a solver is chosen.

``native`` (exact modal solution of the linear coupled system), ``nonlinear`` (stiff
integration for non-linear circuit elements), ``cosim`` (ngspice circuit, exact modal
beam), ``transformer`` (energy-consistent two-way coupling), ``modal`` (the exact
piecewise-linear recursion they share), ``solution`` (the result object), ``threads``
(single-threaded BLAS for small dense work).
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol, runtime_checkable

import numpy as np

from pyactuator.errors import ParameterError

__all__ = ["Solver", "make_solver", "SOLVERS", "PORTS", "FIT_NONLINEAR_OPTIONS"]

#: Solver names: ``native`` is pyactuator's own (the exact modal solver for linear state
#: equations, the non-linear integrator otherwise); ``nonlinear`` forces the integrator;
#: ``ngspice`` is the co-simulation (ngspice circuit + exact modal beam).
SOLVERS = ("native", "nonlinear", "ngspice")
#: Coupling ports: ``mse`` (moment source, the paper's) or ``tf`` (energy-consistent transformer).
PORTS = ("mse", "tf")
#: Non-linear solver options for fits and diagnoses: the error (~3e-7 of the peak at
#: rtol 1e-6) is far below any measurement noise, and each evaluation is 3-5x cheaper than
#: at the library default rtol 1e-8.
FIT_NONLINEAR_OPTIONS = {"rtol": 1e-6, "window_steps": 5}


@runtime_checkable
class Solver(Protocol):
    """What every solver offers (native, nonlinear, ngspice co-simulation, transformer)."""

    disc: Any

    def response(self, wave, t_s: np.ndarray, outputs: list[str]) -> dict[str, np.ndarray]:
        """The named outputs on the times ``t_s`` [s] (SI units, from rest at t = 0)."""

    def solve(self, wave, t_s: np.ndarray, fields: bool | str = "auto"):
        """A full :class:`~pyactuator.solvers.solution.Solution` on the times ``t_s`` [s]."""


def make_solver(model, cells: int = 10, layout: str = "centred", solver: str = "native",
                port: str = "mse", backend: str = "pyspice",
                options: Mapping[str, Any] | None = None) -> Solver:
    """The solver for ``model`` (an :class:`~pyactuator.model.actuator.ActuatorModel` or a
    :class:`~pyactuator.model.actuator.Discretisation`), discretised with ``cells`` cells.

    ``solver``: one of :data:`SOLVERS`; ``port``: one of :data:`PORTS` (``tf`` is one
    linear system solved natively); ``backend``: the ngspice backend (``pyspice`` or
    ``subprocess``); ``options``: keyword arguments of the non-linear solver (e.g.
    :data:`FIT_NONLINEAR_OPTIONS`) or the co-simulation (``options`` string of ngspice).
    """
    if solver not in SOLVERS:
        raise ParameterError(f"solver = {solver!r}: unknown; allowed: {', '.join(SOLVERS)}")
    if port not in PORTS:
        raise ParameterError(f"port = {port!r}: unknown; allowed: {', '.join(PORTS)}")
    disc = model if hasattr(model, "circuit") else model.discretise(cells, layout)
    opts = dict(options or {})
    if port == "tf":
        if solver == "ngspice":
            raise ParameterError("port 'tf' is one linear system solved natively; use solver 'native'")
        from pyactuator.solvers.transformer import TFCoupling

        return TFCoupling(disc)
    if solver == "ngspice":
        from pyactuator.solvers.cosim import CoSimulation

        return CoSimulation(disc, backend, **opts)
    linear = disc.model.has_linear_dynamics and disc.circuit.is_linear
    if solver == "native" and linear:
        from pyactuator.solvers.native import NativeSolver

        return NativeSolver(disc)
    from pyactuator.solvers.nonlinear import NonlinearSolver

    return NonlinearSolver(disc, **opts)
