"""pyactuator: ionic polymer (PEDOT / PEO-NBR) trilayer bending actuators.

Data flows one way: parameters -> model (physics + effects) -> discretisation -> solver
backend (ngspice co-simulation or native) -> solution -> analyses -> plots / CLI.

Quickstart::

    import pyactuator as pa
    sim = pa.Simulation(pa.preset("paper-9375x2000x200"))
    sol = sim.solve(pa.SquareWave(1.5, 0.1), duration_s=20)
    print(sol.tip_displacement_m.max())

Importing pyactuator is light: it imports neither matplotlib nor PySpice.
"""

from pyactuator.errors import (
                     FitError,
                     MeasurementError,
                     NgspiceNotFoundError,
                     ParameterError,
                     PyActuatorError,
                     SimulationError,
)
from pyactuator.model.actuator import ActuatorModel, Discretisation
from pyactuator.model.parameters import (
                     ActuatorParameters,
                     Coupling,
                     Electrochemical,
                     Geometry,
                     Mechanical,
                     load_parameters,
                     preset,
                     preset_names,
                     save_parameters,
)
from pyactuator.model.waveforms import PiecewiseLinear, SineWave, SquareWave, StepWave
from pyactuator.simulation import Simulation
from pyactuator.solvers.solution import Solution

__version__ = "0.1.0"


def __getattr__(name: str):
    """``pa.sweep``, ``pa.fit_each`` and ``pa.diagnose_each`` (:mod:`pyactuator.batch`), imported on
    first use (PEP 562), so that ``import pyactuator`` stays light (Dask only when an engine starts)."""
    if name == "sweep":
        from pyactuator.batch.sweep import sweep

        return sweep
    if name == "fit_each":
        from pyactuator.batch.each import fit_each

        return fit_each
    if name == "diagnose_each":
        from pyactuator.batch.each import diagnose_each

        return diagnose_each
    raise AttributeError(f"module 'pyactuator' has no attribute {name!r}")


__all__ = [
    "ActuatorModel", "ActuatorParameters", "Coupling", "Discretisation", "Electrochemical",
    "FitError", "Geometry", "MeasurementError", "Mechanical", "NgspiceNotFoundError",
    "ParameterError", "PiecewiseLinear", "PyActuatorError", "Simulation", "SimulationError",
    "SineWave", "Solution", "SquareWave", "StepWave", "diagnose_each", "fit_each", "load_parameters", "preset",
    "preset_names", "save_parameters", "sweep",
]
