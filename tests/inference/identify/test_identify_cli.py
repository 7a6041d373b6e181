"""The ``pyactuator identify rc|coupling|stiffness|damping`` command (pyactuator.cli.identify)."""

from __future__ import annotations

import json

import pytest

from pyactuator.cli import main
from pyactuator.model.parameters import load_parameters

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_cli_identify_rc_and_coupling(paper_record, truth, tmp_path, capsys):
    csv = tmp_path / "sq.csv"
    paper_record.to_csv(csv)
    out_json, toml, png = tmp_path / "rc.json", tmp_path / "rc.toml", tmp_path / "rc.png"
    assert main(["identify", "rc", str(csv), "--json", str(out_json), "--plot", str(png),
                 "--preset", "paper-9375x2000x200", "--out", str(toml)]) == 0
    d = json.loads(out_json.read_text())
    assert abs(d["resistance_ohm"] - truth.electrochemical.through_resistance_ohm) < 3 * d["resistance_uncertainty_ohm"]
    assert load_parameters(toml).electrochemical.capacitance_F == pytest.approx(d["capacitance_F"])
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    out = capsys.readouterr().out
    assert "R   =" in out and f"wrote {png}" in out
    cj = tmp_path / "c.json"
    assert main(["identify", "coupling", str(csv), "--preset", "paper-9375x2000x200", "--json", str(cj)]) == 0
    assert json.loads(cj.read_text())["alpha_m3_C"] == pytest.approx(truth.coupling.strain_to_charge_m3_C, rel=0.01)


def test_cli_identify_stiffness_and_damping(decay, truth, flexure_ramp, tmp_path):
    k, x, F = flexure_ramp(seed=4)
    fd = tmp_path / "fd.csv"
    fd.write_text("displacement_m,force_N\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(x.tolist(), F.tolist())))
    params = tmp_path / "paper.toml"
    params.write_text(truth.to_toml())
    sj = tmp_path / "s.json"
    assert main(["identify", "stiffness", str(fd), "--params", str(params), "--json", str(sj)]) == 0
    assert json.loads(sj.read_text())["young_modulus_Pa"] == pytest.approx(truth.mechanical.young_modulus_Pa, rel=0.02)
    dc = tmp_path / "decay.csv"
    decay.to_csv(dc)
    dj, png = tmp_path / "d.json", tmp_path / "d.png"
    assert main(["identify", "damping", str(dc), "--preset", "paper-9375x2000x200", "--json", str(dj),
                 "--plot", str(png)]) == 0
    assert json.loads(dj.read_text())["damping_N_s_m2"] == pytest.approx(truth.mechanical.damping_N_s_m2, rel=0.02)
    assert png.read_bytes()[:8] == PNG_SIGNATURE


def test_cli_identify_input_errors(truth, square_record, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,voltage_V,current_nA\n0,0,0\n1,1,1\n2,1,1\n")
    assert main(["identify", "rc", str(bad)]) == 2
    assert "current_nA" in capsys.readouterr().err
    assert main(["identify", "rc", str(tmp_path / "missing.csv")]) == 2
    with pytest.raises(SystemExit) as exc:         # geometry is required for coupling
        main(["identify", "coupling", str(bad)])
    assert exc.value.code == 2
    good = tmp_path / "g.csv"
    square_record(truth, seed=1).to_csv(good)
    assert main(["identify", "rc", str(good), "--out", str(tmp_path / "x.toml")]) == 2   # --out needs params


@pytest.mark.parametrize("method", ["rc", "coupling", "stiffness", "damping"])
def test_cli_identify_help(method, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["identify", method, "--help"])
    assert exc.value.code == 0
    assert f"usage: pyactuator identify {method}" in capsys.readouterr().out
