"""The user's loop (issue 11 items 1-2): diagnose --out -> compare --params, effects in the file."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pytest

from pyactuator.cli import main
from pyactuator.model.parameters import load_parameters, preset

RECORDS = Path(__file__).resolve().parents[1] / "independent" / "records" / "leakage"
DATA = str(RECORDS / "seed0.csv")
PARAMS = str(RECORDS / "params.toml")


@pytest.fixture(scope="module")
def diagnosed(tmp_path_factory):
    """diagnose DATA --params P --effects leakage,strain_lag --out F.toml --json d.json."""
    d = tmp_path_factory.mktemp("loop")
    fitted, report = d / "F.toml", d / "d.json"
    assert main(["diagnose", DATA, "--params", PARAMS, "--effects", "leakage,strain_lag", "--quiet",
                 "--out", str(fitted), "--json", str(report)]) == 0
    return d, fitted, json.loads(report.read_text())


def _compare(tmp_path, *extra) -> dict:
    out = tmp_path / "c.json"
    assert main(["compare", DATA, *extra, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_diagnose_out_holds_the_chosen_effect_once(diagnosed):
    _, fitted, d = diagnosed
    assert d["chosen"]["effects"] == ["leakage"]
    data = tomllib.loads(fitted.read_text())
    r = data["effects"]["leakage"]["leakage_resistance_ohm"]
    assert math.isfinite(r) and r == pytest.approx(d["chosen"]["fitted"]["leakage.leakage_resistance_ohm"], rel=1e-12)
    # no second value for the leakage resistance: the base key is off (inf) or absent
    assert data["electrochemical"].get("leakage_resistance_ohm", math.inf) == math.inf
    assert "strain_lag" not in data["effects"]


def test_compare_on_the_file_gives_the_chosen_error_without_add(diagnosed, tmp_path, capsys):
    _, fitted, d = diagnosed
    c = _compare(tmp_path, "--params", str(fitted))
    for ch, v in d["chosen"]["nrmse"].items():
        assert c["channels"][ch]["nrmse"] == pytest.approx(v, rel=1e-6)
        # the loop closes: what is left is the recording's noise (RMS residual within 10 % of it)
        assert c["channels"][ch]["rmse"] <= 1.10 * c["channels"][ch]["noise_sigma"], ch
    out = capsys.readouterr().out
    assert "(10 cells, leakage)" in out


def test_diagnose_prints_the_next_command(tmp_path, capsys):
    f = tmp_path / "G.toml"
    assert main(["diagnose", DATA, "--params", PARAMS, "--effects", "leakage", "--quiet", "--out", str(f)]) == 0
    out = capsys.readouterr().out.rstrip().splitlines()
    assert out[-1].strip() == f"pyactuator compare {DATA} --params {f} --plot compare.png"
    assert main(["diagnose", DATA, "--params", PARAMS, "--effects", "leakage", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "--out fitted.toml" in out and "--params fitted.toml" in out


def test_set_reaches_effect_parameters_and_wins_over_the_file(diagnosed, tmp_path):
    _, fitted, d = diagnosed
    base = _compare(tmp_path, "--params", str(fitted))["channels"]["current"]["nrmse"]
    dotted = _compare(tmp_path, "--params", str(fitted), "--set", "leakage.leakage_resistance_ohm=1000")
    flat = _compare(tmp_path, "--params", str(fitted), "--set", "leakage_resistance_ohm=1000")
    assert dotted["channels"]["current"]["nrmse"] > 5 * base
    assert flat["channels"]["current"]["nrmse"] == pytest.approx(dotted["channels"]["current"]["nrmse"], rel=1e-9)


def test_drop_removes_the_effect(diagnosed, tmp_path, capsys):
    _, fitted, _ = diagnosed
    base = _compare(tmp_path, "--params", str(fitted))["channels"]["current"]["nrmse"]
    capsys.readouterr()
    dropped = _compare(tmp_path, "--params", str(fitted), "--drop", "leakage")
    assert dropped["channels"]["current"]["nrmse"] > 5 * base
    assert "(10 cells, no effects)" in capsys.readouterr().out


def test_unknown_effect_table_is_an_error_naming_the_file(diagnosed, tmp_path, capsys):
    _, fitted, _ = diagnosed
    bad = tmp_path / "typo.toml"
    bad.write_text(fitted.read_text().replace("[effects.leakage]", "[effects.leakge]"))
    assert main(["compare", DATA, "--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "did you mean leakage" in err and str(bad) in err and "Traceback" not in err
    text = fitted.read_text().split("[effects.leakage]")
    bad.write_text(text[0] + "[effects.leakage]" + text[1].replace("leakage_resistance_ohm", "leakage_resistanc_ohm"))
    assert main(["compare", DATA, "--params", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "did you mean leakage_resistance_ohm" in err and str(bad) in err


def test_set_of_an_inactive_effect_and_bad_names_are_errors(capsys):
    assert main(["compare", DATA, "--params", PARAMS, "--set", "strain_lag.strain_lag_time_s=0.1"]) == 2
    assert "--add strain_lag" in capsys.readouterr().err
    assert main(["compare", DATA, "--params", PARAMS, "--set", "leakge.leakage_resistance_ohm=1"]) == 2
    assert "did you mean leakage" in capsys.readouterr().err
    assert main(["compare", DATA, "--params", PARAMS, "--drop", "leakage"]) == 2
    assert "not active" in capsys.readouterr().err


def test_two_values_for_one_quantity_are_refused(tmp_path):
    p = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    text = p.to_toml() + "[effects.surface_resistance]\nsheet_resistance_ohm_sq = 30.0\n"
    f = tmp_path / "two.toml"
    f.write_text(text)
    with pytest.raises(Exception, match="two values for sheet_resistance_ohm_sq"):
        load_parameters(f)


def test_saved_model_reads_back_as_the_same_model(tmp_path):
    from pyactuator.model.actuator import ActuatorModel

    p = preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0)
    model = ActuatorModel(p, ("surface_resistance", "leakage"))
    saved = p.with_active_effects(model.effects)
    assert saved.electrochemical.sheet_resistance_ohm_sq == 0.0
    assert saved.effects["surface_resistance"] == {"sheet_resistance_ohm_sq": 20.0}
    f = tmp_path / "m.toml"
    saved.save(f)
    back = load_parameters(f)
    again = ActuatorModel(back, tuple(back.effects))
    assert again.effect_names == ["surface_resistance", "leakage"]
    assert again.effective_params.flat() == model.effective_params.flat()
    assert back.with_active_effects(again.effects) == saved
