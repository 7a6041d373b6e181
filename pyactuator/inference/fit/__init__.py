"""Least-squares fit of the full model to measurements (current and displacements).

:func:`fit_model` adjusts chosen parameters of an :class:`~pyactuator.model.actuator.ActuatorModel`
so that the native solver's clamp current and tip (and ``displacement_m@X``)
displacement match one or several measurements at once::

    from pyactuator.io.measurement import read_measurement
    from pyactuator.inference.fit import fit_model
    res = fit_model([read_measurement("run1.csv")], ActuatorModel(preset("paper-9375x2000x200")),
                    free=["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"])
    print(res.summary()); res.save_params("fitted.toml")
    # plots: pyactuator.plotting.fit.fit_plot(res) returns the axes

The package: :mod:`~pyactuator.inference.fit.parameters` (free parameters and their
coordinates), :mod:`~pyactuator.inference.fit.instrument` (offsets, drive delay, sensor lag),
:mod:`~pyactuator.inference.fit.problem` (data + noise + model = residual),
:mod:`~pyactuator.inference.fit.result` (:class:`FitResult`), and here the optimiser run.

How it works (each choice is documented where it is made):

* Model: ``make_solver(model.with_params(p), cells).response(drive, meas.t_s, ...)`` for
  every measurement, one discretisation per parameter vector (a model with non-linear
  effects gets :class:`pyactuator.solvers.nonlinear.NonlinearSolver`, same API, slower).
* Initial state and drive: the actuator is at rest at t = 0 of each file, whose time
  axis is used as is (negative times are refused).  The drive is the measured voltage
  read as it was applied (:mod:`pyactuator.io.drive`, ``drive_hold``): ``auto`` (default
  unless the file's metadata says otherwise) detects steps and places them at a fitted
  sub-sample instant ``drive_delay_s``; ``zoh`` and ``linear`` are the fixed readings.
* Instrument: a constant offset per channel and file is profiled out (closed form in the
  whitened metric), the drive delay is an extra coordinate; both are reported in
  ``instrument``, apart from the physics (:mod:`pyactuator.inference.fit.instrument`).
* Noise: ``noise="auto"`` (default): for a drive with steps, each channel's AR(p) noise
  is estimated from the data alone, between the switches
  (:func:`pyactuator.inference.noise.estimate_noise`); for any other drive (sine,
  triangle, chirp, a measured drive) from the spectrum of the data's high differences
  (:func:`pyactuator.inference.model_free_noise.spectral_noise`), also from the data alone;
  only where neither applies (too few samples) the fit runs once with white noise of the
  robust sigma of :func:`pyactuator.inference.identify.noise_sigma`, estimates an AR(p)
  model of the residual (:func:`pyactuator.inference.noise.fit_ar`) and refits.
  The fit minimises the whitened (generalised least-squares) residual.
  ``noise="white"``: white noise of the robust sigma; a list of ``{channel: ARNoise}``
  gives the noise per file.
* Residuals: the whitened (model + offset - data) for every finite sample of every channel of every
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
  the estimated (fixed) noise: -2 ln L = chi^2 + ln det(2 pi Sigma) (AR noise), k counting
  the physics, the delays and the offsets.  Differences of
  BIC between models fitted to the same data are what matter.
* Impedance records (:class:`~pyactuator.io.impedance.ImpedanceRecord`, in ``measurements``
  beside the time records): their complex residuals, real and imaginary parts weighted by a
  proportional noise model (``impedance_noise``, or estimated from a first fit's residual),
  join the same least-squares problem (:mod:`pyactuator.inference.fit.impedance`); results in
  ``FitResult.impedance`` and ``nrmse["impedance"]`` / ``nrmse["tip_per_volt"]``.
* Stopping: ``status`` is "converged", "max_nfev" (the budget of model evaluations ran
  out), "out_of_reach" (the caller's chi^2 goal, ``reach``, cannot be met), "interrupted"
  (KeyboardInterrupt in the objective or the progress callback: Ctrl-C) or "failed"; the
  best point found is always returned, never garbage.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from pyactuator.errors import FitError, ParameterError
from pyactuator.inference.fit.impedance import (
    IMPEDANCE_CHANNELS,
    check_linear_model,
    impedance_data,
    impedance_fits,
    reestimated_noise,
)
from pyactuator.inference.fit.instrument import Instrument, InstrumentFit
from pyactuator.inference.fit.optimise import Optimisation
from pyactuator.inference.fit.parameters import (
    DEFAULT_BOUND_FACTOR,
    FreeParameter,
    apply_values,
    resolve_free,
)
from pyactuator.inference.fit.problem import (
    Evaluation,
    FileData,
    FitProblem,
    check_positions,
    solver_outputs,
)
from pyactuator.inference.fit.result import FitResult, channel_label
from pyactuator.inference.fit.uncertainty import (
    Uncertainties,
    bound_flags,
    fit_uncertainties,
)
from pyactuator.inference.model_free_noise import spectral_noise
from pyactuator.inference.noise import (
    NOISE_FLOOR_SOURCE,
    ARNoise,
    estimate_noise,
    fit_ar,
    robust_white_noise,
    white_noise,
)
from pyactuator.io.impedance import ImpedanceRecord
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import ActuatorParameters
from pyactuator.solvers.threads import one_blas_thread

__all__ = ["fit_model", "FitResult", "FreeParameter", "DEFAULT_BOUND_FACTOR", "channel_label", "Instrument",
           "InstrumentFit", "NOISE_MODES", "residual_noise", "noise_from_data"]

#: Noise readings: ``auto`` (white pass, then AR(p) of the residual and a GLS refit), ``white``.
NOISE_MODES = ("auto", "white")


def _white_noise_of(y: np.ndarray, given: float | None, channel: str) -> ARNoise:
    """White noise of the given sigma, or of the robust estimate floored at 1e-9 of the range."""
    if given is not None:
        if not (float(given) > 0 and math.isfinite(float(given))):
            raise ParameterError(f"weights[{channel!r}] = {given!r}: must be a finite noise sigma > 0")
        return white_noise(float(given), "given")
    return robust_white_noise(y)


def _with_gaps(noise: ARNoise, meas: Measurement, y: np.ndarray) -> ARNoise:
    """``noise`` restarting its recursion after each gap of the finite samples' time stamps
    (an interval > 1.5 times the median: dropped samples, NaN)."""
    t = np.asarray(meas.t_s, dtype=float)[np.isfinite(y)]
    if t.size < 3 or not noise.order:
        return noise
    dt = np.diff(t)
    breaks = np.flatnonzero(dt > 1.5 * float(np.median(dt))) + 1
    return dataclasses.replace(noise, breaks=breaks) if breaks.size else noise


def _noise_of(meas: Measurement, drive, y: np.ndarray, given, channel: str, mode: str,
              notes: list[str]) -> ARNoise:
    """:func:`_noise_from_data` with the record's gaps (:func:`_with_gaps`)."""
    return _with_gaps(_noise_from_data(meas, drive, y, given, channel, mode, notes), meas, y)


