"""diagnose(workers=...): candidates fitted in forked processes give the serial result."""

from __future__ import annotations

import multiprocessing
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from pyactuator import ActuatorModel, preset
from pyactuator.inference.diagnose import diagnose
from pyactuator.inference.diagnose.engine import candidate_workers
from pyactuator.inference.synthetic import make_measurement

PAPER = preset("paper-9375x2000x200")


def _child_workers(queue) -> None:
    queue.put(candidate_workers(4, 8))


def test_parallel_candidates_equal_serial():
    if "fork" not in multiprocessing.get_all_start_methods():
        pytest.skip("no fork start method on this platform")
    if threading.active_count() > 1:
        # earlier tests left threads (Dask's offload thread), so diagnose would stay serial here:
        # run this test alone in a fresh interpreter, where the candidates really are forked
        run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              f"{__file__}::test_parallel_candidates_equal_serial"],
                             capture_output=True, text=True, timeout=600, cwd=Path(__file__).parents[3])
        assert run.returncode == 0, run.stdout + run.stderr
        return
    assert candidate_workers(2, 3) == 2
    m = make_measurement(PAPER, "strain_lag", seed=5, duration_s=8.0, sample_rate_Hz=25.0)
    effects = "leakage,strain_lag,contact_resistance"
    seen = {1: [], 2: []}
    serial = diagnose(m, ActuatorModel(PAPER), effects=effects, steps=2, workers=1, progress=seen[1].append)
    parallel = diagnose(m, ActuatorModel(PAPER), effects=effects, steps=2, workers=2, progress=seen[2].append)
    assert parallel.nfev == serial.nfev
    for workers, infos in seen.items():      # one line per candidate as it ends, with its own counts
        ends = [i for i in infos if i["stage"] == "candidate"]
        assert sorted(i["effect"] for i in ends if i["step"] == 1) == sorted(effects.split(","))
        assert [i["index"] for i in ends if i["step"] == 1] == [1, 2, 3]
        first = {i["effect"]: i["candidate_nfev"] for i in ends if i["step"] == 1}
        assert first == {c.effect: c.nfev for c in serial.steps[0].candidates if c.effect in first}, workers
        totals = [i["nfev"] for i in ends]
        assert totals == sorted(totals) and len(set(totals)) == len(totals), workers
    assert parallel.added_effects == serial.added_effects
    assert parallel.chosen.values == serial.chosen.values
    for a, b in zip(serial.candidates, parallel.candidates):
        assert (a.effect, a.status, a.nfev, a.significant) == (b.effect, b.status, b.nfev, b.significant)
        assert a.delta_bic == b.delta_bic and a.fitted == b.fitted and a.notes == b.notes


def test_workers_rule():
    assert candidate_workers(1, 8) == 1
    assert candidate_workers(4, 1) == 1
    assert 1 <= candidate_workers("auto", 8) <= 8
    if "fork" in multiprocessing.get_all_start_methods():
        # 2 only in a process with one Python thread (earlier tests, e.g. Dask clients, may leave threads)
        single = threading.active_count() == 1 and multiprocessing.parent_process() is None
        assert candidate_workers(2, 8) == (2 if single else 1)
        ctx = multiprocessing.get_context("fork")
        queue = ctx.Queue()
        proc = ctx.Process(target=_child_workers, args=(queue,))
        proc.start()
        assert queue.get(timeout=30) == 1          # never nested inside a worker process
        proc.join()
