"""Only the modes that matter (issue 12 item 1): the reduced ladder and beam of NativeSolver
against the full modal solution.

The reference is the native solver with every mode (``truncate=False``) whose beam modes are
computed accurately: the dense eigenproblem of the flexibility ``M^1/2 K^-1 M^1/2`` (K^-1
from triangular solves of the curvature operator), because the eigenproblem of K itself
loses ~cond(K) eps in the lowest modes (cond ~1e12 at 1000 cells).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.waveforms import PiecewiseLinear, SquareWave
from pyactuator.solvers.modal import cluster_error_factor, cluster_nodes
from pyactuator.solvers.native import NativeSolver, reduced_beam, reduced_ladder, time_grid

NAMES = ["current_A", "tip_displacement_m"]
CELLS = 200
WAVE = SquareWave(1.5, 0.1)
T = time_grid(20.0, 1e-3)
TOL = 1e-11     # of each output's peak (issue 12 asks <= 1e-9; achieved 5e-13 at 200 cells)


def accurate_full_solver(disc) -> NativeSolver:
    """Every mode, the beam's from the dense flexibility eigenproblem."""
    disc.beam.__dict__["modes"] = disc.beam.flexibility_modes()
    return NativeSolver(disc, truncate=False)


def rel_error(a: dict, b: dict, names=NAMES) -> float:
    return max(float(np.max(np.abs(a[n] - b[n])) / np.max(np.abs(b[n]))) for n in names)


@pytest.fixture
def sheet_models(paper_sheet):
    return {effects: ActuatorModel(paper_sheet, list(effects))
            for effects in [(), ("strain_lag",), ("leakage",), ("contact_resistance",)]}


@pytest.mark.parametrize("effects", [(), ("strain_lag",), ("leakage",), ("contact_resistance",)])
def test_truncated_equals_the_full_modal_solution(sheet_models, effects):
    disc = sheet_models[effects].discretise(CELLS)
    reduced = NativeSolver(disc, truncate=True)
    assert reduced.ladder.kept + reduced.ladder.nodes < CELLS / 5
    assert reduced.beam_reduction is not None and reduced.beam_reduction.omega.size < CELLS / 2
    out = reduced.response(WAVE, T, NAMES)
    ref = accurate_full_solver(disc).response(WAVE, T, NAMES)
    assert rel_error(out, ref) <= TOL


def test_stated_bounds_hold(sheet_models):
    disc = sheet_models[()].discretise(CELLS)
    reduced = NativeSolver(disc, truncate=True)
    out = reduced.response(WAVE, T, NAMES)
    ref = accurate_full_solver(disc).response(WAVE, T, NAMES)
    V = WAVE(T)
    tv = abs(V[0]) + float(np.sum(np.abs(np.diff(V))))
    lad, beam = reduced.ladder, reduced.beam_reduction
    R_current = lad.current[0]
    current_bound = float(lad.bound_per_volt(R_current)[0]) * float(np.max(np.abs(V)))
    current_err = np.max(np.abs(out["current_A"] - ref["current_A"]))
    assert current_err <= current_bound + 1e-13 * np.max(np.abs(ref["current_A"]))
    # the beam's bound (plus the ladder's, carried through the tip's static gain, both tiny)
    tip_err = np.max(np.abs(out["tip_displacement_m"] - ref["tip_displacement_m"]))
    assert tip_err <= beam.tip_bound_per_volt * tv + 1e-13 * np.max(np.abs(ref["tip_displacement_m"]))
    info = reduced.solve(WAVE, T, fields=False).info                 # the same bounds, reported
    assert info["tip_truncation_bound_m"] == pytest.approx(beam.tip_bound_per_volt * tv, rel=1e-12)
    assert info["current_cluster_bound_A"] == pytest.approx(current_bound, rel=1e-12)


def test_kept_modes_do_not_grow_with_the_cell_count(paper_sheet):
    sizes = []
    for n in (200, 400):
        disc = ActuatorModel(paper_sheet).discretise(n)
        lad = reduced_ladder(disc)
        beam = reduced_beam(disc, lad)
        sizes.append((lad.kept + lad.nodes, beam.omega.size))
    assert sizes[0][0] == sizes[1][0] and abs(sizes[0][1] - sizes[1][1]) <= 4


@pytest.mark.parametrize("effects", [(), ("strain_lag",)])
def test_fields_and_rates_with_the_static_correction(sheet_models, effects):
    disc = sheet_models[effects].discretise(CELLS)
    t = time_grid(12.0, 2e-3)
    fields = ["v_m", "vdot_m_s", "q_C", "kappa_1_m", "state_V"]
    out = NativeSolver(disc, truncate=True).response(WAVE, t, fields)
    ref = accurate_full_solver(disc).response(WAVE, t, fields)
    assert rel_error(out, ref, ["v_m", "q_C", "kappa_1_m", "state_V"]) <= TOL
    # the rate of the static part is exact; the dropped modes' own velocity is what remains
    # (achieved 1.5e-9 without lag, 8e-13 with: the lag smooths the curvature's kinks)
    assert rel_error(out, ref, ["vdot_m_s"]) <= 2e-8


