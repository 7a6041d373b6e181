"""Synthetic measurements with a hidden effect: test data for ``compare`` and ``diagnose``.

:func:`make_measurement` plays the bench: it draws one sample around nominal parameters,
switches one physical effect on (or an "outside" structure that no built-in effect
describes), drives it with a square wave after a rest period, simulates it with a finer,
independent discretisation than the one a fit uses, and adds measured-style noise::

    from pyactuator import preset
    from pyactuator.inference.synthetic import make_measurement
    meas = make_measurement(preset("paper-9375x2000x200"), hidden_effect="leakage", seed=3)
    meas.to_csv("leaky.csv")         # then: pyactuator diagnose leaky.csv --preset ...

What it does, step by step (each choice is one a real bench makes too):

* **Sample scatter.**  R (``through_resistance_ohm``), C (``capacitance_F``) and alpha
  (``strain_to_charge_m3_C``) are multiplied by independent log-normal factors
  exp(N(0, ``scatter``)) drawn from ``seed``: the nominal parameters are a starting point,
  never the truth.  The truth is recorded in the measurement's metadata
  (``true_<key>``, ``hidden_effect``, ``hidden_<param>``).
* **Hidden effect.**  A registered effect (``pyactuator.model.effects.registry()``) is added
  to the model with its example values (``Effect.example_values(params)``, chosen by each
  effect to be clearly detectable at the default noise, yet of realistic size;
  :func:`example_effect_values` lists them) or ``effect_values``.  The
  names of :data:`OUTSIDE_STRUCTURES` add structure that no built-in effect describes:
  ``displacement_drift`` (a slow thermal creep of the displacement baseline,
  D (1 - exp(-t / tau)), common to every displacement channel) and
  ``current_disturbance`` (a periodic pick-up in the current, A sin(2 pi f t), at a
  frequency unrelated to the drive).
* **Drive.**  0 V for ``rest_s``, then a square wave of ``amplitude_V`` (+A first) at
  ``frequency_Hz``, sampled at ``sample_rate_Hz``.  The simulator is driven by exactly
  the sampled voltage, linear between samples (the instrument's DAC updates at the sample
  rate), which is also how a fit reads a measured drive: the drive is not a source of
  model error.
* **Simulation.**  ``cells`` cells (default 40, four times the N = 10 of a fit), cell-
  centred ladder, with the native exact solver (linear dynamics, ``large_deflection``
  included); a non-linear effect (``nonlinear_capacitance``) is integrated by
  :class:`pyactuator.solvers.nonlinear.NonlinearSolver` with at most :data:`NONLINEAR_MAX_CELLS`
  cells (cost) on an equivalent drive with the collinear samples removed
  (:func:`pyactuator.inference.compare.simplified_drive`: the same function, far fewer
  integrator restarts).
* **Noise.**  White Gaussian noise of the standard deviations in ``noise`` (keys
  ``current_A``, ``tip_displacement_m``; the latter also applies to the
  ``displacement_m@X`` columns of ``displacement_at_m``), from the same seed (or
  ``noise_seed``).

:func:`make_measurements` makes several records of the *same* sample (one scatter draw)
at several amplitudes, each with its own noise, e.g. the multi-amplitude case where a
non-linear capacitance shows only across files.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.io.measurement import Measurement
from pyactuator.model.parameters import ActuatorParameters

__all__ = ["make_measurement", "make_measurements", "sample_parameters", "square_drive",
           "example_effect_values", "OUTSIDE_STRUCTURES", "DEFAULT_NOISE", "hidden_choices"]

#: Default noise of the synthetic bench: 5 uA on the current, 0.3 um on the displacements.
DEFAULT_NOISE: dict[str, float] = {"current_A": 5e-6, "tip_displacement_m": 0.3e-6}

#: Structures no built-in effect describes (for the negative test of diagnose), with their
#: default parameters: drift amplitude [m] and time constant [s]; disturbance amplitude [A]
#: and frequency [Hz].
OUTSIDE_STRUCTURES: dict[str, dict[str, float]] = {
    "displacement_drift": {"drift_m": 8e-6, "drift_time_s": 15.0},
    "current_disturbance": {"disturbance_A": 25e-6, "disturbance_frequency_Hz": 0.35},
}


def _builtin_names() -> list[str]:
    from pyactuator.model.effects import registry

    return sorted(registry())


def example_effect_values(params: ActuatorParameters) -> dict[str, dict[str, float]]:
    """Every registered effect's example ("truth") values for the sample ``params``.

    ``{effect: {parameter: value}}`` from each effect's ``example_values(params)``: what
    :func:`sample_parameters` hides unless ``effect_values`` says otherwise.
    """
    from pyactuator.model.effects import registry

    return {name: dict(cls().example_values(params)) for name, cls in registry().items()}


def hidden_choices() -> list[str]:
    """Names accepted as ``hidden_effect``: every registered effect and every outside structure."""
    return _builtin_names() + sorted(OUTSIDE_STRUCTURES)


def square_drive(amplitude_V: float, frequency_Hz: float, duration_s: float, sample_rate_Hz: float,
                 rest_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times [s] and sampled voltage [V]: 0 V until ``rest_s``, then +A, -A, ... half periods.

    The level changes between the last sample of a half period and the first sample at or
    after the switch instant (the drive is read linearly between samples).
    """
    if not (math.isfinite(sample_rate_Hz) and sample_rate_Hz > 0):
        raise ParameterError(f"sample_rate_Hz = {sample_rate_Hz!r}: must be a finite number > 0")
    if not (math.isfinite(frequency_Hz) and frequency_Hz > 0):
        raise ParameterError(f"frequency_Hz = {frequency_Hz!r}: must be a finite number > 0")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ParameterError(f"duration_s = {duration_s!r}: must be a finite number > 0")
    if not (math.isfinite(rest_s) and 0 <= rest_s < duration_s):
        raise ParameterError(f"rest_s = {rest_s!r}: must be in [0, duration_s = {duration_s!r})")
    dt = 1.0 / sample_rate_Hz
    n = int(round(duration_s / dt))
    if n < 10:
        raise ParameterError(f"{n + 1} samples (duration {duration_s!r} s at {sample_rate_Hz!r} Hz): need >= 11")
    t = np.arange(n + 1) * dt
    k = np.arange(n + 1)
    k0 = int(math.ceil(rest_s / dt - 1e-9))            # first sample of the drive
    tau = (k - k0) * dt                                 # time since the drive started (at a sample)
    half = np.floor(tau * 2.0 * frequency_Hz + 1e-9)
    V = np.where(k >= k0, amplitude_V * np.where(half % 2 == 0, 1.0, -1.0), 0.0)
    if k0 == 0:
        V[0] = 0.0                                      # from rest: the first sample is 0 V
    return t, V


