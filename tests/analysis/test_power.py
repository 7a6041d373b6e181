"""Power bookkeeping (pyactuator.analysis.power): balances as invariants, closed-form anchors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import needs_ngspice

import pyactuator as pa
from pyactuator.analysis.power import analyse, simulate_for_energy
from pyactuator.cli import main


def measured_style_drive(duration_s: float, seed: int = 3) -> pa.PiecewiseLinear:
    """A recorded-looking drive: +/-1.5 V square at 0.5 Hz sampled at 10 ms, smoothed edges, noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s + 1e-9, 0.01)
    v = 1.5 * np.sign(np.sin(2 * np.pi * 0.5 * t + 1e-9))
    v = np.convolve(v, np.ones(4) / 4, mode="same") + 0.02 * rng.standard_normal(t.size)
    v[0] = 0.0
    return pa.PiecewiseLinear(t, v)


DRIVES = {
    "square": lambda T: pa.SquareWave(1.5, 0.5),
    "sine": lambda T: pa.SineWave(1.5, 0.5),
    "pwl": measured_style_drive,
}


def assert_balanced(an, bound=1e-6, net=True):
    """|E_in - dE_st - E_d| <= bound x the gross injected energy int max(P_in, 0) dt (and, with
    ``net``, x the net E_in(T), which for the beam can be small when the run ends near rest)."""
    b = an.balance
    for dom in ("electrical", "mechanical"):
        assert b[dom]["relative"] <= bound, (dom, b[dom])
        if net:
            assert b[dom]["relative_to_net"] <= bound, (dom, b[dom])
    assert b["pointwise_max_relative"] < 1e-9
    assert b.get("junction_max_relative", 0.0) < 1e-10


@pytest.mark.parametrize("drive", sorted(DRIVES))
def test_balance_native(paper_sheet, drive):
    wave = DRIVES[drive](6.0)
    sol, an = simulate_for_energy(paper_sheet, wave, 6.0, 1e-3, cells=10)
    assert an.integration == "exact"
    assert_balanced(an, 1e-8)
    assert an.balance["solver_current_mismatch_relative"] < 1e-9


@needs_ngspice
@pytest.mark.ngspice
@pytest.mark.parametrize("drive", sorted(DRIVES))
def test_balance_cosimulation(paper_sheet, drive):
    """ngspice's states: the residual measures how well they obey the model's equations.

    The co-simulation drives the beam with the charge linear between ngspice's own time points;
    that interpolation (not the bookkeeping) sets the mechanical residual, O(step): about 2e-6
    at a 0.1 ms output step, 3e-7 at 25 us (used here, over 1.2 s).
    """
    wave = DRIVES[drive](1.2)
    sol, an = simulate_for_energy(paper_sheet, wave, 1.2, 2.5e-5, cells=10, solver="ngspice")
    assert sol.solver.startswith("ngspice")
    assert_balanced(an, 1e-6, net=False)
    assert an.balance["electrical"]["relative_to_net"] < 1e-6


def test_rc_step_dissipates_what_it_stores(paper_sheet):
    """docs/model.md section 3: a step on an RC network from rest dissipates C V^2 / 2 and stores C V^2 / 2."""
    params = paper_sheet.replace(capacitance_F=2e-5)            # tau ~ 13 ms, any N
    V = 1.2
    wave = pa.StepWave(V, rise_time_s=1e-9)   # a ramp of T_r dissipates ~ T_r / (3 tau) less: 3e-8 here
    sol, an = simulate_for_energy(params, wave, 0.6, 1e-4, cells=6)
    e = an.electrical
    half = 0.5 * params.electrochemical.capacitance_F * V ** 2
    np.testing.assert_allclose(e.stored_J[-1], half, rtol=1e-9)
    np.testing.assert_allclose(e.dissipated_J[-1], half, rtol=1e-6)
    np.testing.assert_allclose(e.injected_J[-1], 2 * half, rtol=1e-6)
    np.testing.assert_allclose(an.efficiency_electrochemical[-1], 0.5, rtol=1e-6)   # 50 % charging
    # the beam ends at rest in its static shape: strain energy v^T K v / 2 of the static solution
    beam = sol.disc.beam
    v_static = beam.static_displacement(sol.kappa_1_m[:, -1])[1:]
    np.testing.assert_allclose(an.mechanical.stored_J[-1], 0.5 * v_static @ beam.stiffness @ v_static, rtol=1e-6)


