"""R and C from the current under a square voltage (paper eq. 3.1): round trips through the simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pyactuator import Simulation, SquareWave
from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify import identify_coupling, identify_rc
from pyactuator.io.measurement import Measurement, with_noise


def test_rc_round_trip(paper_record, truth, within):
    e = truth.electrochemical
    r = identify_rc(paper_record)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, e.through_resistance_ohm, 0.01)
    assert within(r.capacitance_F, r.capacitance_uncertainty_F, e.capacitance_F, 0.01)
    assert within(r.time_constant_s, r.time_constant_uncertainty_s, e.through_resistance_ohm * e.capacitance_F, 0.005)
    assert len(r.segments) == 6
    assert r.looks_like_rc and r.returns_to_zero and not r.leakage_detected
    assert r.leakage_resistance_lower_bound_ohm > 1e5
    assert all(s.r_squared > 0.999 for s in r.segments)
    assert all(0.7 < s.residual_to_noise < 1.4 for s in r.segments)


def test_rc_with_leakage_finds_r_cc(leaky_record, truth, within):
    e = truth.electrochemical
    r = identify_rc(leaky_record)
    assert r.leakage_detected
    assert within(r.leakage_resistance_ohm, r.leakage_resistance_uncertainty_ohm, 2e4, 0.05)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, e.through_resistance_ohm, 0.01)
    assert within(r.capacitance_F, r.capacitance_uncertainty_F, e.capacitance_F, 0.01)
    assert r.parameters()["leakage_resistance_ohm"] == r.leakage_resistance_ohm
    forced = identify_rc(leaky_record, leakage=False)
    assert not forced.looks_like_rc          # without the offset the residuals show structure


def test_rc_flags_a_distributed_line(truth, square_record):
    r = identify_rc(square_record(truth.replace(sheet_resistance_ohm_sq=200.0), seed=13))
    assert not r.looks_like_rc
    assert any("does not look like single-RC" in n for n in r.notes)


def test_rc_and_coupling_skip_missing_samples(paper_record, truth, within):
    e = truth.electrochemical
    n = paper_record.t_s.size
    m = Measurement(paper_record.t_s, paper_record.voltage_V, paper_record.current_A.copy(),
                    paper_record.tip_displacement_m.copy())
    rng = np.random.default_rng(0)
    m.current_A[rng.choice(n, 300, replace=False)] = np.nan
    m.current_A[1] = np.nan                              # the first sample after the first switch
    m.tip_displacement_m[rng.choice(n, 300, replace=False)] = np.nan
    r = identify_rc(m)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, e.through_resistance_ohm, 0.01)
    assert within(r.capacitance_F, r.capacitance_uncertainty_F, e.capacitance_F, 0.01)
    assert sum(s.samples for s in r.segments) < n - 300
    c = identify_coupling(m, truth)
    assert within(c.alpha_m3_C, c.alpha_uncertainty_m3_C, truth.coupling.strain_to_charge_m3_C, 0.01)


def test_rc_says_when_the_half_period_is_too_short(truth, within):
    t = np.arange(0.0, 6.0 + 1e-9, 0.01)
    sol = Simulation(truth).solve(SquareWave(1.5, 1.0), t_s=t, fields=False)     # half period 0.5 s << RC
    r = identify_rc(with_noise(Measurement.from_solution(sol), 1e-5, 5e-7, seed=14))
    assert not r.returns_to_zero and any("has not decayed" in n for n in r.notes)
    assert within(r.resistance_ohm, r.resistance_uncertainty_ohm, truth.electrochemical.through_resistance_ohm, 0.01)


def test_rc_skips_a_last_half_period_cut_short(paper_record):
    keep = paper_record.t_s <= 27.0
    m = Measurement(paper_record.t_s[keep], paper_record.voltage_V[keep], paper_record.current_A[keep])
    r = identify_rc(m)
    assert len(r.segments) == 5
    assert any("last half period (from 25.01 s) skipped" in n for n in r.notes)


def test_rc_needs_switches_and_current(paper_record):
    flat = Measurement(paper_record.t_s, np.full(paper_record.t_s.size, 1.5), paper_record.current_A)
    with pytest.raises(MeasurementError, match="no voltage switch"):
        identify_rc(flat)
    with pytest.raises(MeasurementError, match="current column"):
        identify_rc(Measurement(paper_record.t_s, paper_record.voltage_V))
    with pytest.raises(ParameterError, match="leakage"):
        identify_rc(paper_record, leakage="maybe")


def test_rc_result_is_json_ready(paper_record):
    r = identify_rc(paper_record)
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["method"] == "rc" and d["leakage_resistance_ohm"] is None   # inf -> null
    assert d["parameters"]["capacitance_F"] == pytest.approx(r.capacitance_F)
    assert len(d["segments"]) == 6 and "resistance_ohm" in d["segments"][0]
    assert "_covariance" not in d["segments"][0]
    assert "R   =" in r.summary() and "ohm" in r.summary()
    s = r.segments[1]
    # the fitted current at the switch is the current before it plus the jump
    assert s.current_A(np.array([s.t_switch_s]))[0] == pytest.approx(s.current_before_A + s.current_jump_A, rel=1e-12)
