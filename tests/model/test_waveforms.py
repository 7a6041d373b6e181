"""Drive waveforms: the numpy function and the SPICE source are the same voltage."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator.errors import ParameterError
from pyactuator.model.waveforms import (
    PiecewiseLinear,
    SineWave,
    SquareWave,
    StepWave,
    make_waveform,
)
from pyactuator.spice import get_backend

WAVES = [
    SquareWave(1.5, 0.1),
    SquareWave(0.56, 0.05, offset_V=0.2, rise_time_s=1e-3),
    SineWave(1.0, 0.5, offset_V=0.1),
    StepWave(2.0, start_s=1.0, rise_time_s=1e-2),
    PiecewiseLinear(np.linspace(0, 20, 401), 1.2 * np.sin(np.linspace(0, 20, 401)) ** 3),
]


def spice_voltage(wave, duration, t):
    deck = "\n".join([
        "* waveform check",
        f"Vdrive clamp 0 {wave.spice_source(duration)}",
        "R1 clamp 0 1000",
        ".options reltol=1e-9 vntol=1e-12",
        f".tran {duration / 2000!r} {duration!r} 0 {duration / 4000!r}",
        ".end",
    ]) + "\n"
    res = get_backend("pyspice").run(deck, ["v(clamp)"])
    return res.scale, res["v(clamp)"]


@needs_ngspice
@pytest.mark.parametrize("wave", WAVES, ids=lambda w: w.label)
def test_spice_source_equals_numpy_function(wave):
    duration = 20.0
    t_sp, v_sp = spice_voltage(wave, duration, None)
    # compare at ngspice's own time points: ngspice evaluates the source exactly there
    np.testing.assert_allclose(v_sp, wave(t_sp), rtol=0, atol=1e-9 * max(1.0, np.abs(v_sp).max()))


def test_square_starts_from_rest_and_switches():
    w = SquareWave(1.5, 0.1, rise_time_s=1e-4)
    assert w(0.0) == 0.0
    assert w(1.0) == 1.5
    assert w(5.0) == 1.5 and w(5.0 + 1e-4) == -1.5
    assert w(12.0) == 1.5
    bp = w.breakpoints(20.0)
    assert {0.0, 1e-4, 5.0, 5.0001, 10.0, 10.0001, 15.0, 15.0001, 20.0} <= set(np.round(bp, 12))


def test_pwl_holds_last_value_and_validates():
    w = PiecewiseLinear([0.0, 1.0, 2.0], [0.0, 1.0, 0.5])
    assert w(1.5) == 0.75 and w(10.0) == 0.5
    with pytest.raises(ParameterError, match="strictly increasing"):
        PiecewiseLinear([0.0, 1.0, 1.0], [0, 1, 2])
    with pytest.raises(ParameterError, match="not finite"):
        PiecewiseLinear([0.0, 1.0, 2.0], [0, np.nan, 2])
    with pytest.raises(ParameterError, match="at least 2"):
        PiecewiseLinear([0.0], [1.0])


@pytest.mark.parametrize("kwargs,match", [
    (dict(amplitude_V=1.0, frequency_Hz=0.0), "frequency_Hz"),
    (dict(amplitude_V=np.inf, frequency_Hz=1.0), "amplitude_V"),
    (dict(amplitude_V=1.0, frequency_Hz=1.0, rise_time_s=0.6), "half a period"),
])
def test_square_rejects_bad_values(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        SquareWave(**kwargs)


def test_make_waveform_names_allowed_kinds():
    with pytest.raises(ParameterError, match="square, sine, step"):
        make_waveform("triangle", 1.0, 1.0)
    assert isinstance(make_waveform("sine", 1.0, 2.0), SineWave)