def sample_parameters(params: ActuatorParameters, hidden_effect: str | Sequence[str] | None = None,
                      effect_values: Mapping[str, float] | None = None, scatter: float = 0.05,
                      seed: int | None = 0) -> tuple[ActuatorParameters, dict[str, float]]:
    """One sample: scattered R, C, alpha and the hidden effect's values.

    Returns ``(true_params, values)``: ``true_params`` carries the built-in effect's values in
    ``params.effects`` (so ``ActuatorModel(true_params, (hidden_effect,))`` is the truth),
    ``values`` the effect's (or outside structure's) parameter values (``effect.param`` keys
    for several effects).
    """
    if not (math.isfinite(scatter) and scatter >= 0):
        raise ParameterError(f"scatter = {scatter!r}: must be a finite relative sigma >= 0")
    rng = np.random.default_rng(seed)
    factors = np.exp(rng.normal(0.0, scatter, 3)) if scatter > 0 else np.ones(3)
    f = params.flat()
    p = params.replace(through_resistance_ohm=f["through_resistance_ohm"] * factors[0],
                       capacitance_F=f["capacitance_F"] * factors[1],
                       strain_to_charge_m3_C=f["strain_to_charge_m3_C"] * factors[2])
    values: dict[str, float] = {}
    if hidden_effect is None:
        return p, values
    if not isinstance(hidden_effect, str):
        # several effects at once: effect_values maps each name to its values
        names = list(hidden_effect)
        given = dict(effect_values or {})
        unknown = set(given) - set(names)
        if unknown:
            raise ParameterError(f"effect_values: {sorted(unknown)} are not among the hidden effects {names}")
        for name in names:
            if name in OUTSIDE_STRUCTURES:
                raise ParameterError(f"hidden_effect {name!r}: an outside structure cannot be combined with others")
            sub, vals = sample_parameters(p, name, given.get(name), 0.0, None)
            p = sub
            values.update({f"{name}.{q}": v for q, v in vals.items()})
        return p, values
    if hidden_effect in OUTSIDE_STRUCTURES:
        values = dict(OUTSIDE_STRUCTURES[hidden_effect])
        unknown = set(effect_values or {}) - set(values)
        if unknown:
            raise ParameterError(f"effect_values for {hidden_effect!r}: unknown key(s) {sorted(unknown)}; "
                                 f"allowed: {', '.join(values)}")
        values.update({k: float(v) for k, v in (effect_values or {}).items()})
        return p, values
    from pyactuator.model.effects import get_effect

    eff = get_effect(hidden_effect)       # unknown names list what exists
    values = dict(eff.example_values(p))
    values.update({k: float(v) for k, v in (effect_values or {}).items()})
    known = {q.name for q in eff.parameters}
    unknown = set(values) - known
    if unknown:
        raise ParameterError(f"effect_values for {hidden_effect!r}: unknown key(s) {sorted(unknown)}; "
                             f"allowed: {', '.join(sorted(known)) or 'none (the effect has no parameters)'}")
    if values:
        p = p.with_effect_parameters(hidden_effect, **values)
    return p, values


