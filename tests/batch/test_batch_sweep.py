"""Sweeps: the same table in-process, on a LocalCluster and on a scheduler + 2 worker processes;
failed points reported in their rows; metrics against the closed forms of an RC sample."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyactuator.batch.cluster import scheduler_processes
from pyactuator.batch.sweep import (
    grid_points,
    parse_axis,
    parse_distribution,
    read_sweep_csv,
    run_sweep,
    sample_points,
)
from pyactuator.errors import ParameterError
from pyactuator.model.waveforms import SquareWave

# a short run: 2 s of a 0.5 Hz square wave (the paper's sample, RC = 1.35 s), 2 ms steps
SHORT = dict(wave=SquareWave(1.5, 0.5), duration_s=2.0, step_s=2e-3)
# 6 points, two of which fail (a negative capacitance is refused by the parameter checks)
GRID = ["length_m=6e-3:12e-3:3", "capacitance_F=-1e-3:2e-3:2"]


def _same(a, b):
    # bit-for-bit: both tables are the same computation on the same machine (one sweep point by
    # the in-process path and by a Dask worker, or a table and its CSV, written with every digit)
    assert a.keys == b.keys and a.metrics == b.metrics and a.errors == b.errors
    for n in a.keys + a.metrics:
        np.testing.assert_array_equal(a.columns[n], b.columns[n], err_msg=n)


@pytest.fixture(scope="module")
def in_process():
    return run_sweep("paper-9375x2000x200", vary=GRID, workers=1, **SHORT)


def test_in_process_table_and_failed_points(in_process, tmp_path):
    t = in_process
    assert t.meta["engine"] == "in-process" and len(t) == 6 and t.keys == ["length_m", "capacitance_F"]
    bad = [k for k in range(6) if t.columns["capacitance_F"][k] < 0]
    assert t.failed == bad and len(bad) == 3
    for k in bad:                                   # the row says why and the metrics are NaN
        assert "capacitance_F" in t.errors[k] and "must be" in t.errors[k]
        assert all(math.isnan(t.columns[m][k]) for m in t.metrics)
    good = [k for k in range(6) if k not in bad]
    assert all(np.isfinite(t.columns[m][k]) for m in t.metrics for k in good)
    back = read_sweep_csv(t.to_csv(tmp_path / "s.csv"))         # the CSV holds every digit
    _same(t, back)
    assert back.meta["engine"] == "in-process" and back.meta["failed"] == "3"


def test_local_cluster_gives_the_same_table(in_process):
    t = run_sweep("paper-9375x2000x200", vary=GRID, workers=2, chunk=2, **SHORT)
    assert t.meta["engine"].startswith("dask.distributed tcp://127.0.0.1:") and t.meta["engine"].endswith("(2 workers)")
    _same(in_process, t)


def test_scheduler_and_two_worker_processes_give_the_same_table(in_process):
    with scheduler_processes(workers=2) as address:
        t = run_sweep("paper-9375x2000x200", vary=GRID, scheduler=address, chunk=1, **SHORT)
    assert t.meta["engine"] == f"dask.distributed {address} (2 workers)"
    _same(in_process, t)


def _rc_square(R, C, A, f, duration):
    """Closed forms of a single RC driven by +/-A from rest (no ramp): the switch currents, the capacitor
    voltage at every half period, and the 63 % rise of the first half period."""
    tau, h = R * C, 0.5 / f
    n = int(math.floor(duration / h + 1e-9))
    vc, levels, peaks = [0.0], [], []
    for k in range(n):
        v = A if k % 2 == 0 else -A
        peaks.append(abs(v - vc[-1]) / R)
        vc.append(v + (vc[-1] - v) * math.exp(-h / tau))
        levels.append(v)
    last = 2 * (n // 2)                               # the last complete period: half periods last-2, last-1
    energy = sum(levels[j] * C * (vc[j + 1] - vc[j]) for j in (last - 2, last - 1))
    p = 1 - math.exp(-h / tau)
    return {"peak_current_A": max(peaks), "charge_per_half_period_C": abs(C * (vc[n] - vc[n - 1])),
            "energy_per_cycle_J": energy, "rise_time_63_s": -tau * math.log(1 - (1 - math.exp(-1)) * p)}


def test_metrics_match_the_rc_closed_forms(paper):
    # without sheet resistance the ladder is one RC (tau = 1.35 s); the tip follows the charge
    t = run_sweep(paper, vary={"frequency_Hz": [0.1, 0.25, 0.4]}, duration_s=10.0, workers=1)
    R, C = paper.electrochemical.through_resistance_ohm, paper.electrochemical.capacitance_F
    # achieved: current 3.7e-5 and charge 4.8e-5 (the 0.1 ms ramps), energy 6e-7, rise 8e-4 (beam lag)
    rtol = {"peak_current_A": 4e-4, "charge_per_half_period_C": 5e-4, "energy_per_cycle_J": 1e-5,
            "rise_time_63_s": 8e-3}
    for j, f in enumerate(t.columns["frequency_Hz"]):
        exact = _rc_square(R, C, 1.5, f, 10.0)
        for name, tol in rtol.items():
            assert t.columns[name][j] == pytest.approx(exact[name], rel=tol), (f, name)
    g, m = paper.geometry, paper.mechanical
    f1 = 1.875104068711961 ** 2 / (2 * math.pi * g.length_m ** 2) * math.sqrt(
        m.young_modulus_Pa * g.second_moment_m4 / (m.density_kg_m3 * g.cross_section_m2))
    # Euler-Bernoulli cantilever; the 10-cell beam is 0.84 % low (O(1/N^2): 0.21 % at N = 20)
    assert t.columns["first_resonance_Hz"] == pytest.approx(np.full(3, f1), rel=0.02)
    assert np.all(t.columns["first_resonance_Hz"] < f1)


def test_tip_amplitude_is_half_the_last_period_swing(paper):
    from pyactuator.simulation import Simulation

    t = run_sweep(paper, vary={"amplitude_V": [1.0]}, metrics="tip_amplitude_m", workers=1, **SHORT)
    sol = Simulation(paper).solve(SquareWave(1.0, 0.5), t_s=np.linspace(0, 2.0, 1001))
    x = sol.tip_displacement_m[sol.t_s >= 0.0]        # the run is exactly one period (0 .. 2 s)
    assert t.columns["tip_amplitude_m"][0] == pytest.approx((x.max() - x.min()) / 2, rel=1e-3)


def test_efficiencies_come_from_the_energy_analysis(paper):
    from pyactuator.analysis.energy import simulate_for_energy

    t = run_sweep(paper, vary={"amplitude_V": [1.5]}, metrics="efficiency_electrochemical_max,"
                  "efficiency_global_max", workers=1, **SHORT)
    _, an = simulate_for_energy(paper, SquareWave(1.5, 0.5), 2.0, 2e-3)
    eff = an.summary()["efficiency"]
    assert t.columns["efficiency_electrochemical_max"][0] == pytest.approx(eff["electrochemical"]["max"], rel=1e-9)
    assert t.columns["efficiency_global_max"][0] == pytest.approx(eff["global"]["max"], rel=1e-9)


def test_grid_and_sample_specs():
    ax = parse_axis("thickness_m=1e-4:4e-4:3:log")
    assert ax.values == pytest.approx((1e-4, 2e-4, 4e-4))
    pts = grid_points([parse_axis("a=0:1:2"), parse_axis("b=5:7:3")])
    assert [(p["a"], p["b"]) for p in pts] == [(0, 5), (0, 6), (0, 7), (1, 5), (1, 6), (1, 7)]
    dists = [parse_distribution("capacitance_F=normal(2e-3,1e-4)"), parse_distribution("length_m=uniform(5e-3, 1e-2)")]
    a, b = sample_points(dists, 200, seed=4), sample_points(dists, 200, seed=4)
    assert a == b and a != sample_points(dists, 200, seed=5)
    c = np.array([p["capacitance_F"] for p in a])
    L = np.array([p["length_m"] for p in a])
    assert abs(c.mean() - 2e-3) < 4 * 1e-4 / math.sqrt(200) and 0.7e-4 < c.std() < 1.3e-4
    assert L.min() >= 5e-3 and L.max() <= 1e-2


@pytest.mark.parametrize("spec, words", [
    ("L=1:2", "expected KEY=START:STOP:N"),
    ("length_m=1:2:0", "N = 0 must be an integer >= 1"),
    ("length_m=1:2:x", "must be an integer"),
    ("length_m=0:2:3:log", "log axis needs START > 0"),
    ("length_m=1:2:3:lin", "expected KEY=START:STOP:N"),
])
def test_bad_axes_name_the_value(spec, words):
    with pytest.raises(ParameterError, match=words) as err:
        parse_axis(spec)
    assert spec in str(err.value)


@pytest.mark.parametrize("spec, words", [
    ("C=gauss(1,2)", "allowed: KEY=normal"),
    ("C=normal(1,-2)", "SD = -2.0 must be >= 0"),
    ("C=uniform(3,1)", "must be below HI"),
])
def test_bad_distributions_name_the_value(spec, words):
    with pytest.raises(ParameterError, match=words):
        parse_distribution(spec)


def test_unknown_key_and_bad_engine_are_refused_before_any_work():
    with pytest.raises(ParameterError, match=r"'lenght_m': unknown \(did you mean length_m\?\); allowed: "):
        run_sweep(vary=["lenght_m=1e-3:2e-3:2"], workers=1)
    with pytest.raises(ParameterError, match="workers = 0"):
        run_sweep(vary=["length_m=1e-3:2e-3:2"], workers=0)
    with pytest.raises(ParameterError, match="not both"):
        run_sweep(vary=["length_m=1e-3:2e-3:2"], sample=["capacitance_F=normal(2e-3,1e-4)"], samples=3)


def test_facade_is_lazy_and_returns_a_table():
    import subprocess
    import sys

    code = ("import sys, pyactuator as pa; assert 'distributed' not in sys.modules and 'matplotlib' not in "
            "sys.modules; f = pa.sweep; assert 'distributed' not in sys.modules; print(f.__module__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "pyactuator.batch.sweep"
    import pyactuator as pa

    table = pa.sweep(sample={"capacitance_F": "normal(2e-3,1e-4)"}, samples=2, seed=1,
                     metrics="first_resonance_Hz", workers=1)
    assert len(table) == 2 and "first_resonance_Hz" in (table.dtype.names if hasattr(table, "dtype") else table)


def test_unreachable_scheduler_is_a_failure_naming_the_address(monkeypatch):
    from pyactuator.batch import engine
    from pyactuator.batch.cluster import free_port
    from pyactuator.errors import SimulationError

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 0.5)
    address = f"tcp://127.0.0.1:{free_port()}"
    with pytest.raises(SimulationError, match=f"scheduler {address}: cannot connect"):
        engine.run_batch(abs, [1, -2], scheduler=address)


def test_chunks_keep_the_per_task_overhead_small_and_the_workers_busy():
    from pyactuator.batch.engine import MAX_CHUNK, chunk_size, run_batch

    assert chunk_size(400, 2) == MAX_CHUNK and chunk_size(40, 2) == 5 and chunk_size(3, 8) == 1
    out, info = run_batch(math.sqrt, [4.0, -1.0, 9.0], workers=1, chunk=2)
    assert out[0] == 2.0 and out[2] == 3.0 and out[1].reason == "ValueError: math domain error"
    assert info.describe() == "in-process" and info.chunk == 2


def test_dataframe_when_pandas_is_installed():
    pd = pytest.importorskip("pandas")      # not a dependency: without it pa.sweep gives a structured array
    from pyactuator.batch.sweep import as_table

    t = run_sweep(vary={"frequency_Hz": [0.5]}, metrics="first_resonance_Hz", workers=1, **SHORT)
    df = as_table(t)
    assert isinstance(df, pd.DataFrame) and df.attrs["engine"] == "in-process" and df.attrs["keys"] == ["frequency_Hz"]
    assert list(df.columns) == ["frequency_Hz", "first_resonance_Hz", "error"]
