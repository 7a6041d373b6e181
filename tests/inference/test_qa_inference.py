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
