"""Flexure stiffness and Young's modulus (paper eqs. 3.4-3.5)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pyactuator.errors import MeasurementError, ParameterError
from pyactuator.inference.identify import identify_stiffness
from pyactuator.io.measurement import read_force_displacement


def test_stiffness_round_trip(truth, flexure_ramp, within):
    k, x, F = flexure_ramp(seed=1)
    r = identify_stiffness(F, x, truth)
    assert within(r.stiffness_N_m, r.stiffness_uncertainty_N_m, k, 0.02)
    assert within(r.young_modulus_Pa, r.young_modulus_uncertainty_Pa, truth.mechanical.young_modulus_Pa, 0.02)
    assert r.linear and r.r_squared > 0.999 and abs(r.intercept_N) < 3 * r.intercept_uncertainty_N
    # E = 4 k L^3 / (w h^3) is 3 E I / L^3 solved for E
    g = truth.geometry
    assert r.young_modulus_Pa == pytest.approx(r.stiffness_N_m * g.length_m**3 / (3 * g.second_moment_m4), rel=1e-12)


def test_stiffness_linearity_check_and_geometry_uncertainty(truth, flexure_ramp):
    k, x, F = flexure_ramp(seed=2, curvature=0.3)
    r = identify_stiffness(F, x, truth)
    assert not r.linear and abs(r.curvature_t) > 3
    k, x, F = flexure_ramp(seed=1)
    plain = identify_stiffness(F, x, truth)
    geo = identify_stiffness(F, x, truth, geometry_uncertainty_m=(0.0, 0.0, 5e-6))
    rel = math.hypot(plain.young_modulus_uncertainty_Pa / plain.young_modulus_Pa, 3 * 5e-6 / 2e-4)
    assert geo.young_modulus_uncertainty_Pa / geo.young_modulus_Pa == pytest.approx(rel, rel=1e-9)
    half = identify_stiffness(F, x, truth, load_position_m=truth.geometry.length_m / 2)
    assert half.young_modulus_Pa == pytest.approx(plain.young_modulus_Pa / 8, rel=1e-12)
    with pytest.raises(ParameterError, match="load_position_m"):
        identify_stiffness(F, x, truth, load_position_m=1.0)
    with pytest.raises(MeasurementError, match="at least 3"):
        identify_stiffness(F[:2], x[:2], truth)
    with pytest.raises(ParameterError, match="geometry"):
        identify_stiffness(F, x)


def test_stiffness_without_intercept_and_with_few_points(truth, flexure_ramp):
    k, x, F = flexure_ramp(seed=1)
    through_zero = identify_stiffness(F, x, truth, fit_intercept=False)
    assert through_zero.intercept_N == 0.0
    assert through_zero.stiffness_N_m == pytest.approx(float(F @ x / (x @ x)), rel=1e-12)
    few = identify_stiffness(F[:3], x[:3], truth)
    assert few.curvature_t == 0.0 and any("too few points" in n for n in few.notes)
    with pytest.raises(MeasurementError, match="all displacements are equal"):
        identify_stiffness(F[:3], np.full(3, 1e-5), truth)


def test_stiffness_from_csv(tmp_path, truth, flexure_ramp, within):
    k, x, F = flexure_ramp(seed=3)
    p = tmp_path / "fd.csv"
    rows = "".join(f"{a * 1e6!r},{b * 1e6!r}\n" for a, b in zip(x.tolist(), F.tolist()))
    p.write_text("displacement_um,force_uN\n" + rows)
    r = identify_stiffness(read_force_displacement(p), geometry=truth)
    assert within(r.young_modulus_Pa, r.young_modulus_uncertainty_Pa, truth.mechanical.young_modulus_Pa, 0.02)
    assert r.source == str(p)
    d = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert d["parameters"]["young_modulus_Pa"] > 0 and "force_N" not in d
    assert "E =" in r.summary()
