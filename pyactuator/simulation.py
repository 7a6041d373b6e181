"""The facade: ``Simulation(params).solve(wave, duration_s)`` in one line.

It builds the model, the discretisation and the chosen solver lazily and caches them, so
repeated solves with other drives reuse the factorisations.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import ActuatorParameters
from pyactuator.model.waveforms import Waveform
from pyactuator.solvers import SOLVERS, Solver, make_solver
from pyactuator.solvers.solution import Solution

__all__ = ["Simulation", "output_grid_with_breakpoints"]



class Simulation:
    """Simulate one actuator.

    Parameters
    ----------
    params : ActuatorParameters or ActuatorModel
        An :class:`ActuatorModel` brings its own effects and coupling (then ``effects`` and
        ``coupling`` must stay at their defaults).
    cells : int
        Number of finite-difference cells N (default 10, as in the paper).
    solver : "native" (default: exact modal for linear models, the non-linear integrator
        otherwise), "nonlinear" or "ngspice" (co-simulation); see :data:`pyactuator.solvers.SOLVERS`.
    effects : names of physical effects (see ``pyactuator.model.effects.registry()``); default
        (None): the effects of the parameter set's ``[effects.NAME]`` tables, as on the command line.
    coupling : "curvature" (default, mesh independent) or "paper" (literal eq. 2.13).
    layout : "centred" (default, O(1/N^2)) or "forward" (the paper's forward difference).
    backend : ngspice backend for solver="ngspice": "pyspice" (default) or "subprocess".
    """

    def __init__(self, params: ActuatorParameters | ActuatorModel, cells: int = 10, solver: str = "native",
                 effects=None, coupling: str = "curvature", layout: str = "centred",
                 backend: str = "pyspice"):
        if solver not in SOLVERS:
            raise ParameterError(f"solver = {solver!r}: unknown; allowed: {', '.join(SOLVERS)}")
        if isinstance(params, ActuatorModel):
            if effects is not None or coupling != "curvature":
                raise ParameterError("Simulation(model): effects and coupling belong to the ActuatorModel")
            self.model = params
        else:
            self.model = (ActuatorModel.from_parameters(params, coupling) if effects is None
                          else ActuatorModel(params, tuple(effects), coupling))
        self.cells = cells
        self.solver_name = solver
        self.layout = layout
        self.backend = backend

    @cached_property
    def discretisation(self):
        """The N-cell discretisation (built on first use)."""
        return self.model.discretise(self.cells, self.layout)

    @cached_property
    def solver(self) -> Solver:
        """The solver object (built on first use by :func:`~pyactuator.solvers.make_solver`)."""
        return make_solver(self.discretisation, solver=self.solver_name, backend=self.backend)

    def solve(self, wave: Waveform, duration_s: float | None = None, step_s: float = 1e-3,
              t_s: np.ndarray | None = None, fields: bool | str = "auto") -> Solution:
        """Simulate ``wave`` from rest on a uniform grid (or on the times ``t_s``)."""
        from pyactuator.solvers.native import time_grid

        if t_s is None:
            if duration_s is None:
                raise ParameterError("give duration_s (and step_s) or t_s")
            t_s = time_grid(duration_s, step_s)
        return self.solver.solve(wave, np.asarray(t_s, dtype=float), fields=fields)


def output_grid_with_breakpoints(wave: Waveform, t_s: np.ndarray) -> np.ndarray:
    """``t_s`` [s] with the breakpoints of a piecewise-linear ``wave`` inside it added
    (:func:`pyactuator.solvers.native.merged_grid`: breakpoints within 1e-9 of the span of an
    output time are not added), so that the voltage sampled on the result, read linearly, is
    exactly the drive (a sine has no breakpoints: it is sampled as it is)."""
    from pyactuator.model.waveforms import SineWave
    from pyactuator.solvers.native import merged_grid

    t = np.asarray(t_s, dtype=float)
    if isinstance(wave, SineWave) or t.size < 2:
        return t
    grid = merged_grid(t, wave.breakpoints(float(t[-1])))[0]
    return grid[grid >= t[0]]                   # merged_grid adds t = 0 to a grid starting later
