"""The beam's slowest modes stay accurate at large N (Beam.modes: SVD of the factor of K from
SVD_MIN_CELLS cells on): the modal sum of the static response equals the exact finite-difference
static shape D^-1 P kappa, which needs no eigen-decomposition (two banded triangular factors).

With the banded eigensolver of K the static tip was off by 3.6e-5 at N = 1000 (eps cond(K));
achieved with the SVD: 4.7e-11 at N = 1000, 6e-13 at N = 100."""

from __future__ import annotations

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.model.beam import SVD_MIN_CELLS, Beam


@pytest.mark.parametrize("cells, tol", [(SVD_MIN_CELLS - 1, 2e-9), (100, 1e-11), (1000, 5e-10)])
def test_modal_static_tip_equals_the_exact_static_shape(cells, tol):
    p = pa.preset("paper-9375x2000x200")
    beam = Beam(p.geometry, p.mechanical, cells)
    omega, phi = beam.modes
    kappa = np.ones(cells)                                     # uniform active curvature [1/m]
    exact = np.linalg.solve(beam.curvature_operator, beam.cell_to_node @ kappa)[-1]
    assert exact == pytest.approx(0.5 * p.geometry.length_m**2, rel=1e-12)   # kappa L^2 / 2
    force = beam.active_force_operator @ kappa
    modal = phi[-1] @ ((phi.T @ force) / omega**2)
    assert abs(modal / exact - 1) < tol
    assert np.all(np.diff(omega) > 0)                        # slowest first
    assert np.allclose(phi.T @ (beam.mass_diagonal[:, None] * phi), np.eye(cells), atol=1e-9)
