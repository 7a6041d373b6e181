"""The command line: every command has --help, writes what it says, and uses exit codes 0/1/2."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator.cli import build_parser, main


def command_names():
    parser = build_parser()
    sub = [a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction"][0]
    return sorted(sub.choices)


@pytest.mark.parametrize("name", command_names())
def test_every_command_has_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "usage: pyactuator " + name in out and len(out) > 200


def read_csv(path):
    lines = path.read_text().splitlines()
    meta = [l for l in lines if l.startswith("#")]
    body = [l for l in lines if not l.startswith("#")]
    header = body[0].split(",")
    data = np.array([[float(x) if x else np.nan for x in l.split(",")] for l in body[1:]])
    return meta, header, data


def test_simulate_native_writes_design_csv(tmp_path, capsys):
    out = tmp_path / "r.csv"
    code = main(["simulate", "--preset", "paper-9375x2000x200", "--solver", "native", "--duration", "10",
                 "--step", "0.01", "--out", str(out), "--at", "0.005", "--plot", str(tmp_path / "r.png")])
    assert code == 0
    meta, header, data = read_csv(out)
    assert header == ["time_s", "voltage_V", "current_A", "tip_displacement_m", "displacement_m@0.005"]
    assert "# parameters = paper-9375x2000x200" in meta
    # the uniform grid plus the ends of the two ramps that fall between its rows (0.0001 s,
    # 5.0001 s: simulate writes every breakpoint of the drive, docs/formats.md)
    assert data.shape == (1003, 5)
    assert np.all(np.isin(np.round(np.arange(1001) * 0.01, 9), np.round(data[:, 0], 9)))
    assert data[:, 3].max() > 1e-4  # about 160 um at +1.5 V
    assert (tmp_path / "r.png").stat().st_size > 10_000
    assert "peak current" in capsys.readouterr().out


@needs_ngspice
def test_simulate_ngspice_matches_native(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    common = ["--preset", "paper-9375x2000x200", "--set", "sheet_resistance_ohm_sq=20", "--duration", "10"]
    assert main(["simulate", *common, "--solver", "ngspice", "--out", str(a)]) == 0
    assert main(["simulate", *common, "--solver", "native", "--out", str(b)]) == 0
    da, db = read_csv(a)[2], read_csv(b)[2]
    # every row, the ends of the 0.1 ms ramps included (ngspice must land on the breakpoints)
    for col in (2, 3):
        assert np.max(np.abs(da[:, col] - db[:, col])) < 1e-3 * np.max(np.abs(db[:, col]))


def test_bad_input_exit_code_2(tmp_path, capsys):
    assert main(["simulate", "--preset", "nope", "--out", str(tmp_path / "x.csv")]) == 2
    assert "nope" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[geometry]\nlength_m = -1\n")
    assert main(["simulate", "--params", str(bad), "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "length_m" in err
    assert main(["simulate", "--preset", "paper-9375x2000x200", "--set", "colour=3", "--out", "x.csv"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--preset", "paper-9375x2000x200", "--cells", "0", "--out", "x.csv"])
    assert exc.value.code == 2


def test_netlist_command_writes_runnable_deck(tmp_path):
    out = tmp_path / "s.cir"
    assert main(["netlist", "--preset", "paper-6400x2000x200", "--cells", "5", "--amplitude", "2.06",
                 "--frequency", "0.05", "--duration", "40", "-o", str(out)]) == 0
    text = out.read_text()
    assert "Vdrive clamp 0 PWL(" in text and ".control" in text and "wrdata s.out.txt i_clamp q0 q1 q2 q3 q4" in text
    assert main(["netlist", "--preset", "paper-9375x2000x200"]) == 2  # no --out


def test_presets_command(capsys):
    assert main(["presets"]) == 0
    assert "paper-6400x2000x200" in capsys.readouterr().out
    assert main(["presets", "--show", "paper-9375x2000x200"]) == 0
    assert "capacitance_F = 0.00209" in capsys.readouterr().out


def test_console_script_runs():
    proc = subprocess.run([sys.executable, "-m", "pyactuator.cli", "presets"], capture_output=True, text=True)
    assert proc.returncode == 0 and "paper-9375x2000x200" in proc.stdout


def test_import_is_light():
    code = "import sys, pyactuator; print('matplotlib' in sys.modules, 'PySpice' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.stdout.split() == ["False", "False"], proc.stdout + proc.stderr


def test_effects_command(capsys):
    assert main(["effects"]) == 0
    out = capsys.readouterr().out
    for name in ("leakage", "surface_resistance", "contact_resistance", "ion_diffusion",
                 "nonlinear_capacitance", "strain_lag", "timoshenko", "large_deflection"):
        assert name in out
    assert main(["effects", "--show", "strain_lag"]) == 0
    assert "strain_lag_time_s" in capsys.readouterr().out
    assert main(["effects", "--show", "warp_drive"]) == 2
    assert "allowed:" in capsys.readouterr().err
