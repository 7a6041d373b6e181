"""Tests of the SPICE backends (pyactuator.spice) against an RC circuit with known response."""

from __future__ import annotations

import logging
import os
import resource
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from pyactuator.errors import NgspiceNotFoundError, ParameterError, SimulationError
from pyactuator.spice import PySpiceBackend, SpiceResult, SubprocessBackend, get_backend
from pyactuator.spice.common import find_error_lines, prepare_deck
from pyactuator.spice.subprocess_backend import read_raw

R = 645.0
C = 2.09e-3
TAU = R * C
RAMP = 1e-4  # rise time of the PWL steps, s
V0 = 1.5

RC_DECK = """\
* rc test
Vdrive clamp 0 PWL(0 0 1e-4 1.5 5 1.5 5.0001 -1.5 10 -1.5)
R1 clamp c0 645
C1 c0 0 2.09e-3 ic=0
.options reltol=1e-6 abstol=1e-15 vntol=1e-9
.tran 1e-3 10 0 1e-3 uic
.end
"""

AC_DECK = """\
* rc ac test
Vdrive clamp 0 AC 1
R1 clamp c0 645
C1 c0 0 2.09e-3
.ac dec 10 1e-3 1e3
.end
"""

# Short transient for the repeated-run test: ~1000 points, a few ms per run.
SMALL_DECK = """\
* rc small
Vdrive clamp 0 PWL(0 0 1e-4 1.5 0.5 1.5 0.5001 -1.5 1 -1.5)
R1 clamp c0 645
C1 c0 0 2.09e-4 ic=0
.options reltol=1e-6 abstol=1e-15 vntol=1e-9
.tran 1e-3 1 0 1e-3 uic
.end
"""

# DC value differs from the PWL's time-0 value and no uic: ngspice prints the stderr note
# "vdrive: dc value used for op instead of transient time=0 value." - not an error.
DC_NOTE_DECK = """\
* dc value note
Vdrive clamp 0 DC 1 PWL(0 0 1e-4 1.5 1 1.5)
R1 clamp c0 645
C1 c0 0 2.09e-3
.tran 1e-3 1
.end
"""

BAD_DECKS = {
    "unknown model": (
        "* bad model\nVdrive clamp 0 DC 1\nR1 clamp c0 645\nD1 c0 0 nosuchmodel\n"
        ".tran 1e-3 1 uic\n.end\n",
        "could not find a valid modelname",
    ),
    "unknown subcircuit": (
        "* bad subckt\nVdrive clamp 0 DC 1\nX1 clamp c0 nosuchsub\nC1 c0 0 1e-3\n"
        ".tran 1e-3 1 uic\n.end\n",
        "unknown subckt",
    ),
    "missing include": (
        "* bad include\n.include /nonexistent/pyactuator-test.inc\nVdrive clamp 0 DC 1\n"
        "R1 clamp c0 645\nC1 c0 0 1e-3\n.tran 1e-3 1 uic\n.end\n",
        "Could not find include file",
    ),
    "timestep too small": (
        "* step current into 1 pF\nVdrive a 0 PWL(0 0 1e-3 5)\nR1 a c0 1\n"
        "B1 c0 0 I=v(c0)>0.5 ? 10 : 0\nC1 c0 0 1p\n.tran 1e-5 1e-3\n.end\n",
        "Timestep too small",
    ),
}

BACKEND_NAMES = ["pyspice", "subprocess"]


def _backend(name: str):
    try:
        return get_backend(name)
    except NgspiceNotFoundError as exc:  # developer machine without ngspice
        pytest.skip(f"ngspice not installed: {exc}")


@pytest.fixture(params=BACKEND_NAMES)
def backend(request):
    return _backend(request.param)


def rc_current_exact(t: np.ndarray) -> np.ndarray:
    """Exact RC current for the PWL drive of RC_DECK (superposition of ramp responses), A."""
    slope = V0 / RAMP
    current = np.zeros_like(t)
    for t_k, d_slope in [(0.0, slope), (RAMP, -slope), (5.0, -2 * slope), (5.0 + RAMP, 2 * slope)]:
        after = t > t_k
        current[after] += C * d_slope * (1.0 - np.exp(-(t[after] - t_k) / TAU))
    return current


