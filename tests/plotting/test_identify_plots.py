"""What the bench-method drawings show (pyactuator.plotting.identify): panels, labels and the data
of each line compared with the identification result."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator import Simulation, SquareWave
from pyactuator.inference.identify import (
    identify_coupling,
    identify_damping,
    identify_rc,
    identify_stiffness,
    simulate_release,
)
from pyactuator.io.measurement import Measurement, with_noise
from pyactuator.model.parameters import preset
from pyactuator.plotting import pyplot
from pyactuator.plotting.identify import (
    plot_coupling,
    plot_damping,
    plot_identification,
    plot_rc,
    plot_stiffness,
)

PAPER = preset("paper-9375x2000x200")


@pytest.fixture(autouse=True)
def close_figures():
    yield
    pyplot().close("all")


@pytest.fixture(scope="module")
def square():
    """+/-1.5 V, 0.1 Hz square on the paper's sample, 20 s at 50 Hz, 10 uA / 0.5 um noise."""
    t = np.arange(0.0, 20.0 + 1e-9, 0.02)
    sol = Simulation(PAPER, cells=10).solve(SquareWave(1.5, 0.1), t_s=t, fields=False)
    return with_noise(Measurement.from_solution(sol), 1e-5, 5e-7, seed=1)


def ydata(line) -> np.ndarray:
    return np.asarray(line.get_ydata(), dtype=float)


def test_rc_plot_shows_the_current_the_fits_and_the_residuals(square):
    r = identify_rc(square)
    axes = plot_rc(r)
    assert len(axes) == 2 and len(axes[0].figure.axes) == 2
    assert [a.get_ylabel() for a in axes] == ["clamp current [mA]", "residual [uA]"]
    assert axes[1].get_xlabel() == "time [s]"
    assert f"R = {r.resistance_ohm:.4g} ohm" in axes[0].get_title()
    measured, *fits = axes[0].get_lines()
    assert len(fits) == len(r.segments) == len(axes[1].get_lines())
    assert np.array_equal(ydata(measured), square.current_A * 1e3)
    for seg, fit, resid in zip(r.segments, fits, axes[1].get_lines()):
        t = np.asarray(fit.get_xdata())
        assert t.min() > seg.t_switch_s and t.max() == seg.t_end_s
        assert np.allclose(ydata(fit), seg.current_A(t) * 1e3, rtol=1e-12)
        sel = (square.t_s > seg.t_switch_s) & (square.t_s <= seg.t_end_s)
        assert np.allclose(ydata(resid), (square.current_A[sel] - seg.current_A(t)) * 1e6, rtol=1e-12)
        assert np.abs(ydata(resid)).max() < 6 * 10.0                   # within 6 sigma of the 10 uA noise
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["measured", "fit eq. 3.1"]


def test_coupling_plot_shows_charge_strain_and_the_alpha_line(square):
    c = identify_coupling(square, PAPER)
    axes = plot_coupling(c)
    fig = axes[0].figure
    assert len(axes) == 2 and len(fig.axes) == 3                       # two panels and the strain twin
    twin = fig.axes[2]
    assert axes[0].get_ylabel() == "charge density [MC/m^3]" and twin.get_ylabel() == "bending strain [1e-3]"
    assert (axes[1].get_xlabel(), axes[1].get_ylabel()) == ("charge density [MC/m^3]", "bending strain [1e-3]")
    (density,) = axes[0].get_lines()
    (strain,) = twin.get_lines()
    assert np.array_equal(ydata(density), c.series["charge_density_C_m3"] * 1e-6)
    assert np.array_equal(ydata(strain), c.series["strain"] * 1e3)
    samples, line = axes[1].get_lines()
    assert np.array_equal(ydata(samples), c.series["strain"] * 1e3)
    ends = np.array([np.nanmin(c.series["charge_density_C_m3"]), np.nanmax(c.series["charge_density_C_m3"])])
    assert np.allclose(ydata(line), c.alpha_m3_C * ends * 1e3, rtol=1e-12)
    # the alpha line spans the strain samples (alpha is their slope)
    assert ydata(line).max() == pytest.approx(np.nanmax(ydata(samples)), rel=0.05)
    assert f"alpha = {c.alpha_m3_C:.4g} m^3/C" in [t.get_text() for t in axes[1].get_legend().get_texts()]


def test_stiffness_plot_shows_the_points_the_line_and_the_residuals():
    g = PAPER.geometry
    k = 3 * PAPER.mechanical.young_modulus_Pa * g.second_moment_m4 / g.length_m**3
    x = np.arange(1, 11) * 10e-6
    F = k * x + np.random.default_rng(1).normal(0, 0.2e-6, x.size)
    r = identify_stiffness(F, x, PAPER)
    axes = plot_stiffness(r)
    assert [a.get_ylabel() for a in axes] == ["force [µN]", "residual [µN]"]
    assert axes[1].get_xlabel() == "displacement [µm]"
    assert f"E = {r.young_modulus_Pa / 1e6:.4g}" in axes[0].get_title()
    points, line = axes[0].get_lines()
    assert np.array_equal(ydata(points), F * 1e6)
    assert np.allclose(ydata(line), (r.intercept_N + r.stiffness_N_m * x) * 1e6, rtol=1e-12)
    (resid,) = axes[1].get_lines()
    assert np.allclose(ydata(resid), ydata(points) - ydata(line), rtol=1e-9, atol=1e-12)
    assert abs(ydata(resid).mean()) < 1e-9 and np.abs(ydata(resid)).max() < 1.0   # 0.2 uN noise


def test_damping_plot_shows_the_decay_the_fit_the_peaks_and_the_envelope():
    decay = with_noise(simulate_release(PAPER, np.arange(0.0, 0.06, 1e-4)), 0.0, 5e-7, seed=5)
    d = identify_damping(decay, PAPER)
    axes = plot_damping(d)
    assert [a.get_ylabel() for a in axes] == ["tip displacement [µm]", "|peak - baseline| [µm]"]
    assert [a.get_xlabel() for a in axes] == ["time [ms]", "time [ms]"]
    assert axes[1].get_yscale() == "log"
    measured, fit, peaks = axes[0].get_lines()
    assert np.array_equal(ydata(measured), decay.tip_displacement_m * 1e6)
    assert ydata(fit)[0] == pytest.approx(decay.tip_displacement_m[0] * 1e6, rel=0.02)   # starts at the release
    assert len(ydata(peaks)) == d.peak_times_s.size
    assert np.allclose(np.asarray(peaks.get_xdata()), d.peak_times_s * 1e3, rtol=1e-12)
    magnitudes, envelope = axes[1].get_lines()
    assert np.array_equal(ydata(magnitudes), np.abs(d.peak_values_m) * 1e6)
    assert ydata(envelope)[0] == pytest.approx(abs(d.cosine_parameters[0]) * 1e6, rel=1e-12)
    assert np.all(np.diff(ydata(envelope)) < 0)                       # decays at gamma
    assert ydata(envelope)[-1] / ydata(envelope)[0] == pytest.approx(
        np.exp(-d.gamma_1_s * (d.peak_times_s.max() - d.start_s)), rel=1e-9)


def test_plots_draw_into_given_axes_and_dispatch_on_the_result(square):
    r = identify_rc(square)
    fig, given = pyplot().subplots(2, 1)
    assert plot_rc(r, axes=given) is given and len(fig.axes) == 2
    assert len(given[0].get_lines()) == 1 + len(r.segments)
    dispatched = plot_identification(r)
    assert dispatched[0].get_ylabel() == "clamp current [mA]"
    with pytest.raises(TypeError, match="no drawing"):
        plot_identification(object())
