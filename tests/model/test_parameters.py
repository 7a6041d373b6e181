"""Parameter objects, TOML round trip, presets, geometry scaling and bad input."""

from __future__ import annotations

import math

import pytest

from pyactuator.errors import ParameterError
from pyactuator.model.parameters import (
    ActuatorParameters,
    load_parameters,
    preset,
    preset_names,
)

GOOD = """name = "x"
[geometry]
length_m = 9.375e-3
width_m = 2.0e-3
thickness_m = 2.0e-4
[electrochemical]
through_resistance_ohm = 645.0
capacitance_F = 2.09e-3
sheet_resistance_ohm_sq = 0.0
leakage_resistance_ohm = inf
[coupling]
strain_to_charge_m3_C = 4.56e-10
[mechanical]
young_modulus_Pa = 2.0e8
damping_N_s_m2 = 0.38
density_kg_m3 = 1600.0
"""


def write(tmp_path, text, name="p.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_presets_cover_table1_and_fig12():
    names = preset_names()
    for n in ["paper-9375x2000x200", "paper-10000x3000x200", "paper-10000x3000x200-estimated",
              "paper-6400x2000x200"]:
        assert n in names
    p = preset("paper-9375x2000x200")
    assert p.electrochemical.through_resistance_ohm == 645.0
    assert p.electrochemical.capacitance_F == 2.09e-3
    assert p.coupling.strain_to_charge_m3_C == 4.56e-10
    assert math.isinf(p.electrochemical.leakage_resistance_ohm)
    m = preset("paper-10000x3000x200")
    assert (m.electrochemical.through_resistance_ohm, m.electrochemical.capacitance_F) == (400.0, 5.53e-3)


@pytest.mark.parametrize("name", preset_names())
def test_toml_round_trip_is_lossless(tmp_path, name):
    p = preset(name).with_effect_parameters("strain_lag", strain_lag_time_s=0.123456789012345)
    q = load_parameters(p.save(tmp_path / "rt.toml"))
    assert q == p
    assert q.to_toml() == p.to_toml()


def test_inf_is_supported(tmp_path):
    p = load_parameters(write(tmp_path, GOOD))
    assert math.isinf(p.electrochemical.leakage_resistance_ohm)
    assert "leakage_resistance_ohm = inf" in p.to_toml()


def test_scaling_reproduces_paper_estimate():
    p = preset("paper-9375x2000x200")
    est = p.scaled_to(10e-3, 3e-3, scale_resistance=False)
    # the paper's 3.34 mF estimate = 2.09 mF x 1.6 (area ratio)
    assert est.electrochemical.capacitance_F == pytest.approx(3.344e-3, rel=1e-12)
    assert round(est.electrochemical.capacitance_F * 1e3, 2) == 3.34
    # ... which kept the resistance at 645 ohm unscaled
    assert est.electrochemical.through_resistance_ohm == 645.0
    scaled = p.scaled_to(10e-3, 3e-3)
    assert scaled.electrochemical.through_resistance_ohm == pytest.approx(645 / 1.6)  # 403 ohm
    assert abs(scaled.electrochemical.through_resistance_ohm - 400.0) < 5.0  # close to the 400 measured
    ref = preset("paper-10000x3000x200-estimated")
    assert est.electrochemical.capacitance_F == pytest.approx(ref.electrochemical.capacitance_F)


def test_6400_preset_is_the_documented_scaling():
    p = preset("paper-9375x2000x200").scaled_to(6.4e-3, 2e-3)
    q = preset("paper-6400x2000x200")
    assert q.electrochemical.capacitance_F == pytest.approx(p.electrochemical.capacitance_F, rel=1e-12)
    assert q.electrochemical.through_resistance_ohm == pytest.approx(p.electrochemical.through_resistance_ohm,
                                                                     rel=1e-12)


@pytest.mark.parametrize("old,new,expect", [
    ("capacitance_F = 2.09e-3", "capacitance_F = -2.09e-3", ["capacitance_F", "> 0", "p.toml"]),
    ("capacitance_F = 2.09e-3", "capacitance_F = 0.0", ["capacitance_F", "> 0"]),
    ("capacitance_F = 2.09e-3", "capacitance_F = nan", ["capacitance_F"]),
    ("capacitance_F = 2.09e-3", 'capacitance_F = "big"', ["capacitance_F", "wrong type"]),
    ("capacitance_F = 2.09e-3", "capacitence_F = 2.09e-3", ["capacitence_F", "did you mean capacitance_F"]),
    ("density_kg_m3 = 1600.0", "density_kg_m3 = 1600.0\ncolour = 3", ["colour", "allowed"]),
    ("sheet_resistance_ohm_sq = 0.0", "sheet_resistance_ohm_sq = -1.0", ["sheet_resistance_ohm_sq", ">= 0"]),
    ("leakage_resistance_ohm = inf", "leakage_resistance_ohm = 0.0", ["leakage_resistance_ohm", "inf"]),
    ("young_modulus_Pa = 2.0e8", "young_modulus_Pa = inf", ["young_modulus_Pa", "finite"]),
    ("strain_to_charge_m3_C = 4.56e-10\n", "", ["missing section [coupling]"]),
    ("width_m = 2.0e-3\n", "", ["[geometry]", "missing required key width_m"]),
])
def test_bad_input_names_file_key_and_rule(tmp_path, old, new, expect):
    text = GOOD.replace(old, new)
    if old.startswith("strain_to_charge") and new == "":
        text = text.replace("[coupling]\n", "")
    path = write(tmp_path, text)
    with pytest.raises(ParameterError) as exc:
        load_parameters(path)
    msg = str(exc.value)
    for e in expect:
        assert e in msg, msg
    assert str(path) in msg


def test_optional_keys_default_and_are_documented(tmp_path):
    text = GOOD.replace("sheet_resistance_ohm_sq = 0.0\n", "").replace("leakage_resistance_ohm = inf\n", "")
    p = load_parameters(write(tmp_path, text))
    assert p.electrochemical.sheet_resistance_ohm_sq == 0.0
    assert math.isinf(p.electrochemical.leakage_resistance_ohm)


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_parameters(write(tmp_path, "name = = 3"))
    with pytest.raises(ParameterError, match="cannot read"):
        load_parameters(tmp_path / "nope.toml")


def test_electrode_part_must_leave_ionic_resistance():
    p = preset("paper-9375x2000x200")
    with pytest.raises(ParameterError, match="electrode_through_resistance_ohm"):
        p.replace(electrode_through_resistance_ohm=645.0)
    assert p.replace(electrode_through_resistance_ohm=100.0).electrochemical.ionic_resistance_ohm == 545.0


def test_replace_rejects_unknown_key():
    with pytest.raises(ParameterError, match="did you mean capacitance_F"):
        preset("paper-9375x2000x200").replace(capacitanse_F=1.0)


def test_unknown_preset_lists_names():
    with pytest.raises(ParameterError, match="paper-9375x2000x200"):
        preset("paper-9375")


def test_from_mapping_types():
    with pytest.raises(ParameterError, match="must be a table"):
        ActuatorParameters.from_mapping({"name": "x", "geometry": 3, "electrochemical": {}, "coupling": {},
                                         "mechanical": {}})
