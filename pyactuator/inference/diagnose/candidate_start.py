"""Where a candidate's fit starts: the best of a coarse sweep of its parameters.

An effect's default parameters (its example values) can sit far from what a record holds:
a strain lag of 0.5 s where the data want none moves chi^2 from 1.03e4 to 1.45e5, and the
optimiser then spends most of its evaluations walking back.  Before the fit of a
candidate on a model with linear dynamics (of a larger effect: only toward less of it,
:func:`_swept`), each effect parameter in turn
(coordinate sweep, the others at the best values found so far) is tried
at its current value times :data:`LOG_SCALE_FACTORS` (log-scale parameters) or
:data:`LINEAR_SCALE_FACTORS` (signed ones), clipped inside the bounds, with the base
parameters at the previous step's fit and the offsets profiled.  Each point is scored by
its chi^2 *after* the base parameters' linear compensation (:class:`BaseProfile`: the
whitened residual's part outside the span of the base parameters' whitened Jacobian at
the previous fit; a series sheet resistance is paid back by a lower R, which a raw chi^2
at the old R would not see).  The fit starts from the point of lowest profiled chi^2, with
the base parameters moved by that compensating step when this lowers the raw chi^2;
and only when its raw chi^2 is below that of the effect's current value (else the fit
starts there, as it would without the sweep).  The sweep costs ``len(factors)``
evaluations per parameter, the profile one per base parameter and step.
"""

from __future__ import annotations

import math

import numpy as np

from pyactuator.errors import FitError, ParameterError, SimulationError

__all__ = ["best_start", "BaseProfile", "LOG_SCALE_FACTORS", "LINEAR_SCALE_FACTORS"]

#: Multipliers of a log-scale parameter's current value tried (six decades around it).
LOG_SCALE_FACTORS = (1e-3, 1e-2, 1e-1, 10.0, 100.0)
#: Multipliers of a signed (linear-scale) parameter's current value tried.
LINEAR_SCALE_FACTORS = (-1.0, -0.1, 0.1)
#: Trial values stay this share of the bound's distance inside it (a start at a bound
#: leaves the trust-region optimiser no room).
INSIDE_BOUNDS = 1e-3


def _inside(spec, value: float) -> float:
    """``value`` clipped into the parameter's bounds, :data:`INSIDE_BOUNDS` inside them."""
    if spec.log_scale:
        lo, hi = math.log(spec.lower), math.log(spec.upper)
        margin = INSIDE_BOUNDS * (hi - lo)
        return math.exp(min(max(math.log(value), lo + margin), hi - margin))
    margin = INSIDE_BOUNDS * (spec.upper - spec.lower)
    return min(max(value, spec.lower + margin), spec.upper - margin)


def _swept(effect) -> list[tuple]:
    """(parameter, factors) the sweep tries: every parameter of a one-parameter effect with
    the full factors; of a larger effect only its ``size_parameter``, with
    :data:`SHRINK_FACTORS` (less of the effect: its other basins are not entered); none
    when it declares no size."""
    if len(effect.parameters) <= MAX_SWEPT_PARAMETERS:
        return [(spec, _full_factors(spec)) for spec in effect.parameters]
    return [(spec, SHRINK_FACTORS) for spec in effect.parameters if spec.name == effect.size_parameter]


def _full_factors(spec) -> tuple[float, ...]:
    return LOG_SCALE_FACTORS if spec.log_scale else LINEAR_SCALE_FACTORS


def _trial_values(spec, current: float, sample_interval_s: float = 0.0, factors=None) -> list[float]:
    """The sweep's values of one parameter (``factors`` of ``current``; default by its
    scale); a time constant (``*_time_s``) is not tried below the sampling interval (the
    data cannot resolve it)."""
    if factors is None:
        factors = _full_factors(spec)
    out = []
    for f in factors:
        v = _inside(spec, current * f)
        if spec.name.endswith("_time_s") and v < sample_interval_s:
            continue
        if v != current and v not in out:
            out.append(v)
    return out


#: Effects with more parameters are swept only toward less of the effect (their
#: ``size_parameter`` times :data:`SHRINK_FACTORS`): a two-parameter effect (ion diffusion:
#: a capacitance and a time) has basins in which the base R and C trade roles with its own;
#: full sweeps of both parameters led its fits into the wrong one (R 5-13 times, C a third
#: to a half of the truth, residual still explained) on 6 of the bench corpus's 50 records
#: with ion diffusion or a drifting resistance, against none from its default.
MAX_SWEPT_PARAMETERS = 1
#: Multipliers of a larger effect's size parameter tried (less of the effect only).
SHRINK_FACTORS = (1e-3, 1e-2, 1e-1)
#: Relative step of the base parameters for the profile's Jacobian.
PROFILE_STEP = 1e-4
#: Largest relative move of a base parameter by the compensating step of a start.
MAX_COMPENSATION = 0.5

_ERRORS = (FitError, SimulationError, ParameterError, np.linalg.LinAlgError, ValueError)


