"""Where a candidate's fit starts (inference/diagnose/candidate_start.py), when a fit
that hit its budget goes on (DiagnosisEngine.fit) and when a fit is out of reach
(Optimisation._check_reach).

The engine is replaced by small stand-ins whose chi^2 is a known function of the
parameters, so the tests check the rules themselves: the sweep returns the lowest score
it saw, never a point worse than the effect's own start, stays inside the bounds, moves a
two-parameter effect only toward less of it and nothing on a non-linear model; the profile
removes exactly what a linear change of the base parameters can absorb; a continuation
follows only while the BIC still fell by >= 1; the out-of-reach stop needs two Jacobians
in a row beyond the goal.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from pyactuator import ActuatorModel, preset
from pyactuator.inference.diagnose import candidate_start
from pyactuator.inference.diagnose import engine as engine_module
from pyactuator.inference.diagnose.candidate_start import BaseProfile, _trial_values, best_start
from pyactuator.inference.diagnose.thresholds import CONTINUE_MIN_BIC_GAIN
from pyactuator.model.effects import get_effect


class _Engine:
    """``at(model)``: an evaluation whose chi^2 is ``chi2(model)``; counts the calls."""

    def __init__(self, chi2):
        self.chi2 = chi2
        self.calls = 0

    def at(self, model):
        self.calls += 1
        return types.SimpleNamespace(cost=0.5 * self.chi2(model), model=model)


def _lag(model) -> float:
    return get_effect("strain_lag").values(model.params)["strain_lag_time_s"]


def test_sweep_starts_at_the_lowest_chi2_it_saw():
    eff = get_effect("strain_lag")
    model_on = ActuatorModel(preset("paper-9375x2000x200"), (eff,))
    eng = _Engine(lambda m: 1e4 + (math.log(_lag(m)) - math.log(5e-3)) ** 2)
    model, fit = best_start(eng, model_on, eff, eng.at(model_on))
    tried = [0.5 * f for f in candidate_start.LOG_SCALE_FACTORS]
    best_tried = min(tried + [0.5], key=lambda v: abs(math.log(v) - math.log(5e-3)))
    assert _lag(model) == pytest.approx(best_tried, rel=1e-12)
    assert fit.cost <= 0.5 * eng.chi2(model_on)
    assert eng.calls == 1 + len(tried)          # the start, then one evaluation per trial value


def test_sweep_keeps_the_start_when_nothing_is_better():
    eff = get_effect("strain_lag")
    model_on = ActuatorModel(preset("paper-9375x2000x200"), (eff,))
    eng = _Engine(lambda m: 1e4 + (math.log(_lag(m)) - math.log(0.5)) ** 2)
    on = eng.at(model_on)
    model, fit = best_start(eng, model_on, eff, on)
    assert model is model_on and fit is on


def test_sweep_never_starts_above_the_raw_chi2_of_the_start():
    """A profile that promises the raw-worst point: the promise is checked on the raw chi^2."""
    eff = get_effect("strain_lag")
    model_on = ActuatorModel(preset("paper-9375x2000x200"), (eff,))
    eng = _Engine(lambda m: 1e4 + (math.log(_lag(m)) - math.log(0.5)) ** 2)
    liar = types.SimpleNamespace(chi2=lambda fit: -fit.cost, compensated=lambda fit, params: None)
    on = eng.at(model_on)
    assert best_start(eng, model_on, eff, on, liar) == (model_on, on)


def test_trial_values_inside_the_bounds_and_new():
    for name in ("strain_lag", "leakage", "surface_resistance", "nonlinear_capacitance"):
        (spec,) = get_effect(name).parameters
        for current in (spec.lower, spec.default, spec.upper):
            values = _trial_values(spec, current)
            assert values and current not in values
            assert all(spec.lower < v < spec.upper for v in values), (name, current, values)


def test_two_parameter_effects_swept_toward_less_of_them():
    """ion_diffusion: only its size parameter, only smaller (its other basins are not entered)."""
    eff = get_effect("ion_diffusion")
    assert len(eff.parameters) > candidate_start.MAX_SWEPT_PARAMETERS
    assert eff.size_parameter == "diffusion_capacitance_F"
    model_on = ActuatorModel(preset("paper-9375x2000x200"), (eff,))
    start = eff.values(model_on.params)

    def chi2(m):                              # lowest with the least diffusion capacitance
        return 1e4 + eff.values(m.params)["diffusion_capacitance_F"]
    eng = _Engine(chi2)
    model, _ = best_start(eng, model_on, eff, eng.at(model_on))
    got = eff.values(model.params)
    assert got["diffusion_capacitance_F"] == pytest.approx(1e-3 * start["diffusion_capacitance_F"], rel=1e-12)
    assert got["diffusion_time_s"] == start["diffusion_time_s"]
    assert eng.calls == 1 + len(candidate_start.SHRINK_FACTORS)


def test_no_sweep_on_a_model_with_non_linear_dynamics():
    eff = get_effect("strain_lag")
    model_on = ActuatorModel(preset("paper-9375x2000x200"), ("nonlinear_capacitance", eff))
    eng = _Engine(lambda m: 1e4 + _lag(m))
    on = eng.at(model_on)
    assert best_start(eng, model_on, eff, on) == (model_on, on) and eng.calls == 1


def test_profile_removes_what_the_base_parameters_absorb():
    """Whitened residual linear in R and C: the profiled chi^2 of a residual is its least-
    squares remainder after R and C, and the compensating step is the least-squares move."""
    rng = np.random.default_rng(3)
    p0 = preset("paper-9375x2000x200")
    R0, C0 = p0.flat()["through_resistance_ohm"], p0.flat()["capacitance_F"]
    a, b, c = rng.standard_normal((3, 400))
    A = np.column_stack([a, b])
    c -= A @ np.linalg.lstsq(A, c, rcond=None)[0]      # the base fit's residual: orthogonal to its Jacobian

    def vector(fit):
        p = fit.model.params.flat()
        return c + a * (p["through_resistance_ohm"] - R0) / R0 + b * (p["capacitance_F"] - C0) / C0

    model = ActuatorModel(p0)
    eng = _Engine(lambda m: 0.0)
    base_fit = types.SimpleNamespace(model=model, params=p0, values={"through_resistance_ohm": R0, "capacitance_F": C0})
    profile = BaseProfile(eng, base_fit, model, ["through_resistance_ohm", "capacitance_F"], vector)
    assert eng.calls == 2
    w = rng.standard_normal(400)
    expected = float(np.sum((w - A @ np.linalg.lstsq(A, w, rcond=None)[0]) ** 2))
    trial = types.SimpleNamespace(model=model)
    profile.vector = lambda fit: w if fit is trial else vector(fit)
    assert profile.chi2(trial) == pytest.approx(expected, rel=1e-14)     # achieved 5.6e-16
    # a trial whose residual is that of R + 10 %, C - 5 %: the step moves R by -10 %, C by +5 %
    profile.vector = vector
    shifted = types.SimpleNamespace(model=ActuatorModel(p0.replace(through_resistance_ohm=1.1 * R0,
                                                                   capacitance_F=0.95 * C0)))
    back = profile.compensated(shifted, p0)
    # achieved 3.9e-14 and 9.4e-15 (finite differences of a linear map, step 1e-4: round-off / 1e-4)
    assert back.flat()["through_resistance_ohm"] == pytest.approx(0.9 * R0, rel=4e-13)
    assert back.flat()["capacitance_F"] == pytest.approx(1.05 * C0, rel=1e-13)
    # beyond MAX_COMPENSATION of a value: no compensated start
    far = types.SimpleNamespace(model=ActuatorModel(p0.replace(through_resistance_ohm=1.8 * R0)))
    assert profile.compensated(far, p0) is None


def _stand_in_fit(bics):
    """fit_model stand-in: each call returns the next BIC, status max_nfev."""
    calls = iter(bics)

    def fit_model(meas, model, free, instrument=None, **opts):
        return types.SimpleNamespace(status="max_nfev", bic=next(calls), nfev=60, model=model)
    return fit_model


@pytest.mark.parametrize("bics, continued", [
    ((0.0, -5.0, -5.5, -20.0, -30.0), 2),         # gain 5 goes on; gain 0.5 < 1 stops (its better point kept)
    ((0.0, -5.0, -10.0, -15.0, -20.0), 3),        # every budget gains 5: the cap of 3 continuations
    ((0.0, 1.0, -9.0), 1),                        # no gain: stops, the first point kept
])
def test_continuation_only_while_the_bic_falls_by_one(monkeypatch, bics, continued):
    assert CONTINUE_MIN_BIC_GAIN == 1.0
    monkeypatch.setattr(engine_module, "fit_model", _stand_in_fit(bics))
    eng = engine_module.DiagnosisEngine([], 10, "centred", None, 300, None, None,
                                        engine_module.Instrument(), hard_budget=False)
    res = eng.fit(ActuatorModel(preset("paper-9375x2000x200")), [], "test")
    assert res.continued == continued
    assert res.bic == min(bics[: continued + 1])


def _reach_check(J, r, goal, factor=3.0, times=1, window=math.inf):
    from pyactuator.inference.fit.optimise import Optimisation, OutOfReach

    run = Optimisation.__new__(Optimisation)
    run.reach, run.beyond_reach, run.reach_note = (goal, factor, window), 0, ""
    try:
        for _ in range(times):
            run._check_reach(J, r)
    except OutOfReach:
        return True, run.reach_note
    return False, run.beyond_reach


def test_out_of_reach_rule():
    """chi^2 = |r|^2 = 100; the Gauss-Newton step on J removes the part of r in J's span."""
    rng = np.random.default_rng(1)
    J = rng.standard_normal((200, 2))
    inside = J @ np.array([0.3, -0.2])
    outside = rng.standard_normal(200)
    outside -= J @ np.linalg.lstsq(J, outside, rcond=None)[0]
    r = inside + outside
    chi2, predicted = float(r @ r), float(inside @ inside)
    # out of reach only at the second Jacobian in a row
    assert _reach_check(J, r, goal=chi2 - 3 * predicted - 1.0, times=1) == (False, 1)
    stopped, note = _reach_check(J, r, goal=chi2 - 3 * predicted - 1.0, times=2)
    assert stopped and "Gauss-Newton" in note
    # within reach when 3x the predicted reduction gets below the goal
    assert _reach_check(J, r, goal=chi2 - 3 * predicted + 1.0, times=5) == (False, 0)
    # not judged while chi^2 is more than the window above the goal (still finding its way)
    far = chi2 - 3 * predicted - 1.0
    assert _reach_check(J, r, goal=far, times=5, window=chi2 - far - 1e-9) == (False, 0)
    assert _reach_check(J, r, goal=far, times=2, window=chi2 - far + 1e-9)[0]