def _noise_from_data(meas: Measurement, drive, y: np.ndarray, given, channel: str, mode: str,
                     notes: list[str]) -> ARNoise:
    """Given sigma (white); else, with ``auto``, the noise from the data alone: for a drive
    with detected steps, the AR(p) noise between the switches (:func:`estimate_noise`);
    for any other drive (or when that fails), the AR(p) noise of the spectrum of the data's
    high differences (:func:`~pyactuator.inference.model_free_noise.spectral_noise`); only
    when both fail, white noise of the robust second-difference sigma (replaced after a first
    pass by the residual's AR, which says so in ``notes``)."""
    where = meas.source or "measurement"
    if given is not None or mode != "auto":
        return _white_noise_of(y, given, channel)
    if drive.hold == "auto" and drive.steps.size:
        try:
            est = estimate_noise(meas.t_s, y, drive.steps)
            if est.source == NOISE_FLOOR_SOURCE:
                notes.append(f"{where} {channel}: the data are noise-free between the switches (to 1e-9 of their "
                             f"range): noise sigma set to that floor, {est.sigma_w:.3g}")
            return est
        except ValueError:
            pass                                          # too little between the switches: the spectrum
    try:
        return spectral_noise(y, _drive_transients(meas, drive), 1.0 / drive.dt_s).noise
    except ValueError as exc:
        notes.append(f"{where} {channel}: {exc}; noise estimated from the residual of a first fit instead "
                     "(it absorbs any misfit of the model)")
    return _white_noise_of(y, given, channel)


