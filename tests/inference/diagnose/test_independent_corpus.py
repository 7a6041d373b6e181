"""diagnose on records it did not make (tests/independent: another simulator, bench imperfections).

A fast subset of the benchmark (benchmarks/bench_diagnose.py runs every case and seed with
every candidate): linear candidate effects only, so that each diagnosis takes a few seconds.
The expectations are the issue's: a control invents nothing and is explained; a two-effect
record with --steps 3 gives exactly the two; an effect outside the list is not explained.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from pyactuator.inference.diagnose import diagnose, residual_verdict
from pyactuator.io.measurement import read_measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import load_parameters

RECORDS = Path(__file__).resolve().parents[2] / "independent" / "records"
LINEAR = ["leakage", "surface_resistance", "ion_diffusion", "strain_lag"]


def run(case: str, seed: int, steps: int = 1):
    m = read_measurement(RECORDS / case / f"seed{seed}.csv")
    return diagnose(m, ActuatorModel(load_parameters(RECORDS / case / "params.toml")), effects=LINEAR, steps=steps)


def test_control_invents_nothing():
    d = run("control", 1, steps=3)
    assert d.missing_effect is None and d.added_effects == [] and d.residual_explained
    assert residual_verdict(d.baseline).explained
    assert all(not c.significant for c in d.candidates)


def test_two_effects_found_stepwise_and_nothing_more():
    d = run("leakage+strain_lag", 0, steps=3)
    assert sorted(d.added_effects) == ["leakage", "strain_lag"]
    assert d.residual_explained
    path = d.error_path()                               # nominal -> baseline -> chosen -> noise
    assert list(path) == ["nominal", "baseline", "chosen", "noise"]
    for ch, floor in path["noise"].items():             # the chosen model's error is the noise's
        assert path["chosen"][ch] == pytest.approx(floor, rel=0.05), (ch, path)
    assert len(d.steps) == 3                            # baseline, +first, +second: no third round


def test_effect_outside_the_list_is_not_explained():
    d = run("back_relaxation", 0, steps=2)
    assert not d.residual_explained
    text = d.summary()
    assert "structure left" in text


@pytest.mark.slow
def test_single_effects_found_with_every_candidate():
    for case in ("leakage", "ion_diffusion", "strain_lag"):
        m = read_measurement(RECORDS / case / "seed0.csv")
        d = diagnose(m, ActuatorModel(load_parameters(RECORDS / case / "params.toml")), steps=2)
        assert d.added_effects == [case] and d.residual_explained, (case, d.added_effects)
