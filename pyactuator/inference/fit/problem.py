"""The least-squares problem of a fit: data, noise, nuisances and the model, one object.

A :class:`FitProblem` holds everything that stays fixed while the optimiser moves: each
file's channels and masks, its drive reading (:mod:`pyactuator.io.drive`), its noise model
per channel (:mod:`pyactuator.inference.noise`), the instrument settings
(:mod:`pyactuator.inference.fit.instrument`) and the free parameters.  The optimiser's
coordinates are ``x = [physics..., drive delays...]``: one delay per file whose drive has
steps at unknown instants.  :meth:`FitProblem.evaluate` returns the whitened residual
with the offsets profiled out; :meth:`FitProblem.jacobian` its forward-difference
Jacobian (the strain-to-charge column is exact: every displacement of a linear model is
proportional to alpha).  Impedance records (:mod:`pyactuator.inference.fit.impedance`) add
their whitened complex residuals after the time records' (``impedance=``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from pyactuator.errors import MeasurementError, ParameterError, SimulationError
from pyactuator.inference.fit.impedance import ImpedanceData, impedance_alpha_column, impedance_residual, model_spectra
from pyactuator.inference.fit.instrument import Instrument, first_order_lag
from pyactuator.inference.fit.parameters import FreeParameter, apply_values
from pyactuator.inference.noise import ARNoise
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel

__all__ = ["FitProblem", "FileData", "Evaluation", "interpolate_nodes"]

_ALPHA = "strain_to_charge_m3_C"
_SIMULATION_ERRORS = (ParameterError, SimulationError, np.linalg.LinAlgError, ValueError, FloatingPointError)


def interpolate_nodes(v_nodes: np.ndarray, x_m: float, length_m: float) -> np.ndarray:
    """Displacement at ``x_m`` [m] (linear between the beam nodes 0 .. N) from v (N+1, T)."""
    n = v_nodes.shape[0] - 1
    xs = np.linspace(0.0, length_m, n + 1)
    j = max(min(int(np.searchsorted(xs, x_m, side="right")) - 1, n - 1), 0)
    w = (x_m - xs[j]) / (xs[j + 1] - xs[j])
    return (1 - w) * v_nodes[j] + w * v_nodes[j + 1]


@dataclass
class FileData:
    """One measurement as the fit sees it: channels used, data, masks, noise, drive."""

    meas: Measurement
    drive: Any                                  # SampledDrive
    channels: list[str]
    data: dict[str, np.ndarray]
    masks: dict[str, np.ndarray]
    noise: dict[str, ARNoise]
    outputs: list[str]                          # solver outputs needed
    fits_delay: bool = False                    # the drive delay of this file is a coordinate
    white_constant: dict[str, np.ndarray] = field(default_factory=dict)
    #: Per channel with profiled columns: (Q, R, has_offset, raw columns at every sample):
    #: Q R = the whitened columns [1 (when the offset is fitted), linear terms].
    white_basis: dict[str, tuple] = field(default_factory=dict)

    @property
    def source(self) -> str:
        """The file name (or "")."""
        return self.meas.source

    def whiten(self, channel: str, r: np.ndarray) -> np.ndarray:
        """Whitened residual of ``channel`` over its finite samples."""
        return self.noise[channel].whiten(r[self.masks[channel]])


@dataclass
class Evaluation:
    """The model at one point x: raw outputs, offsets and the whitened residual vector."""

    x: np.ndarray
    outputs: list[dict[str, np.ndarray]]        # model (sensor lag applied, no offsets)
    offsets: list[dict[str, float]]
    residual: np.ndarray                        # whitened, offsets profiled
    spectra: list[dict[str, np.ndarray]] = field(default_factory=list)   # impedance records' model (complex)
    #: Coefficients of each file's and channel's linear instrument terms (empty: none).
    terms: list[dict[str, np.ndarray]] = field(default_factory=list)

    def nuisance(self, problem: "FitProblem", k: int, channel: str) -> np.ndarray | float:
        """Offset plus linear terms of file k's ``channel`` at every sample (what the fit adds
        to the model)."""
        off = self.offsets[k][channel]
        beta = self.terms[k].get(channel) if self.terms else None
        if beta is None or not beta.size:
            return off
        return off + problem.files[k].white_basis[channel][3] @ beta

    @property
    def cost(self) -> float:
        """chi^2 / 2 of the whitened residual."""
        return 0.5 * float(self.residual @ self.residual)


class FitProblem:
    """Fixed data + noise + instrument + free parameters; evaluates residuals at x."""

    def __init__(self, files: list[FileData], model: ActuatorModel, free: list[FreeParameter],
                 instrument: Instrument, cells: int, layout: str, solver_options: Mapping[str, Any],
                 impedance: Sequence[ImpedanceData] = ()):
        self.files = files
        self.impedance = list(impedance)
        self.model = model
        self.free = free
        self.instrument = instrument
        self.cells = cells
        self.layout = layout
        self.solver_options = dict(solver_options)
        self.n_physics = len(free)
        self.delay_files = [f for f in files if f.fits_delay]
        self.delay_slot = {id(f): self.n_physics + i for i, f in enumerate(self.delay_files)}
        self.n_residuals = (sum(int(f.masks[c].sum()) for f in files for c in f.channels)
                            + sum(d.n_residuals for d in self.impedance))
        self.alpha_index = (next((i for i, p in enumerate(free) if p.name == _ALPHA and p.log), None)
                            if model.displacement_scales_with_alpha else None)
        self.failed_evaluations = 0
        for f in files:
            for c in f.channels:
                f.white_constant[c] = f.noise[c].whiten(np.ones(int(f.masks[c].sum())))
                self._profiled_basis(f, c)

    def _profiled_basis(self, f: FileData, c: str) -> None:
        """Q, R of the whitened profiled columns of one channel (offset and linear terms)."""
        from pyactuator.inference.fit.linear_nuisances import nuisance_columns

        X = nuisance_columns(self.instrument.linear, c, f.meas.t_s)
        has_offset = self.instrument.fits_offset(c)
        if not X.shape[1]:
            f.white_basis.pop(c, None)
            return
        mk = f.masks[c]
        cols = np.column_stack(([np.ones(int(mk.sum()))] if has_offset else []) + [X[mk]])
        Q, R = np.linalg.qr(f.noise[c].whiten(cols))
        f.white_basis[c] = (Q, R, has_offset, X)

    # ------------------------------------------------------------------ coordinates
    @property
    def size(self) -> int:
        """Number of optimiser coordinates (physics + delays)."""
        return self.n_physics + len(self.delay_files)

    @property
    def n_offsets(self) -> int:
        """Number of profiled offsets and linear instrument terms (counted as fitted
        parameters in the BIC)."""
        return sum(int(self.instrument.fits_offset(c)) + self.instrument.linear.count(c)
                   for f in self.files for c in f.channels)

    def start(self) -> np.ndarray:
        """x of the start point (delays at half a sample unless given)."""
        x = [p.to_x(p.start) for p in self.free]
        for k, f in enumerate(self.files):
            if not f.fits_delay:
                continue
            d = self.instrument.start_delay(k)
            d = f.drive.dt_s * 0.5 if d is None else min(max(d, 2e-6), f.drive.dt_s)
            x.append(d / f.drive.dt_s)
        return np.asarray(x, dtype=float)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of x (a delay lies within its sample interval)."""
        from pyactuator.io.drive import STEP_RAMP_S

        # a switch completes at least one ramp after the previous sample (the ramp must fit)
        lo = [p.to_x(p.lower) for p in self.free] + [STEP_RAMP_S / f.drive.dt_s for f in self.delay_files]
        hi = [p.to_x(p.upper) for p in self.free] + [1.0] * len(self.delay_files)
        return np.asarray(lo), np.asarray(hi)

    def physics_values(self, x: np.ndarray) -> list[float]:
        """SI values of the free physics parameters at x."""
        return [p.from_x(float(v)) for p, v in zip(self.free, x[: self.n_physics])]

    def delays(self, x: np.ndarray) -> list[float]:
        """Each file's drive delay [s] at x (NaN for files without unknown instants)."""
        out = []
        for k, f in enumerate(self.files):
            given = self.instrument.given_delay(k)
            if f.fits_delay:
                out.append(float(x[self.delay_slot[id(f)]]) * f.drive.dt_s)
            elif f.drive.has_unknown_instants:
                out.append(given if given is not None else 0.5 * f.drive.dt_s)
            else:
                out.append(math.nan)
        return out

    # ------------------------------------------------------------------ model
    def simulate(self, x: np.ndarray) -> list[dict[str, np.ndarray]] | None:
        """Model outputs on every file's samples (sensor lag applied), None if it cannot run."""
        sim = self.simulate_all(x)
        return None if sim is None else sim[0]

    def simulate_all(self, x: np.ndarray) -> tuple[list[dict[str, np.ndarray]], list[dict[str, np.ndarray]]] | None:
        """(time records' outputs, impedance records' complex model values) at x, None if it cannot run."""
        from pyactuator.solvers import make_solver

        try:
            params = apply_values(self.model.params, self.free, self.physics_values(x))
            model = self.model.with_params(params)
            outs, disc = [], model
            if self.files:
                solver = make_solver(model, self.cells, self.layout, options=self.solver_options)
                outs = [self._file_outputs(solver, f, d, params.geometry.length_m)
                        for f, d in zip(self.files, self.delays(x))]
                disc = solver.disc
                self._last_solver = (x[: self.n_physics].copy(), solver, params.geometry.length_m)
            spectra = (model_spectra(disc, self.impedance, self.cells, self.layout, self.instrument.sensor_time_s)
                       if self.impedance else [])
            return outs, spectra
        except _SIMULATION_ERRORS:
            self.failed_evaluations += 1
            return None

    def _file_outputs(self, solver, f: FileData, delay_s: float, length_m: float) -> dict[str, np.ndarray]:
        wave = f.drive.waveform(None if math.isnan(delay_s) else delay_s)
        r = solver.response(wave, f.meas.t_s, f.outputs)
        out = {}
        tau = self.instrument.sensor_time_s
        for c in f.channels:
            if c.startswith("displacement_m@"):
                y = interpolate_nodes(r["v_m"], float(c.split("@", 1)[1]), length_m)
            else:
                y = np.asarray(r[c][0], dtype=float)
            out[c] = first_order_lag(f.meas.t_s, y, tau) if (tau > 0 and c != "current_A") else y
        return out

    # ------------------------------------------------------------------ residuals
    def residual(self, outputs: list[dict[str, np.ndarray]],
                 spectra: Sequence[dict[str, np.ndarray]] = ()) -> tuple | None:
        """(whitened residual with offsets and linear terms profiled, offsets per file, linear
        terms' coefficients per file) or None if not finite; the impedance records' part
        (``spectra``) follows the time records'."""
        parts, offsets, terms = [], [], []
        for f, o in zip(self.files, outputs):
            off, beta = {}, {}
            for c in f.channels:
                w, off[c], b = self._channel_residual(f, c, o[c])
                if b is not None:
                    beta[c] = b
                parts.append(w)
            offsets.append(off)
            terms.append(beta)
        if self.impedance:
            parts.append(impedance_residual(self.impedance, spectra))
        r = np.concatenate(parts) if parts else np.zeros(0)
        return (r, offsets, terms) if np.all(np.isfinite(r)) else None

    def _channel_residual(self, f: FileData, c: str, model_y: np.ndarray) -> tuple[np.ndarray, float, Any]:
        mk = f.masks[c]
        w = f.noise[c].whiten(model_y[mk] - f.data[c][mk])
        basis = f.white_basis.get(c)
        fixed = 0.0 if self.instrument.fits_offset(c) else self.instrument.fixed_offset(c)
        if fixed:
            w = w + fixed * f.white_constant[c]
        if basis is not None:
            Q, R, has_offset, _ = basis
            coef = Q.T @ w
            beta = -np.linalg.solve(R, coef)
            w = w - Q @ coef
            return (w, float(beta[0]), beta[1:]) if has_offset else (w, fixed, beta)
        if not self.instrument.fits_offset(c):
            return w, fixed, None
        one = f.white_constant[c]
        offset = -float(one @ w) / float(one @ one)
        return w + offset * one, offset, None

    def project_offsets(self, column: list[dict[str, np.ndarray]]) -> np.ndarray:
        """A Jacobian column given as raw per-channel model derivatives, whitened and with
        the profiled offsets' and linear terms' directions removed (d residual / d parameter)."""
        parts = [np.zeros(0)]
        for f, o in zip(self.files, column):
            for c in f.channels:
                w = f.noise[c].whiten(o[c][f.masks[c]])
                basis = f.white_basis.get(c)
                if basis is not None:
                    w = w - basis[0] @ (basis[0].T @ w)
                elif self.instrument.fits_offset(c):
                    one = f.white_constant[c]
                    w = w - (float(one @ w) / float(one @ one)) * one
                parts.append(w)
        return np.concatenate(parts)

    def evaluate(self, x: np.ndarray) -> Evaluation | None:
        """The model, offsets and residual at x; None where the model cannot be evaluated."""
        x = np.asarray(x, dtype=float)
        sim = self.simulate_all(x)
        if sim is None:
            return None
        res = self.residual(*sim)
        if res is None:
            self.failed_evaluations += 1
            return None
        return Evaluation(x.copy(), sim[0], res[1], res[0], sim[1], res[2])

    def evaluate_delay_step(self, base: Evaluation, x: np.ndarray) -> Evaluation | None:
        """The problem at ``x``, which differs from ``base.x`` in one file's drive delay only:
        that file alone is simulated again, with the solver of the base's parameters (the
        other files' outputs are the base's).  Equal to :meth:`evaluate` (same solver, same
        parameters), with one file's simulation instead of every file's."""
        x = np.asarray(x, dtype=float)
        changed = np.flatnonzero(x != base.x)
        cached = getattr(self, "_last_solver", None)
        if (changed.size != 1 or changed[0] < self.n_physics or cached is None
                or not np.array_equal(cached[0], base.x[: self.n_physics]) or self.impedance):
            return self.evaluate(x)
        _, solver, length_m = cached
        k = next(j for j, f in enumerate(self.files) if self.delay_slot.get(id(f)) == changed[0])
        outs = list(base.outputs)
        try:
            outs[k] = self._file_outputs(solver, self.files[k], self.delays(x)[k], length_m)
        except _SIMULATION_ERRORS:
            self.failed_evaluations += 1
            return None
        res = self.residual(outs, base.spectra)
        if res is None:
            self.failed_evaluations += 1
            return None
        return Evaluation(x.copy(), outs, res[1], res[0], base.spectra, res[2])

    def alpha_column(self, ev: Evaluation) -> np.ndarray:
        """d residual / d ln(alpha): the displacements scale with alpha, the current does not."""
        column = [{c: (np.zeros_like(o[c]) if c == "current_A" else o[c]) for c in f.channels}
                  for f, o in zip(self.files, ev.outputs)]
        time_part = self.project_offsets(column)
        if not self.impedance:
            return time_part
        return np.concatenate([time_part, impedance_alpha_column(self.impedance, ev.spectra)])

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def channels_of(meas: Measurement, channels: Sequence[str] | None, where: str, notes: list[str],
                    single: bool) -> list[str]:
        """The channels of ``meas`` to fit (all present, or those of ``channels`` present)."""
        avail = meas.channels()
        use = list(avail) if channels is None else [c for c in channels if c in avail]
        if channels is not None:
            missing = [c for c in channels if c not in avail]
            if missing and single:
                raise MeasurementError(f"{where}: no data for channel(s) {', '.join(missing)}; present: "
                                       f"{', '.join(avail) or 'none'}")
            if missing:
                notes.append(f"{where} has no {', '.join(missing)}: fitted on {', '.join(use) or 'nothing'}")
        if not use:
            raise MeasurementError(f"{where}: nothing to fit (no current or displacement samples)")
        return use


def solver_outputs(channels: Sequence[str]) -> list[str]:
    """The solver outputs that give ``channels`` (``v_m`` for any ``displacement_m@X``)."""
    out = [c for c in ("current_A", "tip_displacement_m") if c in channels]
    if any(c.startswith("displacement_m@") for c in channels):
        out.append("v_m")
    return out


def check_positions(meas: Measurement, channels: Sequence[str], length_m: float, where: str) -> None:
    """Every ``displacement_m@X`` column must lie on the beam [0, L]."""
    for c in channels:
        if c.startswith("displacement_m@"):
            x = float(c.split("@", 1)[1])
            if not 0 <= x <= length_m * (1 + 1e-9):
                raise MeasurementError(f"{where}: column {c} is at x = {x:.6g} m, outside the beam "
                                       f"[0, {float(length_m):.6g}] m (the sample length)")