#: A sample where the drive's second difference exceeds this many of its noise sigmas is a
#: kink (a ramp's corner, a glitch): the response changes slope there, and the spectral
#: noise estimate leaves it out with the steps.
KINK_SIGMAS = 8.0


def _drive_transients(meas: Measurement, drive) -> np.ndarray:
    """Sample indices of the drive's steps and kinks (left out of a spectral noise estimate)."""
    steps = drive.steps if drive.hold == "auto" else meas.sampled_drive("auto").steps
    v = np.asarray(meas.voltage_V, dtype=float)
    if v.size < 3:
        return np.asarray(steps, dtype=int)
    t = np.asarray(meas.t_s, dtype=float)
    dt = np.diff(t)
    h = float(np.median(dt))
    d2 = np.abs(np.diff(np.diff(v) / dt)) * h        # slope change (divided differences: irregular clocks)
    floor = max(float(drive.noise_V), 1e-12 * float(np.max(np.abs(v))), 1e-15)
    kinks = np.flatnonzero(d2 > KINK_SIGMAS * math.sqrt(6.0) * floor) + 1
    return np.union1d(np.asarray(steps, dtype=int), kinks)


def noise_from_data(meas: Measurement, y: np.ndarray, channel: str, drive_hold: str | None = None,
                    notes: list[str] | None = None) -> ARNoise:
    """The noise of ``y`` (one channel of ``meas``, e.g. with instrument terms removed) from
    the data alone, by the rule of ``noise="auto"`` (:func:`_noise_of`)."""
    return _noise_of(meas, meas.sampled_drive(drive_hold), np.asarray(y, dtype=float), None, channel, "auto",
                     [] if notes is None else notes)


def _files(meas: list[Measurement], model: ActuatorModel, channels, weights_list, noise_list,
           drive_hold: str | None, instrument: Instrument, notes: list[str],
           noise_mode: str = "white") -> list[FileData]:
    """The fixed per-file data of the problem (channels, masks, noise, drive, delay slot)."""
    files = []
    length = model.params.geometry.length_m
    for j, m in enumerate(meas):
        where = m.source or f"measurement {j}"
        use = FitProblem.channels_of(m, channels, where, notes, single=len(meas) == 1)
        check_positions(m, use, length, where)
        avail = m.channels()
        data = {c: avail[c] for c in use}
        masks = {c: np.isfinite(avail[c]) for c in use}
        if noise_list is not None:
            missing = [c for c in use if c not in noise_list[j]]
            if missing:
                raise ParameterError(f"noise[{j}] has no model for channel(s) {', '.join(missing)}")
            noise = {c: noise_list[j][c] for c in use}
        drive = m.sampled_drive(drive_hold)
        if noise_list is None:
            noise = {c: _noise_of(m, drive, data[c], weights_list[j].get(c), c, noise_mode, notes) for c in use}
        fit_delay = drive.has_unknown_instants and instrument.drive_delay and instrument.given_delay(j) is None
        files.append(FileData(m, drive, use, data, masks, noise, solver_outputs(use), fits_delay=fit_delay))
    return files


def _as_weights(weights, count: int) -> list[dict]:
    if weights is None:
        return [{} for _ in range(count)]
    out = [dict(weights)] * count if isinstance(weights, Mapping) else [dict(w or {}) for w in weights]
    if len(out) != count:
        raise ParameterError(f"weights: {len(out)} dicts for {count} measurements")
    return out


