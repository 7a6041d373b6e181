"""The drive as it was applied (pyactuator.io.drive): step detection, holds, sub-sample instants.

Reference values are closed forms: an ideal step read back at its true sub-sample instant
must give the waveform's exact value at every sample; a sine must stay linear.
"""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.errors import MeasurementError
from pyactuator.io.drive import STEP_RAMP_S, reconstruct_drive, voltage_noise_V

T = np.round(np.arange(0.0, 31.0 + 1e-9, 0.01), 10)


def square(t, t_on, noise=0.0, seed=0):
    """+/-1.5 V, 0.1 Hz, from rest, switching at t_on + 5 k (an ideal step), sampled at t."""
    v = np.where(t < t_on, 0.0, np.where(((t - t_on) // 5.0) % 2 == 0, 1.5, -1.5))
    return v + np.random.default_rng(seed).normal(0.0, noise, t.size) if noise else v


def test_auto_finds_the_switches_and_places_them_at_the_given_instant():
    t_on = 1.0047
    d = reconstruct_drive(T, square(T, t_on, noise=3e-4))
    assert d.hold == "auto" and d.has_unknown_instants
    assert list(d.steps) == [101, 601, 1101, 1601, 2101, 2601]       # first sample at the new level
    assert d.noise_V == pytest.approx(3e-4, rel=0.1)
    w = d.waveform(delay_s=t_on - 1.0)
    # between samples the drive is the ideal step (flat levels: the read-back noise is gone)
    assert w(np.array([1.0046]))[0] == pytest.approx(0.0, abs=1e-4)
    assert w(np.array([1.0047 + 1e-9]))[0] == pytest.approx(1.5, abs=1e-4)
    assert w(np.array([1.0047 - STEP_RAMP_S - 1e-9]))[0] == pytest.approx(0.0, abs=1e-4)
    levels = np.unique(np.round(d.levels, 3))
    assert set(levels) == {-1.5, 0.0, 1.5}


def test_zoh_places_every_change_at_its_sample_and_linear_keeps_the_samples():
    v = square(T, 1.0047)
    z = reconstruct_drive(T, v, "zoh").waveform()
    assert z(np.array([1.0099]))[0] == pytest.approx(0.0) and z(np.array([1.01]))[0] == pytest.approx(1.5)
    lin = reconstruct_drive(T, v, "linear").waveform()
    assert lin(np.array([1.005]))[0] == pytest.approx(0.75)          # the ramp through the samples


def test_smooth_drives_stay_linear():
    sine = 1.5 * np.sin(2 * np.pi * 0.1 * T)
    assert reconstruct_drive(T, sine).hold == "linear"
    fast = 1.5 * np.sin(2 * np.pi * 5.0 * T)                         # 20 samples per period
    assert reconstruct_drive(T, fast).hold == "linear"


def test_noise_estimate_ignores_steps():
    v = square(T, 1.0047, noise=1e-3, seed=3)
    assert voltage_noise_V(v) == pytest.approx(1e-3, rel=0.1)


def test_switches_too_close_for_the_sampling_are_refused_with_the_fix():
    t = np.arange(0.0, 2.0, 0.01)
    v = np.where((np.arange(t.size) // 2) % 2 == 0, 1.0, -1.0)       # switches every 2 samples
    with pytest.raises(MeasurementError, match=r"x\.csv.*--drive-hold"):
        reconstruct_drive(t, v, source="x.csv")
    with pytest.raises(MeasurementError, match="drive_hold = 'cubic'"):
        reconstruct_drive(t, v, "cubic", source="x.csv")
