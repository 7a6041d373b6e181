"""Plots of batches: what is drawn for one key, two keys (heat map), more keys and a random sample."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.batch.each import EachTable
from pyactuator.batch.sweep import SweepTable
from pyactuator.errors import ParameterError
from pyactuator.plotting.batch import fit_each_plot, sweep_plot
from pyactuator.plotting.figures import pyplot


def _table(keys, values, metric=lambda p: p.sum(axis=1)):
    pts = np.array(values, dtype=float)
    cols = {k: pts[:, j] for j, k in enumerate(keys)}
    cols["tip_amplitude_m"] = metric(pts)
    return SweepTable(list(keys), ["tip_amplitude_m"], cols, [""] * len(pts))


def test_one_key_line_with_log_axis():
    t = _table(["thickness_m"], [[1e-4], [2e-4], [4e-4], [8e-4]])
    ax = sweep_plot(t, "tip_amplitude_m")
    assert ax.get_xscale() == "log" and len(ax.lines) == 1
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), t.columns["tip_amplitude_m"])
    pyplot().close(ax.figure)


def test_two_keys_heat_map_masks_failed_points_and_lines_on_request():
    t = _table(["a", "b"], [[a, b] for a in (1, 2, 3) for b in (10, 20)])
    t.columns["tip_amplitude_m"][4] = np.nan
    ax = sweep_plot(t, "tip_amplitude_m")
    z = ax.collections[0].get_array()
    assert z.shape == (2, 3) and np.ma.count_masked(z) == 1
    pyplot().close(ax.figure)
    ax = sweep_plot(t, "tip_amplitude_m", style="lines")
    assert len(ax.lines) == 2 and [ln.get_label() for ln in ax.lines] == ["b = 10", "b = 20"]
    pyplot().close(ax.figure)


def test_structured_array_and_random_points():
    rng = np.random.default_rng(0)
    t = _table(["a"], rng.uniform(1, 2, (7, 1)))
    ax = sweep_plot(t.to_records(), "tip_amplitude_m")          # no metadata: a line through sorted points
    assert len(ax.lines) == 1 and np.all(np.diff(ax.lines[0].get_xdata()) > 0)
    pyplot().close(ax.figure)
    t.meta["mode"] = "sample"
    ax = sweep_plot(t, "tip_amplitude_m")                        # a random sample: points
    assert len(ax.lines) == 1 and ax.lines[0].get_linestyle() == "None"
    pyplot().close(ax.figure)
    t2 = _table(["a", "b"], rng.uniform(1, 2, (7, 2)))
    t2.meta["mode"] = "sample"
    ax = sweep_plot(t2, "tip_amplitude_m")                       # two random keys: a coloured scatter
    np.testing.assert_array_equal(ax.collections[0].get_array(), t2.columns["tip_amplitude_m"])
    pyplot().close(ax.figure)
    with pytest.raises(ParameterError, match="metric 'peak_current_A': not in the table"):
        sweep_plot(t, "peak_current_A")


def test_fit_each_plot_relative_spread():
    res = [{"fitted": {"capacitance_F": c}, "uncertainty": {"capacitance_F": 1e-6}, "status": "converged"}
           for c in (1.9e-3, 2.0e-3, 2.1e-3)]
    t = EachTable("fit", ["A", "B", "C"], [["a.csv"], ["b.csv"], ["c.csv"]], res, ["", "", ""],
                  ["capacitance_F"])
    ax = fit_each_plot(t)
    y = ax.containers[0].lines[0].get_ydata()
    np.testing.assert_allclose(y, [-5.0, 0.0, 5.0], atol=1e-9)
    assert "sd 5 %" in ax.get_legend().get_texts()[0].get_text()
    pyplot().close(ax.figure)
