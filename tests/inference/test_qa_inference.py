"""QA regressions of compare / fit / diagnose (noise-free data, flipped spectra, Ctrl-C, joint files,
empty option lists, bad starts)."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.cli import main
from pyactuator.inference.noise import NOISE_FLOOR_SOURCE, SMOOTH_TIME_CONSTANTS_S, estimate_noise, noise_floor

PRESET = "paper-9375x2000x200"


@pytest.fixture(scope="module")
def qa(tmp_path_factory):
    """p.toml, a noise-free time record without metadata (t_nometa.csv, and with a BOM) and a
    noise-free spectrum zd.csv, all of the preset with sheet_resistance_ohm_sq = 20."""
    d = tmp_path_factory.mktemp("qa")
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()) as out:
        assert main(["presets", "--show", PRESET]) == 0
    (d / "p.toml").write_text(out.getvalue(), encoding="utf-8")
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", "--preset", PRESET, "--set", "sheet_resistance_ohm_sq=20", "--duration", "20",
                     "--step", "0.02", "--cells", "6", "--out", str(d / "t.csv")]) == 0
        assert main(["impedance", "--preset", PRESET, "--set", "sheet_resistance_ohm_sq=20", "--points", "31",
                     "--out", str(d / "zd.csv")]) == 0
    body = [line for line in (d / "t.csv").read_text(encoding="utf-8").splitlines() if not line.startswith("#")]
    (d / "t_nometa.csv").write_text("\n".join(body) + "\n", encoding="utf-8")
    (d / "t_bom.csv").write_text("\ufeff" + "\n".join(body) + "\n", encoding="utf-8")
    return d


# --- A1: noise-free time record without '# drive_hold' -------------------------------------------------

def test_noise_free_segments_give_the_floor_not_an_overflow():
    # exactly in the smooth basis (an exponential of one of its time constants): nothing is left
    t = np.arange(2000) * 0.01
    steps = np.array([1, 500, 1000, 1500])
    y = np.where((t // 5) % 2 == 0, 1.0, -1.0) * (1 - np.exp(-(t % 5) / SMOOTH_TIME_CONSTANTS_S[6])) * 1e-3
    est = estimate_noise(t, y, steps)
    assert est.source == NOISE_FLOOR_SOURCE
    assert est.sigma_w == pytest.approx(noise_floor(y)) and est.sigma_w == pytest.approx(1e-9 * np.ptp(y))


@pytest.mark.parametrize("name", ["t_nometa.csv", "t_bom.csv"])
def test_compare_of_a_noise_free_record_without_metadata_reports(qa, capsys, name):
    code = main(["compare", str(qa / name), "--params", str(qa / "p.toml"), "--cells", "6"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "Traceback" not in out.err and "OverflowError" not in out.err
    assert "NRMSE" in out.out and "noise-free between the switches" in out.out


def test_fit_and_diagnose_of_a_noise_free_record_without_metadata_report_the_floor(qa, capsys):
    code = main(["fit", str(qa / "t_nometa.csv"), "--params", str(qa / "p.toml"), "--cells", "6", "--free",
                 "capacitance_F", "--quiet"])
    out = capsys.readouterr()
    assert code in (0, 1) and "Traceback" not in out.err
    assert "noise-free between the switches" in out.out
    code = main(["diagnose", str(qa / "t_nometa.csv"), "--params", str(qa / "p.toml"), "--cells", "6",
                 "--effects", "surface_resistance", "--quiet"])
    out = capsys.readouterr()
    assert code == 0 and "Traceback" not in out.err
    assert "noise-free between the switches" in out.out and "surface_resistance" in out.out


# --- B9: a -Im Z export (Im Z > 0 everywhere) ----------------------------------------------------------

def _flipped(qa):
    lines = (qa / "zd.csv").read_text(encoding="utf-8").splitlines()
    body = [i for i, line in enumerate(lines) if not line.startswith("#")]
    header = lines[body[0]].split(",")
    k = header.index("z_imag_ohm")
    for i in body[1:]:
        cells = lines[i].split(",")
        cells[k] = repr(-float(cells[k]))
        lines[i] = ",".join(cells)
    path = qa / "z_posimag.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("command", [["fit", "--free", "capacitance_F"], ["diagnose"], ["compare"]])
def test_positive_imaginary_part_everywhere_is_refused(qa, capsys, tmp_path, command):
    flipped = _flipped(qa)
    old = tmp_path / "old.json"
    old.write_bytes(b'{"keep": 1}')
    code = main([command[0], str(flipped), "--params", str(qa / "p.toml"), *command[1:], "--json", str(old)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "z_posimag.csv" in err and "Im Z > 0 at every frequency" in err and "flip" in err
    assert old.read_bytes() == b'{"keep": 1}'


# --- B10 / B11: Ctrl-C stops diagnose and fit without writing outputs --------------------------------------

def _outputs(tmp_path, names):
    paths = {n: tmp_path / n for n in names}
    for n, p in paths.items():
        p.write_bytes(f"old {n}\n".encode())
    return paths


def _unchanged(paths):
    return all(p.read_bytes() == f"old {n}\n".encode() for n, p in paths.items())


def test_ctrl_c_at_the_second_candidate_stops_diagnose(qa, capsys, tmp_path, monkeypatch):
    import pyactuator.cli.diagnose as cli_diagnose
    import pyactuator.inference.diagnose.engine as engine

    seen = []

    class Interrupting:                      # Ctrl-C while the 2nd candidate is being fitted
        def __init__(self, *a, **k):
            pass

        def __call__(self, info):
            seen.append((info.get("stage"), info.get("label")))
            if info.get("stage") == "fit" and info.get("label") == "contact_resistance":
                raise KeyboardInterrupt

    monkeypatch.setattr(cli_diagnose, "_Progress", Interrupting)
    monkeypatch.setattr(engine, "candidate_workers", lambda workers, count: 1)   # in-process candidates
    paths = _outputs(tmp_path, ["d.json", "d.toml", "d.html"])
    code = main(["diagnose", str(qa / "t.csv"), "--params", str(qa / "p.toml"), "--cells", "6",
                 "--effects", "leakage,contact_resistance", "--json", str(paths["d.json"]),
                 "--out", str(paths["d.toml"]), "--report", str(paths["d.html"])])
    out = capsys.readouterr()
    assert ("fit", "leakage") in seen                 # the first candidate was fitted before the interrupt
    assert code == 130 and "Traceback" not in out.err
    assert "interrupted" in out.err and "no output file was written" in out.err
    assert "missing effect" not in out.out.lower() and "next:" not in out.out
    assert _unchanged(paths)


def test_ctrl_c_during_fit_prints_the_best_point_and_writes_nothing(qa, capsys, tmp_path, monkeypatch):
    import pyactuator.cli.fit as cli_fit

    class Interrupting:
        def __init__(self, *a, **k):
            self.calls = 0

        def __call__(self, info):
            self.calls += 1
            if self.calls >= 3:
                raise KeyboardInterrupt

        def close(self):
            pass

    monkeypatch.setattr(cli_fit, "_Progress", Interrupting)
    paths = _outputs(tmp_path, ["f.toml", "f.json"])
    code = main(["fit", str(qa / "zd.csv"), "--params", str(qa / "p.toml"), "--free", "capacitance_F",
                 "--set", "capacitance_F=3e-3", "--out", str(paths["f.toml"]), "--json", str(paths["f.json"])])
    out = capsys.readouterr()
    assert code == 130 and "Traceback" not in out.err
    assert "capacitance_F" in out.out                    # the best point so far is printed
    assert "interrupted" in out.err and "no file was written" in out.err and "f.toml" in out.err
    assert "wrote" not in out.out
    assert _unchanged(paths)


# --- B16, C18, D25, D28: option values that name nothing or cannot be used -> exit 2 with the CLI option ----

@pytest.mark.parametrize("argv, expected", [
    (["diagnose", "{zd}", "--effects", ""], ["--effects ''", "allowed: all", "leakage"]),
    (["diagnose", "{t}", "--effects", " , "], ["--effects ' , '", "allowed: all"]),
    (["fit", "{zd}", "--free", ""], ["--free ''", "capacitance_F"]),
    (["fit", "{zd}", "--free", "capacitance_F,sheet_resistance_ohm_sq"],
     ["'sheet_resistance_ohm_sq' starts at 0", "--set sheet_resistance_ohm_sq=VALUE",
      "--bounds sheet_resistance_ohm_sq=LO:HI"]),
    (["fit", "{zd}", "--free", "capacitance_F", "--bounds", "capacitance_F=3e-3:5e-3"],
     ["outside its bounds [0.003, 0.005]", "--set capacitance_F=VALUE"]),
    (["fit", "{zd}", "--free", "capacitance_F", "--bounds", "capacitance_F=5e-3:1e-3"],
     ["--bounds 'capacitance_F=5e-3:1e-3': LO must be < HI", "--bounds capacitance_F=0.001:0.005"]),
    (["fit", "{t}", "--free", "capacitance_F", "--z-noise", "0.01"], ["--z-noise 0.01", "none of the files"]),
    (["diagnose", "{t}", "--z-noise", "0.01"], ["--z-noise 0.01", "none of the files"]),
    (["compare", "{zd}", "--drive-hold", "linear"], ["--drive-hold linear", "impedance spectrum"]),
    (["diagnose", "{zd}", "--drive-hold", "linear"], ["--drive-hold linear", "impedance spectrum"]),
])
def test_unusable_option_values_exit_2(qa, capsys, tmp_path, argv, expected):
    argv = [a.format(zd=qa / "zd.csv", t=qa / "t.csv") for a in argv]
    old = tmp_path / "old.json"
    old.write_bytes(b"keep")
    code = main([*argv, "--params", str(qa / "p.toml"), "--json", str(old)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and "np.float64" not in err
    for text in expected:
        assert text in err
    assert old.read_bytes() == b"keep"


def test_damping_start_after_the_record_names_the_option_and_plain_numbers(tmp_path, capsys):
    t = np.arange(1000) * 1e-4
    y = 1e-4 * np.exp(-t / 0.02) * np.cos(2 * np.pi * 200 * t)
    path = tmp_path / "decay.csv"
    rows = "".join(f"{a:.17g},{b:.17g}\n" for a, b in zip(t, y))
    path.write_text("time_s,tip_displacement_m\n" + rows, encoding="utf-8")
    code = main(["identify", "damping", str(path), "--start", "10"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert "--start 10" in err and "(0.0999 s)" in err and "np.float64" not in err


# --- B8: a noise-free spectrum of baseline + sheet resistance ----------------------------------------------

def test_noise_free_spectrum_chooses_the_candidate_it_is_consistent_with(qa, capsys, tmp_path):
    out_json = tmp_path / "dz.json"
    code = main(["diagnose", str(qa / "zd.csv"), "--params", str(qa / "p.toml"), "--json", str(out_json)])
    out = capsys.readouterr().out
    assert code == 0
    import json

    d = json.loads(out_json.read_text(encoding="utf-8"))
    assert d["chosen_effects"] == ["surface_resistance"] and d["missing_effect"] == "surface_resistance"
    assert "chosen: surface_resistance" in out
    # the noise is not larger than what the baseline fit itself leaves (its NRMSE is 4.8e-4)
    assert d["relative_noise"] <= 1e-6
    assert "smallest residual of the fitted models" in out and "baseline + surface_resistance" in out


# --- D31: a spectrum fitted exactly, with missing tip points, plotted --------------------------------------

def test_exact_fit_with_gaps_plots_without_warnings_and_says_uncertainty_undetermined(qa, capsys, tmp_path):
    z = tmp_path / "z.csv"
    with_gap = tmp_path / "z_gap.csv"
    assert main(["impedance", "--params", str(qa / "p.toml"), "--points", "21", "--out", str(z)]) == 0
    lines = z.read_text(encoding="utf-8").splitlines()
    body = [i for i, line in enumerate(lines) if not line.startswith("#")]
    cells = lines[body[4]].split(",")
    lines[body[4]] = ",".join(cells[:3] + ["", ""])                # one point without the tip channel
    with_gap.write_text("\n".join(lines) + "\n", encoding="utf-8")
    png = tmp_path / "fit.png"
    capsys.readouterr()
    code = main(["fit", str(with_gap), "--params", str(qa / "p.toml"), "--free",
                 "capacitance_F,through_resistance_ohm", "--plot", str(png), "--quiet"])
    out = capsys.readouterr()
    assert code == 0 and "RuntimeWarning" not in out.err
    assert png.stat().st_size > 10_000
    assert "undetermined" in out.out and "0 (0 %)" not in out.out and "nan" not in out.out
    assert "fitted exactly" in out.out


# --- B12: two records of different samples at the same amplitude, diagnosed jointly --------------------------

def test_equal_amplitudes_are_no_amplitude_dependence():
    from pyactuator.inference.diagnose.features import _amplitude

    same = [(1.49998, 3.342e-3, 3.1e-3, 1e-6, "a"), (1.50001, 3.058e-3, 3.1e-3, 1e-6, "b")]
    assert _amplitude(same, "charge", 1e3, "mC/V") is None
    apart = [(1.0, 3.342e-3, 3.1e-3, 1e-6, "a"), (1.5, 3.058e-3, 3.1e-3, 1e-6, "b")]
    change = _amplitude(apart, "charge", 1e3, "mC/V")
    assert change is not None and change.low_V == 1.0 and change.high_V == 1.5


def test_joint_diagnosis_of_two_control_samples_reports_no_false_features(capsys):
    from pathlib import Path

    records = Path(__file__).resolve().parents[1] / "independent" / "records" / "control"
    code = main(["diagnose", str(records / "seed0.csv"), str(records / "seed1.csv"), "--params",
                 str(records / "params.toml"), "--effects", "leakage", "--cells", "6", "--quiet"])
    out = capsys.readouterr().out
    assert code == 0
    assert "shape depends on amplitude" not in out and "nonlinear_capacitance" not in out
    assert "periodic component" not in out
    assert "2 files fitted with one parameter set" in out and "--each" in out


def test_mostly_positive_imaginary_part_is_noted(qa, capsys):
    lines = (qa / "zd.csv").read_text(encoding="utf-8").splitlines()
    body = [i for i, line in enumerate(lines) if not line.startswith("#")]
    k = lines[body[0]].split(",").index("z_imag_ohm")
    for i in body[1:25]:                                    # 24 of 31 points flipped
        cells = lines[i].split(",")
        cells[k] = repr(-float(cells[k]))
        lines[i] = ",".join(cells)
    path = qa / "z_most.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    code = main(["fit", str(path), "--params", str(qa / "p.toml"), "--free", "capacitance_F", "--quiet"])
    out = capsys.readouterr().out
    assert code in (0, 1)
    assert "Im Z > 0 at 24 of 31 frequencies" in out


def test_ctrl_c_in_a_candidate_fit_stops_the_spectrum_diagnosis(qa, capsys, tmp_path, monkeypatch):
    import dataclasses

    import pyactuator.inference.diagnose.impedance as zdiag

    real, calls = zdiag.fit_model, []

    def interrupted_at_the_third(*args, **kwargs):      # the optimiser turns Ctrl-C into this status
        res = real(*args, **kwargs)
        calls.append(res)
        return dataclasses.replace(res, status="interrupted") if len(calls) == 3 else res

    monkeypatch.setattr(zdiag, "fit_model", interrupted_at_the_third)
    paths = _outputs(tmp_path, ["z.json", "z.toml"])
    code = main(["diagnose", str(qa / "zd.csv"), "--params", str(qa / "p.toml"), "--z-noise", "0.001",
                 "--json", str(paths["z.json"]), "--out", str(paths["z.toml"])])
    out = capsys.readouterr()
    assert len(calls) == 3 and code == 130 and "Traceback" not in out.err
    assert "no output file was written" in out.err and "chosen:" not in out.out
    assert _unchanged(paths)
