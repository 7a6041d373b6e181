"""``pyactuator sweep`` and ``fit / diagnose --each`` on the command line (in-process engine)."""

from __future__ import annotations

import json

import pytest

from pyactuator.batch.sweep import read_sweep_csv, run_sweep
from pyactuator.cli import main
from pyactuator.model.waveforms import SquareWave

RUN = ["--preset", "paper-9375x2000x200", "--frequency", "0.5", "--duration", "2", "--step", "2e-3"]


def test_sweep_writes_the_table_and_the_plot(tmp_path, capsys):
    out, png = tmp_path / "s.csv", tmp_path / "s.png"
    code = main(["sweep", *RUN, "--vary", "length_m=6e-3:12e-3:3", "--vary", "thickness_m=1e-4:4e-4:2:log",
                 "--workers", "1", "--out", str(out), "--plot", str(png), "--quiet"])
    assert code == 0 and png.stat().st_size > 0
    table = read_sweep_csv(out)
    assert table.meta["engine"] == "in-process" and len(table) == 6 and not table.failed
    assert table.keys == ["length_m", "thickness_m"] and table.metrics[0] == "tip_amplitude_m"
    assert "6 points, 0 failed, on in-process" in capsys.readouterr().out


def test_random_sample_on_the_command_line_is_the_api_one(tmp_path):
    out = tmp_path / "r.csv"
    assert main(["sweep", *RUN, "--sample", "capacitance_F=normal(2e-3,2e-4)", "--sample",
                 "through_resistance_ohm=uniform(500,800)", "--samples", "4", "--seed", "3",
                 "--metrics", "peak_current_A,rise_time_63_s", "--workers", "1", "--out", str(out), "--quiet"]) == 0
    cli = read_sweep_csv(out)
    api = run_sweep("paper-9375x2000x200", sample=["capacitance_F=normal(2e-3,2e-4)",
                                                   "through_resistance_ohm=uniform(500,800)"], samples=4, seed=3,
                    wave=SquareWave(1.5, 0.5), duration_s=2.0, step_s=2e-3, metrics="peak_current_A,rise_time_63_s",
                    workers=1)
    for n in api.keys + api.metrics:
        assert list(cli.columns[n]) == list(api.columns[n]), n
    assert cli.meta["seed"] == "3" and cli.meta["mode"] == "sample"


@pytest.mark.parametrize("args, words", [
    (["--vary", "L=1:2"], "--vary 'L=1:2': expected KEY=START:STOP:N"),
    (["--vary", "lenght_m=1e-3:2e-3:2"], "sweep key 'lenght_m': unknown (did you mean length_m?); allowed: length_m"),
    (["--vary", "length_m=1e-3:2e-3:-4"], "N = -4 must be an integer >= 1"),
    (["--sample", "length_m=gauss(1e-2,1e-3)", "--samples", "3"], "allowed: KEY=normal(MEAN,SD)"),
    (["--sample", "length_m=normal(1e-2,1e-3)", "--samples", "-1"], "samples = -1: must be an integer >= 1"),
    (["--sample", "length_m=normal(1e-2,1e-3)"], "needs samples (--samples K)"),
    ([], "nothing to sweep"),
    (["--vary", "length_m=1e-3:2e-3:2", "--metrics", "tip_amplitude"], "metric 'tip_amplitude': unknown"),
    (["--vary", "leakage.leakage_resistance_ohm=1e3:1e4:2"], "effect leakage is not active; add it with --add leakage"),
    (["--vary", "length_m=1e-3:2e-3:2", "--workers", "0"], "workers = 0: must be an integer >= 1"),
    (["--vary", "length_m=1e-3:2e-3:2", "--scheduler", "localhost"], "expected an address like tcp://HOST:PORT"),
])
def test_bad_specs_exit_2_naming_the_value(tmp_path, capsys, args, words):
    out = tmp_path / "s.csv"
    assert main(["sweep", *RUN, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err and not out.exists()


def test_sweep_output_must_be_csv(tmp_path, capsys):
    assert main(["sweep", *RUN, "--vary", "length_m=1e-3:2e-3:2", "--out", str(tmp_path / "s.txt")]) == 2
    assert "give a name ending in .csv" in capsys.readouterr().err


@pytest.fixture(scope="module")
def two_samples(tmp_path_factory):
    """Two records each of samples S1 and S2 (0.5 V and 1.5 V), 8 s at 100 Hz."""
    from pyactuator.inference.synthetic import make_measurements
    from pyactuator.model.parameters import preset

    d = tmp_path_factory.mktemp("batch")
    files = []
    for s in (1, 2):
        for k, m in enumerate(make_measurements(preset("paper-9375x2000x200"), (0.5, 1.5), seed=s, duration_s=8.0)):
            path = d / f"S{s}_{k}.csv"
            m.to_csv(path)
            files.append(str(path))
    return d, files


def test_fit_each_groups_files_per_sample(two_samples, capsys):
    d, files = two_samples
    table, js, png = d / "t.csv", d / "t.json", d / "t.png"
    code = main(["fit", *files, "--preset", "paper-9375x2000x200", "--free",
                 "through_resistance_ohm,capacitance_F,strain_to_charge_m3_C", "--each", "--group-by", r"S\d+",
                 "--workers", "1", "--table", str(table), "--json", str(js), "--plot", str(png), "--quiet"])
    assert code == 0, capsys.readouterr().err
    doc = json.loads(js.read_text())
    assert [s["sample"] for s in doc["samples"]] == ["S1", "S2"]
    assert [len(s["files"]) for s in doc["samples"]] == [2, 2]
    assert doc["meta"]["engine"] == "in-process" and png.stat().st_size > 0
    assert "S1,".encode() in table.read_bytes()


@pytest.mark.parametrize("extra, words", [
    (["--group-by", "S"], "--group-by needs --each"),
    (["--each", "--out", "fitted.toml"], "--out writes one result; with --each use --table"),
    (["--each", "--table", "t.txt"], "give a name ending in .csv"),
])
def test_each_options_are_checked(two_samples, capsys, extra, words):
    d, files = two_samples
    extra = [str(d / e) if e.endswith((".toml", ".txt")) else e for e in extra]
    code = main(["fit", *files[:2], "--preset", "paper-9375x2000x200", "--free", "capacitance_F", *extra])
    assert code == 2 and words in capsys.readouterr().err


def test_diagnose_each(two_samples, capsys):
    d, files = two_samples
    table = d / "d.csv"
    assert main(["diagnose", files[0], files[2], "--preset", "paper-9375x2000x200", "--effects", "leakage",
                 "--each", "--workers", "1", "--table", str(table), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "missing effect: none 2/2" in out and table.exists()
