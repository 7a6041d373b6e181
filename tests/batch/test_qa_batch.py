"""QA regressions of the batch commands: scheduler addresses (no traceback, no hang, nothing left
running), ``--seed``, ``--metrics ""``, the size of a grid or sample, progress on stderr."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

from pyactuator.batch import engine
from pyactuator.batch.cluster import free_port
from pyactuator.batch.sweep import MAX_POINTS, parse_distribution, sample_points
from pyactuator.cli import main
from pyactuator.errors import ParameterError, SimulationError

RUN = ["--preset", "paper-9375x2000x200", "--frequency", "0.5", "--duration", "2", "--step", "2e-3"]
GRID = ["--vary", "length_m=6e-3:12e-3:2"]
RECORD = Path(__file__).parents[1] / "independent" / "records" / "leakage" / "seed0.csv"
OLD = b"# an earlier table\nlength_m,error\n"


@pytest.fixture
def old_table(tmp_path):
    """An existing output file: a refused run must leave it byte-identical."""
    out = tmp_path / "sw.csv"
    out.write_bytes(OLD)
    return out


def _new_threads(before: set[int]) -> list[str]:
    return [t.name for t in threading.enumerate() if t.ident not in before and t.is_alive()]


@pytest.mark.parametrize("address, words", [
    ("http://127.0.0.1:8786", "--scheduler http://127.0.0.1:8786: unknown address scheme 'http'; allowed: "),
    ("tcp://127.0.0.1", "--scheduler tcp://127.0.0.1: tcp:// needs HOST:PORT"),
    ("tcp://127.0.0.1:99999", "tcp:// needs HOST:PORT with a port 1-65535"),
    ("127.0.0.1:8786", "expected an address like tcp://HOST:PORT"),
])
def test_sweep_refuses_a_bad_scheduler_address_at_once(old_table, capsys, address, words):
    before = {t.ident for t in threading.enumerate()}
    t0 = time.perf_counter()
    assert main(["sweep", *RUN, *GRID, "--scheduler", address, "--out", str(old_table)]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    if "scheme" in words:
        assert all(s in err for s in ("tcp", "tls", "ws", "wss", "inproc"))
    assert time.perf_counter() - t0 < 10 and not _new_threads(before)
    assert old_table.read_bytes() == OLD


@pytest.mark.parametrize("command", [["fit", "--free", "capacitance_F"], ["diagnose"]])
def test_each_refuses_a_bad_scheduler_address(tmp_path, capsys, command):
    rec = RECORD
    table = tmp_path / "t.csv"
    table.write_bytes(OLD)
    before = {t.ident for t in threading.enumerate()}
    code = main([command[0], str(rec), "--preset", "paper-9375x2000x200", *command[1:], "--each",
                 "--scheduler", "http://x:1", "--table", str(table)])
    err = capsys.readouterr().err
    assert code == 2 and "--scheduler http://x:1: unknown address scheme 'http'" in err and "Traceback" not in err
    assert table.read_bytes() == OLD and not _new_threads(before)


def test_a_server_that_is_not_dask_fails_within_the_timeout_and_leaves_nothing_running(monkeypatch, old_table,
                                                                                        capsys):
    """A listening socket that never answers (the kernel accepts the connection): a Client's own
    handshake would wait forever there."""
    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 0.5)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)
        address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
        before = {t.ident for t in threading.enumerate()}
        t0 = time.perf_counter()
        with pytest.raises(SimulationError, match=f"scheduler {address}: no Dask scheduler answered within 1 s"):
            engine.run_batch(abs, [1, -2], scheduler=address)
        assert main(["sweep", *RUN, *GRID, "--scheduler", address, "--out", str(old_table)]) == 1
        elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert f"failed: scheduler {address}: no Dask scheduler answered" in err and "Traceback" not in err
    assert elapsed < 10 and not _new_threads(before) and old_table.read_bytes() == OLD


def test_a_client_that_cannot_connect_stops_its_event_loop_thread():
    before = {t.ident for t in threading.enumerate()}
    with pytest.raises(OSError, match="Timed out trying to connect"):
        engine._client(f"tcp://127.0.0.1:{free_port()}", timeout=0.3)
    assert not _new_threads(before)


def test_scheduler_schemes_are_dasks():
    from distributed.comm import registry

    schemes = engine.scheduler_schemes()
    assert {"tcp", "tls", "inproc"} <= set(schemes) and schemes == sorted(registry.backends)
    assert engine.check_scheduler_address("tcp://10.0.0.5:8786") == "tcp://10.0.0.5:8786"
    with pytest.raises(ParameterError, match="scheduler = 'https://h:1': unknown address scheme 'https'"):
        engine.check_scheduler_address("https://h:1")


def test_seed_must_be_a_non_negative_integer(old_table, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", *RUN, "--sample", "capacitance_F=normal(2e-3,1e-4)", "--samples", "2", "--seed", "-1",
              "--workers", "1", "--out", str(old_table)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--seed: '-1' must be an integer >= 0" in err and "Traceback" not in err
    assert old_table.read_bytes() == OLD
    dist = [parse_distribution("capacitance_F=normal(2e-3,1e-4)")]
    with pytest.raises(ParameterError, match=r"seed = -1 \(--seed\): must be an integer >= 0"):
        sample_points(dist, 2, -1)
    assert sample_points(dist, 2, 0) == sample_points(dist, 2, 0)


@pytest.mark.parametrize("metrics", ["", " ", ","])
def test_empty_metrics_list_is_refused_listing_the_metrics(old_table, capsys, metrics):
    assert main(["sweep", *RUN, *GRID, "--metrics", metrics, "--workers", "1", "--out", str(old_table)]) == 2
    err = capsys.readouterr().err
    assert f"--metrics {metrics!r}: no metric given; allowed: tip_amplitude_m, peak_current_A" in err
    assert "or default / all" in err and "Traceback" not in err and old_table.read_bytes() == OLD


def test_a_huge_grid_axis_is_refused_before_any_work(old_table, capsys):
    t0 = time.perf_counter()
    assert main(["sweep", *RUN, "--vary", "length_m=5e-3:15e-3:1000000000", "--workers", "1",
                 "--out", str(old_table)]) == 2
    err = capsys.readouterr().err
    assert "N = 1000000000 values; a sweep may have at most 1000000 points" in err and "Traceback" not in err
    assert time.perf_counter() - t0 < 10 and old_table.read_bytes() == OLD


def test_a_grid_product_over_the_limit_names_the_product_and_the_axes(old_table, capsys):
    assert main(["sweep", *RUN, "--vary", "length_m=5e-3:15e-3:1001", "--vary", "thickness_m=1e-4:3e-4:1000",
                 "--workers", "1", "--out", str(old_table)]) == 2
    err = capsys.readouterr().err
    assert (f"the grid of the --vary axes has 1001 (length_m) x 1000 (thickness_m) = 1001000 points; "
            f"at most {MAX_POINTS} are allowed") in err
    assert "Traceback" not in err and old_table.read_bytes() == OLD


def test_a_huge_random_sample_is_refused(old_table, capsys):
    assert main(["sweep", *RUN, "--sample", "capacitance_F=normal(2e-3,1e-4)", "--samples", str(MAX_POINTS + 1),
                 "--workers", "1", "--out", str(old_table)]) == 2
    err = capsys.readouterr().err
    assert f"samples = {MAX_POINTS + 1} (--samples): at most {MAX_POINTS} points" in err
    assert old_table.read_bytes() == OLD


def test_sweep_shows_points_done_over_total_on_stderr(tmp_path, capsys):
    out = tmp_path / "s.csv"
    assert main(["sweep", *RUN, "--vary", "length_m=6e-3:12e-3:3", "--metrics", "first_resonance_Hz",
                 "--workers", "1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "sweep: 3/3 done" in err
    assert main(["sweep", *RUN, "--vary", "length_m=6e-3:12e-3:3", "--metrics", "first_resonance_Hz",
                 "--workers", "1", "--out", str(out), "--quiet"]) == 0
    assert "done" not in capsys.readouterr().err