#: Cells of the simulator for a non-linear hidden effect (at most): the stiff integration of
#: :class:`pyactuator.solvers.nonlinear.NonlinearSolver` costs 0.5 s at N = 20 and 13 s at N = 40
#: (30 s at 100 Hz, measured); a sample without sheet resistance has identical cells, so
#: its electrical response does not depend on N.
NONLINEAR_MAX_CELLS = 20
#: Tolerances of the non-linear simulator for synthetic truth (relative error ~1e-10 of the
#: peak against rtol = 1e-8, far below any noise).
TRUTH_NONLINEAR_OPTIONS = {"rtol": 1e-7, "window_steps": 5}


def _simulate_truth(true_params: ActuatorParameters, effects: tuple, t: np.ndarray, V: np.ndarray,
                    cells: int, displacement_at_m: Sequence[float]) -> dict[str, np.ndarray]:
    from pyactuator.inference.compare import simplified_drive
    from pyactuator.model.actuator import ActuatorModel

    model = ActuatorModel(true_params, tuple(effects))
    wave = simplified_drive(t, V)
    fields = bool(displacement_at_m)
    from pyactuator.solvers import make_solver

    if model.has_linear_dynamics:
        solver = make_solver(model, cells)
    else:
        solver = make_solver(model, min(cells, NONLINEAR_MAX_CELLS), options=TRUTH_NONLINEAR_OPTIONS)
    sol = solver.solve(wave, t, fields=fields)
    out = {"current_A": np.array(sol.current_A), "tip_displacement_m": np.array(sol.tip_displacement_m)}
    for x in displacement_at_m:
        out[f"@{float(x)!r}"] = np.array(sol.displacement_at(float(x)))
    return out


