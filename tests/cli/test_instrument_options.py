"""CLI: the drive as applied (simulate writes drive_hold; --drive-hold) and the instrument options."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pyactuator.cli import main
from pyactuator.io.measurement import read_measurement

PRESET = ["--preset", "paper-9375x2000x200"]


@pytest.mark.parametrize("step, rise", [("1e-3", "1e-4"), ("1e-3", "2e-3"), ("1e-2", "1e-4"), ("1e-2", "3e-2"),
                                        ("4e-3", "1e-3"), ("2e-2", "2e-2")])
def test_simulate_then_compare_its_own_output_is_exact(tmp_path, capsys, step, rise):
    """A rise shorter, equal to or longer than the output step: the written voltage column
    (with a row at every breakpoint) reproduces the drive, so the residual is round-off."""
    out = tmp_path / "sim.csv"
    assert main(["simulate", *PRESET, "--duration", "6", "--step", step, "--rise-time", rise,
                 "--frequency", "0.2", "--out", str(out)]) == 0
    m = read_measurement(out)
    assert m.drive_hold == "linear"
    assert np.any(np.isclose(m.t_s, 2.5 + float(rise), rtol=0, atol=1e-12))     # the ramp's end is a row
    report = tmp_path / "c.json"
    assert main(["compare", str(out), *PRESET, "--json", str(report)]) == 0
    d = json.loads(report.read_text())
    peak_current = float(np.max(np.abs(m.current_A)))
    assert d["channels"]["current"]["max_abs_error"] < 1e-12 * peak_current
    assert d["channels"]["tip_displacement"]["max_abs_error"] < 1e-12 * float(np.max(np.abs(m.tip_displacement_m)))
    assert d["instrument"][str(out)]["drive_hold"] == "linear"


def test_drive_hold_option_and_instrument_table(tmp_path, capsys):
    out = tmp_path / "sim.csv"
    assert main(["simulate", *PRESET, "--duration", "4", "--step", "1e-2", "--frequency", "0.25",
                 "--out", str(out)]) == 0
    capsys.readouterr()
    params = tmp_path / "p.toml"
    text = (main(["presets", "--show", "paper-9375x2000x200"]), capsys.readouterr().out)[1]
    params.write_text(text + "\n[instrument]\nsensor_time_s = 0.002\n")
    report = tmp_path / "c.json"
    assert main(["compare", str(out), "--params", str(params), "--drive-hold", "zoh", "--json", str(report)]) == 0
    inst = json.loads(report.read_text())["instrument"][str(out)]
    assert inst["drive_hold"] == "zoh" and inst["sensor_time_s"] == 0.002
    assert "sensor lag 2 ms (given)" in capsys.readouterr().out


def test_instrument_table_typo_is_an_error_naming_the_file(tmp_path, capsys):
    params = tmp_path / "p.toml"
    text = (main(["presets", "--show", "paper-9375x2000x200"]), capsys.readouterr().out)[1]
    params.write_text(text + "\n[instrument]\nsensor_tme_s = 0.002\n")
    out = tmp_path / "sim.csv"
    assert main(["simulate", *PRESET, "--duration", "2", "--out", str(out)]) == 0
    assert main(["compare", str(out), "--params", str(params)]) == 2
    err = capsys.readouterr().err
    assert str(params) in err and "did you mean sensor_time_s" in err and "Traceback" not in err


def test_bad_output_paths_are_refused_before_any_work(tmp_path, capsys):
    data = tmp_path / "sim.csv"
    assert main(["simulate", *PRESET, "--duration", "2", "--out", str(data)]) == 0
    kept = tmp_path / "d.json"
    kept.write_text("previous result\n")
    for extra in (["--out", str(tmp_path / "missing" / "F.toml")], ["--plot-steps", str(tmp_path / "s.jpgx")]):
        capsys.readouterr()
        code = main(["diagnose", str(data), *PRESET, "--effects", "leakage", "--quiet", "--json", str(kept), *extra])
        err = capsys.readouterr().err
        assert code == 2 and extra[1] in err and "Traceback" not in err
        assert kept.read_text() == "previous result\n"          # nothing was written
