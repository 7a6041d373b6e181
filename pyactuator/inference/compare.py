"""Compare a model with measurements: where, when and by how much the model fails.

:func:`compare` drives the model with each file's measured voltage (from rest at t = 0,
as a fit does) and compares every measured channel (``current_A``, ``tip_displacement_m``,
``displacement_m@X``) with the model::

    from pyactuator.io.measurement import read_measurement
    from pyactuator.inference.compare import compare
    cmp = compare([read_measurement("run1.csv")], ActuatorModel(preset("paper-9375x2000x200")))
    print(cmp.summary())
    from pyactuator.plotting.compare import comparison_plot
    comparison_plot(cmp)                 # axes; save with pyactuator.plotting.save_figure

Definitions (per channel, per file and pooled over the files):

* residual r = model - data (NaN where the data have no sample);
* ``rmse`` = sqrt(mean r^2); ``nrmse`` = rmse / (max - min of the measured channel), the
  NRMSE of docs/formats.md; ``max_abs_error`` = max |r| with its time and drive phase;
* ``noise_sigma``: the channel's white-noise level estimated from the data alone,
  :func:`pyactuator.inference.identify.noise_sigma` (robust MAD of second differences);
* **regions beyond the noise band**: the residual smoothed by a centred moving average of
  ``w`` samples (w = 2 % of a half period of the drive, at least 5 samples) is compared with
  the band +/- ``band_sigma`` sigma / sqrt(w) (the band of smoothed white noise); a region
  is a run of samples outside the band within one drive phase and of one sign (gaps
  shorter than w bridged), at least w samples long, whose mean raw residual is significant
  at 4 sigma (|mean| sqrt(m) / sigma >= 4 over its
  m samples), so that white noise alone almost never makes one.
* **drive phases** (from the measured voltage, :func:`pyactuator.inference.identify.find_switches`):
  ``rest``: drive ~0 V (|V| <= 2 % of max |V|) before the first switch, or after a switch
  to ~0 V once its after-switch window is over; ``after switch``: the first ``X`` seconds
  after each voltage switch, X = 3 tau (at most half the median half period), tau the decay
  time of the current after a switch (time for the switch-aligned mean current, minus its
  end level, to fall to 1/e of its first value), from the measured current when there is
  one, else from the model's; ``plateau``: the rest of each half period.

Impedance spectra: :func:`compare_impedance` (the model's frequency response at the measured
frequencies; NRMSE = RMS |Z_model - Z| / range of |Z|, relative errors, :class:`ImpedanceComparison`).

Model outputs: :func:`model_outputs` (the native exact solver; the non-linear solver for a
model with non-linear effects), driven by each file's drive as applied
(:meth:`~pyactuator.io.measurement.Measurement.sampled_drive`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyactuator.errors import FitError, MeasurementError, ParameterError
from pyactuator.inference.fit.problem import check_positions, interpolate_nodes, solver_outputs
from pyactuator.inference.noise import robust_white_noise
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import ActuatorParameters
from pyactuator.solvers.threads import one_blas_thread

__all__ = ["compare", "Comparison", "FileComparison", "ChannelComparison", "Region", "model_outputs",
           "simplified_drive", "drive_phases", "channel_label", "PHASES", "DEFAULT_BAND_SIGMA",
           "compare_impedance", "ImpedanceComparison"]

#: Labels of the drive phases.
PHASES = ("rest", "after switch", "plateau")
#: Half-width of the noise band, in standard deviations of the smoothed residual.
DEFAULT_BAND_SIGMA = 3.0
#: A region must have a mean residual significant at this many sigma.
REGION_MIN_Z = 4.0
#: |V| at or below this fraction of max |V| counts as ~0 V (rest).
REST_FRACTION = 0.02
#: Smoothing window: this fraction of a half period (at least MIN_WINDOW samples).
WINDOW_FRACTION = 0.02
MIN_WINDOW = 5


def channel_label(name: str) -> str:
    """Short channel name: "current", "tip_displacement", "displacement@X" (as in NRMSE keys)."""
    from pyactuator.inference.fit import channel_label as _label

    return _label(name)


# ===================================================================== model outputs
def simplified_drive(t_s: np.ndarray, voltage_V: np.ndarray):
    """The piecewise-linear drive through (t_s, voltage_V) with collinear samples removed
    (:func:`pyactuator.io.drive.without_collinear`: the same function up to rounding, a
    sampled square wave keeps only the samples around its switches; solvers that restart at
    every breakpoint run much faster on it)."""
    from pyactuator.io.drive import without_collinear
    from pyactuator.model.waveforms import PiecewiseLinear

    t, v = without_collinear(np.asarray(t_s, dtype=float).ravel(), np.asarray(voltage_V, dtype=float).ravel())
    return PiecewiseLinear(t, v)


def _as_model(model) -> ActuatorModel:
    if isinstance(model, ActuatorParameters):
        return ActuatorModel.from_parameters(model)
    if not isinstance(model, ActuatorModel):
        raise ParameterError(f"model: expected an ActuatorModel or ActuatorParameters, got {type(model).__name__}")
    return model


def _as_list(measurements) -> list[Measurement]:
    meas = [measurements] if isinstance(measurements, Measurement) else list(measurements)
    if not meas:
        raise ParameterError("no measurement given")
    for j, m in enumerate(meas):
        if not isinstance(m, Measurement):
            raise ParameterError(f"measurement {j}: expected a Measurement, got {type(m).__name__}")
        if m.voltage_V is None:
            raise MeasurementError(f"{m.source or f'measurement {j}'}: no voltage_V column: the model needs the drive")
    return meas


def model_outputs(measurements, model, cells: int = 10, layout: str = "centred",
                  solver=None, drive_hold: str | None = None) -> list[dict[str, np.ndarray]]:
    """The model's output on every measured channel of every file, ``[{channel: (T,) array}]``.

    Each file's measured voltage drives the model from rest at t = 0, read as
    :meth:`Measurement.sampled_drive` (``drive_hold`` overrides the file's reading; steps of
    an ``auto`` reading at half a sample); no instrument offsets.  ``solver``: a solver object
    for the model's discretisation to reuse (default: built through
    :class:`pyactuator.simulation.Simulation`, i.e. the native solver, or the non-linear one
    for non-linear effects).
    """
    meas = _as_list(measurements)
    model = _as_model(model)
    if solver is None:
        from pyactuator.simulation import Simulation

        sim = Simulation(model.params, cells=cells, effects=model.effects, coupling=model.coupling, layout=layout)
        solver = sim.solver
    L = model.params.geometry.length_m
    outs = []
    for j, m in enumerate(meas):
        chans = m.channels()
        # the current always: it sets the phases' decay time without a measured current
        names = solver_outputs(["current_A", *chans])
        check_positions(m, list(chans), L, m.source or f"measurement {j}")
        r = solver.response(m.sampled_drive(drive_hold).waveform(), m.t_s, names)
        o = {}
        for c in chans:
            if c.startswith("displacement_m@"):
                o[c] = interpolate_nodes(r["v_m"], float(c.split("@", 1)[1]), L)
            else:
                o[c] = np.asarray(r[c][0], dtype=float)
        if "current_A" not in o:
            o["_model_current_A"] = np.asarray(r["current_A"][0], dtype=float)
        outs.append(o)
    return outs


# ===================================================================== drive phases
@dataclass
class DrivePhases:
    """Phase label of every sample and the switches of one file's drive."""

    labels: np.ndarray              # (T,) index into PHASES
    switch_times_s: list[float]
    switch_index: np.ndarray        # (T,) index of the last switch at or before the sample, -1 before
    after_switch_s: float           # length X of the "after switch" window [s]
    decay_time_s: float             # tau used for X [s] (nan when not measurable)
    half_period_s: float            # median spacing of the switches [s] (nan for < 2 switches)
    rest_level: bool                # whether a ~0 V level exists

    def label(self, k: int) -> str:
        """Phase name of sample k."""
        return PHASES[int(self.labels[k])]


