"""ngspice .ac analysis of the ladder (spice.ac) against the native frequency response at the same N.

Measured when written: |Z_ngspice / Z_native - 1| = 1e-12 and |tip_ngspice - tip_native| = 1e-14 of
the peak |tip / V| at N = 8 (up to 1e-11 for Z at N = 10 with other parameter sets), with every
linear circuit effect, both backends, decade sweep and one run per frequency alike (round-off:
ngspice solves the complex nodal equations by sparse LU, the native side by the modal solution).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator.errors import ParameterError
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.circuit import build_circuit
from pyactuator.solvers.frequency import frequency_response, log_frequencies
from pyactuator.spice.ac import ac_analysis, ac_sweep_deck, decade_points

EFFECTS = ("leakage", "surface_resistance", "contact_resistance", "ion_diffusion", "strain_lag")


def test_decade_grids_are_recognised():
    assert decade_points(log_frequencies(1e-3, 1e3, 61)) == 10
    assert decade_points(log_frequencies(0.5, 5e3, 9)) == 2
    assert decade_points(log_frequencies(1e-3, 1e3, 50)) is None        # 49 / 6 points per decade
    assert decade_points(np.array([1.0, 3.0, 10.0])) is None
    assert decade_points(np.array([1.0])) is None


def test_deck_drives_the_clamp_with_a_unit_ac_source(paper):
    deck = ac_sweep_deck(build_circuit(paper.replace(sheet_resistance_ohm_sq=20.0), 3), ".ac lin 1 10.0 10.0")
    lines = deck.splitlines()
    assert "Vdrive clamp 0 DC 0 AC 1" in lines
    assert ".ac lin 1 10.0 10.0" in lines and lines[-1] == ".end"
    assert sum(line.startswith("C") for line in lines) == 3


def test_frequencies_must_be_positive(paper):
    with pytest.raises(ParameterError, match="> 0 Hz"):
        ac_analysis(build_circuit(paper, 2), [0.0, 1.0])


@needs_ngspice
@pytest.mark.parametrize("backend,points", [("subprocess", 61), ("pyspice", 14)])
def test_ngspice_ac_equals_the_native_response(paper, backend, points):
    """61 points = one .ac dec sweep; 14 points over 6 decades (13 / 6 per decade) = one .ac lin run per frequency."""
    model = ActuatorModel(paper, EFFECTS)
    disc = model.discretise(8)
    f = log_frequencies(1e-3, 1e3, points)
    native = frequency_response(disc, f)
    spice = frequency_response(disc, f, solver="ngspice", backend=backend)
    assert spice.info["spice_runs"] == (1 if points == 61 else points)
    assert spice.solver == f"ngspice-{backend}"
    z_err = np.max(np.abs(spice.impedance_ohm / native.impedance_ohm - 1))
    tip_err = np.max(np.abs(spice.tip_per_volt_m_V - native.tip_per_volt_m_V)) / np.max(native.tip_magnitude_m_V)
    print(f"{backend}: Z {z_err:.2e}, tip {tip_err:.2e}")
    assert z_err < 1e-11
    assert tip_err < 1e-13


@needs_ngspice
def test_ngspice_ac_timoshenko_and_clamp_current(paper):
    disc = ActuatorModel(paper.replace(sheet_resistance_ohm_sq=20.0), ["timoshenko"]).discretise(5)
    f = log_frequencies(1.0, 1e3, 4)
    ac = ac_analysis(disc.circuit, f)
    native = frequency_response(disc, f)
    assert ac.runs == 1                                           # 1, 10, 100, 1000 Hz: a decade sweep
    assert np.max(np.abs(ac.impedance_ohm / native.impedance_ohm - 1)) < 1e-13
    spice = frequency_response(disc, f, solver="ngspice")
    assert np.max(np.abs(spice.tip_per_volt_m_V / native.tip_per_volt_m_V - 1)) < 1e-13
