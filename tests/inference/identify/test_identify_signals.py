"""Signal helpers of the bench methods (pyactuator.inference.identify.signals)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyactuator.inference.identify.signals import (
    bridge_missing,
    end_value,
    find_switches,
    half_periods,
    noise_sigma,
    record_ends_early,
    typical_half_period_s,
)


def test_noise_sigma_of_white_noise_on_a_smooth_signal():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 10, 5000)
    y = np.exp(-t / 1.3) + rng.normal(0, 1e-3, t.size)
    y[::700] += 1.0                        # a few switches / outliers
    assert noise_sigma(y) == pytest.approx(1e-3, rel=0.05)
    assert math.isnan(noise_sigma(np.array([1.0, 2.0, math.nan, 3.0])))   # fewer than 5 finite samples


def test_find_switches_of_the_square_drive(paper_record):
    sw = find_switches(paper_record.t_s, paper_record.voltage_V)
    assert len(sw) == 6
    assert [round(s.after_V - s.before_V, 6) for s in sw] == [1.5, -3.0, 3.0, -3.0, 3.0, -3.0]
    # the switch time is where the sampled voltage crosses mid-jump: within one sample of k * 5 s
    assert all(abs(s.time_s - 5.0 * k) <= 0.01 for k, s in enumerate(sw))
    assert find_switches(paper_record.t_s, np.full(paper_record.t_s.size, 1.5)) == []


def test_a_ramped_switch_is_resolved_and_timed_at_mid_jump():
    t = np.arange(10.0)
    V = np.array([0, 0, 0, 0.5, 1.5, 2, 2, 2, 2, 2])       # 0 -> 2 V over three intervals
    (s,) = find_switches(t, V)
    assert (s.first, s.last, s.before_V, s.after_V, s.resolved) == (2, 4, 0.0, 2.0, True)
    assert s.time_s == pytest.approx(3.5)                   # 1 V crossed halfway from 0.5 to 1.5 V


def test_half_periods_and_a_record_that_stops_early(paper_record):
    t = paper_record.t_s
    cut = t <= 27.0                                          # the last half period lasts 2 s of 5 s
    switches, halves = half_periods(t[cut], paper_record.voltage_V[cut], 0.05)
    assert len(halves) == len(switches) == 6
    assert all(h.first == h.switch.last + 1 for h in halves)
    assert halves[-1].last == int(cut.sum()) - 1
    assert typical_half_period_s(t, halves) == pytest.approx(4.99)
    assert [record_ends_early(t, halves, j) for j in range(6)] == [False] * 5 + [True]
    assert typical_half_period_s(t, halves[:1]) == math.inf and not record_ends_early(t, halves[:1], 0)


def test_end_value_is_the_local_line_at_the_instant():
    t = np.linspace(0.0, 1.0, 11)
    y = 2.0 + 3.0 * t
    y[4] = math.nan
    value, u = end_value(t, y, np.arange(11), 1.0)
    assert value == pytest.approx(5.0, rel=1e-12) and u == pytest.approx(0.0, abs=1e-12)
    assert end_value(t, y, np.array([0, 1]), 1.0)[0] == pytest.approx(2.15)   # two samples: their mean
    assert bridge_missing(t, y)[4] == pytest.approx(2.0 + 3.0 * t[4])      # the missing sample interpolated
    assert bridge_missing(t, t) is t                                       # nothing missing: unchanged