def _decay_time(t: np.ndarray, current: np.ndarray | None, switches) -> float:
    """Decay time of the switch-aligned mean current (to 1/e of its first value above the end level)."""
    if current is None or not switches:
        return math.nan
    taus = []
    for j, s in enumerate(switches):
        a = s.last + 1
        b = switches[j + 1].first if j + 1 < len(switches) else t.size - 1
        if b - a < 20:
            continue
        seg = current[a:b + 1]
        ok = np.isfinite(seg)
        if ok.sum() < 20:
            continue
        sign = math.copysign(1.0, s.after_V - s.before_V)
        y = sign * seg
        tail = np.nanmean(y[-max(3, y.size // 10):])
        y0 = y[0] - tail
        if not (np.isfinite(y0) and y0 > 0):
            continue
        below = np.flatnonzero(np.isfinite(y) & (y - tail <= y0 / math.e))
        if below.size:
            taus.append(float(t[a + below[0]] - t[a]))
    return float(np.median(taus)) if taus else math.nan


def drive_phases(t_s: np.ndarray, voltage_V: np.ndarray, current_A: np.ndarray | None = None,
                 after_switch_s: float | None = None) -> DrivePhases:
    """Label each sample "rest", "after switch" or "plateau" (definitions in the module docstring).

    ``current_A`` (measured or model) sets the decay time; ``after_switch_s`` overrides X.
    """
    from pyactuator.inference.identify import find_switches

    t = np.asarray(t_s, dtype=float)
    V = np.asarray(voltage_V, dtype=float)
    sw = find_switches(t, V, 0.05)
    vmax = float(np.max(np.abs(V))) if V.size else 0.0
    near0 = np.abs(V) <= REST_FRACTION * vmax if vmax > 0 else np.ones(V.size, bool)
    times = [s.time_s for s in sw]
    half = float(np.median(np.diff(times))) if len(times) >= 2 else math.nan
    tau = _decay_time(t, current_A, sw)
    if after_switch_s is not None:
        X = float(after_switch_s)
    else:
        if math.isfinite(tau):
            X = 3.0 * tau
        elif math.isfinite(half):
            X = 0.1 * half
        else:
            X = 0.1 * float(t[-1] - t[0])
        if math.isfinite(half):
            X = min(X, 0.5 * half)
    labels = np.full(t.size, 2, dtype=int)           # plateau
    idx = np.full(t.size, -1, dtype=int)
    if not sw:
        labels[near0] = 0
        return DrivePhases(labels, [], idx, X, tau, half, bool(near0.any()))
    first = sw[0].first
    labels[:first + 1][near0[:first + 1]] = 0
    for j, s in enumerate(sw):
        a = s.first + 1
        b = sw[j + 1].first + 1 if j + 1 < len(sw) else t.size
        idx[a:b] = j
        seg_t = t[a:b]
        after = seg_t < s.time_s + X
        lab = np.where(after, 1, 2)
        if abs(s.after_V) <= REST_FRACTION * vmax:
            lab = np.where(after, 1, 0)
        labels[a:b] = lab
    return DrivePhases(labels, times, idx, X, tau, half, bool(near0.any()))


# ===================================================================== results
@dataclass
class Region:
    """A stretch of one channel where the smoothed residual leaves the noise band."""

    channel: str
    file_index: int
    start_s: float
    end_s: float
    phase: str
    switch_index: int          # which switch's half period (-1: before the first switch)
    samples: int
    mean_residual: float       # model - data, SI unit of the channel
    peak_residual: float       # largest |smoothed residual| (signed) in the region
    z: float                   # |mean| sqrt(samples) / sigma

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        from pyactuator.inference.identify import _jsonable

        return _jsonable(dict(self.__dict__))

    def describe(self, unit_scale: float = 1.0, unit: str = "") -> str:
        """One line: where, which phase, how large."""
        sign = "above" if self.mean_residual > 0 else "below"
        return (f"{channel_label(self.channel)} {self.start_s:.2f}-{self.end_s:.2f} s ({self.phase}): model "
                f"{sign} data by {abs(self.mean_residual) * unit_scale:.3g} {unit} on average ({self.z:.0f} sigma)")


@dataclass
class ChannelComparison:
    """Model against data for one channel of one file (or pooled over the files)."""

    channel: str
    rmse: float
    nrmse: float
    max_abs_error: float
    time_of_max_s: float
    phase_of_max: str
    noise_sigma: float
    samples: int
    regions: list[Region] = field(default_factory=list)
    #: Half-width of the noise band of the smoothed residual [channel unit] (NaN when pooled).
    band_halfwidth: float = math.nan

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        from pyactuator.inference.identify import _jsonable

        d = {k: v for k, v in self.__dict__.items() if k != "regions"}
        d["regions"] = [r.to_dict() for r in self.regions]
        return _jsonable(d)


@dataclass
class FileComparison:
    """One measurement file: data, model, residuals, phases and per-channel metrics."""

    source: str
    t_s: np.ndarray
    voltage_V: np.ndarray
    data: dict[str, np.ndarray]
    model: dict[str, np.ndarray]
    residual: dict[str, np.ndarray]
    smoothed: dict[str, np.ndarray]
    window: int
    phases: DrivePhases
    channels: dict[str, ChannelComparison]


_SCALES = {"current_A": (1e3, "mA", 1e6, "uA")}
_DISP = (1e6, "um", 1e6, "um")


def _scales(channel: str) -> tuple[float, str, float, str]:
    return _SCALES.get(channel, _DISP)


@dataclass
class Comparison:
    """Result of :func:`compare`; see the module docstring for the definitions.

    ``files`` holds one :class:`FileComparison` per measurement; ``channels`` the metrics
    pooled over the files (NRMSE over the pooled range, the largest error of any file).
    """

    model: ActuatorModel
    cells: int
    band_sigma: float
    files: list[FileComparison]
    channels: dict[str, ChannelComparison]
    #: Instrument nuisances fitted with the physics fixed (empty when outputs were given).
    instrument: list = field(default_factory=list)
    #: Notes of the nuisance fit (how the noise was estimated, e.g. at its floor for noise-free data).
    notes: list = field(default_factory=list)

    @property
    def nrmse(self) -> dict[str, float]:
        """Pooled NRMSE per channel, keyed by short label ("current", "tip_displacement", ...)."""
        return {channel_label(c): v.nrmse for c, v in self.channels.items()}

    @property
    def regions(self) -> list[Region]:
        """Every region beyond the noise band, all files and channels, in time order per file."""
        return [r for f in self.files for c in f.channels.values() for r in c.regions]

    def to_dict(self) -> dict:
        """JSON-ready summary (no time series)."""
        from pyactuator.inference.identify import _jsonable

        return _jsonable({
            "model": {"effects": self.model.effect_names, "coupling": self.model.coupling, "cells": self.cells,
                      "parameters": self.model.params.flat()},
            "band_sigma": self.band_sigma,
            "nrmse": self.nrmse,
            "instrument": {(f.source or f"measurement {k}"): f.to_dict() for k, f in enumerate(self.instrument)},
            "notes": list(self.notes),
            "channels": {channel_label(c): v.to_dict() for c, v in self.channels.items()},
            "files": [{"source": f.source, "samples": int(f.t_s.size), "after_switch_s": f.phases.after_switch_s,
                       "decay_time_s": f.phases.decay_time_s, "smoothing_samples": f.window,
                       "channels": {channel_label(c): v.to_dict() for c, v in f.channels.items()}}
                      for f in self.files],
        })

    def summary(self) -> str:
        """Text report: errors per channel, noise, and where the model leaves the noise band."""
        eff = ", ".join(self.model.effect_names) or "no effects"
        lines = [f"comparison of {len(self.files)} file(s) with the model ({self.cells} cells, {eff})",
                 f"  {'channel':22s} {'RMSE':>11s} {'NRMSE':>9s} {'max |err|':>11s} {'at':>22s} {'noise':>10s}"]
        for c, v in self.channels.items():
            _, _, rs, ru = _scales(c)
            lines.append(f"  {channel_label(c):22s} {v.rmse * rs:8.4g} {ru:2s} {v.nrmse:9.3g} "
                         f"{v.max_abs_error * rs:8.4g} {ru:2s} {f'{v.time_of_max_s:.3f} s ({v.phase_of_max})':>22s} "
                         f"{v.noise_sigma * rs:7.3g} {ru}")
        lines += ["  instrument: " + inst.describe() for inst in self.instrument]
        lines += ["  note: " + n for n in self.notes]
        regs = self.regions
        if not regs:
            lines.append(f"  the residual stays within the noise band (+/-{self.band_sigma:g} sigma, smoothed) "
                         "everywhere")
        else:
            by_phase: dict[str, int] = {}
            for r in regs:
                by_phase[r.phase] = by_phase.get(r.phase, 0) + r.samples
            lines.append(f"  {len(regs)} region(s) beyond the noise band (+/-{self.band_sigma:g} sigma, smoothed); "
                         "samples by phase: " + ", ".join(f"{k} {v}" for k, v in by_phase.items()))
            for r in sorted(regs, key=lambda r: -r.z)[:12]:
                _, _, rs, ru = _scales(r.channel)
                where = (f"[{Path(self.files[r.file_index].source).name or f'file {r.file_index}'}] "
                         if len(self.files) > 1 else "")
                lines.append(f"    {where}{r.describe(rs, ru)}")
            if len(regs) > 12:
                lines.append(f"    ... {len(regs) - 12} more")
        return "\n".join(lines)


# ===================================================================== compare
def _moving_average(r: np.ndarray, w: int) -> np.ndarray:
    """Centred moving average over w samples, NaN-aware (NaN where the window has no sample)."""
    ok = np.isfinite(r)
    x = np.where(ok, r, 0.0)
    k = np.ones(w)
    num = np.convolve(x, k, mode="same")
    den = np.convolve(ok.astype(float), k, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[den < 0.5 * w] = np.nan
    return out


def _regions(channel: str, j: int, t: np.ndarray, r: np.ndarray, sm: np.ndarray, noise, w: int,
             band_sigma: float, phases: DrivePhases) -> list[Region]:
    """Runs of the smoothed residual outside the band (same phase, same sign, gaps < w bridged).

    ``noise`` is the channel's :class:`~pyactuator.inference.noise.ARNoise`: the band is
    ``band_sigma`` standard deviations of a w-sample mean of that noise, and a region's
    mean is judged against the long-run sigma (coloured noise has a wider band)."""
    sigma = noise.long_run_sigma
    if not (sigma > 0 and math.isfinite(sigma)):
        return []
    band = band_sigma * noise.mean_sd(w)
    out_mask = np.isfinite(sm) & (np.abs(sm) > band)
    n = t.size
    runs = []                      # (first, last, sign, phase)
    k = 0
    while k < n:
        if not out_mask[k]:
            k += 1
            continue
        m = k
        sign = np.sign(sm[k])
        while (m + 1 < n and out_mask[m + 1] and phases.labels[m + 1] == phases.labels[k]
               and np.sign(sm[m + 1]) == sign):
            m += 1
        if runs and runs[-1][2] == sign and runs[-1][3] == phases.labels[k] and k - runs[-1][1] <= w \
                and np.all(phases.labels[runs[-1][1]:k + 1] == phases.labels[k]):
            runs[-1] = (runs[-1][0], m, sign, phases.labels[k])
        else:
            runs.append((k, m, sign, phases.labels[k]))
        k = m + 1
    regs = []
    for k, m, sign, lab in runs:
        seg = r[k:m + 1]
        ok = np.isfinite(seg)
        cnt = int(ok.sum())
        if cnt < w:
            continue
        mean = float(np.mean(seg[ok]))
        z = abs(mean) * math.sqrt(cnt) / sigma
        if z < REGION_MIN_Z or np.sign(mean) != sign:
            continue
        sseg = sm[k:m + 1]
        p = int(np.nanargmax(np.abs(sseg)))
        regs.append(Region(channel, j, float(t[k]), float(t[m]), PHASES[int(lab)], int(phases.switch_index[k]), cnt,
                           mean, float(sseg[p]), z))
    return regs


def _metrics(channel: str, residuals: list[np.ndarray], data: list[np.ndarray], times: list[np.ndarray],
             phase_list: list[DrivePhases], sigma: float) -> ChannelComparison:
    r = np.concatenate(residuals)
    y = np.concatenate(data)
    ok = np.isfinite(r)
    if not ok.any():
        return ChannelComparison(channel, math.nan, math.nan, math.nan, math.nan, "", sigma, 0)
    rmse = float(np.sqrt(np.mean(r[ok] ** 2)))
    span = float(np.nanmax(y) - np.nanmin(y))
    nrmse = rmse / span if span > 0 else math.inf
    best, where = -1.0, (math.nan, "")
    for rr, tt, ph in zip(residuals, times, phase_list):
        okk = np.isfinite(rr)
        if not okk.any():
            continue
        k = int(np.nanargmax(np.abs(np.where(okk, rr, np.nan))))
        if abs(rr[k]) > best:
            best, where = float(abs(rr[k])), (float(tt[k]), ph.label(k))
    return ChannelComparison(channel, rmse, nrmse, best, where[0], where[1], sigma, int(ok.sum()))


@one_blas_thread
def compare(measurements, model, cells: int = 10, *, layout: str = "centred", band_sigma: float = DEFAULT_BAND_SIGMA,
            outputs: list[dict[str, np.ndarray]] | None = None, noise=None, instrument=None,
            drive_hold: str | None = None) -> Comparison:
    """Compare ``model`` with ``measurements`` channel by channel (see the module docstring).

    Parameters
    ----------
    measurements : one :class:`Measurement` or a list (each driven by its own voltage).
    model : :class:`ActuatorModel` (or :class:`ActuatorParameters`: no effects).
    cells : finite-difference cells N of the model.
    layout : ladder layout.
    band_sigma : half-width of the noise band in standard deviations of the smoothed residual.
    outputs : model outputs already computed (as :func:`model_outputs` returns them, or a
        fit's ``model_outputs``, which include its instrument offsets), to skip the simulation.
    noise : per file ``{channel: ARNoise}`` (e.g. a fit's ``noise``); default: estimated.
    instrument : the nuisances fitted with the physics fixed (default
        :class:`~pyactuator.inference.fit.Instrument`: offsets and drive delay; pass
        ``Instrument.none()`` to compare with the raw data); ignored with ``outputs``.
    drive_hold : overrides the files' ``drive_hold`` reading of the voltage.
    """
    meas = _as_list(measurements)
    model = _as_model(model)
    if not (math.isfinite(band_sigma) and band_sigma > 0):
        raise ParameterError(f"band_sigma = {band_sigma!r}: must be a finite number > 0")
    fitted_instrument, notes = [], []
    if outputs is None:
        from pyactuator.inference.fit import fit_model

        nuisance = fit_model(meas, model, [], cells, layout=layout, instrument=instrument, drive_hold=drive_hold,
                             noise=noise if noise is not None else "auto")
        outs = [dict(o) for o in nuisance.model_outputs]
        _add_model_current(meas, model, cells, layout, outs, drive_hold)
        noise, fitted_instrument = nuisance.noise, nuisance.instrument
        notes = [w for w in nuisance.warnings if "noise" in w]
    else:
        outs = outputs
    if len(outs) != len(meas):
        raise ParameterError(f"outputs: {len(outs)} entries for {len(meas)} measurements")
    files: list[FileComparison] = []
    pooled: dict[str, dict[str, list]] = {}
    for j, (m, o) in enumerate(zip(meas, outs)):
        chans = m.channels()
        if not chans:
            raise MeasurementError(f"{m.source or f'measurement {j}'}: no current or displacement samples to compare")
        cur = chans.get("current_A")
        if cur is None:
            cur = o.get("_model_current_A")
        phases = drive_phases(m.t_s, m.voltage_V, cur)
        dt = float(np.median(np.diff(m.t_s)))
        half = phases.half_period_s if math.isfinite(phases.half_period_s) else m.duration_s
        w = max(MIN_WINDOW, int(round(WINDOW_FRACTION * half / dt)))
        w = min(w, max(MIN_WINDOW, m.t_s.size // 10))
        data, mod, res, smo, per = {}, {}, {}, {}, {}
        for c, y in chans.items():
            if c not in o:
                raise ParameterError(f"outputs[{j}] has no channel {c!r}")
            yy = np.asarray(y, dtype=float)
            mo = np.asarray(o[c], dtype=float)
            r = np.where(np.isfinite(yy), mo - yy, np.nan)
            chan_noise = noise[j][c] if noise is not None and c in noise[j] else robust_white_noise(yy)
            sig = chan_noise.sigma
            sm = _moving_average(r, w)
            data[c], mod[c], res[c], smo[c] = yy, mo, r, sm
            cc = _metrics(c, [r], [yy], [m.t_s], [phases], sig)
            cc.regions = _regions(c, j, m.t_s, r, sm, chan_noise, w, band_sigma, phases)
            cc.band_halfwidth = band_sigma * chan_noise.mean_sd(w)
            per[c] = cc
            pl = pooled.setdefault(c, {"r": [], "y": [], "t": [], "ph": [], "sig": [], "n": [], "regions": []})
            pl["r"].append(r)
            pl["y"].append(yy)
            pl["t"].append(m.t_s)
            pl["ph"].append(phases)
            pl["sig"].append(sig)
            pl["n"].append(int(np.isfinite(yy).sum()))
            pl["regions"] += cc.regions
        files.append(FileComparison(m.source, m.t_s, m.voltage_V, data, mod, res, smo, w, phases, per))
    channels = {}
    for c, pl in pooled.items():
        sig = pl["sig"]
        n = np.asarray(pl["n"], dtype=float)
        s2 = np.asarray([s if math.isfinite(s) else 0.0 for s in sig]) ** 2
        pooled_sigma = float(math.sqrt(np.sum(n * s2) / np.sum(n))) if np.sum(n) > 0 else math.nan
        cc = _metrics(c, pl["r"], pl["y"], pl["t"], pl["ph"], pooled_sigma)
        cc.regions = list(pl["regions"])
        channels[c] = cc
    return Comparison(model, int(cells), float(band_sigma), files, channels, fitted_instrument, notes)


def _add_model_current(meas, model, cells, layout, outs, drive_hold) -> None:
    """The model's current for files without a measured current (it sets the drive phases)."""
    for m, o in zip(meas, outs):
        if "current_A" not in o:
            from pyactuator.solvers import make_solver

            wave = m.sampled_drive(drive_hold).waveform()
            r = make_solver(model, cells, layout).response(wave, m.t_s, ["current_A"])
            o["_model_current_A"] = np.asarray(r["current_A"][0], dtype=float)


# ===================================================================== impedance spectra
@dataclass
class ImpedanceComparison:
    """Result of :func:`compare_impedance`: the model against impedance spectra.

    ``fits`` holds one :class:`~pyactuator.inference.fit.impedance.ImpedanceFit` per record
    (complex model and residual at the measured frequencies, NRMSE = RMS |Z_model - Z| / range
    of |Z|, relative RMS, the largest relative error and its frequency); ``records`` the
    :class:`~pyactuator.io.impedance.ImpedanceRecord` objects.
    """

    model: ActuatorModel
    cells: int
    records: list
    fits: list

    @property
    def nrmse(self) -> dict[str, dict[str, float]]:
        """NRMSE per record (source) and channel ("impedance", "tip_per_volt")."""
        return {(z.source or f"impedance record {k}"): {channel_label(c): v for c, v in z.nrmse.items()}
                for k, z in enumerate(self.fits)}

    def to_dict(self) -> dict:
        """JSON-ready summary (no spectra)."""
        from pyactuator.inference.identify import _jsonable

        return _jsonable({
            "model": {"effects": self.model.effect_names, "coupling": self.model.coupling, "cells": self.cells,
                      "parameters": self.model.params.flat()},
            "impedance": {(z.source or f"impedance record {k}"): z.to_dict() for k, z in enumerate(self.fits)},
        })

    def summary(self) -> str:
        """Text report: the errors of every record and channel."""
        eff = ", ".join(self.model.effect_names) or "no effects"
        lines = [f"comparison of {len(self.fits)} impedance record(s) with the model ({self.cells} cells, {eff})"]
        lines += ["  " + z.describe() for z in self.fits]
        return "\n".join(lines)


def compare_impedance(records, model, cells: int = 10, *, layout: str = "centred",
                      sensor_time_s: float = 0.0) -> ImpedanceComparison:
    """Compare ``model`` with impedance spectra (:class:`~pyactuator.io.impedance.ImpedanceRecord`,
    one or a list): its frequency response
    (:func:`pyactuator.solvers.frequency.frequency_response`, linear models only) at every
    measured frequency, for the impedance and, where measured, the tip per volt.  Draw it with
    :func:`pyactuator.plotting.impedance.impedance_plot` (``measured=`` the record)."""
    from pyactuator.inference.fit.impedance import check_linear_model, impedance_data, impedance_fits, model_spectra
    from pyactuator.io.impedance import ImpedanceRecord

    recs = [records] if isinstance(records, ImpedanceRecord) else list(records)
    if not recs:
        raise ParameterError("no impedance record given")
    model = _as_model(model)
    try:
        check_linear_model(model)
    except FitError as exc:
        raise ParameterError(str(exc)) from None
    data = impedance_data(recs, None, None, [])
    spectra = model_spectra(model, data, cells, layout, sensor_time_s)
    return ImpedanceComparison(model, int(cells), recs, impedance_fits(data, spectra))
