"""The impedance block of a fit: spectra (:class:`~pyactuator.io.impedance.ImpedanceRecord`)
as residuals of the same least-squares problem as the time records.

Model: :func:`pyactuator.solvers.frequency.frequency_response` of the trial model (the
discretisation the time-domain solver uses when the fit has time records too), at every
record's frequencies at once: Z at the clamp and, where measured, the tip per volt.

Residuals (the choice): the real and the imaginary part of (model - data) of every point,
each divided by ``sigma_k = eps |data_k|`` (*modulus weighting*, the proportional error
structure of impedance analysers: Boukamp, Orazem & Tribollet; impedance.py's
``weight_by_modulus``).  To first order (model - data) / |data| = d ln|Z| + j d phase, so
this is the log-modulus-and-phase fit with equal weights, but it stays defined and smooth
where a phase wraps or a point is noisy, and it is the objective of the peer fitters.

Noise model: proportional complex noise, independent Gaussian of standard deviation
``eps |Z_k|`` on each part of each point, one ``eps`` per record and channel (impedance,
tip per volt).  ``eps`` is given (``impedance_noise``, dimensionless) or estimated from the
residual of a first fit: eps^2 = sum |r_k / data_k|^2 / (2 K) x n / (n - k_fit) (the
residual's share of the degrees of freedom), after which the fit is repeated with it.  That
estimate absorbs any misfit of the model, as the time records' residual estimate does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from pyactuator.errors import FitError, MeasurementError, ParameterError
from pyactuator.io.impedance import ImpedanceRecord

__all__ = ["IMPEDANCE_CHANNELS", "ProportionalNoise", "ImpedanceData", "ImpedanceFit", "impedance_data",
           "model_spectra", "impedance_residual", "impedance_alpha_column", "reestimated_noise", "impedance_fits",
           "PROVISIONAL_RELATIVE_NOISE"]

#: Complex channels of an impedance record, as the fit names them.
IMPEDANCE_CHANNELS = ("impedance_ohm", "tip_per_volt_m_V")
#: Relative noise of the first pass when none is given (replaced by the residual's estimate).
PROVISIONAL_RELATIVE_NOISE = 0.01


@dataclass(frozen=True)
class ProportionalNoise:
    """Independent Gaussian noise of ``relative * |data_k|`` on the real and on the imaginary
    part of point k (``relative`` dimensionless); ``source``: "given", "provisional" or
    "residual"."""

    relative: float
    scale: np.ndarray               # |data_k| of the channel's finite points
    source: str

    @property
    def sigma(self) -> float:
        """The relative standard deviation eps (per component)."""
        return self.relative

    def whiten(self, r: np.ndarray) -> np.ndarray:
        """(2K,) real vector [Re r / sigma_k, Im r / sigma_k] of the complex residual r (K,)."""
        s = self.relative * self.scale
        return np.concatenate([r.real / s, r.imag / s])

    def log_det(self) -> float:
        """ln det(2 pi Sigma) over the 2K components (the BIC's normalisation)."""
        return float(2.0 * np.sum(np.log(2.0 * np.pi * (self.relative * self.scale) ** 2)))

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {"model": "proportional complex", "relative_sigma": self.relative, "source": self.source}


@dataclass
class ImpedanceData:
    """One impedance record as the fit sees it: channels used, complex data, masks, noise."""

    record: ImpedanceRecord
    channels: list[str]
    data: dict[str, np.ndarray]
    masks: dict[str, np.ndarray]
    noise: dict[str, ProportionalNoise]

    @property
    def source(self) -> str:
        """The file name (or "")."""
        return self.record.source

    @property
    def n_residuals(self) -> int:
        """Real residuals: two per finite point and channel."""
        return sum(2 * int(self.masks[c].sum()) for c in self.channels)

    def whitened(self, c: str, model: np.ndarray) -> np.ndarray:
        """Whitened residual of channel ``c`` for the complex model values at every frequency."""
        mk = self.masks[c]
        return self.noise[c].whiten(model[mk] - self.data[c][mk])

    def with_noise(self, noise: dict[str, ProportionalNoise]) -> "ImpedanceData":
        """The same data with another noise model."""
        return ImpedanceData(self.record, self.channels, self.data, self.masks, dict(noise))


def _relative(given, where: str) -> float | None:
    if given is None:
        return None
    g = float(given)
    if not (math.isfinite(g) and g > 0):
        raise ParameterError(f"impedance_noise = {given!r} ({where}): must be a finite relative sigma > 0 "
                             "(e.g. 0.005 for 0.5 % of |Z| per component)")
    return g


def check_sign_convention(record: ImpedanceRecord, where: str, notes: list[str]) -> None:
    """Refuse a spectrum whose Im Z is > 0 at every frequency (an export of -Im Z: a capacitive
    sample has Im Z < 0 in the convention V / I with I into the actuator); note it when most
    of the points are > 0."""
    im = np.imag(np.asarray(record.impedance_ohm))
    im = im[np.isfinite(im)]
    if not im.size:
        return
    positive = int(np.sum(im > 0))
    if positive == im.size:
        raise MeasurementError(f"{where}: Im Z > 0 at every frequency ({im.size} points): the sign convention looks "
                               "flipped (a -Im Z export?); pyactuator expects Im Z < 0 for a capacitive sample "
                               "(Z = V / I, I into the actuator): flip the sign of the imaginary column "
                               "(z_imag_ohm in a pyactuator CSV; export Im Z, not -Im Z, from the potentiostat)")
    if positive > im.size / 2:
        notes.append(f"{where}: Im Z > 0 at {positive} of {im.size} frequencies: a capacitive sample has Im Z < 0; "
                     "check the sign of the imaginary column")


def impedance_data(records: Sequence[ImpedanceRecord], channels: Sequence[str] | None,
                   relative_noise: float | dict | None, notes: list[str]) -> list[ImpedanceData]:
    """The fixed per-record data: channels (all present, or those of ``channels``), masks and
    noise (``relative_noise``: one eps for every channel, ``{channel: eps}``, or None to
    estimate it from the residual of a first fit)."""
    out = []
    for j, rec in enumerate(records):
        where = rec.source or f"impedance record {j}"
        check_sign_convention(rec, where, notes)
        avail = rec.channels()
        use = list(avail) if channels is None else [c for c in channels if c in avail]
        if channels is not None and not use:
            raise MeasurementError(f"{where}: nothing to fit among the channels {', '.join(channels)}; an "
                                   f"impedance record has {', '.join(avail)}")
        noise = {}
        for c in use:
            given = relative_noise.get(c) if isinstance(relative_noise, dict) else relative_noise
            eps = _relative(given, c)
            scale = np.abs(avail[c][np.isfinite(avail[c])])
            if np.any(scale == 0):
                raise MeasurementError(f"{where}: {c} is 0 at some frequency: proportional noise needs |value| > 0")
            noise[c] = ProportionalNoise(eps if eps is not None else PROVISIONAL_RELATIVE_NOISE, scale,
                                         "given" if eps is not None else "provisional")
            if eps is None:
                notes.append(f"{where} {c}: relative noise estimated from the residual of a first fit (it absorbs "
                             "any misfit of the model); give impedance_noise (--z-noise) to fix it")
        out.append(ImpedanceData(rec, use, {c: avail[c] for c in use}, {c: np.isfinite(avail[c]) for c in use},
                                 noise))
    return out


def check_linear_model(model) -> None:
    """Impedance records need a linear model (the frequency response is small-signal)."""
    bad = [e.name for e in model.effects if not e.linear]
    if bad:
        raise FitError(f"impedance records need a linear model; non-linear effect(s) {', '.join(bad)} are active "
                       "(drop them, or fit the time records alone)")


def model_spectra(model_or_disc, data: Sequence[ImpedanceData], cells: int, layout: str,
                  sensor_time_s: float = 0.0) -> list[dict[str, np.ndarray]]:
    """Complex model values {channel: (K,)} of every record, from one frequency response at
    all records' frequencies (``model_or_disc``: a model, or a discretisation to reuse)."""
    from pyactuator.solvers.frequency import frequency_response

    f = np.concatenate([d.record.frequency_Hz for d in data])
    resp = frequency_response(model_or_disc, f, cells, layout, sensor_time_s=sensor_time_s)
    out, at = [], 0
    for d in data:
        k = d.record.size
        full = {"impedance_ohm": resp.impedance_ohm[at: at + k], "tip_per_volt_m_V": resp.tip_per_volt_m_V[at: at + k]}
        out.append({c: np.asarray(full[c]) for c in d.channels})
        at += k
    return out


def impedance_residual(data: Sequence[ImpedanceData], spectra: Sequence[dict[str, np.ndarray]]) -> np.ndarray:
    """Whitened residual of every record and channel, concatenated (record, channel, Re then Im)."""
    parts = [d.whitened(c, s[c]) for d, s in zip(data, spectra) for c in d.channels]
    return np.concatenate(parts) if parts else np.zeros(0)


def impedance_alpha_column(data: Sequence[ImpedanceData], spectra: Sequence[dict[str, np.ndarray]]) -> np.ndarray:
    """d residual / d ln(alpha): the tip per volt scales with alpha, the impedance does not."""
    parts = []
    for d, s in zip(data, spectra):
        for c in d.channels:
            if c == "impedance_ohm":
                parts.append(np.zeros(2 * int(d.masks[c].sum())))
            else:
                mk = d.masks[c]
                parts.append(d.noise[c].whiten(s[c][mk]))
    return np.concatenate(parts) if parts else np.zeros(0)


def reestimated_noise(data: Sequence[ImpedanceData], spectra: Sequence[dict[str, np.ndarray]], n_total: int,
                      k_fitted: int) -> list[ImpedanceData]:
    """Every record with its provisional noise replaced by the residual's relative sigma (module doc)."""
    share = n_total / max(n_total - k_fitted, 1)
    out = []
    for d, s in zip(data, spectra):
        noise = {}
        for c in d.channels:
            n = d.noise[c]
            if n.source != "provisional":
                noise[c] = n
                continue
            mk = d.masks[c]
            rel = np.abs((s[c][mk] - d.data[c][mk]) / d.data[c][mk])
            eps = math.sqrt(float(np.sum(rel**2)) / (2 * rel.size) * share)
            noise[c] = ProportionalNoise(max(eps, 1e-12), n.scale, "residual")
        out.append(d.with_noise(noise))
    return out


@dataclass
class ImpedanceFit:
    """The model against one impedance record at the fitted parameters.

    ``model[channel]`` / ``residual[channel]`` (model - data) are complex, NaN where the record
    has no sample; ``nrmse[channel]`` = RMS |residual| / (max |data| - min |data|) (the
    package's NRMSE: RMS residual over the measured range), ``relative_rms[channel]`` =
    RMS |residual / data|, ``max_relative[channel]`` = max |residual / data| and
    ``at_frequency_Hz[channel]`` where it is; ``noise`` the noise model used.
    """

    source: str
    frequency_Hz: np.ndarray
    data: dict[str, np.ndarray]
    model: dict[str, np.ndarray]
    residual: dict[str, np.ndarray]
    nrmse: dict[str, float]
    relative_rms: dict[str, float]
    noise: dict[str, ProportionalNoise]
    max_relative: dict[str, float] = field(default_factory=dict)
    at_frequency_Hz: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary (no arrays)."""
        return {"nrmse": self.nrmse, "relative_rms": self.relative_rms, "max_relative": self.max_relative,
                "at_frequency_Hz": self.at_frequency_Hz, "points": int(self.frequency_Hz.size),
                "noise": {c: n.to_dict() for c, n in self.noise.items() if n.source != "provisional"}}

    def describe(self) -> str:
        """One line: file, errors and noise per channel."""
        parts = []
        for c in self.nrmse:
            text = (f"{c}: NRMSE {self.nrmse[c]:.3g}, relative RMS {self.relative_rms[c]:.3g}, largest "
                    f"{self.max_relative[c]:.3g} at {self.at_frequency_Hz[c]:.4g} Hz")
            n = self.noise.get(c)
            if n is not None and n.source != "provisional":
                text += f", noise {n.relative:.3g} |value| per component ({n.source})"
            parts.append(text)
        return f"{self.source or 'impedance record'}: " + "; ".join(parts)


def impedance_fits(data: Sequence[ImpedanceData], spectra: Sequence[dict[str, np.ndarray]]) -> list[ImpedanceFit]:
    """:class:`ImpedanceFit` of every record at the model values ``spectra``."""
    out = []
    for d, s in zip(data, spectra):
        res, nrmse, rel, worst, where = {}, {}, {}, {}, {}
        for c in d.channels:
            mk = d.masks[c]
            r = np.where(mk, s[c] - d.data[c], np.nan + 0j)
            res[c] = r
            mag = np.abs(d.data[c][mk])
            span = float(mag.max() - mag.min())
            rms = float(np.sqrt(np.mean(np.abs(r[mk]) ** 2)))
            nrmse[c] = rms / span if span > 0 else math.inf
            e = np.abs(r[mk] / d.data[c][mk])
            rel[c] = float(np.sqrt(np.mean(e**2)))
            k = int(np.argmax(e))
            worst[c], where[c] = float(e[k]), float(d.record.frequency_Hz[mk][k])
        out.append(ImpedanceFit(d.source, d.record.frequency_Hz, dict(d.data), dict(s), res, nrmse, rel,
                                dict(d.noise), worst, where))
    return out
