"""What the frequency-response drawing shows (pyactuator.plotting.impedance): Nyquist beside the
Bode diagrams of Z and tip / V, a measured overlay, a record without a tip channel."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pyactuator.model.parameters import preset
from pyactuator.plotting import pyplot
from pyactuator.plotting.impedance import impedance_plot
from pyactuator.solvers.frequency import frequency_response, log_frequencies


@pytest.fixture(autouse=True)
def close_figures():
    yield
    pyplot().close("all")


@pytest.fixture(scope="module")
def response():
    p = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    return frequency_response(p, log_frequencies(1e-3, 1e3, 31), 8)


def test_panels_and_data(response):
    axes = impedance_plot(response)
    assert len(axes) == 5
    nyq, zmag, zph, tmag, tph = axes
    assert nyq.get_xlabel() == "Re Z [ohm]" and nyq.get_ylabel() == "-Im Z [ohm]"
    assert nyq.get_aspect() == 1.0                                  # equal aspect
    x, y = (np.asarray(a, dtype=float) for a in nyq.get_lines()[0].get_data())
    assert np.array_equal(x, response.impedance_ohm.real) and np.array_equal(y, -response.impedance_ohm.imag)
    assert zmag.get_xscale() == "log" and zmag.get_yscale() == "log"
    assert np.array_equal(zmag.get_lines()[0].get_ydata(), np.abs(response.impedance_ohm))
    assert np.allclose(zph.get_lines()[0].get_ydata(), -response.impedance_phase_deg)
    assert np.allclose(tmag.get_lines()[0].get_ydata(), response.tip_magnitude_m_V * 1e6)
    assert tmag.get_ylabel().endswith("m/V]")                        # um/V (or the micro sign)
    assert np.allclose(tph.get_lines()[0].get_ydata(), response.tip_phase_deg)
    assert tph.get_xlabel() == "frequency [Hz]"
    # the first beam mode is marked on the tip panels
    f1 = response.info["mode_frequencies_Hz"][0]
    assert any(np.allclose(line.get_xdata(), f1) for line in tmag.get_lines()[1:])


def test_measured_overlay_and_impedance_only_record(response):
    measured = SimpleNamespace(frequency_Hz=response.frequency_Hz[::3],
                               impedance_ohm=response.impedance_ohm[::3] * 1.01)
    axes = impedance_plot(response, measured=measured)
    assert len(axes) == 5
    labels = [line.get_label() for line in axes[0].get_lines()]
    assert "measured" in labels and any(label.startswith("model") for label in labels)
    only = impedance_plot(measured)
    assert len(only) == 3 and only[-1].get_xlabel() == "frequency [Hz]"
