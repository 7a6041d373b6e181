"""Free parameters of a fit: name, start, bounds, and the optimiser's coordinate.

Parameters are fitted as x = ln(p / p_start) (log space), with default bounds
[1e-3, 1e3] x p_start, intersected with an effect parameter's own [lower, upper]; an
effect parameter with ``log_scale=False``, or a parameter given bounds that include 0,
is fitted linearly, x = (p - p_start) / scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from pyactuator.errors import ParameterError
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import _RULES, ActuatorParameters

__all__ = ["FreeParameter", "resolve_free", "apply_values", "DEFAULT_BOUND_FACTOR"]

#: Default bounds of a log-space parameter: [start / factor, start * factor].
DEFAULT_BOUND_FACTOR = 1e3


@dataclass
class FreeParameter:
    """A fitted parameter: flat key or ``effect.param``, start, bounds and transform."""

    name: str
    effect: str | None
    key: str
    start: float
    lower: float
    upper: float
    log: bool = True
    scale: float = 1.0

    def to_x(self, value: float) -> float:
        """Optimiser coordinate of a parameter value."""
        return math.log(value / self.start) if self.log else (value - self.start) / self.scale

    def from_x(self, x: float) -> float:
        """Parameter value (SI) of an optimiser coordinate."""
        return self.start * math.exp(x) if self.log else self.start + self.scale * x

    def dvalue_dx(self, x: float) -> float:
        """d value / d x at x (propagates uncertainties)."""
        return self.from_x(x) if self.log else self.scale


def resolve_free(model: ActuatorModel, free: Sequence[str], bounds: Mapping | None,
                  start: Mapping | None) -> list[FreeParameter]:
    """The :class:`FreeParameter` of each name in ``free`` (flat key or ``effect.param``),
    with user ``bounds`` / ``start`` values applied; raises ParameterError with
    the allowed names or the reason a start cannot be used."""
    bounds = dict(bounds or {})
    start = dict(start or {})
    flat = model.params.flat()
    effects = {e.name: e for e in model.effects}
    out: list[FreeParameter] = []
    for name in free:
        name = name.strip()
        if not name:
            continue
        if any(p.name == name for p in out):
            raise ParameterError(f"free parameter {name!r} given twice")
        lo_rule, hi_rule = 0.0, math.inf
        log = True
        if "." in name:
            eff, _, key = name.partition(".")
            if eff not in effects:
                raise ParameterError(f"free parameter {name!r}: effect {eff!r} is not in the model (its effects: "
                                     f"{', '.join(effects) or 'none'}; add it with --add {eff})")
            spec = {p.name: p for p in effects[eff].parameters}
            if key not in spec:
                raise ParameterError(f"free parameter {name!r}: effect {eff!r} has no parameter {key!r}; allowed: "
                                     + ", ".join(f"{eff}.{k}" for k in spec))
            value = effects[eff].values(model.params)[key]
            lo_rule, hi_rule, log = spec[key].lower, spec[key].upper, spec[key].log_scale
            effect = eff
        else:
            if name not in flat:
                import difflib

                close = difflib.get_close_matches(name, list(flat), n=1)
                raise ParameterError(f"free parameter {name!r}: unknown"
                                     f"{' (did you mean ' + close[0] + '?)' if close else ''}; "
                                     f"allowed: {', '.join(flat)}, or EFFECT.PARAM of an effect in the model")
            value = flat[name]
            effect, key = None, name
            if _RULES[name] == "nonneg":
                lo_rule = 0.0
        if name in start:
            value = float(start[name])
        user = bounds.pop(name, None)
        if user is not None:
            try:
                lo, hi = (float(v) for v in user)
            except (TypeError, ValueError):
                raise ParameterError(f"bounds[{name!r}] = {user!r}: expected (lower, upper)") from None
            if not lo < hi:
                raise ParameterError(f"bounds[{name!r}] = ({lo:g}, {hi:g}): lower must be < upper "
                                     f"(CLI: --bounds {name}={min(lo, hi):g}:{max(lo, hi):g})")
        else:
            lo, hi = None, None
        if log and (lo is not None and lo <= 0):
            log = False
        if log and not (0 < value < math.inf):
            if lo is not None and 0 < lo and hi < math.inf:
                value = math.sqrt(lo * hi)
            else:
                raise ParameterError(f"free parameter {name!r} starts at {value:g}, which log-space fitting cannot "
                                     f"use: give a finite positive start (CLI: --set {name}=VALUE; Python: start=) "
                                     f"or finite bounds > 0 (CLI: --bounds {name}=LO:HI)")
        if not math.isfinite(value):
            raise ParameterError(f"free parameter {name!r} starts at {value:g}: give a finite start (CLI: "
                                 f"--set {name}=VALUE; Python: start=)")
        if lo is None:
            if log:
                lo, hi = value / DEFAULT_BOUND_FACTOR, value * DEFAULT_BOUND_FACTOR
            else:
                span = (hi_rule - lo_rule) if math.isfinite(hi_rule - lo_rule) else max(abs(value), 1.0) * 2e3
                lo, hi = value - span, value + span
            lo, hi = max(lo, lo_rule), min(hi, hi_rule)
            if log and lo <= 0:
                lo = value / DEFAULT_BOUND_FACTOR
        if not (lo <= value <= hi):
            raise ParameterError(f"free parameter {name!r}: start {value:g} is outside its bounds [{lo:g}, {hi:g}]: "
                                 f"give a start inside (CLI: --set {name}=VALUE; Python: start=) or bounds that "
                                 f"contain {value:g} (CLI: --bounds {name}=LO:HI)")
        if value in (lo, hi) and user is not None:
            # a start on a bound (e.g. a sheet resistance of 0 with bounds (0, 200)) gives the
            # optimiser a one-sided, often degenerate Jacobian: start in the middle instead
            value = math.sqrt(lo * hi) if (log and lo > 0) else 0.5 * (lo + hi)
        scale = 1.0
        if not log:
            scale = abs(value) if value != 0 else (hi - lo) / 10.0
        out.append(FreeParameter(name, effect, key, float(value), float(lo), float(hi), log, scale))
    if bounds:
        raise ParameterError(f"bounds given for parameters that are not free: {', '.join(bounds)}")
    return out


def apply_values(params: ActuatorParameters, free: list[FreeParameter], values: Sequence[float]) -> ActuatorParameters:
    """``params`` with each free parameter set to its value (SI)."""
    flat = {f.key: v for f, v in zip(free, values) if f.effect is None}
    p = params.replace(**flat) if flat else params
    by_effect: dict[str, dict[str, float]] = {}
    for f, v in zip(free, values):
        if f.effect is not None:
            by_effect.setdefault(f.effect, {})[f.key] = v
    for eff, vals in by_effect.items():
        p = p.with_effect_parameters(eff, **vals)
    return p
