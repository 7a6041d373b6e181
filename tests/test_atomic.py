"""Atomic output (pyactuator.atomic): a failing or interrupted writer leaves the old file intact
and no temporary file behind; the new file gets the usual permissions."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from pyactuator.atomic import atomic_path, write_text_atomic
from pyactuator.io.csvout import write_signal_csv


def test_success_replaces_the_file_and_leaves_nothing_else(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("old")
    write_text_atomic(p, "new")
    assert p.read_text() == "new" and [q.name for q in tmp_path.iterdir()] == ["a.txt"]


def test_new_file_has_umask_permissions_not_mkstemp_0600(tmp_path):
    umask = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "b.txt", "x")
    finally:
        os.umask(umask)
    assert stat.S_IMODE((tmp_path / "b.txt").stat().st_mode) == 0o644


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_failure_inside_the_block_keeps_the_old_file(tmp_path, error):
    p = tmp_path / "c.csv"
    p.write_text("good\n")
    with pytest.raises(error), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise error("killed while writing")
    assert p.read_text() == "good\n" and [q.name for q in tmp_path.iterdir()] == ["c.csv"]


def test_temporary_name_keeps_the_suffix_for_format_sniffing_writers(tmp_path):
    with atomic_path(tmp_path / "fig.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path
        tmp.write_bytes(b"")


def test_signal_csv_failing_midway_keeps_the_old_csv(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("time_s\n0\n")
    with pytest.raises(ValueError):     # columns of different lengths: fails before a byte is kept
        write_signal_csv(p, {"a": np.zeros(3), "b": np.zeros(4)}, {})
    assert p.read_text() == "time_s\n0\n" and len(list(tmp_path.iterdir())) == 1
