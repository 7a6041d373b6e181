"""The outcome of a fit: values, uncertainties, goodness, instrument nuisances, noise."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pyactuator.inference.fit.impedance import ImpedanceFit
from pyactuator.inference.fit.instrument import InstrumentFit
from pyactuator.inference.noise import ARNoise
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import ActuatorParameters, save_parameters

__all__ = ["FitResult", "channel_label"]


def channel_label(name: str) -> str:
    """The short channel name used in ``nrmse`` ("current", "tip_displacement", "displacement@X",
    "impedance", "tip_per_volt")."""
    if name == "current_A":
        return "current"
    if name == "tip_displacement_m":
        return "tip_displacement"
    if name.startswith("displacement_m@"):
        return "displacement@" + name.split("@", 1)[1]
    if name in ("impedance_ohm", "tip_per_volt_m_V"):            # impedance records' complex channels
        return {"impedance_ohm": "impedance", "tip_per_volt_m_V": "tip_per_volt"}[name]
    return name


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
    #: Instrument nuisances fitted per file (offsets, drive delay), never physics.
    instrument: list[InstrumentFit] = field(default_factory=list)
    #: Noise model per file and channel (AR(p); white = AR(0)).
    noise: list[dict[str, ARNoise]] = field(default_factory=list, repr=False)
    #: Whitened residual per file and channel (finite samples only), for the noise tests.
    whitened_residuals: list[dict[str, np.ndarray]] = field(default_factory=list, repr=False)
    #: Number of fitted parameters in the BIC: physics + delays + offsets.
    n_fitted: int = 0
    #: Impedance records fitted (beside the time records in ``measurements``).
    impedance_records: list = field(default_factory=list, repr=False)
    #: The model against each impedance record (complex model, residuals, NRMSE, noise).
    impedance: list[ImpedanceFit] = field(default_factory=list, repr=False)

    @property
    def params(self) -> ActuatorParameters:
        """The fitted parameter set (start parameters with the fitted values)."""
        return self.model.params

    @property
    def success(self) -> bool:
        """True when the optimiser converged."""
        return self.status == "converged"

    def save_params(self, path: str | Path) -> Path:
        """Write the fitted model as parameter TOML (readable by ``--params``): the fitted
        parameters, and every active effect as an ``[effects.NAME]`` table at its fitted values
        (a table makes its effect active when read; one value per quantity)."""
        return save_parameters(self.params.with_active_effects(self.model.effects), path)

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
            "noise": [{c: n.to_dict() for c, n in d.items()} for d in self.noise],
            "instrument": {(f.source or f"measurement {k}"): f.to_dict() for k, f in enumerate(self.instrument)},
            "elapsed_s": self.elapsed_s,
            "cells": self.cells,
            "layout": self.layout,
            "effects": self.model.effect_names,
            "coupling": self.model.coupling,
            "measurements": [m.source or f"measurement {k}" for k, m in enumerate(self.measurements)],
            "impedance": {(z.source or f"impedance record {k}"): z.to_dict() for k, z in enumerate(self.impedance)},
            "parameters": self.params.flat(),
        })

    def summary(self) -> str:
        """Human-readable report: values, uncertainties, correlations, fit quality, warnings."""
        spectra = f" and {len(self.impedance)} impedance record(s)" if self.impedance else ""
        lines = [f"fit of {len(self.measurements)} measurement(s){spectra}, {self.n_residuals} residuals, model "
                 f"{self.cells} cells ({', '.join(self.model.effect_names) or 'no effects'}): {self.status} "
                 f"after {self.nfev} model evaluations, {self.elapsed_s:.3g} s",
                 f"  {'parameter':34s} {'start':>12s} {'fitted':>14s} {'uncertainty':>12s}"]
        for n in self.free:
            v, u = self.values[n], self.uncertainties[n]
            rel = f"({100 * u / abs(v):.2g} %)" if v and math.isfinite(u) else ""
            flag = f"  at {self.at_bound[n]} bound" if n in self.at_bound else ""
            shown = f"{u:12.3g}" if not math.isnan(u) else f"{'undetermined':>12s}"
            lines.append(f"  {n:34s} {self.start[n]:12.5g} {v:14.6g} {shown} {rel}{flag}")
        if len(self.free) > 1:
            lines.append("  correlation: " + "; ".join(
                f"{a}/{b} {self.correlation[i, j]:+.3f}" for i, a in enumerate(self.free)
                for j, b in enumerate(self.free) if j > i))
        lines.append("  NRMSE: " + ", ".join(f"{k} {v:.3g}" for k, v in self.nrmse.items())
                     + f"; reduced chi^2 {self.chi2_reduced:.4g}; BIC {self.bic:.6g}")
        for inst in self.instrument:
            lines.append("  instrument: " + inst.describe())
        for k, d in enumerate(self.noise):
            lines.append(f"  noise ({self.measurements[k].source or f'measurement {k}'}): " + "; ".join(
                f"{channel_label(c)} {n.to_dict()['model']} sigma {n.sigma:.3g}" for c, n in d.items()))
        for z in self.impedance:
            lines.append("  impedance " + z.describe())
        if self.message:
            lines.append(f"  optimiser: {self.message}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)