def make_measurement(params: ActuatorParameters, hidden_effect: str | Sequence[str] | None = None,
                     effect_values: Mapping[str, float] | None = None, amplitude_V: float = 1.5,
                     frequency_Hz: float = 0.1, duration_s: float = 30.0, sample_rate_Hz: float = 100.0,
                     rest_s: float = 2.0, cells: int = 40, noise: Mapping[str, float] | None = None,
                     scatter: float = 0.05, seed: int | None = 0, *, noise_seed: int | None = None,
                     displacement_at_m: Sequence[float] = ()) -> Measurement:
    """A synthetic bench record of one sample with a hidden effect (see the module docstring).

    Parameters
    ----------
    params : nominal parameters (e.g. a preset); R, C and alpha are scattered around them.
    hidden_effect : None (control), a registered effect name, an outside structure
        (:data:`OUTSIDE_STRUCTURES`), or a sequence of registered effect names (several at once).
    effect_values : the hidden effect's parameter values (default: its ``example_values``);
        for a sequence of effects, ``{effect: {param: value}}``.
    amplitude_V, frequency_Hz : square drive (+A first) [V], [Hz].
    duration_s, sample_rate_Hz : record length [s] and sampling [Hz].
    rest_s : 0 V before the drive starts [s].
    cells : cells of the simulator (default 40, finer than a fit's 10).
    noise : white-noise sigma per channel, ``{"current_A": A, "tip_displacement_m": m}``
        (default :data:`DEFAULT_NOISE`; a missing key means no noise on that channel).
    scatter : relative log-normal sigma of R, C, alpha around ``params``.
    seed : seeds the scatter (and the noise unless ``noise_seed`` is given).
    displacement_at_m : positions X [m] of extra ``displacement_m@X`` columns.
    """
    if cells < 1:
        raise ParameterError(f"cells = {cells!r}: must be >= 1")
    true_params, values = sample_parameters(params, hidden_effect, effect_values, scatter, seed)
    t, V = square_drive(amplitude_V, frequency_Hz, duration_s, sample_rate_Hz, rest_s)
    if hidden_effect is None or (isinstance(hidden_effect, str) and hidden_effect in OUTSIDE_STRUCTURES):
        builtin: tuple = ()
    elif isinstance(hidden_effect, str):
        builtin = (hidden_effect,)
    else:
        builtin = tuple(hidden_effect)
    out = _simulate_truth(true_params, builtin, t, V, cells, displacement_at_m)
    disp = {float(x): out[f"@{float(x)!r}"] for x in displacement_at_m}
    if hidden_effect == "displacement_drift":
        creep = values["drift_m"] * (1.0 - np.exp(-t / values["drift_time_s"]))
        out["tip_displacement_m"] = out["tip_displacement_m"] + creep
        L = true_params.geometry.length_m
        disp = {x: v + creep * (x / L) ** 2 for x, v in disp.items()}
    elif hidden_effect == "current_disturbance":
        out["current_A"] = out["current_A"] + values["disturbance_A"] * np.sin(
            2 * math.pi * values["disturbance_frequency_Hz"] * t)
    sig = dict(DEFAULT_NOISE if noise is None else noise)
    unknown = set(sig) - {"current_A", "tip_displacement_m"}
    if unknown:
        raise ParameterError(f"noise: unknown key(s) {sorted(unknown)}; allowed: current_A, tip_displacement_m")
    rng = np.random.default_rng(seed if noise_seed is None else noise_seed)
    # draw in a fixed order so that a given seed gives the same noise whatever is asked
    e_i = rng.normal(0.0, 1.0, t.size)
    e_v = rng.normal(0.0, 1.0, t.size)
    current = out["current_A"] + sig.get("current_A", 0.0) * e_i
    tip = out["tip_displacement_m"] + sig.get("tip_displacement_m", 0.0) * e_v
    disp = {x: v + sig.get("tip_displacement_m", 0.0) * rng.normal(0.0, 1.0, t.size) for x, v in disp.items()}
    hidden_text = "none"
    if hidden_effect:
        hidden_text = hidden_effect if isinstance(hidden_effect, str) else "+".join(hidden_effect)
    meta = {"source": "pyactuator.inference.synthetic.make_measurement", "hidden_effect": hidden_text,
            "seed": str(seed), "cells": str(cells), "scatter": repr(scatter),
            "amplitude_V": repr(amplitude_V), "frequency_Hz": repr(frequency_Hz), "rest_s": repr(rest_s),
            "length_m": repr(true_params.geometry.length_m),
            "noise": ", ".join(f"{k} {v:g}" for k, v in sig.items())}
    for k in ("through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"):
        meta[f"true_{k}"] = repr(true_params.flat()[k])
    for k, v in values.items():
        meta[f"hidden_{k}"] = repr(float(v))
    return Measurement(t, V, current, tip, disp, meta, [], "")


def make_measurements(params: ActuatorParameters, amplitudes_V: Sequence[float] = (0.5, 1.0, 1.5),
                      hidden_effect: str | None = None, seed: int | None = 0, **kwargs) -> list[Measurement]:
    """Records of the same sample (one scatter draw from ``seed``) at several amplitudes.

    Each record gets its own noise (noise seed ``seed * 1000 + k`` for the k-th amplitude,
    or ``k`` when ``seed`` is None); ``kwargs`` go to :func:`make_measurement`.
    """
    if "noise_seed" in kwargs or "amplitude_V" in kwargs:
        raise ParameterError("make_measurements: give amplitudes_V (and seed), not amplitude_V / noise_seed")
    out = []
    for k, a in enumerate(amplitudes_V):
        m = make_measurement(params, hidden_effect, amplitude_V=float(a), seed=seed,
                             noise_seed=(k if seed is None else seed * 1000 + k), **kwargs)
        m.source = f"synthetic {m.meta['hidden_effect']} {float(a):g} V"
        out.append(m)
    return out