def test_large_deflection_reads_the_corrected_slope(paper_sheet):
    disc = ActuatorModel(paper_sheet, ["large_deflection"]).discretise(CELLS)
    out = NativeSolver(disc, truncate=True).response(WAVE, T, NAMES)
    ref = accurate_full_solver(disc).response(WAVE, T, NAMES)
    assert rel_error(out, ref) <= TOL


def test_measured_style_drive(paper_sheet):
    """Switches at sub-sample instants with 1 us ramps (the fit's records)."""
    t_k = np.array([0.0, 1.0033, 1.003301, 6.0071, 6.007101, 11.2, 40.0])
    wave = PiecewiseLinear(t_k, np.array([0.0, 0.0, 1.5, 1.5, -1.5, -1.5, -1.5]))
    disc = ActuatorModel(paper_sheet).discretise(CELLS)
    t = time_grid(31.0, 1e-2)
    out = NativeSolver(disc, truncate=True).response(wave, t, NAMES)
    ref = accurate_full_solver(disc).response(wave, t, NAMES)
    assert rel_error(out, ref) <= TOL


def test_other_structures_fall_back_to_every_mode(paper_sheet):
    disc = ActuatorModel(paper_sheet, ["ion_diffusion"]).discretise(CELLS)
    assert reduced_ladder(disc) is None                      # two cell time constants
    solver = NativeSolver(disc, truncate=True)
    assert solver.ladder.kept == len(disc.mna.state_nodes)
    assert reduced_beam(ActuatorModel(paper_sheet, ["timoshenko"]).discretise(CELLS), solver.ladder) is None


def test_cluster_interpolation_bound():
    lower, upper, count = 0.6, 0.7, 4
    x, A = cluster_nodes(lower, upper, count)
    c, h = 0.5 * (lower + upper), 0.5 * (upper - lower)
    t = np.linspace(0, 400, 400001)
    worst = 0.0
    for mu in np.linspace(lower, upper, 41):
        ell = A.T @ ((mu - c) / h) ** np.arange(count)
        assert np.allclose(A.T @ np.vander((x - c) / h, count, increasing=True).T, np.eye(count))
        err = np.abs(np.exp(-mu * t) - ell @ np.exp(-np.outer(x, t)))
        worst = max(worst, float(np.sum(err) * (t[1] - t[0])))
    assert worst <= cluster_error_factor(lower, upper, count)
    assert worst >= 1e-3 * cluster_error_factor(lower, upper, count)   # the bound is not vacuous


@needs_ngspice
@pytest.mark.parametrize("effects", [(), ("strain_lag",)])
def test_cosimulation_with_the_projected_beam(sheet_models, effects):
    """From 64 cells the co-simulation drives only the kept beam modes (charges projected as
    ngspice hands each vector over): it equals the every-mode co-simulation within that
    path's own beam-eigenvalue error (7.5e-9 at 200 cells), and the native solver within
    ngspice's tolerances."""
    from pyactuator.solvers.cosim import CoSimulation

    disc = sheet_models[effects].discretise(CELLS)
    t = time_grid(12.0, 1e-3)
    streamed = CoSimulation(disc).solve(WAVE, t, fields=False)
    assert streamed.info.get("streamed") and streamed.info["beam_modes"] < CELLS / 2
    every = CoSimulation(disc, truncate=False).solve(WAVE, t, fields=False)
    native = accurate_full_solver(disc).response(WAVE, t, NAMES)
    tip = np.ravel(native["tip_displacement_m"])
    peak = np.max(np.abs(tip))
    assert np.max(np.abs(streamed.tip_displacement_m - every.tip_displacement_m)) <= 1e-7 * peak
    assert np.max(np.abs(streamed.tip_displacement_m - tip)) <= 1e-5 * peak          # achieved 8e-7
    assert np.array_equal(streamed.current_A, every.current_A)


@pytest.mark.parametrize("sheet, effects", [(0.0, ("contact_resistance",)), (0.0, ()), (20.0, ("leakage",))])
def test_ladder_reduction_from_the_threshold(paper, sheet, effects):
    """64 cells (the threshold): the ladder is reduced, the beam keeps every mode; without
    sheet resistance the compact part has rank 1 (one rail node) or 0 (the rail is the clamp)."""
    disc = ActuatorModel(paper.replace(sheet_resistance_ohm_sq=sheet), list(effects)).discretise(64)
    reduced = NativeSolver(disc)
    assert reduced.ladder.kept + reduced.ladder.nodes < 64 and reduced.beam_reduction is None
    out = reduced.response(WAVE, T, NAMES)
    ref = NativeSolver(disc, truncate=False).response(WAVE, T, NAMES)
    assert rel_error(out, ref) <= TOL
