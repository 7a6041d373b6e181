"""The tiled segment evaluation (one table of e^{lam pos h} shared by all tiles) against the
same closed form evaluated point by point (every tile one point, as before the tables)."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.waveforms import PiecewiseLinear, SquareWave
from pyactuator.solvers import modal
from pyactuator.solvers.native import NativeSolver, drive_on_grid, time_grid

NAMES = ["current_A", "tip_displacement_m", "v_m"]


def _grids():
    t = time_grid(4.0, 1e-3)
    mixed = np.r_[np.arange(0.0, 1.0, 1e-3 / 3), np.arange(1.0, 2.5, 1e-3), np.arange(2.5005, 4.0, 2e-3)]
    ramps = PiecewiseLinear([0.0, 0.5003, 0.5013, 1.7, 2.3, 4.1], [0.0, 0.0, 1.5, 1.5, -1.5, -1.5])
    return {"square": (SquareWave(1.5, 0.5), t), "ramps between samples": (ramps, t),
            "mixed steps": (SquareWave(1.5, 0.5), mixed)}


@pytest.mark.parametrize("case", list(_grids()))
@pytest.mark.parametrize("cells", [10, 100])
def test_tiles_equal_point_by_point(paper_sheet, case, cells, monkeypatch):
    wave, t = _grids()[case]
    solver = NativeSolver(ActuatorModel(paper_sheet).discretise(cells))
    drive = drive_on_grid(wave, t)
    C, _, _ = solver.output_matrix(NAMES)
    tiles = modal.segment_tiles(drive.grid, drive.knots)
    assert tiles.offsets.size > 20 and np.count_nonzero(tiles.size > 20) >= 4     # tables are used
    tiled = solver.system.simulate(drive.grid, drive.V[None, :], C, method="segments", tiles=tiles)
    monkeypatch.setattr(modal, "TILE_MAX", 1)
    single = modal.segment_tiles(drive.grid, drive.knots)
    assert single.offsets.size == 1
    direct = solver.system.simulate(drive.grid, drive.V[None, :], C, method="segments", tiles=single)
    peak = np.max(np.abs(direct), axis=1, keepdims=True)
    assert np.all(np.abs(tiled - direct) <= 2e-14 * peak)      # (achieved: 2.1e-15)


def test_off_grid_points_become_single_tiles():
    t = np.r_[np.arange(0.0, 1.0, 1e-2), 1.0 + np.sort(np.random.default_rng(0).uniform(0, 1, 50))]
    knots = np.array([0, t.size - 1])
    tiles = modal.segment_tiles(t, knots)
    # the uniform stretch in long tiles but the one reaching into the random points
    assert np.all(tiles.size[tiles.tile[1:100 - tiles.offsets.size]] > 1)
    assert np.all(tiles.size[tiles.tile[101:]] == 1)
    # every point lies pos h after its tile's first one, to the grid's rounding
    dev = tiles.tau - tiles.T[tiles.tile] - tiles.offsets[tiles.pos]
    assert np.max(np.abs(dev)) <= modal.TILE_TOL * np.spacing(t[-1])


def test_many_outputs_by_states_equal_point_by_point(paper_sheet, monkeypatch):
    """More outputs than modes (fields) take the states path of the tiles."""
    wave, t = _grids()["ramps between samples"]
    solver = NativeSolver(ActuatorModel(paper_sheet).discretise(10))
    drive = drive_on_grid(wave, t)
    C, _, _ = solver.output_matrix(["u_V", "i_A", "q_C", "state_V", "kappa_1_m", "v_m", "vdot_m_s"])
    assert C.shape[0] > max(solver.system._segment_modes().lam.size, modal.STATES_MIN_OUTPUTS)
    tiled = solver.system.simulate(drive.grid, drive.V[None, :], C, method="segments",
                                   tiles=modal.segment_tiles(drive.grid, drive.knots))
    monkeypatch.setattr(modal, "TILE_MAX", 1)
    direct = solver.system.simulate(drive.grid, drive.V[None, :], C, method="segments",
                                    tiles=modal.segment_tiles(drive.grid, drive.knots))
    peak = np.max(np.abs(direct), axis=1, keepdims=True)
    assert np.all(np.abs(tiled - direct) <= 2e-14 * peak)
