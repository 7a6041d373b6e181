"""The voltage column read as a drive: a ramp sampled by a few points and a one-sample
glitch are neither switches nor an error (bench records of the independent bench corpus
had both: tests/independent/bench_corpus.py, ``steps`` drives with 0.02-0.2 s ramps and
a glitch)."""

import numpy as np
import pytest

from pyactuator.errors import MeasurementError
from pyactuator.io.drive import reconstruct_drive


def test_a_ramp_over_two_samples_is_read_linearly():
    t = np.arange(200) * 0.01
    v = np.where(t < 1.0, 0.0, 1.0)
    v[100] = 0.5                              # the ramp passes one sample: two jumps the same way
    d = reconstruct_drive(t, v)
    assert d.steps.size == 0 and d.hold == "linear"


def test_a_one_sample_glitch_is_not_a_drive():
    t = np.arange(200) * 0.01
    v = np.sin(2 * np.pi * 0.2 * t)
    v[120] += 0.8                             # out and back within one sample
    d = reconstruct_drive(t, v)
    assert d.steps.size == 0 and d.hold == "linear"
    assert d.levels[120] == v[120]            # read through the sample: the response there saw it


def test_an_undersampled_switching_is_still_refused():
    """Two switches one sample apart that do not come back to the level before (+1 -> -1 ->
    0): neither a ramp nor a glitch."""
    t = np.arange(200) * 0.01
    v = np.ones(200)
    v[120] = -1.0
    v[121:] = 0.0
    with pytest.raises(MeasurementError, match="within 1 sample"):
        reconstruct_drive(t, v)