def test_rc_transient_follows_exponential(backend):
    res = backend.run(RC_DECK, vectors=["i(vdrive)", "v(c0)", "v(clamp)"])
    assert res.scale_name == "time"
    t = res.scale
    # With "uic", ngspice 39 does not store the t = 0 point: the scale starts at its first step.
    assert t.dtype == float and 0.0 <= t[0] < 1e-5 and t[-1] == pytest.approx(10.0)
    assert np.all(np.diff(t) > 0)
    current = -res["i(vdrive)"]
    assert current.dtype == float and current.shape == t.shape
    peak = V0 / R
    late = t > 1e-3
    error = np.max(np.abs(current[late] - rc_current_exact(t[late]))) / peak
    assert error < 1e-3, f"RC current deviates by {error:.2e} of the peak"
    # Far from the ramps, the step formula shifted by half the ramp holds as well.
    away = late & ((t < 4.999) | (t > 5.0011))
    step = peak * np.exp(-(t - RAMP / 2) / TAU) - np.where(
        t > 5, 2 * peak * np.exp(-(t - 5 - RAMP / 2) / TAU), 0.0
    )
    assert np.max(np.abs(current[away] - step[away])) / peak < 1e-3
    # Kirchhoff: v(clamp) - v(c0) = R i.
    np.testing.assert_allclose(res["v(clamp)"] - res["v(c0)"], R * current, atol=1e-9)


def test_backends_agree():
    a = _backend("pyspice").run(RC_DECK, ["i(vdrive)", "v(c0)"])
    b = _backend("subprocess").run(RC_DECK, ["i(vdrive)", "v(c0)"])
    assert a.scale.shape == b.scale.shape
    np.testing.assert_allclose(a.scale, b.scale, rtol=1e-12, atol=0)
    for name in ("i(vdrive)", "v(c0)"):
        scale = np.max(np.abs(a[name]))
        assert np.max(np.abs(a[name] - b[name])) <= 1e-12 * scale, name
    a_ac = _backend("pyspice").run(AC_DECK, ["i(vdrive)"])
    b_ac = _backend("subprocess").run(AC_DECK, ["i(vdrive)"])
    np.testing.assert_allclose(a_ac.scale, b_ac.scale, rtol=1e-12, atol=0)
    np.testing.assert_allclose(a_ac["i(vdrive)"], b_ac["i(vdrive)"], rtol=1e-12, atol=0)


def test_ac_impedance(backend):
    res = backend.run(AC_DECK, vectors=["i(vdrive)", "v(c0)"])
    assert res.scale_name == "frequency"
    f = res.scale
    assert f.dtype == float and len(f) == 61
    np.testing.assert_allclose(f, np.logspace(-3, 3, 61), rtol=1e-12)
    current = res["i(vdrive)"]
    assert np.iscomplexobj(current)
    z_expected = R + 1.0 / (1j * 2 * np.pi * f * C)
    np.testing.assert_allclose(1.0 / (-current), z_expected, rtol=1e-6)
    np.testing.assert_allclose(res["v(c0)"], 1.0 / (1j * 2 * np.pi * f * C) / z_expected, rtol=1e-6)


@pytest.mark.parametrize("case", sorted(BAD_DECKS))
def test_bad_deck_raises_with_ngspice_message(backend, case):
    deck, message = BAD_DECKS[case]
    with pytest.raises(SimulationError, match="(?i)" + message):
        backend.run(deck, vectors=["v(c0)"])
    # The backend stays usable after a failure.
    assert len(backend.run(SMALL_DECK, ["v(c0)"]).scale) > 100


def test_unknown_vector_raises(backend):
    with pytest.raises(SimulationError, match=r"v\(nosuchnode\)|nosuchnode"):
        backend.run(RC_DECK, vectors=["v(c0)", "v(nosuchnode)"])


