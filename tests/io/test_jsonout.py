"""JSON output (pyactuator.io.jsonout): one sanitiser, strict JSON, atomic writes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator.inference.identify import _jsonable
from pyactuator.io.jsonout import jsonable, write_json


def test_jsonable_makes_numpy_python_and_non_finite_null():
    d = jsonable({"a": np.float64(math.inf), 1: np.array([1.0, math.nan]),
                  "b": (np.int64(2), np.bool_(True), None, "x"), "c": {"d": [np.float32(0.5), -math.inf]}})
    assert d == {"a": None, "1": [1.0, None], "b": [2, True, None, "x"], "c": {"d": [0.5, None]}}
    assert type(d["b"][0]) is int and type(d["b"][1]) is bool
    json.dumps(d, allow_nan=False)
    assert _jsonable is jsonable                     # the name fit, compare and diagnose import


def test_write_json_is_strict_and_replaces_the_file(tmp_path):
    p = tmp_path / "r.json"
    p.write_text("old")
    assert write_json(p, {"x": np.nan, "y": np.arange(3)}) == p
    assert p.read_text() == '{\n  "x": null,\n  "y": [\n    0,\n    1,\n    2\n  ]\n}\n'
    assert [q.name for q in tmp_path.iterdir()] == ["r.json"]          # no temporary file left


def test_write_json_keeps_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    p = tmp_path / "r.json"
    p.write_text('{"ok": 1}\n')
    with pytest.raises(TypeError):
        write_json(p, {"x": object()})                               # not JSON: nothing written

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr("pyactuator.atomic.os.replace", fail)  # fails after the temporary file is written
    with pytest.raises(OSError):
        write_json(p, {"new": 2})
    assert p.read_text() == '{"ok": 1}\n' and [q.name for q in tmp_path.iterdir()] == ["r.json"]
