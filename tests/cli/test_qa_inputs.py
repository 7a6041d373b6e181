"""Regression tests for the QA findings on inputs of simulate / netlist / bondgraph / energy and the
shared readers (parameter TOML, [instrument] table, output checks, impedance vs time records)."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from pyactuator.cli import main
from pyactuator.io.impedance import is_impedance_file, read_impedance
from pyactuator.io.measurement import read_measurement
from pyactuator.model.parameters import preset

PRESET = ["--preset", "paper-9375x2000x200"]


def _refused(capsys, argv, *parts, keep=None):
    """The command exits 2 without a traceback, the message holds ``parts``, ``keep`` is unchanged."""
    before = keep.read_bytes() if keep is not None and keep.exists() else None
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for part in parts:
        assert part in err, (part, err)
    if keep is not None:
        assert (keep.read_bytes() if keep.exists() else None) == before
    return err


@pytest.fixture
def toml(tmp_path):
    return preset("paper-9375x2000x200").to_toml()


@pytest.fixture
def old_out(tmp_path):
    path = tmp_path / "old.csv"
    path.write_text("keep me\n")
    return path


# ------------------------------------------------------------------ parameter TOML (A2, D26, B14, D25)
def test_non_utf8_parameter_files_are_refused_naming_file_and_byte(tmp_path, capsys, toml, old_out):
    latin = tmp_path / "latin1.toml"
    latin.write_bytes(toml.replace('name = "paper', 'name = "p\u00e4per').encode("latin-1"))
    _refused(capsys, ["simulate", "--params", str(latin), "--out", str(old_out)], "latin1.toml", "not a UTF-8",
             "at byte", keep=old_out)
    utf16 = tmp_path / "utf16.toml"
    utf16.write_bytes(toml.encode("utf-16"))
    _refused(capsys, ["simulate", "--params", str(utf16), "--out", str(old_out)], "utf16.toml", "at byte 0",
             keep=old_out)


def test_parameter_file_with_bom_is_read(tmp_path, capsys, toml):
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + (toml + "[instrument]\nsensor_time_s = 0.0\n").encode())
    out = tmp_path / "b.csv"
    assert main(["simulate", "--params", str(bom), "--duration", "0.1", "--out", str(out)]) == 0
    assert out.exists()


@pytest.mark.parametrize("table, parts", [
    ("current_ofset_A = 1e-6", ["unknown key", "did you mean current_offset_A"]),
    ("sensor_time_s = -1", ["sensor_time_s = -1", ">= 0"]),
    ('sensor_time_s = "abc"', ["expected a number"]),
])
@pytest.mark.parametrize("command", [
    ["simulate", "--duration", "0.1"], ["energy", "--duration", "0.1"], ["netlist"], ["bondgraph"],
    ["impedance", "--points", "5"],
])
def test_bad_instrument_table_is_refused_by_every_command(tmp_path, capsys, toml, table, parts, command):
    path = tmp_path / "inst.toml"
    path.write_text(toml + "[instrument]\n" + table + "\n")
    out = tmp_path / ("o.dot" if command[0] == "bondgraph" else "o.cir" if command[0] == "netlist" else "o.csv")
    argv = [*command, "--params", str(path)] + ([] if command[0] == "energy" else ["--out", str(out)])
    _refused(capsys, argv, "inst.toml", "[instrument]", *parts)
    assert not out.exists()


def test_effect_table_out_of_range_names_the_file(tmp_path, capsys, toml, old_out):
    path = tmp_path / "eff.toml"
    path.write_text(toml + "[effects.leakage]\nleakage_resistance_ohm = -4.0\n")
    _refused(capsys, ["simulate", "--params", str(path), "--out", str(old_out)], "eff.toml: [effects.leakage]",
             "leakage_resistance_ohm = -4.0", keep=old_out)


# ------------------------------------------------------------------ geometry and large deflection (B17)
def test_beam_shorter_than_thick_is_refused(capsys, old_out):
    _refused(capsys, ["simulate", *PRESET, "--set", "length_m=1e-7", "--out", str(old_out)],
             "length_m = 1e-07", "thickness_m = 0.0002", "larger than", keep=old_out)


def test_large_tip_deflection_warns_without_large_deflection(tmp_path, capsys):
    out = tmp_path / "big.csv"
    argv = ["simulate", *PRESET, "--cells", "4", "--amplitude", "100", "--duration", "2", "--step", "0.01"]
    assert main([*argv, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "beyond the small-deflection beam model" in err and "--add large_deflection" in err
    tip = read_measurement(out).tip_displacement_m
    assert np.max(np.abs(tip)) > 0.1 * 9.375e-3          # the warning is true of the file written
    assert main(["simulate", *PRESET, "--cells", "4", "--duration", "2", "--step", "0.01", "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err      # 1.5 V: 130 um on 9.4 mm, no warning


# ------------------------------------------------------------------ outputs (C19)
def test_write_protected_output_is_refused_and_kept(capsys, old_out):
    os.chmod(old_out, stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
    try:
        _refused(capsys, ["simulate", *PRESET, "--duration", "0.1", "--out", str(old_out)], str(old_out),
                 "write-protected", keep=old_out)
    finally:
        os.chmod(old_out, stat.S_IRUSR | stat.S_IWUSR)


# ------------------------------------------------------------------ drive files (B15, D25)
def _drive(tmp_path, name, rows):
    path = tmp_path / name
    path.write_text("time_s,voltage_V\n" + "".join(f"{t!r},{v!r}\n" for t, v in rows))
    return path


def test_drive_that_starts_late_or_negative_is_refused(tmp_path, capsys, old_out):
    late = _drive(tmp_path, "late.csv", [(2.0 + 0.01 * k, 1.5) for k in range(50)])
    _refused(capsys, ["simulate", *PRESET, "--drive", str(late), "--out", str(old_out)], f"--drive {late}",
             "t = 2 s", "add a row at t = 0", keep=old_out)
    neg = _drive(tmp_path, "neg.csv", [(-1.0 + 0.01 * k, 1.5) for k in range(50)])
    err = _refused(capsys, ["simulate", *PRESET, "--drive", str(neg), "--out", str(old_out)], f"--drive {neg}",
                   "t = -1 s", keep=old_out)
    assert "np.float64" not in err


# ------------------------------------------------------------------ netlist (A5, C20, D25, D28, D29)
def test_netlist_refresh_paper_onto_a_file_and_with_other_options(tmp_path, capsys, old_out):
    _refused(capsys, ["netlist", "--refresh-paper", str(old_out)], "exists and is not a folder", keep=old_out)
    _refused(capsys, ["netlist", "--refresh-paper", str(tmp_path / "d"), "-o", str(old_out)], "drop --out",
             keep=old_out)
    _refused(capsys, ["netlist", "--refresh-paper", str(tmp_path / "d"), *PRESET], "drop --preset")
    assert not (tmp_path / "d").exists()
    assert main(["netlist", "--refresh-paper", str(tmp_path / "d")]) == 0
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["paper-10000x3000x200_N10.cir",
                                                                  "paper-9375x2000x200_N10.cir"]


@pytest.mark.parametrize("extra, parts", [
    (["--subckt", ""], ["--subckt ''", "SPICE identifier"]),
    (["--subckt", "A", "--dialect", "spice3"], ["--dialect would be ignored"]),
    (["--subckt", "A", "--amplitude", "2"], ["--amplitude would be ignored"]),
    (["--subckt", "A", "--modes", "11"], ["--modes 11", "0 .. 10"]),
    (["--subckt", "A", "--mode-cutoff", "-5"], ["--mode-cutoff -5"]),
    (["--subckt", "A", "--modes", "1", "--mode-cutoff", "5"], ["--modes 1 and --mode-cutoff 5"]),
    (["--step", "10", "--duration", "5"], ["--step 10", "--duration 5"]),
])
def test_netlist_refuses_ignored_or_bad_options_with_option_names(tmp_path, capsys, extra, parts):
    lib = tmp_path / "a.lib"
    lib.write_text("keep\n")
    err = _refused(capsys, ["netlist", *PRESET, *extra, "-o", str(lib)], *parts, keep=lib)
    assert "modes = " not in err and "cutoff_Hz = " not in err and "step_s = " not in err


def test_netlist_is_not_refused_by_the_simulation_memory_estimate(tmp_path, capsys):
    out = tmp_path / "big.cir"
    assert main(["netlist", *PRESET, "--cells", "30000", "-o", str(out)]) == 0      # about 0.5 s, 3 MB
    text = out.read_text()
    assert "(0 output samples)" not in capsys.readouterr().err
    assert text.count("\nR") >= 30000 and " q29999" in text and text.rstrip().endswith(".end")   # every cell


def test_memory_refusal_does_not_mention_zero_samples(tmp_path, capsys):
    err = _refused(capsys, ["bondgraph", *PRESET, "--cells", "100000", "-o", str(tmp_path / "b.dot")], "--cells")
    assert "0 output samples" not in err


# ------------------------------------------------------------------ simulate --solver nonlinear (D28)
def test_solver_nonlinear_really_integrates_a_linear_model(tmp_path):
    base = ["simulate", *PRESET, "--cells", "4", "--duration", "2", "--step", "0.01"]
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main([*base, "--solver", "nonlinear", "--out", str(a)]) == 0
    assert main([*base, "--out", str(b)]) == 0
    ma, mb = read_measurement(a), read_measurement(b)
    assert ma.meta["solver"].startswith("nonlinear") and mb.meta["solver"] == "native"
    peak = np.max(np.abs(mb.tip_displacement_m))
    assert np.max(np.abs(ma.tip_displacement_m - mb.tip_displacement_m)) < 1e-4 * peak   # integrator vs exact


# ------------------------------------------------------------------ bondgraph (A7, D25, D27, D28)
@pytest.mark.parametrize("extra, out, parts", [
    (["--cell", "99"], "b.dot", ["--cell 99", "0 .. 9"]),
    (["--add", "nonlinear_capacitance"], "b.dot", ["nonlinear_capacitance", "drop it"]),
    (["--domain", "mechanical"], "b.dot", ["--domain mechanical", "give --cell K"]),
    (["--cells", "500"], "b.png", ["7003 elements", "at most 100 cells", ".dot"]),
    (["--cells", "2000", "--check"], "b.dot", ["--cells 2000", "at most 250"]),
])
def test_bondgraph_refusals(tmp_path, capsys, extra, out, parts):
    _refused(capsys, ["bondgraph", *PRESET, *extra, "-o", str(tmp_path / out)], *parts)
    assert not (tmp_path / out).exists()


def test_bondgraph_word_with_cell_and_large_deflection_note(tmp_path, capsys):
    _refused(capsys, ["bondgraph", "--word", "--cell", "2", "-o", str(tmp_path / "w.dot")], "--word", "drop --cell")
    assert main(["bondgraph", *PRESET, "--add", "large_deflection", "--check", "-o", str(tmp_path / "b.dot")]) == 0
    assert "only the displacement readout non-linear" in capsys.readouterr().out


# ------------------------------------------------------------------ energy (C18, D32, A7)
@pytest.mark.parametrize("extra, parts", [
    (["--add", "nonlinear_capacitance"], ["nonlinear_capacitance", "linear model"]),
    (["--add", "large_deflection"], ["large_deflection", "linear model"]),
    (["--plot", "e.png"], ["--plot takes a folder", "fig13_power_maps.png"]),
    (["--integration", "exact", "--cells", "2000"], ["--integration exact --cells 2000", "at most 300"]),
])
def test_energy_refusals(tmp_path, capsys, monkeypatch, extra, parts):
    monkeypatch.chdir(tmp_path)
    _refused(capsys, ["energy", *PRESET, "--duration", "0.1", *extra], *parts)
    assert list(tmp_path.iterdir()) == []                # no folder e.png


# ------------------------------------------------------------------ impedance vs time records (C21-C23, D24, D30)
def _spectrum_text(tmp_path):
    path = tmp_path / "z.csv"
    assert main(["impedance", *PRESET, "--cells", "4", "--points", "7", "--out", str(path)]) == 0
    return path.read_text()


def test_impedance_csv_with_crlf_metadata_and_bom_is_read(tmp_path):
    text = _spectrum_text(tmp_path)
    assert text.startswith("#")
    crlf = tmp_path / "crlf.csv"
    crlf.write_bytes(text.replace("\n", "\r\n").encode())
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + "".join(ln for ln in text.splitlines(True) if not ln.startswith("#")).encode())
    ref = read_impedance(tmp_path / "z.csv")
    for path in (crlf, bom):
        assert is_impedance_file(path)
        np.testing.assert_array_equal(read_impedance(path).impedance_ohm, ref.impedance_ohm)


def test_empty_file_says_it_is_empty(tmp_path, capsys):
    empty = tmp_path / "e.csv"
    empty.write_bytes(b"\xef\xbb\xbf")
    _refused(capsys, ["compare", *PRESET, str(empty)], "e.csv: the file has no text")


def test_time_record_with_frequency_column_and_mpt_suffix_is_a_time_record(tmp_path):
    sim = tmp_path / "t.csv"
    assert main(["simulate", *PRESET, "--cells", "4", "--duration", "0.5", "--out", str(sim)]) == 0
    lines = sim.read_text().splitlines(True)
    k = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    extra = tmp_path / "tf.csv"
    extra.write_text("".join(lines[:k]) + lines[k].rstrip("\n") + ",frequency_Hz\n"
                     + "".join(ln.rstrip("\n") + ",1\n" for ln in lines[k + 1:]))
    mpt = tmp_path / "t.mpt"
    mpt.write_text(sim.read_text())
    for path in (extra, mpt):
        assert not is_impedance_file(path)
        assert read_measurement(path).t_s.size == read_measurement(sim).t_s.size
    with pytest.raises(Exception, match="a time record"):
        read_impedance(mpt)


def test_misspelt_frequency_column_gets_did_you_mean(tmp_path, capsys):
    text = _spectrum_text(tmp_path)
    typo = tmp_path / "typo.csv"
    typo.write_text(text.replace("frequency_Hz,", "frequncy_Hz,"))
    assert is_impedance_file(typo)
    _refused(capsys, ["compare", *PRESET, str(typo)], "frequncy_Hz", "did you mean frequency_Hz")
