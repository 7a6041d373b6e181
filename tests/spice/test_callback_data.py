"""The PySpice backend's data path: ngspice's SendData callback with ``.save none`` (no copy of
the output data inside ngspice), checked against ``ngspice -b`` raw files (subprocess backend)."""

from __future__ import annotations

import numpy as np
import pytest

from pyactuator.errors import NgspiceNotFoundError
from pyactuator.spice import get_backend, pyspice_backend


def _ladder_deck(cells: int, duration_s: float, step_s: float) -> str:
    """RC ladder (645 ohm / 2.09 uF per cell), +/-1.5 V square drive switching at half time."""
    half = duration_s / 2
    lines = [f"* ladder {cells}",
             f"Vdrive clamp 0 PWL(0 0 1e-4 1.5 {half!r} 1.5 {half + 1e-4!r} -1.5 {duration_s!r} -1.5)",
             "R0 clamp c0 645"]
    for k in range(cells):
        lines.append(f"C{k} c{k} 0 2.09e-6")
        if k + 1 < cells:
            lines.append(f"R{k + 1} c{k} c{k + 1} 645")
    lines += [".options reltol=1e-6 abstol=1e-15 vntol=1e-9",
              f".tran {step_s!r} {duration_s!r} 0 {step_s!r} uic", ".end"]
    return "\n".join(lines) + "\n"


def _backend(name: str):
    try:
        return get_backend(name)
    except NgspiceNotFoundError as exc:
        pytest.skip(f"ngspice not installed: {exc}")


class _Blocks:
    """A ``points`` consumer keeping copies of every block."""

    def __init__(self):
        self.names, self.scales, self.blocks = None, [], []

    def points(self, names, scale, block):
        self.names = list(names)
        self.scales.append(scale.copy())
        self.blocks.append(block.copy())


def test_streamed_blocks_equal_ngspice_b_raw_file_and_later_runs(monkeypatch):
    """Blocks of 37 points (crossing every boundary) concatenate to exactly what `ngspice -b`
    writes; a normal run after the streamed one (ngspice keeps .save none set) is complete."""
    pyspice, sub = _backend("pyspice"), _backend("subprocess")
    deck = _ladder_deck(20, 0.2, 1e-4)
    names = ["i(vdrive)"] + [f"v(c{k})" for k in range(0, 20, 3)]
    monkeypatch.setattr(pyspice_backend._Collector, "BLOCK", 37)
    sink = _Blocks()
    streamed = pyspice.run(deck, names, consume=sink)
    assert streamed.vectors == {} and sink.names == names
    scale, block = np.concatenate(sink.scales), np.vstack(sink.blocks)
    reference = sub.run(deck, names)
    assert scale.size == reference.scale.size > 37 * 10
    np.testing.assert_array_equal(streamed.scale, scale)
    np.testing.assert_allclose(scale, reference.scale, rtol=1e-14, atol=0)
    for j, name in enumerate(names):
        peak = np.max(np.abs(reference[name]))
        assert np.max(np.abs(block[:, j] - reference[name])) <= 1e-14 * peak, name
    again = pyspice.run(deck, names)
    np.testing.assert_array_equal(again.scale, scale)
    for j, name in enumerate(names):
        np.testing.assert_array_equal(again[name], block[:, j])


def _peak_growth_mb(fn) -> float:
    """Growth of this process's peak resident memory [MB] while fn() runs (Linux)."""
    def status(key):
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith(key + ":")) / 1024
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # the peak (VmHWM) restarts from the current resident size
    except OSError:
        pytest.skip("no /proc/self/clear_refs: cannot reset the peak resident size")
    before = status("VmRSS")
    fn()
    return status("VmHWM") - before


def test_streamed_run_holds_no_copy_of_the_data():
    """101 vectors x ~15000 points (12 MB of float64): a run whose consumer only sums the blocks
    grows the process by a small fraction of that (ngspice storing the vectors: >= 12 MB)."""
    pyspice = _backend("pyspice")
    deck = _ladder_deck(100, 1.5, 1e-4)
    names = ["i(vdrive)"] + [f"v(c{k})" for k in range(100)]

    class Sum:
        total, points_seen = 0.0, 0

        def points(self, names, scale, block):
            self.total += float(block[:, 1:].sum())
            self.points_seen += scale.size

    sink = Sum()
    pyspice.run(_ladder_deck(100, 0.01, 1e-4), names, consume=Sum())  # warm-up: buffers, imports
    growth = _peak_growth_mb(lambda: pyspice.run(deck, names, consume=sink))
    data_mb = len(names) * sink.points_seen * 8 / 2**20
    assert data_mb > 10
    assert growth < 0.25 * data_mb, f"grew {growth:.1f} MB for {data_mb:.0f} MB of data"


def test_consumer_error_is_raised_and_the_next_run_works(monkeypatch):
    """An error in ``points`` during the run (inside ngspice's callback) reaches the caller."""
    pyspice = _backend("pyspice")
    deck = _ladder_deck(3, 0.05, 1e-4)
    monkeypatch.setattr(pyspice_backend._Collector, "BLOCK", 16)

    class Broken:
        def points(self, names, scale, block):
            raise ValueError("consumer broke")

    with pytest.raises(ValueError, match="consumer broke"):
        pyspice.run(deck, ["v(c0)"], consume=Broken())
    assert pyspice.run(deck, ["v(c0)"])["v(c0)"].size > 100