def residual_noise(problem: FitProblem, ev: Evaluation, source: str = "residual",
                   notes: list[str] | None = None) -> list[dict[str, ARNoise]]:
    """AR(p) noise model of every file's and channel's residual at ``ev`` (model + offset - data);
    channels whose noise was given or estimated from the data alone keep it."""
    notes = [] if notes is None else notes
    out = []
    for k, (f, o) in enumerate(zip(problem.files, ev.outputs)):
        d = {}
        for c in f.channels:
            if f.noise[c].source != "second differences":       # given, or from the data alone
                d[c] = f.noise[c]
                continue
            mk = f.masks[c]
            r = (o[c] + ev.nuisance(problem, k, c))[mk] - f.data[c][mk]
            try:
                model = fit_ar(r, source=source)
            except ValueError as exc:
                notes.append(f"{f.source or 'measurement'} {c}: {exc}: white noise of the robust sigma assumed")
                d[c] = f.noise[c]
                continue
            span = float(np.max(f.data[c][mk]) - np.min(f.data[c][mk]))
            floor = max(1e-9 * span, 1e-30)          # noise-free data stay usable, as with white noise
            d[c] = model if model.sigma_w >= floor else ARNoise(model.phi, floor, model.n, source)
        out.append(d)
    return out


def _with_noise(files: list[FileData], noise: list[dict[str, ARNoise]]) -> list[FileData]:
    return [FileData(f.meas, f.drive, f.channels, f.data, f.masks, dict(n), f.outputs, f.fits_delay)
            for f, n in zip(files, noise)]


def _run(problem: FitProblem, x0: np.ndarray, opts: dict, progress, t_start: float):
    run = Optimisation(problem, opts["max_nfev"], opts["diff_step"], progress, t_start)
    run.reach = opts.get("reach")
    status, message = run.run(x0, opts["ftol"], opts["xtol"])
    return run, status, message


