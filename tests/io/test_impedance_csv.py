"""The impedance CSV writer (io.impedance_csv): columns, metadata, optional tip pair, atomic, checks."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pyactuator.errors import ParameterError
from pyactuator.io.impedance_csv import IMPEDANCE_COLUMNS, TIP_COLUMNS, write_impedance_csv


def test_impedance_only_record_and_metadata(tmp_path):
    rec = SimpleNamespace(frequency_Hz=np.array([0.1, 1.0, 10.0]), impedance_ohm=np.array([1 - 2j, 3 - 4j, np.nan]))
    path = write_impedance_csv(tmp_path / "z.csv", rec, {"source": "potentiostat", "cells": 4})
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("# convention = Z = V / I")
    assert "# source = potentiostat" in lines and "# cells = 4" in lines
    header = [line for line in lines if not line.startswith("#")][0]
    assert header.split(",") == list(IMPEDANCE_COLUMNS)
    assert lines[-1] == "10.0,,"                                  # NaN -> empty cells
    assert lines[-3] == "0.1,1.0,-2.0"


def test_tip_columns_and_errors(tmp_path):
    rec = SimpleNamespace(frequency_Hz=np.array([1.0]), impedance_ohm=np.array([5 - 1j]),
                          tip_per_volt_m_V=np.array([1e-4 - 2e-6j]))
    text = write_impedance_csv(tmp_path / "t.csv", rec).read_text(encoding="utf-8")
    assert ",".join(IMPEDANCE_COLUMNS + TIP_COLUMNS) in text and text.endswith("1.0,5.0,-1.0,0.0001,-2e-06\n")
    with pytest.raises(ParameterError, match="one line"):
        write_impedance_csv(tmp_path / "x.csv", rec, {"note": "two\nlines"})
    bad = SimpleNamespace(frequency_Hz=np.array([1.0, 2.0]), impedance_ohm=np.array([1.0]))
    with pytest.raises(ParameterError, match="one length"):
        write_impedance_csv(tmp_path / "y.csv", bad)
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "y.csv").exists()
