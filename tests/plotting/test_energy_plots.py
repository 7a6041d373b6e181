"""What the energy figures draw (pyactuator.plotting.energy): panels, labels, and data equal to the analysis."""

from __future__ import annotations

import numpy as np
import pytest

import pyactuator as pa
from pyactuator.analysis.power import simulate_for_energy
from pyactuator.plotting import pyplot
from pyactuator.plotting.energy import (
    efficiencies_plot,
    power_maps_plot,
    total_powers_plot,
)


@pytest.fixture(scope="module")
def analysis_tf():
    """A short TF-port run (so the 'passed to the beam' curve and the conversion efficiency exist)."""
    from pyactuator.model.parameters import preset

    params = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    _, an = simulate_for_energy(params, pa.SquareWave(1.5, 0.5), 2.0, 2e-3, cells=4, port="tf")
    return an


@pytest.fixture(autouse=True)
def close_figures():
    yield
    pyplot().close("all")


def test_power_maps(analysis_tf):
    an = analysis_tf
    assert an.t_s.size <= 1500          # no decimation: the maps are drawn sample by sample
    axes = power_maps_plot(an)
    assert axes.shape == (3, 2)
    fig = axes[0, 0].figure
    assert len(fig.axes) == 12                              # six maps and their colour bars
    expected = {(0, 0): 1e3 * an.e_line_W, (0, 1): 1e9 * an.m_injected_nodes_W, (1, 0): 1e3 * an.e_stored_cells_W,
                (1, 1): 1e9 * an.m_stored_nodes_W, (2, 0): 1e3 * an.e_dissipated_cells_W,
                (2, 1): 1e9 * an.m_dissipated_nodes_W}
    for (i, j), Z in expected.items():
        ax = axes[i, j]
        assert ax.get_title().startswith(f"({'abcdef'[2 * i + j]})")
        assert ax.get_xlabel() == "time [s]" and ax.get_ylabel() == "x [mm]"
        (mesh,) = ax.collections
        np.testing.assert_array_equal(np.asarray(mesh.get_array()).reshape(Z.shape), Z)
        lo, hi = ax.get_xlim()
        assert lo <= an.t_s[0] and hi >= an.t_s[-1]
    labels = [a.get_ylabel() for a in fig.axes[6:]]
    assert labels.count("power per cell [mW]") == 2 and labels.count("power per node [nW]") == 3
    assert "line power [mW]" in labels
    # signed maps have symmetric colour limits
    vmin, vmax = axes[1, 0].collections[0].get_clim()
    assert vmin == -vmax == -np.max(np.abs(1e3 * an.e_stored_cells_W))


def test_power_maps_decimate_but_keep_the_peaks(analysis_tf, monkeypatch):
    import pyactuator.plotting.energy as pe

    an = analysis_tf
    monkeypatch.setattr(pe, "MAX_MAP_COLUMNS", 100)
    axes = pe.power_maps_plot(an)
    step = int(np.ceil(an.t_s.size / 100))
    columns = an.t_s.size // step
    Z = np.asarray(axes[2, 0].collections[0].get_array()).reshape(an.x_cells_m.size, columns)
    kept = 1e3 * an.e_dissipated_cells_W[:, :columns * step]
    assert columns <= 100
    np.testing.assert_array_equal(np.max(Z, axis=1), np.max(kept, axis=1))     # peaks survive


def test_total_powers(analysis_tf):
    an = analysis_tf
    axes = total_powers_plot(an)
    assert axes.shape == (2, 2)
    for col, dom, scale, prefix in ((0, an.electrical, 1e3, "m"), (1, an.mechanical, 1e9, "n")):
        for row, unit, values in ((0, "W", (dom.injected_W, dom.stored_W, dom.dissipated_W, dom.transferred_W)),
                                  (1, "J", (dom.injected_J, dom.stored_J, dom.dissipated_J, dom.transferred_J))):
            ax = axes[row, col]
            assert ax.get_ylabel() == f"{'power' if unit == 'W' else 'energy'} [{prefix}{unit}]"
            lines = ax.get_lines()
            assert [ln.get_label() for ln in lines[:3]] == ["injected", "stored", "dissipated"]
            assert len(lines) == (4 if np.any(values[3]) else 3)
            for ln, v in zip(lines, values):
                np.testing.assert_array_equal(ln.get_xdata(), an.t_s)
                np.testing.assert_allclose(ln.get_ydata(), scale * v, rtol=0, atol=0)
    assert len(axes[0, 0].get_lines()) == 4          # the TF draw of the electrical side
    assert len(axes[0, 1].get_lines()) == 3
    assert axes[1, 0].get_xlabel() == "time [s]"


def test_efficiencies(analysis_tf):
    an = analysis_tf
    axes = efficiencies_plot(an)
    assert len(axes) == 3
    for ax, eta in zip(axes, (an.efficiency_electrochemical, an.efficiency_mechanical, an.efficiency_global)):
        assert ax.get_ylabel() == "efficiency [%]"
        np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), 100 * eta)
    conversion = axes[2].get_lines()[1]
    assert conversion.get_label().startswith("conversion")
    np.testing.assert_array_equal(conversion.get_ydata(), 100 * an.efficiency_conversion)
    finite = np.isfinite(an.efficiency_electrochemical)
    assert 0 < np.max(100 * an.efficiency_electrochemical[finite]) < 100
    assert axes[-1].get_xlabel() == "time [s]"


def test_draws_into_given_axes(analysis_tf):
    fig, axes = pyplot().subplots(3, 1)
    assert efficiencies_plot(analysis_tf, axes) is axes
    assert len(fig.axes) == 3 and all(len(ax.get_lines()) >= 1 for ax in axes)