@one_blas_thread
def fit_model(measurements: Measurement | Sequence[Measurement], model: ActuatorModel | ActuatorParameters,
              free: Sequence[str] | str, cells: int = 10, weights: Mapping | Sequence[Mapping] | None = None,
              bounds: Mapping[str, tuple[float, float]] | None = None,
              progress: Callable[[dict], Any] | None = None, max_nfev: int = 500, *,
              start: Mapping[str, float] | None = None, channels: Sequence[str] | None = None,
              layout: str = "centred", diff_step: float = 1e-6, ftol: float = 1e-10,
              xtol: float = 1e-10, solver_options: Mapping[str, Any] | None = None,
              noise: str | Sequence[Mapping[str, ARNoise]] = "auto", drive_hold: str | None = None,
              instrument: Instrument | None = None,
              impedance_noise: float | Mapping[str, float] | None = None,
              reach: tuple[float, float, float] | None = None) -> FitResult:
    """Fit ``free`` parameters of ``model`` to ``measurements`` jointly (see the module docstring).

    Parameters
    ----------
    measurements : one :class:`Measurement` or a list, fitted jointly; impedance spectra
        (:class:`~pyactuator.io.impedance.ImpedanceRecord`) may be among them.
    model : the :class:`ActuatorModel` (or parameters) whose values start the fit.
    free : names of the fitted parameters (flat keys or ``effect.param``), list or "a,b".
    cells : finite-difference cells N.
    weights : noise sigma per channel (one dict for all files or one per file); given sigmas
        are white noise and are not re-estimated.
    bounds, start : per-parameter (lower, upper) bounds and start values (SI).
    progress : called with a dict after every model evaluation (``nfev``, ``cost``, ...).
    max_nfev : budget of model evaluations (per pass).
    channels : channels to fit (default: every one present).
    layout : ladder layout.
    diff_step, ftol, xtol : finite-difference step and optimiser tolerances.
    solver_options : keyword arguments of the non-linear solver (models with non-linear effects).
    noise : "auto" (AR(p) from the first pass's residual, then a GLS refit), "white", or a
        list (one per file) of ``{channel: ARNoise}``.
    drive_hold : overrides every file's ``drive_hold`` ("auto", "zoh", "linear").
    instrument : the nuisances to fit (default :class:`Instrument`: offsets and drive delay).
    impedance_noise : relative sigma eps of the impedance records' proportional noise (each of
        Re and Im of point k has eps |data_k|), one number or ``{channel: eps}``; None: estimated
        from a first fit's residual.  ``weights``, ``noise`` and ``drive_hold`` concern the time
        records (in their order).
    reach : (chi^2 goal, factor, window), for a caller that only needs to know whether the
        fit gets below the goal (chi^2 = sum of squared weighted residuals): the fit stops
        with status "out_of_reach" when at two Jacobians in a row its chi^2 is at most
        ``window`` above the goal and, minus ``factor`` times the reduction a full
        Gauss-Newton step predicts, still above it.  None: never.
    """
    t_start = time.perf_counter()
    given = [measurements] if isinstance(measurements, (Measurement, ImpedanceRecord)) else list(measurements)
    if not given:
        raise ParameterError("fit_model: no measurement given")
    meas = [m for m in given if not isinstance(m, ImpedanceRecord)]
    spectra = [m for m in given if isinstance(m, ImpedanceRecord)]
    if isinstance(model, ActuatorParameters):
        model = ActuatorModel.from_parameters(model)
    if spectra:
        check_linear_model(model)
    time_channels = None if channels is None else [c for c in channels if c not in IMPEDANCE_CHANNELS]
    noise_list = _check_noise(noise, len(meas))
    instrument = Instrument() if instrument is None else instrument
    fps = resolve_free(model, free.split(",") if isinstance(free, str) else list(free),
                       bounds, start)
    notes: list[str] = []
    files = _files(meas, model, time_channels, _as_weights(weights, len(meas)), noise_list, drive_hold, instrument,
                   notes, noise if isinstance(noise, str) else "given")
    zdata = impedance_data(spectra, channels, impedance_noise, notes)
    problem = FitProblem(files, model, fps, instrument, cells, layout,
                         {} if model.is_linear else (solver_options or {}), zdata)
    if problem.n_residuals <= problem.size + problem.n_offsets:
        raise FitError(f"{problem.n_residuals} data samples for {problem.size + problem.n_offsets} fitted "
                       "parameters: not enough to fit")
    opts = dict(max_nfev=max_nfev, diff_step=diff_step, ftol=ftol, xtol=xtol, reach=reach)
    run, status, message = _run(problem, problem.start(), opts, progress, t_start)
    if run.best is None:
        raise FitError("the model cannot be evaluated at the start parameters "
                       + ", ".join(f"{p.name} = {p.start:g}" for p in fps))
    provisional = noise == "auto" and any(f.noise[c].source == "second differences" for f in files for c in f.channels)
    z_provisional = any(n.source == "provisional" for d in zdata for n in d.noise.values())
    if (provisional or z_provisional) and status != "interrupted":
        new_files = _with_noise(files, residual_noise(problem, run.best, notes=notes)) if provisional else files
        new_z = (reestimated_noise(zdata, run.best.spectra, problem.n_residuals, problem.size + problem.n_offsets)
                 if z_provisional else zdata)
        problem = FitProblem(new_files, model, fps, instrument, cells, layout, problem.solver_options, new_z)
        first_nfev, first_njev = run.nfev, run.njev
        run, status, message = _run(problem, run.best.x, opts, progress, t_start)
        run.nfev += first_nfev
        run.njev += first_njev
    return _result(problem, run, status, message, notes, meas, t_start, spectra)


def _check_noise(noise, count: int):
    if isinstance(noise, str):
        if noise not in NOISE_MODES:
            raise ParameterError(f"noise = {noise!r}: unknown; allowed: {', '.join(NOISE_MODES)}, or a list of "
                                 "{channel: ARNoise} per file")
        return None
    out = [dict(n) for n in noise]
    if len(out) != count:
        raise ParameterError(f"noise: {len(out)} entries for {count} measurements")
    return out


def _status_warnings(status: str, message: str, max_nfev: int) -> list[str]:
    if status == "out_of_reach":
        return [f"{message}: the best point found is returned, its uncertainties are approximate"]
    if status == "max_nfev":
        return [f"not converged within {max_nfev} model evaluations: the best point found is returned"]
    if status == "interrupted":
        return ["interrupted: the best point found so far is returned"]
    if status == "failed":
        return [f"the optimiser failed ({message}): the best point found is returned"]
    return []


def _coordinate_names(problem: FitProblem) -> list[str]:
    return [p.name for p in problem.free] + [f"drive_delay_s[{f.source or k}]"
                                             for k, f in enumerate(problem.delay_files)]


