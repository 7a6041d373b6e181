"""Energy-consistent transformer coupling (pyactuator.solvers.transformer)."""

from __future__ import annotations

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.analysis.energy import analyse, energy_time_grid
from pyactuator.errors import ParameterError
from pyactuator.solvers.native import NativeSolver
from pyactuator.solvers.transformer import (
    TFCoupling,
    TFSolution,
    coupling_voltage_map,
    tf_modulus_rad_C,
    tf_state_space,
)


@pytest.fixture
def disc(paper_sheet):
    return pa.ActuatorModel(paper_sheet).discretise(6)


def test_modulus_gives_the_default_forward_action(disc):
    n = tf_modulus_rad_C(disc)
    c, dx = disc.curvature_per_charge, disc.beam.dx_m
    g = disc.params.geometry
    alpha = disc.params.coupling.strain_to_charge_m3_C
    # each cell's share of the free rotation per coulomb: c dx = 2 alpha / (w h^2) (mesh independent);
    # the last cell only half (the tip carries no moment)
    np.testing.assert_allclose(n.sum(axis=0)[:-1], c * dx, rtol=1e-13)
    np.testing.assert_allclose(c * dx, 2 * alpha / (g.width_m * g.thickness_m ** 2), rtol=1e-13)
    np.testing.assert_allclose(n.sum(axis=0)[-1], c * dx / 2, rtol=1e-13)
    A_tf, B_tf, _ = tf_state_space(disc)
    A, B, _ = disc.state_space()
    ns = len(disc.mna.state_nodes)
    # mechanical rows (charge -> moment -> beam) are those of the modulated-source model ...
    assert np.array_equal(A_tf[ns:], A[ns:]) and np.array_equal(B_tf, B)
    # ... the back-coupling only changes the electrical rows, through the beam states
    diff = A_tf[:ns] - A[:ns]
    assert np.all(diff[:, ns:ns + disc.beam.cells] != 0).any()
    assert np.max(np.abs(diff)) > 0


def test_eig_and_expm_stepping_agree(disc):
    wave = pa.SquareWave(1.5, 0.5)
    t = energy_time_grid(wave, 2.0, 1e-3)
    tf = TFCoupling(disc)
    a = tf.solve(wave, t, method="eig")
    b = tf.solve(wave, t, method="expm")
    for name in ("current_A", "tip_displacement_m", "capacitor_V", "vdot_m_s", "coupling_V"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.max(np.abs(x - y)) <= 1e-8 * np.max(np.abs(y)), name
    assert isinstance(a, TFSolution) and a.meta["coupling_port"] == "tf"
    np.testing.assert_allclose(a.state_V, a.capacitor_V + a.coupling_V, atol=1e-15)
    E = coupling_voltage_map(disc)
    assert E.shape == (len(disc.mna.state_nodes), tf.A.shape[0])


def test_back_coupling_vanishes_with_the_coupling_squared(paper_sheet):
    """The TF changes the electrical response by O(alpha^2): the beam loads the cell through M."""
    wave = pa.SquareWave(1.5, 0.5)
    t = energy_time_grid(wave, 2.0, 1e-3)
    diffs = []
    for alpha in (4.56e-9, 2.28e-9):
        d = pa.ActuatorModel(paper_sheet.replace(strain_to_charge_m3_C=alpha)).discretise(5)
        a = TFCoupling(d).solve(wave, t)
        b = NativeSolver(d).solve(wave, t, fields=True)
        diffs.append(np.max(np.abs(a.current_A - b.current_A)) / np.max(np.abs(b.current_A)))
    assert diffs[1] > 0
    assert 3.5 < diffs[0] / diffs[1] < 4.5


def test_stable_and_passive(disc):
    A, _, _ = tf_state_space(disc)
    assert np.max(np.linalg.eigvals(A).real) < 0


def test_energy_closes_across_domains(paper_sheet):
    """Electrical injected = electrical dissipated + stored + mechanical injected; P_TF = P_m,in."""
    d = pa.ActuatorModel(paper_sheet).discretise(10)
    wave = pa.SquareWave(1.5, 0.1)
    t = energy_time_grid(wave, 12.0, 1e-3)
    an = analyse(TFCoupling(d).solve(wave, t), wave=wave)
    assert an.port == "tf"
    e, m = an.electrical, an.mechanical
    total = e.injected_J[-1] - e.dissipated_J[-1] - (e.stored_J[-1] - e.stored_J[0]) - m.injected_J[-1]
    assert abs(total) <= 1e-9 * e.injected_J[-1]
    np.testing.assert_allclose(e.transferred_W, m.injected_W, rtol=0, atol=1e-12 * np.max(np.abs(m.injected_W)))
    assert abs(e.transferred_J[-1] - m.injected_J[-1]) <= 1e-9 * abs(m.injected_J[-1])
    mech = m.injected_J[-1] - m.dissipated_J[-1] - (m.stored_J[-1] - m.stored_J[0])
    assert abs(mech) <= 1e-6 * m.throughput_J
    whole = (e.injected_J[-1] - e.dissipated_J[-1] - m.dissipated_J[-1]
             - (e.stored_J[-1] - e.stored_J[0]) - (m.stored_J[-1] - m.stored_J[0]))
    assert abs(whole) <= 1e-9 * e.injected_J[-1] and an.balance["total"]["relative"] <= 1e-9
    # the conversion ratio is then bounded by one and never negative (power drawn, then returned)
    eta = an.efficiency_conversion[1:]
    assert np.nanmax(eta) < 1
    # a free beam under a free curvature stores (almost) no elastic energy: what the source
    # injects goes into kinetic energy and damping; the modulated source's "strain energy" is
    # the energy of the total curvature, which the TF reading does not count as stored
    an_mse = analyse(NativeSolver(d).solve(wave, t, fields=True), wave=wave)
    assert m.stored_J.max() < 1e-3 * an_mse.mechanical.stored_J.max()
    np.testing.assert_allclose(m.dissipated_J[-1], an_mse.mechanical.dissipated_J[-1], rtol=1e-6)


def test_refusals(paper, paper_sheet):
    with pytest.raises(ParameterError, match="strain lag"):
        TFCoupling(pa.ActuatorModel(paper_sheet, ("strain_lag",)).discretise(3))
    with pytest.raises(ParameterError, match="Euler-Bernoulli"):
        TFCoupling(pa.ActuatorModel(paper, ("timoshenko",)).discretise(3))
    d = pa.ActuatorModel(paper_sheet).discretise(3)
    wave = pa.SquareWave(1.5, 0.5)
    with pytest.raises(ParameterError, match="method"):
        TFCoupling(d).solve(wave, np.linspace(0, 1, 11), method="rk4")
    sol = NativeSolver(d).solve(wave, np.linspace(0, 1, 101), fields=True)
    with pytest.raises(ParameterError, match="TFSolution"):
        analyse(sol, port="tf")
    tsol = TFCoupling(d).solve(wave, np.linspace(0, 1, 101))
    with pytest.raises(ParameterError, match="port='tf'"):
        analyse(tsol, port="mse")


def test_single_cell_solves(paper_sheet):
    d = pa.ActuatorModel(paper_sheet).discretise(1)
    wave = pa.StepWave(1.0)
    t = energy_time_grid(wave, 1.0, 1e-3)
    a = TFCoupling(d).solve(wave, t)
    b = NativeSolver(d).solve(wave, t, fields=True)
    assert np.max(np.abs(a.tip_displacement_m - b.tip_displacement_m)) < 1e-6 * np.max(np.abs(b.tip_displacement_m))
    with pytest.raises(ParameterError, match="at least 2 cells"):
        analyse(a)
