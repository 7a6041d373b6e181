"""What the signal drawings show (pyactuator.plotting.signals): three panels against time for a
Solution or a Measurement, one displacement panel for a mechanical record."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator import Simulation, SquareWave
from pyactuator.io.measurement import Measurement
from pyactuator.model.parameters import preset
from pyactuator.plotting import plot_signals, pyplot
from pyactuator.plotting.signals import plot_displacements, plot_measurement

LABELS = ["voltage [V]", "clamp current [mA]", "tip displacement [µm]"]


@pytest.fixture(autouse=True)
def close_figures():
    yield
    pyplot().close("all")


@pytest.fixture(scope="module")
def solution():
    t = np.arange(0, 4.0001, 0.01)
    return Simulation(preset("paper-9375x2000x200")).solve(SquareWave(1.5, 0.5), t_s=t, fields=True)


def ydata(ax, k=0) -> np.ndarray:
    return np.asarray(ax.get_lines()[k].get_ydata(), dtype=float)


def test_signals_of_a_solution(solution):
    axes = plot_signals(solution)
    assert len(axes) == 3 and len(axes[0].figure.axes) == 3
    assert [a.get_ylabel() for a in axes] == LABELS and axes[2].get_xlabel() == "time [s]"
    assert [len(a.get_lines()) for a in axes] == [1, 1, 1]
    assert np.array_equal(ydata(axes[0]), solution.voltage_V)
    assert np.array_equal(ydata(axes[1]), solution.current_A * 1e3)
    assert np.array_equal(ydata(axes[2]), solution.tip_displacement_m * 1e6)
    assert ydata(axes[0]).max() == pytest.approx(1.5) and ydata(axes[0]).min() == pytest.approx(-1.5)
    assert axes[1].get_legend().get_texts()[0].get_text() == solution.solver
    assert solution.meta["parameters"] in axes[0].get_title()


def test_plot_signals_overlays_on_given_axes(solution):
    axes = plot_signals(solution)
    again = plot_signals(solution, axes=axes, label="second")
    assert again is axes and [len(a.get_lines()) for a in axes] == [2, 2, 2]
    assert [t.get_text() for t in axes[1].get_legend().get_texts()] == [solution.solver, "second"]
    assert np.array_equal(ydata(axes[2], 1), ydata(axes[2], 0))


def test_measurement_with_voltage_uses_dots_when_short(solution):
    short = Measurement.from_solution(solution)
    keep = short.t_s <= 1.0                                           # 101 samples: dots and lines
    m = Measurement(short.t_s[keep], short.voltage_V[keep], short.current_A[keep], short.tip_displacement_m[keep])
    axes = plot_measurement(m)
    assert [a.get_ylabel() for a in axes] == LABELS
    assert axes[1].get_lines()[0].get_marker() == "." and axes[1].get_lines()[0].get_label() == "measurement"
    assert np.array_equal(ydata(axes[1]), m.current_A * 1e3)
    assert plot_measurement(short)[1].get_lines()[0].get_marker() == "None"   # 401 samples: lines only


def test_mechanical_record_is_one_displacement_panel(solution):
    m = Measurement.from_solution(solution, displacement_at_m=[0.005])
    mech = Measurement(m.t_s, None, None, m.tip_displacement_m, m.displacements_m)
    (ax,) = plot_measurement(mech)
    assert len(ax.figure.axes) == 1
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("time [s]", "displacement [µm]")
    assert [line.get_label() for line in ax.get_lines()] == ["tip", "x = 5 mm"]
    assert np.array_equal(ydata(ax, 0), mech.tip_displacement_m * 1e6)
    assert np.array_equal(ydata(ax, 1), mech.displacements_m[0.005] * 1e6)
    assert ydata(ax, 1).max() < ydata(ax, 0).max()                    # mid-span moves less than the tip
    _, given = pyplot().subplots()
    assert plot_displacements(mech, ax=given, label="laser") is given
    assert given.get_lines()[0].get_label() == "laser"


def test_a_long_record_gets_a_zoom_panel_of_its_last_switches():
    from pyactuator.plotting.figures import zoom_window

    t = np.arange(0, 2000.0001, 0.5)
    sol = Simulation(preset("paper-9375x2000x200")).solve(SquareWave(1.5, 0.05), t_s=t)
    axes = plot_signals(sol)
    zooms = [c for a in axes for c in a.child_axes if c.get_title().startswith("zoom: ")]
    assert len(zooms) == 3
    lo, hi = zoom_window(sol.t_s, sol.voltage_V)
    assert hi == 2000.0 and 1945 < lo < 1951           # from the 5th-last switch (10 s apart) with a margin
    assert zooms[2].get_xlim() == (lo, hi) and zooms[2].get_ylim() == axes[2].get_ylim()
    shown = np.asarray(zooms[2].get_lines()[0].get_xdata())
    assert shown.min() >= lo and shown.max() == hi


def test_a_short_record_has_no_zoom(solution):
    axes = plot_signals(solution)
    assert not [c for a in axes for c in a.child_axes]