def _uncertainties(problem: FitProblem, run: Optimisation, status: str, chi2_red: float) -> Uncertainties | None:
    xb = run.best.x
    if status == "interrupted":
        return None
    try:
        J = run.final_jacobian(xb)
    except KeyboardInterrupt:
        return None
    phys = problem.physics_values(xb)
    values = phys + [float(xb[i]) * f.drive.dt_s for i, f in zip(range(problem.n_physics, problem.size),
                                                                 problem.delay_files)]
    scales = ([abs(p.dvalue_dx(float(xb[i]))) for i, p in enumerate(problem.free)]
              + [f.drive.dt_s for f in problem.delay_files])
    unc = fit_uncertainties(J, chi2_red, _coordinate_names(problem), values, scales)
    unc.sigma_x = unc.sigma_x * np.asarray(scales)       # now in SI units of each coordinate
    return unc


def _instrument(problem: FitProblem, ev: Evaluation, unc: Uncertainties | None, chi2_red: float) -> list[InstrumentFit]:
    delays = problem.delays(ev.x)
    out = []
    for k, (f, off, delay) in enumerate(zip(problem.files, ev.offsets, delays)):
        offset_u, terms = {}, {}
        for c in f.channels:
            one = f.white_constant[c]
            fitted = problem.instrument.fits_offset(c)
            offset_u[c] = float(math.sqrt(chi2_red / float(one @ one))) if fitted and chi2_red > 0 else math.nan
            if c in f.white_basis:
                offset_u[c], terms[c] = _linear_terms(problem, f, c, ev.terms[k][c], chi2_red)
        delay_u = math.nan
        if f.fits_delay and unc is not None:
            delay_u = float(unc.sigma_x[problem.delay_slot[id(f)]])
        out.append(InstrumentFit(f.source, f.drive.hold, dict(off), offset_u, delay, delay_u,
                                 problem.instrument.sensor_time_s, terms))
    return out


def _linear_terms(problem: FitProblem, f, c: str, beta: np.ndarray, chi2_red: float) -> tuple[float, dict]:
    """(offset uncertainty, the channel's linear terms as reported) from the profiled basis:
    cov = chi2_red (R^T R)^-1 (offset first when it is fitted)."""
    from pyactuator.inference.fit.linear_nuisances import describe_terms

    _, R, has_offset, _ = f.white_basis[c]
    Rinv = np.linalg.inv(R)
    sd = np.sqrt(max(chi2_red, 0.0) * np.sum(Rinv**2, axis=1))
    offset_u = float(sd[0]) if has_offset else math.nan
    sd_terms = sd[1:] if has_offset else sd
    scale, unit = (1e6, "uA") if c == "current_A" else (1e6, "um")
    lin = problem.instrument.linear
    return offset_u, {"labels": lin.labels(c), "values": [float(v) for v in beta],
                      "uncertainties": [float(v) for v in sd_terms],
                      "text": describe_terms(lin, c, beta, f.meas.t_s, scale, unit)}


def _goodness(problem: FitProblem, ev: Evaluation):
    """Residuals (model + offset - data), model outputs with offsets, NRMSE, ln det, whitened parts."""
    residuals, model_outs, whitened = [], [], []
    pooled: dict[str, list] = {}
    log_det, at = 0.0, 0
    for k, (f, o) in enumerate(zip(problem.files, ev.outputs)):
        rr, mo, wr = {}, {}, {}
        for c in f.channels:
            mk = f.masks[c]
            n = int(mk.sum())
            mo[c] = o[c] + ev.nuisance(problem, k, c)
            rr[c] = np.where(mk, mo[c] - f.data[c], np.nan)
            wr[c] = ev.residual[at: at + n]
            at += n
            log_det += f.noise[c].log_det(n)
            pooled.setdefault(c, []).append((rr[c][mk], f.data[c][mk]))
        residuals.append(rr)
        model_outs.append(mo)
        whitened.append(wr)
    nrmse = {}
    for c, parts in pooled.items():
        d = np.concatenate([p[0] for p in parts])
        y = np.concatenate([p[1] for p in parts])
        span = float(y.max() - y.min())
        nrmse[channel_label(c)] = float(np.sqrt(np.mean(d**2)) / span) if span > 0 else math.inf
    for d in problem.impedance:
        log_det += sum(d.noise[c].log_det() for c in d.channels)
    nrmse.update(_impedance_nrmse(problem, ev))
    return residuals, model_outs, whitened, nrmse, log_det


