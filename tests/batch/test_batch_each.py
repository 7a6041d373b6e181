"""Batch fits and diagnoses: every sample fitted on its own, its parameters recovered, failures per sample."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pyactuator.batch.each import diagnose_each, fit_each, group_files
from pyactuator.errors import ParameterError
from pyactuator.inference.synthetic import make_measurement

FREE = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]


@pytest.fixture(scope="module")
def records():
    """Three samples 15 % apart (log-normal scatter of R, C, alpha), 12 s at 100 Hz with bench noise;
    simulated with 40 cells, fitted with 10."""
    from pyactuator.model.parameters import preset

    out = []
    for seed in (1, 2, 3):
        m = make_measurement(preset("paper-9375x2000x200"), None, duration_s=12.0, seed=seed, scatter=0.15)
        m.source = f"S{seed}.csv"
        out.append(m)
    return out


def test_each_sample_recovers_its_own_parameters(records, paper):
    bad = dataclasses.replace(records[0], t_s=records[0].t_s - 1.0, source="shifted.csv")   # negative times
    table = fit_each({**{m.source: [m] for m in records}, "shifted": [bad]}, paper, FREE, workers=1)
    assert table.samples == ["S1.csv", "S2.csv", "S3.csv", "shifted"] and table.meta["engine"] == "in-process"
    assert table.results[3] is None and table.errors[3] and table.meta["failed"] == "1"
    truths = np.array([[float(m.meta[f"true_{k}"]) for k in FREE] for m in records])
    # the samples differ by far more than the tolerance, so each fit recovers its own sample
    assert np.all(np.ptp(truths, axis=0) / truths.mean(axis=0) > 0.05)
    for j, name in enumerate(FREE):
        fitted = table.values(name)[:3]
        # achieved: within 5e-4 (the 10-cell model against the 40-cell truth dominates the noise)
        np.testing.assert_allclose(fitted, truths[:, j], rtol=5e-3, err_msg=name)
        assert np.all(table.uncertainties(name)[:3] > 0) and math.isnan(table.values(name)[3])
    spread = table.spread()["capacitance_F"]
    assert spread["n"] == 3 and spread["sd"] == pytest.approx(np.std(table.values("capacitance_F")[:3], ddof=1))


def test_table_csv_and_json(records, paper, tmp_path):
    import csv
    import json

    from pyactuator.io.jsonout import write_json

    table = fit_each(records[:2], paper, ",".join(FREE), workers=1, max_nfev=60)
    table.to_csv(tmp_path / "t.csv")
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert "# engine = in-process" in lines
    rows = list(csv.DictReader(ln for ln in lines if not ln.startswith("#")))
    assert [r["sample"] for r in rows] == ["S1", "S2"]
    assert float(rows[1]["capacitance_F"]) == table.values("capacitance_F")[1]
    assert float(rows[1]["capacitance_F_sigma"]) == table.uncertainties("capacitance_F")[1]
    doc = json.loads(write_json(tmp_path / "t.json", table.to_dict()).read_text())
    assert doc["samples"][0]["result"]["fitted"]["capacitance_F"] == table.values("capacitance_F")[0]
    assert set(doc["spread"]) == set(FREE)


def test_diagnose_each_counts_the_missing_effects(paper):
    samples = {"control": [make_measurement(paper, None, duration_s=12.0, seed=7)],
               "leaky": [make_measurement(paper, "leakage", duration_s=12.0, seed=8)]}
    table = diagnose_each(samples, paper, effects=["leakage"], workers=1)
    assert table.counts() == {"none": 1, "leakage": 1}
    assert table.results[1]["missing_effect"] == "leakage" and not any(table.errors)


def test_group_files():
    files = ["data/S1_0.5V.csv", "data/S2_0.5V.csv", "data/S1_1.5V.csv"]
    assert group_files(files) == {"S1_0.5V": [files[0]], "S2_0.5V": [files[1]], "S1_1.5V": [files[2]]}
    assert group_files(files, r"S\d+") == {"S1": [files[0], files[2]], "S2": [files[1]]}
    assert group_files(files, r"_(\d\.\d)V") == {"0.5": files[:2], "1.5": [files[2]]}
    with pytest.raises(ParameterError, match=r"does not match the file name 'S2_0.5V.csv'"):
        group_files(files, r"S1")
    with pytest.raises(ParameterError, match="not a regular expression"):
        group_files(files, r"S(\d")
    # equal stems in other folders are told apart by their folders; the same file twice is refused
    twins = ["a/control/seed0.csv", "a/control/seed1.csv", "a/strain_lag/seed0.csv"]
    assert list(group_files(twins)) == ["control/seed0", "seed1", "strain_lag/seed0"]
    with pytest.raises(ParameterError, match="given twice"):
        group_files(["x.csv", "./x.csv"])


def test_each_independent_record_gives_its_own_sample():
    """fit_each on the three control records of the independent corpus (tests/independent: another
    simulator, 240 cells, AR(1) noise, offsets, drive delay, per-sample scatter of R, C, alpha, E):
    every sample's fitted R, C and alpha is its own truth.  Achieved: within 0.19 % and 2.3 standard
    errors (seed0's C and alpha); the samples themselves differ by up to 14 % in R."""
    import json
    from pathlib import Path

    from pyactuator.model.parameters import load_parameters

    folder = Path(__file__).resolve().parents[1] / "independent" / "records" / "control"
    truth = json.loads((folder.parent / "manifest.json").read_text())["control"]["records"]
    free = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]
    files = [str(folder / name) for name in sorted(truth)]
    table = fit_each(files, load_parameters(folder / "params.toml"), free, workers=1)
    assert len(table) == 3 and not any(table.errors)
    for k, name in enumerate(sorted(truth)):
        true = truth[name]["truth"]
        assert table.files[k] == [files[k]]
        for key in free:
            value, sd = table.values(key)[k], table.uncertainties(key)[k]
            assert abs(value / true[key] - 1) < 0.01 and abs(value - true[key]) < 5 * sd, (name, key)
