"""Shared result helpers of the bench methods (pyactuator.inference.identify.results)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator.errors import ParameterError
from pyactuator.inference.identify import _jsonable
from pyactuator.inference.identify.results import (
    format_uncertain,
    jsonable,
    sample_geometry,
    weighted_mean,
)


def test_weighted_mean_takes_the_larger_of_internal_and_external_uncertainty():
    mean, u = weighted_mean(np.array([1.0, 3.0]), np.array([1.0, 1.0]))
    assert mean == 2.0 and u == pytest.approx(1.0)          # scatter (external) 1.0 > internal 0.71
    mean, u = weighted_mean(np.array([1.0, 1.1]), np.array([1.0, 1.0]))
    assert u == pytest.approx(1 / math.sqrt(2))             # internal
    assert weighted_mean(np.array([2.0, 4.0]), np.array([0.0, math.nan])) == (3.0, pytest.approx(1.0))
    assert all(math.isnan(x) for x in weighted_mean(np.array([math.nan]), np.array([1.0])))


def test_jsonable_writes_non_finite_numbers_as_null():
    d = jsonable({"a": np.float64(math.inf), 1: np.array([1.0, math.nan]), "b": (np.int64(2), True, None, "x")})
    assert json.dumps(d, allow_nan=False) == '{"a": null, "1": [1.0, null], "b": [2, true, null, "x"]}'
    assert _jsonable is jsonable                           # the name fit, compare and diagnose import


def test_format_uncertain_and_sample_geometry(truth):
    assert format_uncertain(2.09e-3, 1e-5, "mF", 1e3) == "2.09 +/- 0.01 mF (0.48 %)"
    assert format_uncertain(645.0, math.nan, "ohm") == "645 ohm"
    assert format_uncertain(math.inf, 1.0, "ohm") == "inf ohm"
    assert sample_geometry(truth) is truth.geometry and sample_geometry(truth.geometry) is truth.geometry
    with pytest.raises(ParameterError, match="Geometry"):
        sample_geometry(1.0)