def test_notes_on_stderr_do_not_raise(backend):
    res = backend.run(DC_NOTE_DECK, vectors=["v(c0)", "i(vdrive)"])
    assert any("dc value used for op" in line for line in res.log)
    assert res["v(c0)"][-1] == pytest.approx(V0 * (1 - np.exp(-(1 - RAMP / 2) / TAU)), rel=1e-3)


def test_error_line_classification():
    harmless = [
        "Using SPARSE 1.3 as Direct Linear Solver",
        "Note: vdrive: dc value used for op instead of transient time=0 value.",
        "Warning: vdrive: no DC value, transient time 0 value used",
        "Warning: singular matrix:  check node c1",
        "Trying gmin =   1.0000E-03 Note: One successful gmin step",
        "Note: Transient op finished successfully",
        "Note: can't find init file.",
    ]
    assert find_error_lines(harmless) == []
    fatal = [
        "Error on line 4 or its substitute:",
        "Error: circuit not parsed.",
        'doAnalyses: TRAN:  Timestep too small; time = 0.0001, timestep = 1.25e-17',
        "run simulation(s) aborted",
        "Warning from checkvalid: vector c9 is not available or has zero length.",
    ]
    assert find_error_lines(fatal) == fatal


def _rss_mb() -> float:
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # peak, KiB on Linux


def test_repeated_runs_do_not_leak_or_slow_down():
    backend = _backend("pyspice")
    cpu_times, rss = [], []
    for _ in range(200):
        start = time.process_time()
        res = backend.run(SMALL_DECK, ["i(vdrive)", "v(c0)"])
        cpu_times.append(time.process_time() - start)
        rss.append(_rss_mb())
        assert len(res.scale) > 500
    growth = rss[-1] - rss[19]
    assert growth < 20.0, f"resident memory grew {growth:.1f} MB from run 20 to run 200"
    early, late = np.mean(cpu_times[10:60]), np.mean(cpu_times[-50:])
    assert late <= 1.5 * early, f"runs slowed down: {early * 1e3:.2f} ms -> {late * 1e3:.2f} ms"


def test_missing_ngspice_program():
    with pytest.raises(NgspiceNotFoundError) as info:
        SubprocessBackend(executable="/nonexistent/bin/ngspice")
    assert NgspiceNotFoundError.INSTALL_HINT in str(info.value)
    with pytest.raises(NgspiceNotFoundError):
        get_backend("subprocess", executable="no-such-ngspice-program")


def test_missing_ngspice_library(tmp_path):
    with pytest.raises(NgspiceNotFoundError) as info:
        PySpiceBackend(library_path=tmp_path / "libngspice.so.0")
    assert NgspiceNotFoundError.INSTALL_HINT in str(info.value)
    with pytest.raises(NgspiceNotFoundError):
        get_backend("pyspice", library_path="/nonexistent/libngspice.so")


def test_one_library_per_process(tmp_path):
    backend = _backend("pyspice")
    # Asking again for the loaded library (by name or path) reuses the process-wide ngspice.
    assert PySpiceBackend(library_path=backend.library_path).library_path == backend.library_path
    other = tmp_path / "libngspice.so"
    other.write_text("not a library")
    with pytest.raises(ParameterError, match="already loaded"):
        PySpiceBackend(library_path=other)


def test_fresh_process_loads_quietly(tmp_path):
    """In a new interpreter: a bad library fails cleanly, the real one then loads, no log noise."""
    bogus = tmp_path / "libngspice.so"
    bogus.write_text("not a library")
    script = textwrap.dedent(
        f"""
        from pyactuator.errors import NgspiceNotFoundError
        from pyactuator.spice import get_backend
        try:
            get_backend("pyspice", library_path={str(bogus)!r})
        except NgspiceNotFoundError:
            pass
        else:
            raise SystemExit("bogus library accepted")
        backend = get_backend("pyspice")
        res = backend.run({DC_NOTE_DECK!r}, ["v(c0)"])
        assert backend.ngspice_version, backend.ngspice_version
        print("ok", len(res.scale), backend.ngspice_version)
        """
    )
    root = Path(__file__).resolve().parents[2]
    path = os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, "-c", script],
        cwd=root,
        env=dict(os.environ, PYTHONPATH=path),
        capture_output=True,
        text=True,
        timeout=60,
    )
    if "ngspice shared library is not available" in proc.stderr:
        pytest.skip("ngspice shared library not installed")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("ok"), proc.stdout
    assert proc.stderr == "", proc.stderr  # no "Unsupported Ngspice version", no PySpice errors


