"""Time integration of the powers (pyactuator.analysis.integration): exact vs quadrature, time grids."""

from __future__ import annotations

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.analysis.integration import energy_time_grid, exact_interval_energies
from pyactuator.analysis.power import analyse
from pyactuator.analysis.power_model import PowerModel
from pyactuator.errors import ParameterError
from pyactuator.solvers.native import NativeSolver, time_grid


def test_exact_integration_beats_quadrature(paper_sheet):
    wave = pa.SquareWave(1.5, 0.5)
    t = energy_time_grid(wave, 4.0, 1e-3)
    sol = NativeSolver(pa.ActuatorModel(paper_sheet).discretise(8)).solve(wave, t, fields=True)
    res = {m: analyse(sol, integration=m, junctions=False).balance for m in ("exact", "hermite", "trapezoid")}
    # the beam's transients (130 Hz .. 10 kHz modes) are not resolved by 1 ms samples: only the
    # exact integral of the powers along the trajectory closes the mechanical balance
    assert res["exact"]["mechanical"]["relative"] < 1e-8
    assert res["trapezoid"]["mechanical"]["relative"] > 1e3 * res["exact"]["mechanical"]["relative"]
    assert res["hermite"]["electrical"]["relative"] < 1e-3 * res["trapezoid"]["electrical"]["relative"]


def test_doubling_equals_van_loan(paper_sheet):
    wave = pa.SquareWave(1.5, 1.0)
    t = energy_time_grid(wave, 1.2, 1e-3)
    disc = pa.ActuatorModel(paper_sheet).discretise(5)
    sol = NativeSolver(disc).solve(wave, t, fields=True)
    pm = PowerModel(disc)
    X = pm.states(sol)
    names = ["e_in", "e_diss", "m_in", "m_diss"]
    a = exact_interval_energies(pm, names, X, sol.voltage_V, t, method="doubling")
    b = exact_interval_energies(pm, names, X, sol.voltage_V, t, method="vanloan")
    for k in names:
        assert np.max(np.abs(a[k] - b[k])) <= 1e-8 * np.max(np.abs(b[k])), k


def test_grid_must_contain_the_breakpoints(paper_sheet):
    wave = pa.SquareWave(1.5, 0.5)
    disc = pa.ActuatorModel(paper_sheet).discretise(3)
    sol = NativeSolver(disc).solve(wave, time_grid(2.0, 1e-3), fields=True)
    with pytest.raises(ParameterError, match="breakpoint"):
        analyse(sol, wave=wave)
    for step in (1e-3, 1e-4, 2.5e-4):
        t = energy_time_grid(wave, 3.0, step)
        assert np.min(np.diff(t)) > 0.99 * wave.rise_time_s
        bp = wave.breakpoints(3.0)
        bp = bp[(bp > 0) & (bp < 3.0)]
        assert np.all(np.isin(bp, t))