class BaseProfile:
    """chi^2 of a whitened residual after the best linear change of the base parameters.

    ``vector(fit)`` is a fit's whitened residual; the Jacobian of it with respect to each
    of ``free`` (SI values of ``base_fit``, relative step :data:`PROFILE_STEP`) is taken by
    forward differences of ``engine.at`` and orthonormalised (Q); then
    ``chi2(w) = |w - Q Q' w|^2``.  A base parameter that cannot be moved is left out."""

    def __init__(self, engine, base_fit, base_model, free: list[str], vector):
        self.vector = vector
        self.names: list[str] = []
        w0 = vector(base_fit)
        columns = []
        for name in free:
            v = base_fit.values.get(name)
            if v is None or not math.isfinite(v):
                continue
            h = PROFILE_STEP * abs(v) if v != 0 else PROFILE_STEP
            try:
                moved = engine.at(base_model.with_params(_moved(base_fit.params, name, v + h)))
            except _ERRORS:
                continue
            columns.append((vector(moved) - w0) / h)
            self.names.append(name)
        self.values = {n: base_fit.values[n] for n in self.names}
        if columns:
            self.Q, self.R = np.linalg.qr(np.column_stack(columns))
        else:
            self.Q, self.R = np.zeros((w0.size, 0)), np.zeros((0, 0))

    def chi2(self, fit) -> float:
        """Profiled chi^2 of ``fit``'s whitened residual."""
        w = self.vector(fit)
        return float(np.sum((w - self.Q @ (self.Q.T @ w)) ** 2))

    def compensated(self, fit, params):
        """``params`` with the base parameters moved by the Gauss-Newton step that removes
        the part of ``fit``'s whitened residual they can absorb; None when that step would
        move one by more than :data:`MAX_COMPENSATION` of itself (outside the linear reach)."""
        if not self.names:
            return None
        try:
            step = -np.linalg.solve(self.R, self.Q.T @ self.vector(fit))
        except np.linalg.LinAlgError:
            return None
        for name, d in zip(self.names, step):
            v = self.values[name]
            if not (math.isfinite(d) and abs(d) <= MAX_COMPENSATION * abs(v)):
                return None
            params = _moved(params, name, v + float(d))
        return params


def _moved(params, name: str, value: float):
    """``params`` with the free parameter ``name`` (a base key or ``effect.key``) at ``value``."""
    if "." in name:
        effect, key = name.split(".", 1)
        return params.with_effect_parameters(effect, **{key: value})
    return params.replace(**{name: value})


def best_start(engine, model_on, effect, on, profile: BaseProfile | None = None,
               sample_interval_s: float = 0.0):
    """(model, fit) of the lowest (profiled, with ``profile``) chi^2 the sweep of the module
    docstring finds, starting from ``model_on`` (the candidate at its current values) and
    its evaluation ``on`` (``engine.at(model_on)``).  Every trial is one counted
    evaluation of ``engine``.

    A candidate on a model with non-linear state equations starts at its current values:
    on one resistance-drift record of the bench corpus, swept starts on a non-linear base
    took the diagnosis from 14 s to 150-180 s.  The cause was the whole-record
    integration's warm start (Newton's method from the states of a far trial point failed
    and every evaluation fell to step-by-step Radau), since fixed in
    :mod:`pyactuator.solvers.trajectory` (that diagnosis: 24 s); lifting this restriction
    waits for a corpus measurement."""
    if not (model_on.is_linear and model_on.has_linear_dynamics):
        return model_on, on
    swept = _swept(effect)
    score = profile.chi2 if profile is not None else (lambda fit: 2.0 * fit.cost)
    best_model, best, best_score = model_on, on, score(on)
    for spec, factors in swept:
        current = effect.values(best_model.params)[spec.name]
        for value in _trial_values(spec, current, sample_interval_s, factors):
            params = best_model.params.with_effect_parameters(effect.name, **{spec.name: value})
            trial_model = best_model.with_params(params)
            try:
                trial = engine.at(trial_model)
            except _ERRORS:
                continue                       # a point the solver cannot take is not a start
            trial_score = score(trial)
            if trial_score < best_score:
                best_model, best, best_score = trial_model, trial, trial_score
    if profile is not None and best is not on:
        best_model, best = _compensated_start(engine, profile, best_model, best)
    if best.cost > on.cost:                   # the profile's promise not kept: the start as it was
        return model_on, on
    return best_model, best


def _compensated_start(engine, profile: BaseProfile, model, fit):
    """(model, fit) with the base parameters at the profile's compensating step when that
    point's chi^2 is lower (the optimiser then starts near the profiled score); else as given."""
    params = profile.compensated(fit, model.params)
    if params is None:
        return model, fit
    moved = model.with_params(params)
    try:
        trial = engine.at(moved)
    except _ERRORS:
        return model, fit
    return (moved, trial) if trial.cost < fit.cost else (model, fit)
