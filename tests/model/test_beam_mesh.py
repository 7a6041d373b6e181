"""Beam mesh independent of the cell count (issue 12 item 2).

The beam has M segments (``discretise(cells, beam_segments=M)``, default M = min(N, 208)); the
N cells' piecewise-constant curvature reaches its nodes as the hat-weighted mean
(``Discretisation.node_curvature_map``), which makes the static deflection exact at every beam
node for any M.  Checked against the closed-form deflection of a cantilever with piecewise-
constant free curvature kappa_k = 2 alpha q_k / (w h^2 dx) (achieved 2.5e-14 at N = 3000,
M = 208), the Euler-Bernoulli frequencies (observed order 2.000, the error constants of
FREQUENCY_ERROR_CONSTANTS), the M = N native solution (tip within 7.4e-8 of its peak at N = 500,
M = 208), the energy balance and the bond graph with M != N.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_triangular

from pyactuator.analysis.bondgraph import build_bond_graph, energy_coordinates
from pyactuator.analysis.power import analyse, energy_time_grid
from pyactuator.errors import ParameterError
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.beam import (
    BEAM_SEGMENTS,
    FREQUENCY_ERROR_CONSTANTS,
    Beam,
    beam_segments_for,
    default_beam_segments,
    hat_curvature_map,
)
from pyactuator.model.parameters import preset
from pyactuator.model.timoshenko import euler_bernoulli_cantilever_frequencies_Hz
from pyactuator.model.waveforms import SquareWave
from pyactuator.solvers.native import NativeSolver, time_grid


def cell_curvature(disc, seed: int = 0) -> np.ndarray:
    """kappa_k = c q_k [1/m] for positive, uneven cell charges q_k [C] (a charging front)."""
    x = disc.circuit.x_cells_m / disc.params.geometry.length_m
    q = 1e-6 * (np.exp(-3 * x) + 0.3 * np.random.default_rng(seed).uniform(size=x.size))
    return disc.curvature_per_charge * q


def exact_deflection(kappa: np.ndarray, length_m: float, x_m: np.ndarray) -> np.ndarray:
    """v(x) [m] of a cantilever with curvature kappa_k [1/m] on N equal cells: the double integral."""
    n = kappa.size
    a, b = np.arange(n) * length_m / n, np.arange(1, n + 1) * length_m / n
    ramp = lambda s: np.clip(s, 0.0, None) ** 2            # noqa: E731
    return 0.5 * (ramp(x_m[:, None] - a[None, :]) - ramp(x_m[:, None] - b[None, :])) @ kappa


def _paper():
    return preset("paper-9375x2000x200")


def test_default_mesh_and_the_aligned_map():
    assert BEAM_SEGMENTS == beam_segments_for(1e-4, 2) == 208
    assert [default_beam_segments(n) for n in (1, 2, 100, 208, 209, 3000)] == [2, 2, 100, 208, 208, 208]
    assert ActuatorModel(_paper()).discretise(1000).beam.cells == 208
    beam = Beam(_paper().geometry, _paper().mechanical, 9)
    assert np.array_equal(hat_curvature_map(9, 9), beam.cell_to_node)
    assert np.allclose(hat_curvature_map(1000, 37).sum(axis=1), 1.0, rtol=0, atol=1e-15)
    with pytest.raises(ParameterError):
        ActuatorModel(_paper()).discretise(10, beam_segments=1)


@pytest.mark.parametrize("cells, segments", [(1000, 37), (3000, 208), (7, 3), (5, 12)])
def test_static_shape_is_exact_on_any_mesh(cells, segments):
    """D v = node curvature (the static equations K v = F_a kappa) gives the closed form at every node."""
    disc = ActuatorModel(_paper()).discretise(cells, beam_segments=segments)
    beam, L = disc.beam, disc.params.geometry.length_m
    assert beam.cells == segments
    kappa = cell_curvature(disc)
    exact = exact_deflection(kappa, L, beam.x_nodes_m[1:])
    dx = L / cells
    assert exact[-1] == pytest.approx(np.sum(kappa * dx * (L - (np.arange(cells) + 0.5) * dx)), rel=1e-13)
    v = solve_triangular(beam.curvature_operator, disc.node_curvature_map @ kappa, lower=True)
    assert np.max(np.abs(v - exact)) <= 1e-12 * np.max(np.abs(exact))          # achieved 2.5e-14
    via_segments = solve_triangular(beam.curvature_operator, beam.cell_to_node @ (disc.beam_map @ kappa), lower=True)
    assert np.max(np.abs(via_segments - exact)) <= 1e-12 * np.max(np.abs(exact))


@pytest.mark.parametrize("effects", [(), ("timoshenko",)])
def test_static_tip_through_the_stiffness(effects):
    """The force the solvers use (active_force_map, K): the same exact shape, to eps cond(K)."""
    disc = ActuatorModel(_paper(), list(effects)).discretise(400, beam_segments=24)
    beam = disc.beam
    kappa = cell_curvature(disc, seed=1)
    v = beam.displacement_operator @ np.linalg.solve(beam.stiffness, disc.active_force_map @ kappa)
    exact = np.r_[0.0, exact_deflection(kappa, disc.params.geometry.length_m, beam.x_nodes_m[1:])]
    assert np.max(np.abs(v - exact)) <= 1e-10 * np.max(np.abs(exact))          # achieved 5e-13 / 1.1e-11


def test_frequencies_converge_at_second_order():
    p = _paper()
    exact = euler_bernoulli_cantilever_frequencies_Hz(p.geometry, p.mechanical, 3)
    ms = (40, 80, 160)
    err = np.array([Beam(p.geometry, p.mechanical, m).natural_frequencies_Hz(3) / exact - 1 for m in ms])
    order = np.log2(err[1] / err[2])
    assert np.all(np.abs(order - 2.0) < 0.01)                                  # achieved 1.998 .. 2.000
    assert np.allclose(-err[2] * ms[2] ** 2, FREQUENCY_ERROR_CONSTANTS, rtol=2e-3)   # achieved 4e-4
    f = Beam(p.geometry, p.mechanical, BEAM_SEGMENTS).natural_frequencies_Hz(2)
    assert np.all(np.abs(f / exact[:2] - 1) < 1e-4)                            # 2.0e-5, 9.9e-5


def test_native_tip_on_the_default_mesh_matches_the_cell_mesh(paper_sheet):
    model, wave, t = ActuatorModel(paper_sheet), SquareWave(1.5, 0.2), time_grid(6.0, 2e-3)
    names = ["current_A", "tip_displacement_m"]
    own = NativeSolver(model.discretise(500)).response(wave, t, names)
    cell = NativeSolver(model.discretise(500, beam_segments=500)).response(wave, t, names)
    tip = cell["tip_displacement_m"]
    assert np.max(np.abs(own["tip_displacement_m"] - tip)) <= 1e-6 * np.max(np.abs(tip))   # achieved 7.4e-8
    assert np.array_equal(own["current_A"], cell["current_A"])                 # the circuit never sees the beam


def test_fields_energy_and_bond_graph_on_a_coarser_beam(paper_sheet):
    disc = ActuatorModel(paper_sheet).discretise(12, beam_segments=5)
    wave = SquareWave(1.5, 0.5)
    t = energy_time_grid(wave, 3.0, 1e-3)
    sol = NativeSolver(disc).solve(wave, t, fields=True)
    assert sol.v_m.shape == (6, t.size) and sol.q_C.shape == (12, t.size)
    assert np.array_equal(sol.x_nodes_m, disc.beam.x_nodes_m)
    # the bending moment the Solution derives equals E I (D v - P kappa_a) of the discretisation
    EI = disc.beam.bending_stiffness_N_m2
    moment = EI * (disc.beam.curvature_operator @ sol.v_m[1:] - disc.node_curvature_map @ sol.kappa_1_m)
    assert np.max(np.abs(sol.M_N_m[:-1] - moment)) <= 2e-12 * np.max(np.abs(moment))   # achieved 2.4e-13
    balance = analyse(sol, wave=wave).balance
    for dom in ("electrical", "mechanical"):
        assert balance[dom]["relative"] <= 1e-8, balance[dom]                   # achieved 1e-13 / 3e-10
    eq = build_bond_graph(disc).equations()
    A, B, _ = disc.state_space()
    T = energy_coordinates(disc)
    At = T @ A @ np.linalg.inv(T)
    assert np.max(np.abs(eq.A - At) / np.max(np.abs(At), axis=1)[:, None]) < 1e-10
    assert np.max(np.abs(eq.B[:, 0] - T @ B)) < 1e-10 * np.max(np.abs(T @ B))


@pytest.mark.parametrize("bad", [0, -3, 2.5, "x", True])
def test_bad_beam_segments_are_refused(bad):
    """Not an integer >= 2: a ParameterError naming the value (2.5 used to become 2 silently)."""
    from pyactuator.errors import ParameterError
    from pyactuator.model.parameters import preset

    with pytest.raises(ParameterError, match="beam_segments"):
        ActuatorModel(preset("paper-9375x2000x200")).discretise(300, beam_segments=bad)
