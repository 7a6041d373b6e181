"""``pyactuator impedance``: the impedance CSV and plot, the ngspice path, exit 2 on bad input."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator.cli import main
from pyactuator.model.actuator import ActuatorModel
from pyactuator.solvers.frequency import frequency_response, log_frequencies

COLUMNS = ["frequency_Hz", "z_real_ohm", "z_imag_ohm", "tip_per_volt_real_m_V", "tip_per_volt_imag_m_V"]
PRESET = "paper-9375x2000x200"


def read(path):
    lines = path.read_text(encoding="utf-8").splitlines()
    meta = dict(line[2:].split(" = ", 1) for line in lines if line.startswith("# "))
    body = [line for line in lines if not line.startswith("#")]
    return meta, body[0].split(","), np.array([[float(x) for x in line.split(",")] for line in body[1:]])


def test_writes_the_impedance_csv_and_plot(tmp_path, capsys, paper):
    out, png = tmp_path / "z.csv", tmp_path / "z.png"
    code = main(["impedance", "--preset", PRESET, "--cells", "6", "--fmin", "0.01", "--fmax", "500",
                 "--points", "17", "--add", "leakage", "--set", "sheet_resistance_ohm_sq=20",
                 "--out", str(out), "--plot", str(png)])
    assert code == 0
    assert "wrote" in capsys.readouterr().out
    meta, header, data = read(out)
    assert header == COLUMNS
    assert meta["parameters"] == PRESET and meta["cells"] == "6" and meta["effects"] == "leakage"
    assert meta["solver"] == "native" and "I into the actuator" in meta["convention"]
    f = log_frequencies(0.01, 500.0, 17)
    api = frequency_response(ActuatorModel(paper.replace(sheet_resistance_ohm_sq=20.0), ["leakage"]), f, 6)
    assert np.array_equal(data[:, 0], f)                          # written with repr: exact round trip
    assert np.array_equal(data[:, 1] + 1j * data[:, 2], api.impedance_ohm)
    assert np.array_equal(data[:, 3] + 1j * data[:, 4], api.tip_per_volt_m_V)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    assert not list(tmp_path.glob(".*tmp*"))                      # no temporary file left behind


def test_transformer_port_and_sensor_time(tmp_path, paper):
    out = tmp_path / "tf.csv"
    assert main(["impedance", "--preset", PRESET, "--cells", "4", "--fmin", "1", "--fmax", "100", "--points", "3",
                 "--port", "tf", "--sensor-time", "0.002", "--out", str(out)]) == 0
    meta, _, data = read(out)
    assert meta["port"] == "tf" and meta["sensor_time_s"] == "0.002"
    api = frequency_response(paper, log_frequencies(1.0, 100.0, 3), 4, sensor_time_s=0.002, port="tf")
    assert np.array_equal(data[:, 3] + 1j * data[:, 4], api.tip_per_volt_m_V)


@needs_ngspice
def test_ngspice_solver(tmp_path):
    nat, spi = tmp_path / "n.csv", tmp_path / "s.csv"
    common = ["impedance", "--preset", PRESET, "--cells", "4", "--fmin", "1", "--fmax", "100", "--points", "3"]
    assert main(common + ["--out", str(nat)]) == 0
    assert main(common + ["--solver", "ngspice", "--out", str(spi)]) == 0
    meta, _, s = read(spi)
    _, _, n = read(nat)
    assert meta["solver"] == "ngspice-subprocess"
    zs, zn = s[:, 1] + 1j * s[:, 2], n[:, 1] + 1j * n[:, 2]
    assert np.max(np.abs(zs / zn - 1)) < 1e-11


@pytest.mark.parametrize("bad", [["--fmin", "0"], ["--fmin", "-1"], ["--fmax", "abc"], ["--fmax", "inf"],
                                 ["--points", "0"], ["--points", "2.5"]])
def test_bad_option_values_exit_2(tmp_path, bad, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["impedance", "--preset", PRESET, "--out", str(tmp_path / "z.csv")] + bad)
    assert exc.value.code == 2
    assert bad[0] in capsys.readouterr().err


@pytest.mark.parametrize("extra,message", [
    (["--fmin", "10", "--fmax", "1"], "--fmax"),
    (["--fmin", "10", "--fmax", "10"], "--fmax"),
    (["--points", "1"], "--points"),
    (["--add", "nonlinear_capacitance"], "nonlinear_capacitance"),
])
def test_bad_combinations_exit_2_without_output(tmp_path, capsys, extra, message):
    out = tmp_path / "z.csv"
    assert main(["impedance", "--preset", PRESET, "--out", str(out)] + extra) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_output_paths_checked_before_work(tmp_path, capsys):
    assert main(["impedance", "--preset", PRESET, "--out", str(tmp_path / "z.txt")]) == 2
    assert main(["impedance", "--preset", PRESET, "--out", str(tmp_path / "z.csv"),
                 "--plot", str(tmp_path / "z.doc")]) == 2
    assert main(["impedance", "--preset", PRESET, "--out", str(tmp_path / "missing" / "z.csv")]) == 2
    assert "--out" in capsys.readouterr().err


OLD = b"# an earlier spectrum\nfrequency_Hz,z_real_ohm,z_imag_ohm\n"


def test_too_many_points_refused_with_the_limit(tmp_path, capsys):
    from pyactuator.cli.impedance import MAX_POINTS

    out = tmp_path / "z.csv"
    out.write_bytes(OLD)
    assert main(["impedance", "--preset", PRESET, "--points", "1000000000", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--points 1000000000: at most {MAX_POINTS} frequencies" in err and "Traceback" not in err
    assert out.read_bytes() == OLD


def test_too_many_cells_names_cells_and_frequencies(tmp_path, capsys):
    out = tmp_path / "z.csv"
    out.write_bytes(OLD)
    assert main(["impedance", "--preset", PRESET, "--cells", "1000000", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--cells 1000000 with --points 61: the spectrum would need about" in err
    assert "(1000000 cells x 61 frequencies" in err and "output samples" not in err and "Traceback" not in err
    assert out.read_bytes() == OLD


def test_memory_estimate_is_above_the_arrays_it_counts():
    """The estimate covers the four complex (points x cells) arrays and the state matrices."""
    from pyactuator.cli.common import estimate_memory_bytes
    from pyactuator.cli.impedance import spectrum_memory_bytes

    assert spectrum_memory_bytes(300, 20000) >= estimate_memory_bytes(300) + 4 * 16 * 20000 * 300
    assert spectrum_memory_bytes(30, 200, "tf") > spectrum_memory_bytes(30, 200)


def test_parameter_file_sensor_time_applies_and_the_option_overrides(tmp_path, paper):
    params = tmp_path / "p.toml"
    params.write_text(paper.to_toml() + "\n[instrument]\nsensor_time_s = 0.002\n", encoding="utf-8")
    common = ["impedance", "--params", str(params), "--cells", "4", "--fmin", "1", "--fmax", "100", "--points", "3"]
    f = log_frequencies(1.0, 100.0, 3)
    for extra, tau in (([], 0.002), (["--sensor-time", "0.005"], 0.005), (["--sensor-time", "0"], 0.0)):
        out = tmp_path / f"z{tau}.csv"
        assert main(common + extra + ["--out", str(out)]) == 0
        meta, _, data = read(out)
        assert meta.get("sensor_time_s") == (repr(tau) if tau else None)
        api = frequency_response(paper, f, 4, sensor_time_s=tau)
        assert np.array_equal(data[:, 3] + 1j * data[:, 4], api.tip_per_volt_m_V)
        assert np.array_equal(data[:, 1] + 1j * data[:, 2], api.impedance_ohm)      # Z has no sensor
    lagged, plain = read(tmp_path / "z0.002.csv")[2], read(tmp_path / "z0.0.csv")[2]
    tip_l, tip_p = lagged[:, 3] + 1j * lagged[:, 4], plain[:, 3] + 1j * plain[:, 4]
    assert np.allclose(tip_l * (1 + 2j * np.pi * f * 0.002), tip_p, rtol=1e-12)      # first-order lag


def test_bad_instrument_sensor_time_in_the_file_exits_2(tmp_path, capsys, paper):
    params = tmp_path / "p.toml"
    params.write_text(paper.to_toml() + "\n[instrument]\nsensor_time_s = -1\n", encoding="utf-8")
    out = tmp_path / "z.csv"
    out.write_bytes(OLD)
    assert main(["impedance", "--params", str(params), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "[instrument] sensor_time_s = -1: must be a finite number >= 0" in err and "Traceback" not in err
    assert out.read_bytes() == OLD
