"""Peer check: pyactuator's impedance fit against impedance.py's equivalent-circuit fit.

The stored spectrum tests/independent/impedance/rc_leak_contact.csv (independent closed form,
0.5 % proportional noise) has no sheet resistance, so the ladder collapses to one lumped
network, R_c + (R_cc || (R_t + C)) with the contact resistance R_c known.  impedance.py fits
the same data with ``CustomCircuit('R0-p(R1,R2-C1)')`` (R0 = R_c held constant) and with the
textbook ``R0-p(R1,C1)``, both with ``weight_by_modulus=True``: the objective pyactuator
minimises (real and imaginary parts over |Z|).  Achieved (numpy 2.4, scipy 1.17, impedance
1.7.1): values agree to 1.2e-9 relative, standard uncertainties to 6e-6; the R0-p(R1,C1)
parameters computed from pyactuator's fit agree to 2e-9.  Tolerances are about 10x those.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pyactuator import ActuatorModel
from pyactuator.inference.fit import fit_model
from pyactuator.io.impedance import ImpedanceRecord, read_impedance
from pyactuator.model.parameters import preset

# impedance.models.circuits imports matplotlib, altair and pandas (the latter undeclared by impedance 1.7.1:
# pyproject's eis extra adds it); with altair 6.4 and pandas 3.1 none of them warns, so no warning filter is needed
circuits = pytest.importorskip("impedance.models.circuits", reason="the peer check needs impedance.py (and pandas)")

INDEPENDENT = Path(__file__).resolve().parents[1] / "independent"
sys.path.insert(0, str(INDEPENDENT))
DATA = INDEPENDENT / "impedance" / "rc_leak_contact.csv"
R_C = 15.0                                    # the record's contact resistance (metadata truth.whole)
FREE = ["leakage_resistance_ohm", "through_resistance_ohm", "capacitance_F"]


@pytest.fixture(scope="module")
def spectrum():
    rec = read_impedance(DATA)
    assert float(rec.meta["truth.whole.contact_resistance_ohm"]) == R_C
    return rec


@pytest.fixture(scope="module")
def ours(spectrum):
    start = preset("paper-9375x2000x200").replace(through_resistance_ohm=500.0, capacitance_F=3e-3,
                                                  leakage_resistance_ohm=3000.0, contact_resistance_ohm=R_C)
    # without sheet resistance every cell is the same: 2 cells are exact for the impedance
    res = fit_model(spectrum, ActuatorModel(start), FREE, cells=2)
    assert res.success
    return res


def test_same_network_same_parameters_as_impedance_py(spectrum, ours):
    cc = circuits.CustomCircuit("R0-p(R1,R2-C1)", constants={"R0": R_C}, initial_guess=[3000.0, 500.0, 3e-3])
    cc.fit(spectrum.frequency_Hz, spectrum.impedance_ohm, weight_by_modulus=True)
    values = np.array([ours.values[k] for k in FREE])
    sigmas = np.array([ours.uncertainties[k] for k in FREE])
    np.testing.assert_allclose(cc.parameters_, values, rtol=1e-8)
    np.testing.assert_allclose(cc.conf_, sigmas, rtol=1e-4)
    truth = [float(spectrum.meta[f"truth.whole.{k}"]) for k in FREE]
    assert np.all(np.abs(values - truth) < 4 * sigmas)         # achieved 1.1, 0.33, 0.85 sigma


def test_textbook_randles_circuit_maps_one_to_one(spectrum, ours):
    """R0-p(R1,C1) spans the same first-order responses: R0 = R_c + R_cc || R_t,
    R1 = R_cc^2 / (R_cc + R_t), C1 = C (R_cc + R_t)^2 / R_cc^2."""
    cc = circuits.CustomCircuit("R0-p(R1,C1)", initial_guess=[400.0, 5000.0, 3e-3])
    cc.fit(spectrum.frequency_Hz, spectrum.impedance_ohm, weight_by_modulus=True)
    rcc, rt, c = (ours.values[k] for k in FREE)
    mapped = [R_C + rcc * rt / (rcc + rt), rcc**2 / (rcc + rt), c * (rcc + rt) ** 2 / rcc**2]
    np.testing.assert_allclose(cc.parameters_, mapped, rtol=3e-8)


def test_transmission_line_element_where_it_applies():
    """impedance.py's TLMQ (gamma = 1) is the pure RC line sqrt(R_ion Z_s) coth sqrt(R_ion / Z_s):
    pyactuator's ladder with sheet resistance and (almost) no through resistance.  On a
    closed-form spectrum (R_sq 20 ohm/sq, R_c 15 ohm, 1 mHz - 10 Hz, 0.5 % noise), R0-TLMQ0 and
    pyactuator's fit differ by the ladder's discretisation only: at N = 40 by 4.5e-3 (R_c),
    1.2e-3 (R_ion = 2 R_sq L / w), 4.5e-6 (C) relative, at most 0.37 sigma; 4.0x less at N = 80
    (O(N^-2)).  Tolerances 10x those; the ratio within 3-5."""
    import impedance_closed_form as icf  # tests/independent (no pyactuator code)

    s = icf.sample_from_whole(9.375e-3, 2e-3, 1e-6, 2.09e-3, sheet_resistance_ohm_sq=20.0, contact_resistance_ohm=15.0)
    f = icf.log_frequencies(1e-3, 10.0, 8)
    rec = ImpedanceRecord(f, icf.with_noise(icf.impedance_ohm(s, f), 0.005, 3))
    cc = circuits.CustomCircuit("R0-TLMQ0", constants={"TLMQ0_2": 1.0}, initial_guess=[5.0, 100.0, 3e-3])
    cc.fit(f, rec.impedance_ohm, weight_by_modulus=True)
    start = preset("paper-9375x2000x200").replace(through_resistance_ohm=1e-6, sheet_resistance_ohm_sq=10.0,
                                                  contact_resistance_ohm=5.0, capacitance_F=3e-3)
    free = ["contact_resistance_ohm", "sheet_resistance_ohm_sq", "capacitance_F"]
    ion = 2 * 9.375e-3 / 2e-3                   # R_ion per ohm/sq of sheet resistance
    diff = {}
    for cells in (40, 80):
        res = fit_model(rec, ActuatorModel(start), free, cells=cells)
        ours = np.array([res.values[k] for k in free]) * [1, ion, 1]
        sigma = np.array([res.uncertainties[k] for k in free]) * [1, ion, 1]
        diff[cells] = np.abs(cc.parameters_ / ours - 1)
        assert np.all(np.abs(cc.parameters_ - ours) < 4 * sigma)
    assert np.all(diff[40] < [4.5e-2, 1.2e-2, 4.5e-5])
    assert 3 < diff[40][0] / diff[80][0] < 5 and 3 < diff[40][1] / diff[80][1] < 5