def _impedance_nrmse(problem: FitProblem, ev: Evaluation) -> dict[str, float]:
    """RMS |model - data| / range of |data|, pooled over the impedance records, per channel."""
    pooled: dict[str, list] = {}
    for d, s in zip(problem.impedance, ev.spectra):
        for c in d.channels:
            mk = d.masks[c]
            pooled.setdefault(c, []).append((s[c][mk] - d.data[c][mk], np.abs(d.data[c][mk])))
    out = {}
    for c, parts in pooled.items():
        r = np.concatenate([p[0] for p in parts])
        mag = np.concatenate([p[1] for p in parts])
        span = float(mag.max() - mag.min())
        out[channel_label(c)] = float(np.sqrt(np.mean(np.abs(r) ** 2)) / span) if span > 0 else math.inf
    return out


def _result(problem: FitProblem, run: Optimisation, status: str, message: str, notes: list[str],
            meas: list[Measurement], t_start: float, spectra: Sequence[ImpedanceRecord] = ()) -> FitResult:
    best = run.best
    n_res = problem.n_residuals
    k_total = problem.size + problem.n_offsets
    chi2 = float(best.residual @ best.residual)
    chi2_red = chi2 / max(n_res - k_total, 1)
    unc = _uncertainties(problem, run, status, chi2_red)
    names = [p.name for p in problem.free]
    vals = problem.physics_values(best.x)
    warnings = list(notes)
    if problem.failed_evaluations:
        warnings.append(f"{problem.failed_evaluations} trial parameter set(s) could not be simulated (invalid "
                        "combination) and were rejected")
    if unc is None:
        warnings.append("uncertainties not computed (interrupted)")
        sigma = {n: math.nan for n in names}
        corr = np.full((len(names), len(names)), math.nan)
        cond = math.nan
    else:
        warnings += unc.warnings
        sigma = {n: float(unc.sigma_x[i]) for i, n in enumerate(names)}
        corr = unc.correlation[: len(names), : len(names)]
        cond = unc.condition_number
    lower, upper = problem.bounds()
    at_bound = bound_flags(best.x[: problem.n_physics], lower, upper, names)
    for n, side in at_bound.items():
        f = next(p for p in problem.free if p.name == n)
        warnings.append(f"{n} ended at its {side} bound ({f.lower if side == 'lower' else f.upper:g}): the optimum "
                        "may lie beyond it; widen bounds or check the model")
    warnings += _status_warnings(status, message, run.max_nfev)
    residuals, model_outs, whitened, nrmse, log_det = _goodness(problem, best)
    fitted = problem.model.with_params(apply_values(problem.model.params, problem.free, vals))
    return FitResult(
        model=fitted, free=names, values=dict(zip(names, vals)), uncertainties=sigma, correlation=corr,
        start={p.name: p.start for p in problem.free}, bounds={p.name: (p.lower, p.upper) for p in problem.free},
        cost=0.5 * chi2, chi2_reduced=chi2_red, n_residuals=n_res, nfev=run.nfev, njev=run.njev,
        status=status, message=message, warnings=warnings, at_bound=at_bound, nrmse=nrmse,
        bic=chi2 + log_det + k_total * math.log(n_res),
        noise_sigma=[{c: f.noise[c].sigma for c in f.channels} for f in problem.files],
        residuals=residuals, model_outputs=model_outs, elapsed_s=time.perf_counter() - t_start,
        cells=problem.cells, layout=problem.layout, condition_number=cond, measurements=meas,
        instrument=_instrument(problem, best, unc, chi2_red), noise=[dict(f.noise) for f in problem.files],
        whitened_residuals=whitened, n_fitted=k_total, impedance_records=list(spectra),
        impedance=impedance_fits(problem.impedance, best.spectra))
