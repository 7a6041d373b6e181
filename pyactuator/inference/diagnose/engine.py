"""The diagnosis engine: baseline, screening and fitting of candidate effects, stepwise.

One :class:`DiagnosisEngine` per diagnosis holds what stays fixed (data, cells, layout,
drive reading, instrument settings) and, once the baseline is fitted, the noise model of
every file and channel (estimated from the data alone, so every fit of the diagnosis is
judged on the same likelihood and their BIC are comparable).
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import threading
import time
from typing import Any, Callable, Sequence

import numpy as np

from pyactuator.errors import FitError, ParameterError, SimulationError
from pyactuator.inference.compare import _as_list, _as_model
from pyactuator.inference.diagnose.candidate_start import BaseProfile, best_start
from pyactuator.inference.diagnose.features import residual_features
from pyactuator.inference.diagnose.instrument_candidates import (
    DRIFT_CANDIDATE,
    INSTRUMENT_CANDIDATES,
    SENSOR_CANDIDATE,
    drift_candidate,
    sensor_lag_candidate,
)
from pyactuator.inference.diagnose.result import CandidateResult, Diagnosis, Step
from pyactuator.inference.diagnose.selection import base_shift, budget_note, decide
from pyactuator.inference.diagnose.thresholds import (
    _ALPHA,
    _C,
    _R,
    BUDGET_CONTINUATIONS,
    CONTINUE_MIN_BIC_GAIN,
    DEFAULT_MAX_NFEV,
    DEFAULT_STEP_CAP,
    DELTA_BIC_THRESHOLD,
    LINEAR_FTOL,
    MAX_RELATIVE_UNCERTAINTY,
    MIN_CONTRIBUTION_SIGMA,
    NONLINEAR_DIFF_STEP,
    NONLINEAR_FTOL,
    REACH_FACTOR,
    REACH_WINDOW,
    SCREEN_MIN_CHI2,
)
from pyactuator.inference.diagnose.verdict import residual_verdict, where_structure_is
from pyactuator.inference.fit import Instrument, fit_model
from pyactuator.model.actuator import ActuatorModel
from pyactuator.solvers import FIT_NONLINEAR_OPTIONS
from pyactuator.solvers.threads import one_blas_thread

__all__ = ["diagnose", "baseline_free", "DiagnosisEngine", "DRIFT_CANDIDATE"]

_FIT_ERRORS = (FitError, SimulationError, ParameterError, np.linalg.LinAlgError, ValueError)


def _not_interrupted(res):
    """``res``, unless its fit was interrupted (Ctrl-C): then the whole diagnosis stops
    (KeyboardInterrupt), since a ranking with one fit cut short is wrong."""
    if res.status == "interrupted":
        raise KeyboardInterrupt("diagnosis interrupted during a fit")
    return res


class DiagnosisEngine:
    """Fits and screens with fixed data, noise models, instrument and evaluation bookkeeping."""

    def __init__(self, meas, cells: int, layout: str, progress, max_nfev: int, channels,
                 drive_hold: str | None, instrument: Instrument, workers: int | str = 1,
                 hard_budget: bool = True):
        self.meas = meas
        self.hard_budget = hard_budget      # False: a fit stopped by its budget goes on (warm start)
        self.workers = workers
        self.cells = cells
        self.layout = layout
        self.progress = progress
        self.max_nfev = max_nfev
        self.channels = channels
        self.drive_hold = drive_hold
        self.instrument = instrument
        self.noise = None             # per file {channel: ARNoise}, set by the baseline fit
        self.delays: tuple[float, ...] = ()
        self.nfev = 0
        self.t0 = time.perf_counter()

    def report(self, **info) -> None:
        """Pass a progress record to the user's callback (with the evaluations so far)."""
        if self.progress is not None:
            info.setdefault("elapsed_s", time.perf_counter() - self.t0)
            info.setdefault("nfev", self.nfev)
            self.progress(info)

    def _options(self, model: ActuatorModel, label: str, reach: tuple[float, float, float] | None = None) -> dict:
        def progress(info):
            self.report(stage="fit", label=label, fit_nfev=info["nfev"], nfev=self.nfev + info["nfev"])

        opts = dict(cells=self.cells, layout=self.layout, channels=self.channels, drive_hold=self.drive_hold,
                    noise=self.noise if self.noise is not None else "auto",
                    progress=progress if self.progress else None, reach=reach)
        if not (model.is_linear and model.has_linear_dynamics):
            opts.update(diff_step=NONLINEAR_DIFF_STEP, ftol=NONLINEAR_FTOL, xtol=NONLINEAR_FTOL,
                        max_nfev=max(20, self.max_nfev // 5), solver_options=FIT_NONLINEAR_OPTIONS)
        else:
            opts.update(ftol=LINEAR_FTOL, xtol=LINEAR_FTOL, max_nfev=self.max_nfev)
        return opts

    def fit(self, model: ActuatorModel, free: list[str], label: str,
            reach: tuple[float, float, float] | None = None):
        """Fit ``free`` (and the instrument nuisances) of ``model``; delays start at the baseline's.

        Without a hard budget, a fit that stops at its evaluation budget while its BIC still
        falls goes on from where it stopped, up to :data:`BUDGET_CONTINUATIONS` times and while
        the budget before lowered the BIC by :data:`CONTINUE_MIN_BIC_GAIN` or more; the
        number of continuations is ``res.continued`` (``res.status`` stays "max_nfev" when
        the last one hit the budget too).  ``reach``: :func:`~pyactuator.inference.fit.fit_model`'s."""
        inst = dataclasses.replace(self.instrument, start_delays=self.delays)
        res = _not_interrupted(fit_model(self.meas, model, free, instrument=inst,
                                         **self._options(model, label, reach)))
        self.nfev += res.nfev
        continued, gain = 0, math.inf         # the first budget's gain is not known: it goes on
        while (res.status == "max_nfev" and not self.hard_budget and continued < BUDGET_CONTINUATIONS
               and gain >= CONTINUE_MIN_BIC_GAIN):
            more = _not_interrupted(fit_model(self.meas, res.model, free, instrument=inst,
                                              **self._options(res.model, f"{label} (continued)", reach)))
            self.nfev += more.nfev
            continued += 1
            gain = res.bic - more.bic
            if not gain > 0:
                break
            res = more
        res.continued = continued
        return res

    def fit_with(self, instrument: Instrument, model: ActuatorModel, free: list[str], label: str):
        """:meth:`fit` with another instrument (the engine's is left as it was)."""
        keep = self.instrument
        self.instrument = instrument
        try:
            return self.fit(model, free, label)
        finally:
            self.instrument = keep

    def at_with(self, instrument: Instrument, model: ActuatorModel):
        """:meth:`at` with another instrument (the engine's is left as it was)."""
        keep = self.instrument
        self.instrument = instrument
        try:
            return self.at(model)
        finally:
            self.instrument = keep

    def at(self, model: ActuatorModel):
        """``model`` evaluated (no physics fitted; offsets profiled, delays at the baseline's)."""
        inst = dataclasses.replace(self.instrument, drive_delay=False, fixed_delays=self.delays, start_delays=())
        opts = self._options(model, "evaluation")
        opts["max_nfev"] = 1
        res = fit_model(self.meas, model, [], instrument=inst, **opts)
        self.nfev += res.nfev
        return _not_interrupted(res)

    def remember(self, fit) -> None:
        """Keep the noise models and drive delays of ``fit`` for the next fits."""
        self.noise = [dict(n) for n in fit.noise]
        self.delays = tuple(f.drive_delay_s for f in fit.instrument)


def whitened_vector(fit) -> np.ndarray:
    """All of a fit's whitened residual, in file and channel order."""
    parts = [np.asarray(v) for w in fit.whitened_residuals for v in w.values()]
    return np.concatenate(parts) if parts else np.zeros(0)


def baseline_free(measurements, model: ActuatorModel) -> list[str]:
    """The baseline's free parameters for these data (rule in the module docstring, point 2).

    The parameters of effects already in the model are *not* included here; :func:`diagnose`
    adds those the data see (screened as the candidates are).
    """
    meas = _as_list(measurements)
    has_i = any("current_A" in m.channels() for m in meas)
    has_v = any(c != "current_A" for m in meas for c in m.channels())
    free = []
    if has_i:
        free += [_R, _C]
    if has_v:
        if not has_i:
            free.append(_R)
        free.append(_ALPHA)
    if not free:
        raise ParameterError("no current or displacement channel in the data: nothing to diagnose")
    return free


def _effect_free(effect) -> list[str]:
    return [f"{effect.name}.{p.name}" for p in effect.parameters]


def _perturbed(effect, spec, value: float) -> float:
    if spec.log_scale:
        v = value * 1.5
        if v > spec.upper:
            v = value / 1.5
        return v
    span = spec.upper - spec.lower
    v = value + 0.1 * span
    if v > spec.upper:
        v = value - 0.1 * span
    return v


def _screen(engine: DiagnosisEngine, base_model: ActuatorModel, base_r: np.ndarray, effect):
    """(visible, fit with the effect on at its start, note, largest |change| of a sample in sigmas)."""
    model_on = base_model.with_effects(effect)
    on = engine.at(model_on)
    r_on = whitened_vector(on)
    d_on = float(np.sum((r_on - base_r) ** 2))
    peak = float(np.max(np.abs(r_on - base_r))) if r_on.size else math.nan
    if d_on >= SCREEN_MIN_CHI2:
        return True, on, "", peak
    start = effect.values(model_on.params)
    biggest = 0.0
    for spec in effect.parameters:
        v = _perturbed(effect, spec, start[spec.name])
        p = model_on.params.with_effect_parameters(effect.name, **{spec.name: v})
        r_p = whitened_vector(engine.at(model_on.with_params(p)))
        biggest = max(biggest, float(np.sum((r_p - r_on) ** 2)))
        if biggest >= SCREEN_MIN_CHI2:
            return True, on, "", peak
    return False, on, (f"the data do not depend on it: switching it on changes chi^2 by {d_on:.2g}, changing its "
                       f"parameters by {biggest:.2g} (< {SCREEN_MIN_CHI2:g})"), peak


def _contribution(engine: DiagnosisEngine, fit, effect) -> float:
    """Largest |model with the effect - same parameters without it| over all samples, in noise sigmas."""
    effects = tuple(e for e in fit.model.effects if e.name != effect.name)
    try:
        off = engine.at(ActuatorModel(fit.model.params, effects, fit.model.coupling))
    except _FIT_ERRORS:
        return math.nan
    r_on, r_off = whitened_vector(fit), whitened_vector(off)
    return float(np.max(np.abs(r_on - r_off))) if r_on.size else math.nan


def _identifiable(fit, names: list[str]) -> tuple[bool, list[str]]:
    notes = []
    for n in names:
        v, u = fit.values[n], fit.uncertainties[n]
        if n in fit.at_bound:
            notes.append(f"{n} at its {fit.at_bound[n]} bound ({v:.4g})")
        elif not math.isfinite(u):
            notes.append(f"{n} not identifiable (infinite uncertainty)")
        elif v == 0 or u > MAX_RELATIVE_UNCERTAINTY * abs(v):
            notes.append(f"{n} = {v:.4g} +/- {u:.2g}: not determined by the data")
    if any("rank-deficient" in w and any(n in w for n in names) for w in fit.warnings):
        notes.append("rank-deficient Jacobian")
    return not notes, notes


def _unresolvable(fit, effect, sample_interval_s: float) -> str | None:
    """Why a fitted effect is a recording artefact rather than physics, or None.

    A time constant of the effect (a parameter named ``*_time_s``) shorter than the
    sampling interval cannot be told from the sensor's bandwidth or the drive's timing."""
    for spec in effect.parameters:
        if spec.name.endswith("_time_s"):
            value = fit.values.get(f"{effect.name}.{spec.name}", math.nan)
            if value < sample_interval_s:
                return (f"not resolvable at this sampling rate: sensor or timing ({spec.name} = {value * 1e3:.3g} ms "
                        f"< the sampling interval {sample_interval_s * 1e3:.3g} ms)")
    return None


def _invisible(name, eff, base_fit, on, note, peak, nfev, t0) -> CandidateResult:
    start = eff.values(on.params)
    fitted = dict(base_fit.values)
    fitted.update({f"{name}.{k}": v for k, v in start.items()})
    unc = dict(base_fit.uncertainties)
    unc.update({f"{name}.{k}": math.inf for k in start})
    n = on.n_residuals
    bic = on.bic + (base_fit.n_fitted - on.n_fitted + len(start)) * math.log(n)     # as if fitted
    return CandidateResult(name, fitted, unc, dict(base_fit.nrmse), bic, bic - base_fit.bic, False, False,
                           "not visible", [note], nfev, time.perf_counter() - t0, eff.signature, None, peak)


def _judge(engine: DiagnosisEngine, name: str, eff, res, base_fit, nfev0: int, t0: float,
           sample_interval_s: float) -> CandidateResult:
    """Significance of a fitted candidate (:func:`~.selection.decide`): BIC, fit status,
    identifiability, resolution; the share of the baseline's excess chi^2 it removes is reported."""
    extra = _effect_free(eff)
    ident, notes = _identifiable(res, extra)
    contribution = _contribution(engine, res, eff)
    if not extra:
        ident = contribution >= MIN_CONTRIBUTION_SIGMA
        if not ident:
            notes.append(f"its largest contribution to any sample is {contribution:.2g} sigma "
                         f"(< {MIN_CONTRIBUTION_SIGMA:g}): below the noise")
    delta = float(res.bic - base_fit.bic)
    budget = budget_note(res.status, getattr(res, "continued", 0))
    base_chi2 = 2.0 * base_fit.cost
    excess = base_chi2 - (base_fit.n_residuals - base_fit.n_fitted)
    share = (base_chi2 - 2.0 * res.cost) / excess if excess > 0 else 0.0
    artefact = _unresolvable(res, eff, sample_interval_s)
    shift = base_shift(base_fit, res, [n for n in (_R, _C, _ALPHA) if n in base_fit.values], against="previous")
    largest = max((v for v in shift.values() if math.isfinite(v)), default=math.nan)
    significant, reason = decide(delta, res.status, ident, artefact, largest)
    status = "not resolvable" if artefact and delta < DELTA_BIC_THRESHOLD else res.status
    notes = [reason] + notes + ([budget] if budget else []) + ([res.message] if res.status == "out_of_reach" else [])
    nfev = engine.nfev - nfev0                 # the contribution's evaluation included
    return CandidateResult(name, dict(res.values), dict(res.uncertainties), dict(res.nrmse), float(res.bic), delta,
                           significant, ident, status, notes, nfev, time.perf_counter() - t0, eff.signature, res,
                           contribution, share, bool(budget), reason)


def _reach(base_fit, eff) -> tuple[float, float, float]:
    """(chi^2 at which the candidate's delta BIC is 0, :data:`REACH_FACTOR`,
    :data:`REACH_WINDOW`): the goal of its fit (the noise models are fixed, so
    delta BIC = delta chi^2 + (extra parameters) ln n)."""
    goal = 2.0 * base_fit.cost - len(eff.parameters) * math.log(base_fit.n_residuals)
    return goal, REACH_FACTOR, REACH_WINDOW


def _candidate(engine, name, base_fit, base_model, free, base_r, dt, profile=None) -> CandidateResult:
    from pyactuator.model.effects import get_effect

    eff = get_effect(name)
    t0, nfev0 = time.perf_counter(), engine.nfev
    try:
        plain = ActuatorModel(base_fit.params, base_model.effects, base_model.coupling)
        visible, on, note, peak = _screen(engine, plain, base_r, eff)
        if not visible:
            return _invisible(name, eff, base_fit, on, note, peak, engine.nfev - nfev0, t0)
        model_c, _ = best_start(engine, plain.with_effects(eff), eff, on, profile, dt)
        res = engine.fit(model_c, free + _effect_free(eff), label=name, reach=_reach(base_fit, eff))
    except _FIT_ERRORS as exc:
        return CandidateResult(name, {}, {}, {}, math.nan, math.nan, False, False, "error",
                               [f"{type(exc).__name__}: {exc}"], engine.nfev - nfev0, time.perf_counter() - t0,
                               eff.signature, None)
    return _judge(engine, name, eff, res, base_fit, nfev0, t0, dt)


#: What a forked candidate process needs (set in the parent right before the pool forks).
_JOB: tuple | None = None


#: The instrument candidates offered at every step, by their name in the candidate list.
INSTRUMENT_OFFERS = {DRIFT_CANDIDATE: drift_candidate, SENSOR_CANDIDATE: sensor_lag_candidate}


#: Prefix of a backward-step job: the fit refitted without the effect named after it.
WITHOUT = "without:"


def _job(engine, name: str, args):
    """One job of a step: a physical candidate's :class:`CandidateResult`, an instrument
    candidate's offer (:mod:`~.instrument_candidates`; None when it offers nothing), or
    (``WITHOUT`` + effect) the fit ``args[0]`` without that effect (None if it fails)."""
    base_fit, base_model, free = args[:3]
    if name in INSTRUMENT_OFFERS:
        return INSTRUMENT_OFFERS[name](engine, base_fit, base_model, free)
    if name.startswith(WITHOUT):
        try:
            return _without(engine, base_fit, name[len(WITHOUT):], list(base_fit.free))
        except _FIT_ERRORS:
            return None
    return _candidate(engine, name, *args)


def _candidate_in_process(name: str) -> tuple[Any, int, float]:
    """One job (:func:`_job`) in a forked worker, the model evaluations and seconds it took
    (progress goes through the parent)."""
    from pyactuator.solvers.threads import single_blas_thread

    engine, args = _JOB
    engine.progress = None
    t0, nfev0 = time.perf_counter(), engine.nfev
    with single_blas_thread():            # the processes share the cores: no BLAS threads on top
        result = _job(engine, name, args)
    return result, engine.nfev - nfev0, time.perf_counter() - t0


def candidate_workers(workers: int | str, count: int) -> int:
    """Processes for ``count`` candidates: ``workers`` ("auto": one per CPU not already busy,
    from the 1-minute load average) capped by the candidates, and 1 unless the
    diagnosis runs in a main process with a single Python thread where ``fork`` exists (a
    diagnosis inside a worker pool or a threaded scheduler stays serial)."""
    if workers == "auto":          # one per CPU that is not busy already (shared machines)
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        busy = os.getloadavg()[0] - 1.0 if hasattr(os, "getloadavg") else 0.0
        workers = max(1, min(cpus, math.ceil(cpus - max(busy, 0.0) - 1e-9)))
    workers = min(int(workers), count)
    if workers <= 1 or multiprocessing.parent_process() is not None or threading.active_count() > 1:
        return 1
    return workers if "fork" in multiprocessing.get_all_start_methods() else 1


def _expected_cost(name: str) -> int:
    """Sort key: candidates with non-linear state equations (a stiff integration per
    evaluation) first, so that the other processes fill up with the cheap ones."""
    from pyactuator.model.effects import get_effect

    if name in INSTRUMENT_OFFERS or name.startswith(WITHOUT):   # a search and a fit; a refit
        return 0
    return 0 if not get_effect(name).has_linear_dynamics else 1


def _run_jobs(engine: DiagnosisEngine, args: tuple, jobs: list[str],
              on_done: Callable[[str, int, float], None] | None = None) -> dict:
    """{job: :func:`_job` result}, in ``engine.workers`` forked processes when that pays
    (:func:`candidate_workers`).  The results do not depend on where they ran.  ``on_done(job,
    evaluations, seconds)`` is called in the parent as each job ends (the job's own counts)."""
    global _JOB
    workers = candidate_workers(engine.workers, len(jobs))
    done = {}
    if workers <= 1:
        for name in jobs:
            t0, nfev0 = time.perf_counter(), engine.nfev
            done[name] = _job(engine, name, args)
            if on_done is not None:
                on_done(name, engine.nfev - nfev0, time.perf_counter() - t0)
        return done
    from concurrent.futures import ProcessPoolExecutor, as_completed

    _JOB = (engine, args)
    try:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            futures = {pool.submit(_candidate_in_process, name): name for name in sorted(jobs, key=_expected_cost)}
            for future in as_completed(futures):
                name = futures[future]
                result, nfev, seconds = future.result()
                engine.nfev += nfev
                done[name] = result
                if on_done is not None:
                    on_done(name, nfev, seconds)
    finally:
        _JOB = None
    return {name: done[name] for name in jobs}


def _run_candidates(engine: DiagnosisEngine, base_fit, base_model: ActuatorModel, free: list[str],
                    names: list[str], step: int) -> tuple[list[CandidateResult], dict]:
    """Every candidate of one step, physical (``names``) and instrument
    (:data:`INSTRUMENT_OFFERS`).  Returns (candidate results sorted by evidence, the
    instrument offers by name)."""
    base_r = whitened_vector(base_fit)
    dt = min(m.sample_step_s for m in engine.meas)
    plain = ActuatorModel(base_fit.params, base_model.effects, base_model.coupling)
    # the start sweep runs on models with linear dynamics only: no profile for a non-linear base
    profile = (BaseProfile(engine, base_fit, plain, free, whitened_vector)
               if plain.is_linear and plain.has_linear_dynamics else None)
    finished = []

    def report(name: str, nfev: int, seconds: float) -> None:
        if name in names:
            finished.append(name)
            engine.report(stage="candidate", effect=name, index=len(finished), total=len(names), step=step,
                          candidate_nfev=nfev, candidate_s=seconds)

    done = _run_jobs(engine, (base_fit, base_model, free, base_r, dt, profile), list(names) + list(INSTRUMENT_OFFERS),
                     report)
    offers = {k: done[k] for k in INSTRUMENT_OFFERS if done[k] is not None}
    out = [done[n] for n in names] + [o[2] for o in offers.values()]
    out.sort(key=_by_evidence)
    return out, offers


def _by_evidence(c: CandidateResult) -> tuple:
    """Sort key: finite delta BIC first, lowest (strongest evidence) first."""
    return (not math.isfinite(c.delta_bic), c.delta_bic if math.isfinite(c.delta_bic) else 0.0)


def _candidate_names(model: ActuatorModel, effects) -> tuple[list[str], list[str]]:
    from pyactuator.model.effects import registry

    reg = registry()
    have = set(model.effect_names)
    notes = []
    if effects is None or (isinstance(effects, str) and effects.strip() == "all"):
        names = [n for n in reg if n not in have]
    else:
        if isinstance(effects, str):
            effects = [e.strip() for e in effects.split(",") if e.strip()]
        names = []
        for e in effects:
            if e not in reg:
                raise ParameterError(f"effect {e!r}: unknown; allowed: all, " + ", ".join(sorted(reg)))
            if e in have:
                notes.append(f"{e} is already in the model: not a candidate")
                continue
            if e not in names:
                names.append(e)
    return names, notes


def _free_model_effects(engine: DiagnosisEngine, model: ActuatorModel, free: list[str], notes: list[str]):
    """Fit with the model's own effects fixed, then free those of their parameters the data see."""
    probe = engine.fit(model, free, label="baseline (model's effects fixed)")
    engine.remember(probe)
    r0 = whitened_vector(probe)
    for eff in model.effects:
        start = eff.values(probe.params)
        for spec in eff.parameters:
            v = _perturbed(eff, spec, start[spec.name])
            p = probe.params.with_effect_parameters(eff.name, **{spec.name: v})
            rp = whitened_vector(engine.at(probe.model.with_params(p)))
            if float(np.sum((rp - r0) ** 2)) >= SCREEN_MIN_CHI2:
                free.append(f"{eff.name}.{spec.name}")
            else:
                notes.append(f"{eff.name}.{spec.name} kept at {start[spec.name]:.4g}: the data do not depend on it")
    return probe.model


def _without(engine: DiagnosisEngine, fit, effect_name: str, free: list[str]):
    """``fit``'s model refitted without one of its effects (its parameters dropped from ``free``)."""
    effects = tuple(e for e in fit.model.effects if e.name != effect_name)
    model = ActuatorModel(fit.params, effects, fit.model.coupling)
    kept = [f for f in free if not f.startswith(effect_name + ".")]
    return engine.fit(model, kept, label=f"without {effect_name}")


def _drop_redundant(engine: DiagnosisEngine, fit, added: list[str], base_effects: int):
    """Backward step: an effect added earlier that the later ones make unnecessary (removing it
    worsens the BIC by less than ``-DELTA_BIC_THRESHOLD``) is dropped, the first such in the
    order they were added (the refits run at once, :func:`_run_jobs`).  Returns (fit, dropped)."""
    names = list(added[:-1])
    done = _run_jobs(engine, (fit, fit.model, list(fit.free)), [WITHOUT + n for n in names]) if names else {}
    for name in names:
        reduced = done[WITHOUT + name]
        if reduced is not None and reduced.status == "converged" and reduced.bic - fit.bic < -DELTA_BIC_THRESHOLD:
            return reduced, name
    return fit, None


def _stepwise(engine: DiagnosisEngine, base, model: ActuatorModel, free: list[str], names: list[str], steps: int):
    """The stepwise path (:mod:`~.selection`): add the best candidate taken while one is, at
    most ``steps`` physical effects; a drifting sensor zero competes as an instrument
    candidate (not counted in ``steps``); after each addition, drop an earlier effect that
    has become redundant (bidirectional stepwise).  Returns (steps, first round, added,
    chosen fit, whether the last step examined took nothing)."""
    step_list = [Step(0, list(model.effect_names), None, base)]
    current_fit, current_model, current_free = base, model, list(free)
    remaining, first_round, added = list(names), None, []
    exhausted, s = False, 0
    while True:
        if len(added) >= int(steps):
            break
        cands, offers = _run_candidates(engine, current_fit, current_model, current_free, remaining, s + 1)
        step_list[-1].candidates = cands
        first_round = cands if first_round is None else first_round
        best = next((c for c in cands if c.significant), None)
        if best is None:
            exhausted = True
            break
        s += 1
        for c in cands:
            if c.significant and c is not best:
                c.reason = f"significant, but {best.effect} is stronger (delta BIC {best.delta_bic:.4g})"
                c.notes.insert(0, c.reason)
        current_fit = best.fit
        if best.effect in INSTRUMENT_CANDIDATES:
            engine.instrument = offers[best.effect][0]
            label = "zero drift" if best.effect == DRIFT_CANDIDATE else (
                f"sensor lag {engine.instrument.sensor_time_s * 1e3:.3g} ms")
            step_list.append(Step(s, list(current_fit.model.effect_names), None, current_fit, instrument=label))
            continue
        added.append(best.effect)
        remaining = [n for n in remaining if n != best.effect]
        step_list.append(Step(s, list(current_fit.model.effect_names), best.effect, current_fit))
        current_fit, dropped = _drop_redundant(engine, current_fit, added, len(model.effects))
        if dropped:
            added.remove(dropped)
            step_list.append(Step(s, list(current_fit.model.effect_names), None, current_fit, dropped=dropped))
        current_model, current_free = current_fit.model, list(current_fit.free)
    return step_list, first_round or [], added, current_fit, exhausted


def _with_instrument_terms(engine: DiagnosisEngine, base, model: ActuatorModel, free: list[str], notes: list[str]):
    """The baseline refitted with the mains lines its residual holds
    (:func:`~.nuisance_search.search_lines`), the noise estimated again without them;
    every later fit carries them."""
    from pyactuator.inference.diagnose.nuisance_search import search_lines

    terms, found = search_lines(base, engine.instrument.linear)
    if not found:
        return base
    engine.instrument = dataclasses.replace(engine.instrument, linear=terms)
    notes += found
    refit = engine.fit(model, free, label="baseline with mains lines")
    engine.noise = _noise_without_terms(engine, refit)
    refit = engine.fit(model, free, label="baseline with mains lines")
    engine.remember(refit)
    return refit


def _noise_without_terms(engine: DiagnosisEngine, fit) -> list[dict]:
    """Each channel's noise estimated again from the data minus the fitted lines and drift
    (a line left in the data is taken for coloured noise by the estimate)."""
    from pyactuator.inference.fit import noise_from_data
    from pyactuator.inference.fit.linear_nuisances import nuisance_columns

    out = []
    for m, inst, noise in zip(engine.meas, fit.instrument, fit.noise):
        d = dict(noise)
        for c, term in inst.terms.items():
            y = m.channels()[c] - nuisance_columns(engine.instrument.linear, c, m.t_s) @ np.asarray(term["values"])
            d[c] = noise_from_data(m, y, c, engine.drive_hold)
        out.append(d)
    return out


def _path_notes(step_list: list[Step], shift: dict[str, float], exhausted: bool, cap: int) -> list[str]:
    """What a user must know about the path: the base parameters' move at the last step, a
    step cap that stopped it, budgets hit."""
    notes = []
    moved = {k: v for k, v in shift.items() if math.isfinite(v) and v > 2.0}
    if moved:
        notes.append("the last step moved the base parameters by " + ", ".join(
            f"{k} {v:.3g} sigma" for k, v in moved.items()) + " (in the final fit's uncertainties)")
    if not exhausted:
        notes.append(f"the step cap ({cap}) was reached with every step taking an effect: a further one was "
                     "not tried (raise --steps to try)")
    hit = sorted({c.effect for st in step_list for c in (st.candidates or []) if c.budget_hit})
    if hit:
        notes.append("evaluation budget hit by: " + ", ".join(hit))
    return notes


@one_blas_thread
def diagnose(measurements, model, effects: str | Sequence[str] = "all", cells: int = 10, steps: int | None = None,
             progress: Callable[[dict], Any] | None = None, *, layout: str = "centred",
             channels: Sequence[str] | None = None, max_nfev: int | None = None, drive_hold: str | None = None,
             instrument: Instrument | None = None, workers: int | str = "auto") -> Diagnosis:
    """Which effect is the model missing?  (Procedure and thresholds: :mod:`pyactuator.inference.diagnose`.)

    Parameters
    ----------
    measurements : one :class:`Measurement` or a list (fitted jointly, e.g. several amplitudes).
    model : the starting :class:`ActuatorModel` (or :class:`ActuatorParameters`); its
        parameters are the fits' start values, its effects stay in every model.
    effects : "all" (every registered effect not in the model) or a list / comma-separated
        string of effect names.
    cells : finite-difference cells N of the fitted models.
    steps : at most this many effects are added stepwise (>= 1; default
        :data:`~.thresholds.DEFAULT_STEP_CAP`): the path goes on while a candidate is taken
        (:mod:`~.selection`); ``steps=1`` is a single step.
    progress : called with a dict at each stage (``stage`` "baseline"; "candidate" as each
        candidate ends, with ``effect``, ``index`` (order of ending), ``total``, ``step``,
        and its own ``candidate_nfev`` and ``candidate_s``; "fit" with ``label`` and
        ``fit_nfev``; "done"), plus the diagnosis's ``nfev`` and ``elapsed_s`` so far.
    layout : ladder layout.
    channels : channels to use (default every one present).
    max_nfev : model-evaluation budget of each linear fit (a fifth of it, at least 20, for a
        non-linear fit: one evaluation costs 20-50 times more), a hard cap.  Not given: the
        budget is :data:`~.thresholds.DEFAULT_MAX_NFEV` and a fit that hits it while its BIC
        still falls goes on from where it stopped (:meth:`DiagnosisEngine.fit`).  Either way
        a candidate that hit its budget says so (``budget_hit``).
    drive_hold : overrides the files' reading of the voltage column ("auto", "zoh", "linear").
    instrument : the recording's nuisances (default: offsets and drive delay fitted).
    workers : processes for the candidates of a step ("auto": one per CPU; forked, and only
        from a main process with one Python thread, else serial: :func:`candidate_workers`).
        The result is the same for any value.
    """
    t_start = time.perf_counter()
    meas = _as_list(measurements)
    model = _as_model(model)
    steps = DEFAULT_STEP_CAP if steps is None else steps
    if int(steps) < 1:
        raise ParameterError(f"steps = {steps!r}: must be >= 1")
    if max_nfev is not None and int(max_nfev) < 1:
        raise ParameterError(f"max_nfev = {max_nfev!r}: must be >= 1")
    if int(cells) < 1:
        raise ParameterError(f"cells = {cells!r}: must be >= 1")
    names, notes = _candidate_names(model, effects)
    engine = DiagnosisEngine(meas, int(cells), layout, progress,
                             int(max_nfev) if max_nfev is not None else DEFAULT_MAX_NFEV,
                             list(channels) if channels is not None else None, drive_hold,
                             instrument if instrument is not None else Instrument(), workers,
                             hard_budget=max_nfev is not None)
    free = baseline_free(meas, model)
    start_model = model
    engine.report(stage="baseline", free=list(free))
    if model.effects:
        model = _free_model_effects(engine, model, free, notes)
    base = engine.fit(model, free, label="baseline")
    engine.remember(base)
    base = _with_instrument_terms(engine, base, model, free, notes)
    notes += [w for w in base.warnings if "noise-free" in w]     # noise at its floor (e.g. simulated data)
    nominal = engine.at(start_model)                # the start parameters, nuisances fitted
    if base.status != "converged":
        notes.append(f"the baseline fit ended with status {base.status!r}: {base.message}")
    step_list, first_round, added, chosen, exhausted = _stepwise(engine, base, model, free, names, int(steps))
    # the first effect of the chosen model (a first-round favourite that later effects made
    # redundant is not what is missing)
    missing = added[0] if added else None
    verdict = residual_verdict(chosen)
    shift = base_shift(step_list[-2].fit, chosen, list(free)) if len(step_list) > 1 else {}
    notes += _path_notes(step_list, shift, exhausted, int(steps)) + where_structure_is(verdict)
    base_verdict = residual_verdict(base) if chosen is not base else verdict
    feats = residual_features(meas, base, chosen, outside=not verdict.explained)
    if len(meas) > 1 and not verdict.explained:
        notes.append(f"{len(meas)} files fitted with one parameter set: if they are different samples, their "
                     "sample-to-sample differences show as structure in the residual features; diagnose each file "
                     "on its own (--each) to tell them apart")
    engine.report(stage="done")
    return Diagnosis(model=model, cells=int(cells), free=list(free), baseline=base, candidates=first_round,
                     missing_effect=missing, residual_explained=verdict.explained, chosen=chosen,
                     added_effects=added, residual_test=verdict.channels,
                     baseline_residual_test=base_verdict.channels, features=feats, steps=step_list,
                     noise=engine.noise, measurements=meas, nfev=engine.nfev,
                     elapsed_s=time.perf_counter() - t_start, notes=notes, layout=layout, nominal=nominal,
                     step_cap=int(steps), last_step_shift=shift, search_complete=exhausted)