def test_unsupported_version_warning_is_filtered(caplog):
    _backend("pyspice")
    logger = logging.getLogger("PySpice.Spice.NgSpice.Shared.NgSpiceShared")
    with caplog.at_level(logging.WARNING):
        logger.warning("Unsupported Ngspice version 39")
        logger.warning("another warning")
    messages = [record.getMessage() for record in caplog.records]
    assert messages == ["another warning"]


def test_reentrant_run_is_refused():
    from pyactuator.spice.pyspice_backend import _exclusive

    backend = _backend("pyspice")
    with _exclusive():
        with pytest.raises(SimulationError, match="re-entrant"):
            backend.run(SMALL_DECK, ["v(c0)"])
    assert len(backend.run(SMALL_DECK, ["v(c0)"]).scale) > 100


def test_get_backend_names():
    with pytest.raises(ParameterError, match="pyspice, subprocess"):
        get_backend("spectre")
    with pytest.raises(ParameterError, match="option"):
        get_backend("subprocess", library_path="x")
    assert isinstance(_backend("Subprocess"), SubprocessBackend)
    assert isinstance(_backend("pyspice"), PySpiceBackend)


@pytest.mark.parametrize(
    "deck",
    [
        "",
        RC_DECK.replace(".end", ".control\nrun\n.endc\n.end"),
        RC_DECK.replace(".tran 1e-3 10 0 1e-3 uic", "* no analysis"),
        RC_DECK.replace(".tran 1e-3 10 0 1e-3 uic", ".op"),
        RC_DECK.replace(".end", ".ac dec 10 1 10\n.end"),
    ],
    ids=["empty", "control", "no-analysis", "op", "two-analyses"],
)
def test_malformed_deck_is_a_parameter_error(deck):
    with pytest.raises(ParameterError):
        prepare_deck(deck)


@pytest.mark.parametrize("vectors", [[], ["c0"], ["v(a b)"], ["v(a,b)"], [3]])
def test_bad_vector_names(backend, vectors):
    with pytest.raises(ParameterError):
        backend.run(RC_DECK, vectors)


def test_result_lookup_is_case_insensitive(backend):
    res = backend.run(SMALL_DECK, ["I(Vdrive)", "v(c0)"])
    assert isinstance(res, SpiceResult)
    assert list(res.vectors) == ["I(Vdrive)", "v(c0)"]
    assert res["i(vdrive)"] is res["I(Vdrive)"]
    assert "V(C0)" in res and "v(c9)" not in res
    with pytest.raises(KeyError):
        res["v(c9)"]


def test_subprocess_timeout():
    backend = _backend("subprocess")
    slow = SubprocessBackend(executable=backend.executable, timeout=0.01)
    long_deck = RC_DECK.replace(".tran 1e-3 10 0 1e-3 uic", ".tran 1e-6 100 0 1e-6 uic")
    with pytest.raises(SimulationError, match="timed out"):
        slow.run(long_deck, ["v(c0)"])


def test_read_raw_rejects_truncated_file():
    header = (
        b"Title: t\nPlotname: Transient Analysis\nFlags: real\nNo. Variables: 2\n"
        b"No. Points: 3\nVariables:\n\t0\ttime\ttime\n\t1\tv(a)\tvoltage\nBinary:\n"
    )
    data = np.arange(6, dtype="<f8").tobytes()
    scale_name, names, values = read_raw(header + data)
    assert scale_name == "time" and names == ["time", "v(a)"]
    np.testing.assert_array_equal(values[:, 1], [1.0, 3.0, 5.0])
    with pytest.raises(SimulationError, match="truncated"):
        read_raw(header + data[:-8])
