"""Least-squares fit of the full model to measurements (current and displacements).

:func:`fit_model` adjusts chosen parameters of an :class:`~pyactuator.model.actuator.ActuatorModel`
so that the native solver's clamp current and tip (and ``displacement_m@X``)
displacement match one or several measurements at once::

    from pyactuator.io.measurement import read_measurement
    from pyactuator.inference.fit import fit_model
    res = fit_model([read_measurement("run1.csv")], ActuatorModel(preset("paper-9375x2000x200")),
                    free=["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"])
    print(res.summary()); res.save_params("fitted.toml"); res.plot("fit.png")

How it works (each choice is documented where it is made):

* Model: ``NativeSolver(model.with_params(p).discretise(cells)).response(meas.drive(),
  meas.t_s, ...)`` for every measurement, one discretisation per parameter vector (a model
  with non-linear effects uses :class:`pyactuator.solvers.nonlinear.NonlinearSolver`, same API,
  slower).
* Initial state and drive: the actuator is at rest at t = 0 of each file, whose time
  axis is used as is (a file starting later has its first voltage held from t = 0; a
  non-zero first voltage is a step from 0 V at t = 0; negative times are refused).  The
  drive is the measured voltage, linear between samples: a square wave that switches inside a sample
  interval dt is read as a ramp over that interval, centred half a sample from the true
  switch when the source switches at a sample instant.  That shifts the fitted R, C and
  alpha by a relative amount of order dt / (R C) (measured: 0.2-0.6 % for dt = 10 ms and
  R C = 1.35 s, 0.05 % for dt = 1 ms); sample faster, or record the drive's switch
  instants, when that matters.
* Residuals: (model - data) / sigma for every finite sample of every channel of every
  measurement, jointly; NaN samples are skipped.  sigma is each channel's noise,
  given in ``weights`` or estimated from the data by
  :func:`pyactuator.inference.identify.noise_sigma` (robust MAD of second differences), floored at
  1e-9 of the channel's range so that noise-free synthetic data stay usable.
* Parameters: fitted as x = ln(p / p_start) (log space), with default bounds
  [1e-3, 1e3] x p_start, intersected with an effect parameter's own [lower, upper];
  an effect parameter with ``log_scale=False``, or a parameter given bounds that include
  0, is fitted linearly, x = (p - p_start) / scale.  ``bounds={name: (lo, hi)}``
  overrides the defaults; a start of 0 or inf (sheet resistance, leakage) needs either
  ``start`` or such bounds, and a start that lies on a given bound is moved to the
  middle of the bounds (geometric middle in log space).
* Optimiser: :func:`scipy.optimize.least_squares` (trust-region reflective) with a
  forward-difference Jacobian in x (step ``diff_step``, relative for log parameters).
  The strain-to-charge ratio alpha enters a linear model as a pure scale factor of every
  displacement, so its Jacobian column is exact and costs no model evaluation.
* Uncertainties: covariance (J^T J)^-1 s^2 with s^2 = chi^2 / (n - k) the reduced
  chi-square, from the SVD of J; standard uncertainties sigma_p = p sigma_x (log) and the
  correlation matrix.  Warnings: relative uncertainty above 50 %, |correlation| above
  0.995, a rank-deficient or ill-conditioned Jacobian (condition number above 1e8);
  parameters that end at a bound are flagged.
* Goodness: ``nrmse[channel]`` = RMS residual / measured range (over all measurements);
  ``bic`` = -2 ln L + k ln n with the Gaussian likelihood of the weighted residuals at
  the estimated (fixed) noise: -2 ln L = chi^2 + sum ln(2 pi sigma_i^2).  Differences of
  BIC between models fitted to the same data are what matter.
* Stopping: ``status`` is "converged", "max_nfev" (the budget of model evaluations ran
  out), "interrupted" (KeyboardInterrupt in the objective or the progress callback:
  Ctrl-C) or "failed"; the best point found is always returned, never garbage.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from pyactuator.errors import (
    FitError,
    MeasurementError,
    ParameterError,
    SimulationError,
)
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import _RULES, ActuatorParameters, save_parameters

__all__ = ["fit_model", "FitResult", "FreeParameter", "DEFAULT_BOUND_FACTOR", "channel_label"]

#: Default bounds of a log-space parameter: [start / factor, start * factor].
DEFAULT_BOUND_FACTOR = 1e3
#: Warn when a parameter's relative standard uncertainty exceeds this.
RELATIVE_UNCERTAINTY_WARNING = 0.5
#: Warn when two parameters' |correlation| exceeds this.
CORRELATION_WARNING = 0.995
#: Warn when the Jacobian's condition number exceeds this.
CONDITION_WARNING = 1e8

_ALPHA = "strain_to_charge_m3_C"


def channel_label(name: str) -> str:
    """The short channel name used in ``nrmse`` ("current", "tip_displacement", "displacement@X")."""
    if name == "current_A":
        return "current"
    if name == "tip_displacement_m":
        return "tip_displacement"
    if name.startswith("displacement_m@"):
        return "displacement@" + name.split("@", 1)[1]
    return name


class _Budget(Exception):
    """Raised inside the objective when the evaluation budget is spent."""


# ===================================================================== free parameters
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


def _resolve_free(model: ActuatorModel, free: Sequence[str], bounds: Mapping | None,
                  start: Mapping | None) -> list[FreeParameter]:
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
                raise ParameterError(f"free parameter {name!r}: unknown{' (did you mean ' + close[0] + '?)' if close else ''}; "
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
                raise ParameterError(f"bounds[{name!r}] = {user!r}: lower must be < upper")
        else:
            lo, hi = None, None
        if log and (lo is not None and lo <= 0):
            log = False
        if log and not (0 < value < math.inf):
            if lo is not None and 0 < lo and hi < math.inf:
                value = math.sqrt(lo * hi)
            else:
                raise FitError(f"free parameter {name!r} starts at {value!r}, which log-space fitting cannot use: "
                               "give a finite positive start (start={...}, or --set KEY=VALUE) or finite bounds > 0")
        if not math.isfinite(value):
            raise FitError(f"free parameter {name!r} starts at {value!r}: give a finite start")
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
            raise FitError(f"free parameter {name!r}: start {value!r} is outside its bounds [{lo!r}, {hi!r}]")
        if value in (lo, hi) and user is not None:
            # a start on a bound (e.g. a sheet resistance of 0 with bounds (0, 200)) gives the
            # optimiser a one-sided, often degenerate Jacobian: start in the middle instead
            value = math.sqrt(lo * hi) if (log and lo > 0) else 0.5 * (lo + hi)
        scale = 1.0
        if not log:
            scale = abs(value) if value != 0 else (hi - lo) / 10.0
        out.append(FreeParameter(name, effect, key, float(value), float(lo), float(hi), log, scale))
    if not out:
        raise ParameterError("no free parameter given (e.g. free=['through_resistance_ohm', 'capacitance_F'])")
    if bounds:
        raise ParameterError(f"bounds given for parameters that are not free: {', '.join(bounds)}")
    return out


def _apply(params: ActuatorParameters, free: list[FreeParameter], values: Sequence[float]) -> ActuatorParameters:
    flat = {f.key: v for f, v in zip(free, values) if f.effect is None}
    p = params.replace(**flat) if flat else params
    by_effect: dict[str, dict[str, float]] = {}
    for f, v in zip(free, values):
        if f.effect is not None:
            by_effect.setdefault(f.effect, {})[f.key] = v
    for eff, vals in by_effect.items():
        p = p.with_effect_parameters(eff, **vals)
    return p


# ===================================================================== result
@dataclass
class FitResult:
    """Outcome of :func:`fit_model`; see the module docstring for the definitions.

    ``values`` / ``uncertainties`` map each free parameter to its fitted value and
    standard uncertainty (SI, inf when not identifiable); ``correlation`` is the k x k
    matrix in the order of ``free``; ``residuals[m][channel]`` is model - data (NaN
    where the measurement has no sample), ``model_outputs[m][channel]`` the model.
    """

    model: ActuatorModel
    free: list[str]
    values: dict[str, float]
    uncertainties: dict[str, float]
    correlation: np.ndarray
    start: dict[str, float]
    bounds: dict[str, tuple[float, float]]
    cost: float
    chi2_reduced: float
    n_residuals: int
    nfev: int
    njev: int
    status: str
    message: str
    warnings: list[str]
    at_bound: dict[str, str]
    nrmse: dict[str, float]
    bic: float
    noise_sigma: list[dict[str, float]]
    residuals: list[dict[str, np.ndarray]]
    model_outputs: list[dict[str, np.ndarray]]
    elapsed_s: float
    cells: int
    layout: str
    condition_number: float
    measurements: list[Measurement] = field(default_factory=list, repr=False)

    @property
    def params(self) -> ActuatorParameters:
        """The fitted parameter set (start parameters with the fitted values)."""
        return self.model.params

    @property
    def success(self) -> bool:
        """True when the optimiser converged."""
        return self.status == "converged"

    def save_params(self, path: str | Path) -> Path:
        """Write the fitted parameters as TOML (readable by ``pyactuator simulate --params``)."""
        return save_parameters(self.params, path)

    def to_dict(self) -> dict:
        """JSON-ready summary (inf / NaN written as null)."""
        from pyactuator.inference.identify import _jsonable

        return _jsonable({
            "fitted": self.values,
            "uncertainty": self.uncertainties,
            "correlation": {"names": self.free, "matrix": self.correlation},
            "start": self.start,
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "at_bound": self.at_bound,
            "nrmse": self.nrmse,
            "bic": self.bic,
            "cost": self.cost,
            "chi2_reduced": self.chi2_reduced,
            "n_residuals": self.n_residuals,
            "nfev": self.nfev,
            "njev": self.njev,
            "status": self.status,
            "success": self.success,
            "message": self.message,
            "warnings": self.warnings,
            "condition_number": self.condition_number,
            "noise_sigma": self.noise_sigma,
            "elapsed_s": self.elapsed_s,
            "cells": self.cells,
            "layout": self.layout,
            "effects": self.model.effect_names,
            "coupling": self.model.coupling,
            "measurements": [m.source or f"measurement {k}" for k, m in enumerate(self.measurements)],
            "parameters": self.params.flat(),
        })

    def summary(self) -> str:
        """Human-readable report: values, uncertainties, correlations, fit quality, warnings."""
        lines = [f"fit of {len(self.measurements)} measurement(s), {self.n_residuals} residuals, model "
                 f"{self.cells} cells ({', '.join(self.model.effect_names) or 'no effects'}): {self.status} "
                 f"after {self.nfev} model evaluations, {self.elapsed_s:.3g} s",
                 f"  {'parameter':34s} {'start':>12s} {'fitted':>14s} {'uncertainty':>12s}"]
        for n in self.free:
            v, u = self.values[n], self.uncertainties[n]
            rel = f"({100 * u / abs(v):.2g} %)" if v and math.isfinite(u) else ""
            flag = f"  at {self.at_bound[n]} bound" if n in self.at_bound else ""
            lines.append(f"  {n:34s} {self.start[n]:12.5g} {v:14.6g} {u:12.3g} {rel}{flag}")
        if len(self.free) > 1:
            lines.append("  correlation: " + "; ".join(
                f"{a}/{b} {self.correlation[i, j]:+.3f}" for i, a in enumerate(self.free)
                for j, b in enumerate(self.free) if j > i))
        lines.append("  NRMSE: " + ", ".join(f"{k} {v:.3g}" for k, v in self.nrmse.items())
                     + f"; reduced chi^2 {self.chi2_reduced:.4g}; BIC {self.bic:.6g}")
        if self.message:
            lines.append(f"  optimiser: {self.message}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def plot(self, path: str | Path | None = None):
        """Model against measurement with residual panels (one column per measurement)."""
        from pyactuator.plotting import pyplot, save_figure

        plt = pyplot()
        chans = []
        for r in self.residuals:
            for c in r:
                if c not in chans:
                    chans.append(c)
        ncol = max(len(self.measurements), 1)
        nrow = 2 * max(len(chans), 1)
        ratios = [2, 1] * max(len(chans), 1)
        fig, axes = plt.subplots(nrow, ncol, figsize=(6.5 * ncol, 2.0 * nrow), sharex="col", squeeze=False,
                                 gridspec_kw={"height_ratios": ratios})
        scale = {"current_A": (1e3, "mA"), "tip_displacement_m": (1e6, "um")}
        rscale = {"current_A": (1e6, "uA")}
        for j, m in enumerate(self.measurements):
            for i, c in enumerate(chans):
                ax, axr = axes[2 * i, j], axes[2 * i + 1, j]
                s, unit = scale.get(c, (1e6, "um"))
                rs, runit = rscale.get(c, (s, unit))
                if c in self.residuals[j]:
                    data = self.model_outputs[j][c] - self.residuals[j][c]
                    ax.plot(m.t_s, data * s, ".", ms=1.5, color="0.55", label="measured")
                    ax.plot(m.t_s, self.model_outputs[j][c] * s, "-", lw=1, color="C3", label="fitted model")
                    axr.plot(m.t_s, self.residuals[j][c] * rs, ".", ms=1.5, color="C0")
                ax.set_ylabel(f"{channel_label(c)} [{unit}]")
                axr.set_ylabel(f"resid. [{runit}]")
                ax.grid(True, alpha=0.3)
                axr.grid(True, alpha=0.3)
                if i == 0:
                    ax.set_title(Path(m.source).name if m.source else f"measurement {j}", fontsize=9)
                    ax.legend(loc="best", fontsize=7)
            axes[-1, j].set_xlabel("time [s]")
        fig.suptitle(", ".join(f"{n} = {self.values[n]:.4g}" for n in self.free) + f"  ({self.status})", fontsize=9)
        fig.tight_layout()
        if path is not None:
            save_figure(fig, path)
        return axes


# ===================================================================== the fit
def fit_model(measurements: Measurement | Sequence[Measurement], model: ActuatorModel | ActuatorParameters,
              free: Sequence[str] | str, cells: int = 10, weights: Mapping | Sequence[Mapping] | None = None,
              bounds: Mapping[str, tuple[float, float]] | None = None,
              progress: Callable[[dict], Any] | None = None, max_nfev: int = 500, *,
              start: Mapping[str, float] | None = None, channels: Sequence[str] | None = None,
              layout: str = "centred", diff_step: float = 1e-6, ftol: float = 1e-10,
              xtol: float = 1e-10, solver_options: Mapping[str, Any] | None = None) -> FitResult:
    """Fit ``free`` parameters of ``model`` to ``measurements`` jointly (see the module docstring).

    Parameters
    ----------
    measurements : one :class:`Measurement` or a list (fitted together).
    model : :class:`ActuatorModel` (or an :class:`ActuatorParameters`, no effects); its
        parameters are the start values.
    free : parameter names: flat keys of :class:`ActuatorParameters` or ``effect.param``
        for an effect of the model (a comma-separated string is accepted).
    cells : finite-difference cells N of the model.
    weights : noise standard deviation of each channel, ``{"current_A": sigma [A],
        "tip_displacement_m": sigma [m], "displacement_m@X": ...}``, for every
        measurement, or a list of such dicts, one per measurement; each residual is
        divided by its sigma.  Missing channels are estimated from the data.
    bounds : ``{name: (lower, upper)}`` in SI, overriding the defaults.
    progress : called after every model evaluation with a dict (``nfev``, ``cost``,
        ``best_cost``, ``values``, ``elapsed_s``); raising KeyboardInterrupt in it stops
        the fit with status "interrupted".
    max_nfev : budget of model evaluations (Jacobian columns included).
    start : ``{name: value}`` start values overriding the model's.
    channels : which channels to fit (default every one present: ``current_A``,
        ``tip_displacement_m``, ``displacement_m@X``).
    layout : ladder layout of the model.
    diff_step : finite-difference step in x (relative change for log parameters).
    ftol, xtol : tolerances of :func:`scipy.optimize.least_squares`.
    solver_options : keyword arguments for the non-linear solver
        (:class:`pyactuator.solvers.nonlinear.NonlinearSolver`, e.g. ``rtol``), used when the model
        has non-linear effects; the linear native solver takes none.
    """
    from scipy.optimize import least_squares

    from pyactuator.inference.identify import noise_sigma
    from pyactuator.solvers import make_solver

    t_start = time.perf_counter()
    meas = [measurements] if isinstance(measurements, Measurement) else list(measurements)
    if not meas:
        raise ParameterError("fit_model: no measurement given")
    if isinstance(model, ActuatorParameters):
        model = ActuatorModel(model)
    solver_kwargs = {} if model.is_linear else dict(solver_options or {})
    if isinstance(free, str):
        free = free.split(",")
    fps = _resolve_free(model, list(free), bounds, start)
    names = [f.name for f in fps]
    k = len(fps)
    if isinstance(weights, Mapping) or weights is None:
        weights_list = [dict(weights or {})] * len(meas)
    else:
        weights_list = [dict(w or {}) for w in weights]
        if len(weights_list) != len(meas):
            raise ParameterError(f"weights: {len(weights_list)} dicts for {len(meas)} measurements")

    # ------------------------------------------------------------ data set-up (once)
    setups = []
    setup_notes: list[str] = []
    for j, m in enumerate(meas):
        where = m.source or f"measurement {j}"
        drive = m.drive()
        avail = m.channels()
        use = list(avail) if channels is None else [c for c in channels if c in avail]
        if channels is not None:
            missing = [c for c in channels if c not in avail]
            if missing and len(meas) == 1:
                raise MeasurementError(f"{where}: no data for channel(s) {', '.join(missing)}; present: "
                                       f"{', '.join(avail) or 'none'}")
            if missing:
                setup_notes.append(f"{where} has no {', '.join(missing)}: fitted on {', '.join(use) or 'nothing'}")
        if not use:
            raise MeasurementError(f"{where}: nothing to fit (no current or displacement samples)")
        data, sig, masks = {}, {}, {}
        for c in use:
            y = avail[c]
            ok = np.isfinite(y)
            s = weights_list[j].get(c)
            if s is None:
                s = noise_sigma(y)
                rng = float(np.nanmax(y) - np.nanmin(y))
                floor = 1e-9 * rng if rng > 0 else 1e-30
                s = max(s, floor) if math.isfinite(s) else max(floor, 1e-30)
            elif not (float(s) > 0 and math.isfinite(float(s))):
                raise ParameterError(f"weights[{c!r}] = {s!r}: must be a finite noise sigma > 0")
            data[c], sig[c], masks[c] = y, float(s), ok
        L = model.params.geometry.length_m
        for c in use:
            if c.startswith("displacement_m@"):
                x = float(c.split("@", 1)[1])
                if not 0 <= x <= L * (1 + 1e-9):
                    raise MeasurementError(f"{where}: column {c} is at x = {x!r} m, outside the beam [0, {L!r}] m")
        out_names = []
        if "current_A" in use:
            out_names.append("current_A")
        if "tip_displacement_m" in use:
            out_names.append("tip_displacement_m")
        if any(c.startswith("displacement_m@") for c in use):
            out_names.append("v_m")
        setups.append(dict(meas=m, drive=drive, use=use, data=data, sigma=sig, masks=masks, names=out_names))
    n_res = sum(int(s["masks"][c].sum()) for s in setups for c in s["use"])
    if n_res <= k:
        raise FitError(f"{n_res} data samples for {k} free parameters: not enough to fit")

    lower = np.array([f.to_x(f.lower) for f in fps])
    upper = np.array([f.to_x(f.upper) for f in fps])
    x0 = np.zeros(k) if all(f.log for f in fps) else np.array([f.to_x(f.start) for f in fps])
    # every displacement of the linear model is proportional to alpha (c = kappa_a / q is)
    alpha_idx = next((i for i, f in enumerate(fps) if f.name == _ALPHA and f.log), None) if model.is_linear else None

    state: dict[str, Any] = {"nfev": 0, "njev": 0, "best_cost": math.inf, "best_x": x0.copy(), "best": None, "cache": None,
                             "jac": None, "bad": 0, "budget": max_nfev}

    def values_of(x):
        return [f.from_x(float(v)) for f, v in zip(fps, x)]

    def simulate(x) -> list[dict[str, np.ndarray]] | None:
        """Model outputs on each measurement's samples, or None for an invalid parameter set."""
        if state["nfev"] >= state["budget"]:
            raise _Budget()
        state["nfev"] += 1
        try:
            p = _apply(model.params, fps, values_of(x))
            solver = make_solver(model.with_params(p), cells, layout, options=solver_kwargs)
            outs = []
            for s in setups:
                r = solver.response(s["drive"], s["meas"].t_s, s["names"])
                o = {}
                for c in s["use"]:
                    if c.startswith("displacement_m@"):
                        o[c] = _interp_nodes(r["v_m"], float(c.split("@", 1)[1]), p.geometry.length_m)
                    else:
                        o[c] = r[c][0]
                outs.append(o)
            return outs
        except (ParameterError, SimulationError, np.linalg.LinAlgError, ValueError, FloatingPointError):
            state["bad"] += 1
            return None

    def residual_vector(outs) -> np.ndarray:
        parts = []
        for s, o in zip(setups, outs):
            for c in s["use"]:
                mk = s["masks"][c]
                parts.append((o[c][mk] - s["data"][c][mk]) / s["sigma"][c])
        r = np.concatenate(parts)
        if not np.all(np.isfinite(r)):
            return None
        return r

    def mech_vector(outs) -> np.ndarray:
        """d r / d ln(alpha): every displacement is proportional to alpha, the current is not."""
        parts = []
        for s, o in zip(setups, outs):
            for c in s["use"]:
                mk = s["masks"][c]
                parts.append(np.zeros(int(mk.sum())) if c == "current_A" else o[c][mk] / s["sigma"][c])
        return np.concatenate(parts)

    bad_scale = {"value": None}

    def evaluate(x):
        """(residuals, outputs) at x, with bookkeeping; invalid sets give a large residual."""
        x = np.asarray(x, dtype=float)
        outs = simulate(x)
        r = None if outs is None else residual_vector(outs)
        if r is None:
            big = bad_scale["value"] if bad_scale["value"] is not None else 1e6
            r = np.full(n_res, big)
            outs = None
        cost = 0.5 * float(r @ r)
        if outs is not None and cost < state["best_cost"]:
            state["best_cost"], state["best_x"], state["best"] = cost, x.copy(), (r, outs)
        if progress is not None:
            progress({"nfev": state["nfev"], "cost": cost, "best_cost": state["best_cost"],
                      "values": dict(zip(names, values_of(x))), "elapsed_s": time.perf_counter() - t_start})
        return r, outs

    def evaluate_quiet(x):
        outs = simulate(np.asarray(x, dtype=float))
        return residual_vector(outs), outs

    def fun(x):
        c = state["cache"]
        if c is not None and np.array_equal(c[0], x):
            return c[1]
        r, outs = evaluate(x)
        state["cache"] = (np.array(x, dtype=float), r, outs)
        return r

    def jac(x):
        state["njev"] += 1
        x = np.asarray(x, dtype=float)
        c = state["cache"]
        if c is None or not np.array_equal(c[0], x):
            fun(x)
            c = state["cache"]
        r0, outs0 = c[1], c[2]
        J = np.empty((n_res, k))
        for i in range(k):
            if i == alpha_idx and outs0 is not None:
                J[:, i] = mech_vector(outs0)
                continue
            h = diff_step * max(1.0, abs(x[i]))
            xp = x.copy()
            step = h if x[i] + h <= upper[i] else -h
            xp[i] += step
            rp, outs = evaluate(xp)
            if outs is None:
                xp[i] = x[i] - step
                step = -step
                rp, outs = evaluate(xp)
            J[:, i] = (rp - r0) / step if outs is not None and outs0 is not None else 0.0
        state["jac"] = (x.copy(), J)
        return J

    # ------------------------------------------------------------ run
    status, message = "failed", ""
    r_start, outs_start = evaluate(x0)
    if outs_start is None:
        raise FitError("the model cannot be evaluated at the start parameters "
                       + ", ".join(f"{n} = {v:g}" for n, v in zip(names, values_of(x0))))
    bad_scale["value"] = 1e3 * max(1.0, float(np.sqrt(np.mean(r_start**2))))
    state["cache"] = (x0.copy(), r_start, outs_start)
    try:
        res = least_squares(fun, x0, jac=jac, bounds=(lower, upper), method="trf", x_scale=1.0,
                            ftol=ftol, xtol=xtol, gtol=1e-12, max_nfev=max_nfev)
        message = res.message
        if res.status > 0:
            status = "converged"
        elif res.status == 0:
            status = "max_nfev"
        else:
            status = "failed"
        if 0.5 * float(res.fun @ res.fun) <= state["best_cost"] and res.status >= 0:
            state["best_x"], state["best_cost"] = np.array(res.x), 0.5 * float(res.fun @ res.fun)
    except _Budget:
        status, message = "max_nfev", f"the budget of {max_nfev} model evaluations is spent"
    except KeyboardInterrupt:
        status, message = "interrupted", "interrupted (KeyboardInterrupt): best point so far returned"

    # ------------------------------------------------------------ at the best point
    xb = state["best_x"]
    warnings: list[str] = list(setup_notes)
    if state["bad"]:
        warnings.append(f"{state['bad']} trial parameter set(s) could not be simulated (invalid combination) and "
                        "were rejected")
    state["budget"] = math.inf       # the final evaluations below are always allowed
    if state.get("best") is not None and np.array_equal(state["best_x"], xb):
        rb, outs_b = state["best"]
    else:
        rb, outs_b = evaluate_quiet(xb)
    J = None
    if state["jac"] is not None and np.array_equal(state["jac"][0], xb):
        J = state["jac"][1]
    elif status != "interrupted":
        try:
            state["cache"] = (xb.copy(), rb, outs_b)
            J = jac(xb)
        except KeyboardInterrupt:
            status, message = "interrupted", "interrupted (KeyboardInterrupt) while computing the uncertainties"
    vals = values_of(xb)
    chi2 = float(rb @ rb)
    dof = n_res - k
    chi2_red = chi2 / dof
    unc = {n: math.nan for n in names}
    corr = np.full((k, k), math.nan)
    cond = math.nan
    if J is not None:
        U, S, Vt = np.linalg.svd(J, full_matrices=False)
        cond = float(S[0] / S[-1]) if S[-1] > 0 else math.inf
        tol = S[0] * 1e-12 if S[0] > 0 else 0.0
        good = S > tol
        inv = np.where(good, 1.0 / np.where(good, S, 1.0) ** 2, 0.0)
        cov_x = (Vt.T * inv) @ Vt * chi2_red
        sx = np.sqrt(np.maximum(np.diag(cov_x), 0.0))
        null = Vt[~good]
        for i in range(k):
            if null.size and np.any(np.abs(null[:, i]) > 1e-3):
                sx[i] = math.inf
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov_x / np.outer(sx, sx)
        corr[~np.isfinite(corr)] = math.nan
        np.fill_diagonal(corr, 1.0)
        for i, f in enumerate(fps):
            unc[f.name] = float(abs(f.dvalue_dx(xb[i])) * sx[i])
        if not good.all():
            involved = [names[i] for i in range(k) if np.any(np.abs(null[:, i]) > 1e-3)]
            warnings.append("the Jacobian is rank-deficient: the data carry no information on "
                            + ", ".join(involved) + " (not identifiable)")
        elif cond > CONDITION_WARNING:
            weak = Vt[-1]
            involved = [names[i] for i in np.argsort(-np.abs(weak)) if abs(weak[i]) > 0.2]
            warnings.append(f"the Jacobian is ill-conditioned (condition number {cond:.3g}): "
                            f"poorly determined combination of {', '.join(involved)}")
        for i, n in enumerate(names):
            rel = unc[n] / abs(vals[i]) if vals[i] else math.inf
            if math.isfinite(sx[i]) and rel > RELATIVE_UNCERTAINTY_WARNING:
                warnings.append(f"{n} is not identifiable from these data: relative uncertainty {100 * rel:.3g} % "
                                "(the data barely depend on it)")
        for i in range(k):
            for j in range(i + 1, k):
                if abs(corr[i, j]) > CORRELATION_WARNING:
                    warnings.append(f"{names[i]} and {names[j]} are strongly correlated ({corr[i, j]:+.4f}): only "
                                    "a combination of them is determined")
    else:
        warnings.append("uncertainties not computed (" + ("interrupted" if status == "interrupted" else "no Jacobian")
                        + ")")
    at_bound = {}
    for i, f in enumerate(fps):
        span = upper[i] - lower[i]
        if xb[i] - lower[i] <= 1e-6 * span:
            at_bound[f.name] = "lower"
        elif upper[i] - xb[i] <= 1e-6 * span:
            at_bound[f.name] = "upper"
    for n, side in at_bound.items():
        lo, hi = next((f.lower, f.upper) for f in fps if f.name == n)
        warnings.append(f"{n} ended at its {side} bound ({lo if side == 'lower' else hi:g}): the optimum may lie "
                        "beyond it; widen bounds or check the model")
    if status == "max_nfev":
        warnings.append(f"not converged within {max_nfev} model evaluations: the best point found is returned")
    elif status == "interrupted":
        warnings.append("interrupted: the best point found so far is returned")
    elif status == "failed":
        warnings.append(f"the optimiser failed ({message}): the best point found is returned")

    # goodness of fit
    residuals, model_outs, noise = [], [], []
    sq: dict[str, list] = {}
    rng: dict[str, list] = {}
    log_sig = 0.0
    for s, o in zip(setups, outs_b):
        rr, mo, ns = {}, {}, {}
        for c in s["use"]:
            mk = s["masks"][c]
            d = np.where(mk, o[c] - s["data"][c], np.nan)
            rr[c], mo[c], ns[c] = d, o[c], s["sigma"][c]
            sq.setdefault(c, []).append(d[mk])
            rng.setdefault(c, []).append(s["data"][c][mk])
            log_sig += int(mk.sum()) * math.log(2 * math.pi * s["sigma"][c] ** 2)
        residuals.append(rr)
        model_outs.append(mo)
        noise.append(ns)
    nrmse = {}
    for c in sq:
        d = np.concatenate(sq[c])
        y = np.concatenate(rng[c])
        span = float(y.max() - y.min())
        nrmse[channel_label(c)] = float(np.sqrt(np.mean(d**2)) / span) if span > 0 else math.inf
    bic = chi2 + log_sig + k * math.log(n_res)
    fitted = model.with_params(_apply(model.params, fps, vals))
    return FitResult(
        model=fitted, free=names, values=dict(zip(names, vals)), uncertainties=unc, correlation=corr,
        start={f.name: f.start for f in fps}, bounds={f.name: (f.lower, f.upper) for f in fps},
        cost=0.5 * chi2, chi2_reduced=chi2_red, n_residuals=n_res, nfev=state["nfev"], njev=state["njev"],
        status=status, message=message, warnings=warnings, at_bound=at_bound, nrmse=nrmse, bic=bic,
        noise_sigma=noise, residuals=residuals, model_outputs=model_outs,
        elapsed_s=time.perf_counter() - t_start, cells=cells, layout=layout, condition_number=cond,
        measurements=meas)


def _interp_nodes(v_nodes: np.ndarray, x_m: float, length_m: float) -> np.ndarray:
    """Displacement at ``x_m`` (linear between the beam nodes 0 .. N) from v (N+1, T)."""
    n = v_nodes.shape[0] - 1
    xs = np.linspace(0.0, length_m, n + 1)
    j = min(int(np.searchsorted(xs, x_m, side="right")) - 1, n - 1)
    j = max(j, 0)
    w = (x_m - xs[j]) / (xs[j + 1] - xs[j])
    return (1 - w) * v_nodes[j] + w * v_nodes[j + 1]
