"""A drive-delay column of the fit's Jacobian simulates only its own file
(FitProblem.evaluate_delay_step) and gives exactly the full evaluation's residual."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pyactuator.inference.fit import Instrument, _files
from pyactuator.inference.fit.parameters import resolve_free
from pyactuator.inference.fit.problem import FitProblem
from pyactuator.io.measurement import read_measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import load_parameters

RECORDS = Path(__file__).resolve().parents[2] / "independent" / "records" / "control"


def test_delay_step_equals_the_full_evaluation():
    meas = [read_measurement(RECORDS / f"seed{k}.csv") for k in range(2)]
    model = ActuatorModel(load_parameters(RECORDS / "params.toml"))
    fps = resolve_free(model, ["through_resistance_ohm", "capacitance_F"], None, None)
    inst = Instrument()
    problem = FitProblem(_files(meas, model, None, [{}, {}], None, None, inst, []), model, fps, inst, 6,
                         "centred", {}, [])
    assert problem.size == problem.n_physics + 2              # one delay per file
    x = problem.start()
    base = problem.evaluate(x)
    file_outputs, calls = problem._file_outputs, []
    problem._file_outputs = lambda *a: calls.append(1) or file_outputs(*a)
    fast = []
    for i in range(problem.n_physics, problem.size):
        xp = x.copy()
        xp[i] += 1e-3
        fast.append((xp, problem.evaluate_delay_step(base, xp)))
    assert len(calls) == 2                                    # one file simulated per delay column
    for xp, ev in fast:
        full = problem.evaluate(xp)
        assert np.array_equal(ev.residual, full.residual)
        assert ev.offsets == full.offsets