@pytest.mark.parametrize("variant", ["sheet", "no_sheet_contact", "forward_leaky"])
def test_per_cell_bookkeeping(paper, variant):
    """Line power differences = stored + dissipated per cell; cells add up to the totals."""
    params = paper.replace(sheet_resistance_ohm_sq=20.0)
    layout = "centred"
    if variant == "no_sheet_contact":
        params = paper.replace(contact_resistance_ohm=5.0)
    elif variant == "forward_leaky":
        params = params.replace(leakage_resistance_ohm=3e3, electrode_through_resistance_ohm=50.0)
        layout = "forward"
    sol, an = simulate_for_energy(params, pa.SquareWave(1.5, 1.0), 1.5, 1e-3, cells=5, layout=layout)
    scale = np.max(np.abs(an.electrical.injected_W))
    np.testing.assert_allclose(an.e_line_W[0], sol.voltage_V * sol.current_A, atol=1e-12 * scale)
    cell_sum = an.e_stored_cells_W + an.e_dissipated_cells_W
    np.testing.assert_allclose(an.e_injected_cells_W, cell_sum, atol=1e-12 * scale)
    np.testing.assert_allclose(cell_sum.sum(axis=0), an.electrical.injected_W, atol=1e-12 * scale)
    np.testing.assert_allclose(an.e_dissipated_cells_W.sum(axis=0), an.electrical.dissipated_W, atol=1e-12 * scale)
    mscale = np.max(np.abs(an.mechanical.injected_W))
    for arr, tot in ((an.m_injected_nodes_W, an.mechanical.injected_W), (an.m_stored_nodes_W, an.mechanical.stored_W),
                     (an.m_dissipated_nodes_W, an.mechanical.dissipated_W)):
        np.testing.assert_allclose(arr.sum(axis=0), tot, atol=1e-12 * mscale)
    # per-cell energies use the trapezoid rule (the domain total is the exact integral)
    np.testing.assert_allclose(an.e_dissipated_cells_J.sum(), an.electrical.dissipated_J[-1], rtol=1e-3)
    mixed = analyse(sol, integration="mixed", junctions=False)    # corrected trapezoid per cell
    np.testing.assert_allclose(mixed.e_dissipated_cells_J.sum(), an.electrical.dissipated_J[-1], rtol=1e-8)
    # with a sheet resistance the line power falls along the length (fig. 13a)
    if variant == "sheet":
        peak = np.max(an.e_line_W, axis=1)
        assert np.all(np.diff(peak) < 0)


def test_summary_json_and_table(paper_sheet, tmp_path):
    sol, an = simulate_for_energy(paper_sheet, pa.SquareWave(1.5, 0.5), 4.0, 1e-3, cells=4)
    s = an.summary(period_s=2.0)
    for dom in ("electrical", "mechanical"):
        d = s[dom]
        assert d["injected_peak_W"] >= d["injected_mean_W"]
        assert d["per_cycle"]["injected_J"] is not None
    assert 0 < s["efficiency"]["electrochemical"]["max"] < 1
    assert s["loss_location"]["electrical_first_cell_fraction"] > 1 / 4     # most loss near the clamp
    path = an.to_json(tmp_path / "e.json", period_s=2.0)
    data = json.loads(path.read_text())
    assert data["balance"]["electrical"]["relative"] == pytest.approx(an.balance["electrical"]["relative"])
    assert data["cell_extremes"]["electrical_stored_min"]["value_W"] < 0
    text = an.table(2.0)
    assert "electrical domain" in text and "mechanical domain" in text and "energy balance" in text


def test_strain_lag_balances(paper_sheet):
    sol, an = simulate_for_energy(paper_sheet, pa.SquareWave(1.5, 0.5), 3.0, 1e-3, cells=5,
                                     effects=("strain_lag",))
    assert_balanced(an, 1e-8)


def test_cli_energy(tmp_path, capsys):
    j = tmp_path / "e.json"
    assert main(["energy", "--preset", "paper-9375x2000x200", "--set", "sheet_resistance_ohm_sq=20", "--cells", "4",
                 "--duration", "3", "--frequency", "0.5", "--json", str(j), "--plot", str(tmp_path / "f")]) == 0
    out = capsys.readouterr().out
    assert "efficiencies" in out and "energy balance" in out
    data = json.loads(j.read_text())
    assert data["balance"]["electrical"]["relative"] < 1e-6 and data["balance"]["mechanical"]["relative"] < 1e-6
    assert data["mechanical"]["injected_gross_J"] > 0
    assert data["electrical"]["per_cycle"]["period_s"] == 2.0
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == [
        "fig13_power_maps.png", "fig14_total_power.png", "fig15_efficiency.png"]
    assert main(["energy", "--preset", "paper-9375x2000x200", "--cells", "3", "--duration", "2", "--port", "tf",
                 "--compare-paper"]) == 0
    out = capsys.readouterr().out
    assert "port tf" in out and "beside the paper" in out
    assert main(["energy", "--preset", "paper-9375x2000x200", "--port", "tf", "--solver", "ngspice"]) == 2
    assert "--port tf" in capsys.readouterr().err

