"""Diagnosis of impedance spectra: which effect's frequency signature the data show.

:func:`diagnose_impedance` does for spectra (:class:`~pyactuator.io.impedance.ImpedanceRecord`)
what :func:`pyactuator.inference.diagnose.diagnose` does for time records, in two parts:

1. **Signatures of the measured spectrum** (:func:`spectrum_signatures`, model-free), each effect
   described in frequency terms:

   * *sheet resistance* (``surface_resistance``): a stretch of the Nyquist curve at 45 degrees
     (tangent angle 35-55 degrees over at least half a decade) above the capacitive line: the
     RC transmission line's sqrt(j omega) regime; Re Z rises by about R_s / 3 across it;
   * *leakage*: a finite DC limit, -phase below 20 degrees and |Z| flat (log-log slope above
     -0.25) at the lowest frequencies: Z(0) is a resistance, the membrane conducts;
   * without either: capacitive at the lowest frequency (-phase above 70 degrees), C ~ -1/(omega Im Z).

   *Ion diffusion* (a second, slower charging path: the capacitive line bends, a second arc, a
   |Z| slope shallower than -1) is described from its fitted candidate only (part 2): its bend
   of a few degrees is not told apart from 0.5 % noise by the curve's shape alone.

2. **Candidate effects fitted** (the model's verdict): the baseline (``through_resistance_ohm``,
   ``capacitance_F``, plus ``strain_to_charge_m3_C`` with a tip channel) is fitted, then each
   candidate effect the spectrum can see (screened: switched on at its defaults, the whitened
   residual must move by ``SCREEN_MIN_CHI2``) is fitted on top with its parameters free;
   stepwise, the candidate with the lowest BIC joins while delta BIC < ``DELTA_BIC_THRESHOLD``
   (-10, as for time records), at most ``steps`` times.  Noise: proportional, ``impedance_noise``
   or, when not given, estimated once from the smallest residual per degree of freedom among
   the *full* model (the baseline with every visible candidate at once: the most flexible model,
   whose residual is the closest to the noise, as Mallows' C_p takes sigma from the full
   regression), the baseline and each candidate alone (a full model that its many parameters
   kept the optimiser from fitting must not claim more noise than a simpler fit leaves), and
   then the same for every fit, so the BIC compare (delta BIC = delta chi^2 + delta k ln n).
   Candidates within |DELTA_BIC_THRESHOLD| of the best are indistinguishable on the data: the
   one with the fewest parameters is chosen (said in ``notes``; e.g. ion diffusion's second RC
   branch mimics a transmission line over a few decades).  A candidate whose fitted parameters
   are not all identifiable (relative uncertainty above 50 %, or at a bound) is not chosen:
   e.g. contact resistance beside a free through resistance (the two mostly add).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from pyactuator.errors import FitError, ParameterError, SimulationError
from pyactuator.inference.diagnose.thresholds import (
    _ALPHA,
    _C,
    _R,
    DELTA_BIC_THRESHOLD,
    LINEAR_FTOL,
    MAX_RELATIVE_UNCERTAINTY,
    SCREEN_MIN_CHI2,
)
from pyactuator.inference.fit import fit_model
from pyactuator.inference.fit.impedance import (
    PROVISIONAL_RELATIVE_NOISE,
    check_linear_model,
    check_sign_convention,
    impedance_data,
    impedance_residual,
    model_spectra,
)
from pyactuator.inference.noise import NOISE_FLOOR_RELATIVE
from pyactuator.io.impedance import ImpedanceRecord
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import ActuatorParameters
from pyactuator.solvers.threads import one_blas_thread

__all__ = ["diagnose_impedance", "spectrum_signatures", "ImpedanceDiagnosis", "Signature", "ImpedanceCandidate"]

_FIT_ERRORS = (FitError, SimulationError, ParameterError, np.linalg.LinAlgError, ValueError)


# ===================================================================== model-free signatures
@dataclass(frozen=True)
class Signature:
    """One feature of a measured spectrum: ``name``, the effects it points at, a value with its
    unit, the frequency band [Hz] and the sentence that describes it."""

    name: str
    effects: tuple[str, ...]
    value: float
    unit: str
    band_Hz: tuple[float, float]
    text: str

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"name": self.name, "effects": list(self.effects), "value": self.value, "unit": self.unit,
                "band_Hz": list(self.band_Hz), "text": self.text}


#: A Nyquist step shorter than this fraction of |Z| gives no angle (noise would set it).
MIN_NYQUIST_STEP = 0.02


def _nyquist_angle_deg(f: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Tangent angle of the Nyquist curve (-Im Z against Re Z) walked from high to low frequency,
    per interval of the ascending frequencies ``f`` [degrees; 90 = a capacitor's vertical line];
    NaN where the step is shorter than ``MIN_NYQUIST_STEP`` |Z|."""
    d = np.diff(z)
    theta = np.degrees(np.arctan2(d.imag, -d.real))
    return np.where(np.abs(d) >= MIN_NYQUIST_STEP * np.abs(z[1:]), theta, np.nan)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of every run of True (stop exclusive)."""
    out, start = [], None
    for k, m in enumerate(list(mask) + [False]):
        if m and start is None:
            start = k
        elif not m and start is not None:
            out.append((start, k))
            start = None
    return out


def _sheet_signature(f, z, theta) -> Signature | None:
    best = None
    for a, b in _runs((theta >= 35.0) & (theta <= 55.0)):
        span = math.log10(f[b] / f[a])              # intervals a .. b-1 join points a .. b
        if span >= 0.5 and (best is None or span > best[2]):
            best = (a, b, span)
    if best is None:
        return None
    a, b, span = best
    rise = float(z[a].real - z[b].real)
    return Signature("nyquist_45_degrees", ("surface_resistance",), rise, "ohm", (float(f[a]), float(f[b])),
                     f"a 45-degree line in the Nyquist plot from {f[a]:.3g} to {f[b]:.3g} Hz ({span:.2g} decades; "
                     f"Re Z rises by {rise:.3g} ohm across it): resistance distributed along the electrodes "
                     "(sheet resistance: the RC line's sqrt(j omega) regime, across all of which Re Z rises by "
                     "R_s / 3)")


def _low_frequency_signatures(f, z) -> list[Signature]:
    out = []
    phase = -np.degrees(np.angle(z))
    k = min(3, f.size - 1)
    slope = float(np.polyfit(np.log10(f[: k + 1]), np.log10(np.abs(z[: k + 1])), 1)[0])
    band = (float(f[0]), float(f[k]))
    if phase[0] < 20.0 and slope > -0.25:
        out.append(Signature("dc_limit", ("leakage",), float(z[0].real), "ohm", band,
                             f"a finite DC limit: at {f[0]:.3g} Hz -phase is {phase[0]:.3g} degrees and |Z| is flat "
                             f"(slope {slope:.2f}), Z -> {z[0].real:.4g} ohm: a DC path through the membrane "
                             "(leakage; R_cc ~ that resistance minus the series resistance)"))
        return out
    if phase[0] > 70.0:
        c = float(-1.0 / (2 * np.pi * f[0] * z[0].imag))
        out.append(Signature("capacitive_limit", (), c, "F", band,
                             f"capacitive at the lowest frequency ({f[0]:.3g} Hz: -phase {phase[0]:.3g} degrees, "
                             f"|Z| slope {slope:.2f}; C ~ {c:.4g} F): no DC path visible (no leakage down to "
                             f"{f[0]:.3g} Hz)"))
    return out


def spectrum_signatures(record: ImpedanceRecord) -> list[Signature]:
    """The frequency signatures of a measured spectrum (module docstring, part 1), model-free.
    An empty list: one RC, or too few points to tell."""
    order = np.argsort(record.frequency_Hz)
    f, z = record.frequency_Hz[order], record.impedance_ohm[order]
    out = []
    sheet = _sheet_signature(f, z, _nyquist_angle_deg(f, z))
    if sheet is not None:
        out.append(sheet)
    return out + _low_frequency_signatures(f, z)


# ===================================================================== effects in frequency terms
def effect_signature(effect: str, params: ActuatorParameters, values: dict) -> str:
    """What ``effect`` looks like in a spectrum, at the fitted ``params`` (whole-sample SI)."""
    g, e = params.geometry, params.electrochemical
    c, rt = e.capacitance_F, e.through_resistance_ohm
    v = {k.split(".", 1)[-1]: x for k, x in values.items()}
    if effect == "surface_resistance":
        rs = 2.0 * v.get("sheet_resistance_ohm_sq", e.sheet_resistance_ohm_sq) * g.length_m / g.width_m
        return (f"sheet resistance: a 45-degree (sqrt(j omega)) stretch of the Nyquist plot above "
                f"1/(2 pi R_s C) = {1 / (2 * math.pi * rs * c):.3g} Hz (R_s = 2 R_sq L / w = {rs:.4g} ohm), up to "
                f"1/(2 pi R_t C) = {1 / (2 * math.pi * rt * c):.3g} Hz where the through resistance takes over; "
                f"the low-frequency real part exceeds the high-frequency one by up to R_s / 3 = {rs / 3:.4g} ohm")
    if effect == "leakage":
        rcc = v.get("leakage_resistance_ohm", e.leakage_resistance_ohm)
        return (f"leakage: a finite DC limit, the low-frequency arc closes on the real axis (Z(0) ~ R_cc = "
                f"{rcc:.4g} ohm plus the series resistances) below 1/(2 pi (R_cc + R_t) C) = "
                f"{1 / (2 * math.pi * (rcc + rt) * c):.3g} Hz, instead of a vertical capacitive line")
    if effect == "contact_resistance":
        return (f"contact resistance: the whole spectrum shifted right by {v.get('contact_resistance_ohm', 0.0):.4g} "
                "ohm (a real series offset at every frequency, seen apart from the through resistance only "
                "through the sheet resistance's shape)")
    if effect == "ion_diffusion":
        cd, td = v.get("diffusion_capacitance_F", math.nan), v.get("diffusion_time_s", math.nan)
        return (f"ion diffusion: a second, slower charging path: the capacitance rises from C = {c:.4g} F to "
                f"C + C_d = {c + cd:.4g} F below 1/(2 pi tau_d) = {1 / (2 * math.pi * td):.3g} Hz (a second arc, "
                "the capacitive line bends, |Z| slope shallower than -1 around it)")
    return f"{effect}: fitted " + ", ".join(f"{k} = {x:.4g}" for k, x in v.items())


# ===================================================================== fitted candidates
@dataclass
class ImpedanceCandidate:
    """One candidate effect fitted on top of the current model: ``fitted`` values, ``delta_bic``
    against the current model, ``significant`` and why not (``notes``)."""

    effect: str
    step: int
    fitted: dict
    uncertainties: dict
    delta_bic: float
    chi2: float
    significant: bool
    notes: list[str] = field(default_factory=list)
    #: The effect's frequency signature at the fitted values (significant candidates).
    signature: str = ""

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {"effect": self.effect, "step": self.step, "fitted": self.fitted, "uncertainty": self.uncertainties,
                "delta_bic": self.delta_bic, "chi2": self.chi2, "significant": self.significant, "notes": self.notes,
                "signature": self.signature}


@dataclass
class ImpedanceDiagnosis:
    """Result of :func:`diagnose_impedance`: signatures per record, the candidates of every step,
    the chosen effects and the final fit (a :class:`~pyactuator.inference.fit.FitResult`)."""

    signatures: dict[str, list[Signature]]
    baseline: object
    candidates: list[ImpedanceCandidate]
    chosen: list[str]
    final: object
    relative_noise: float
    noise_source: str
    notes: list[str] = field(default_factory=list)

    @property
    def missing_effect(self) -> str | None:
        """The first effect chosen (None when the baseline suffices)."""
        return self.chosen[0] if self.chosen else None

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        from pyactuator.inference.identify import _jsonable

        return _jsonable({
            "signatures": {k: [s.to_dict() for s in v] for k, v in self.signatures.items()},
            "baseline": {"fitted": self.baseline.values, "nrmse": self.baseline.nrmse},
            "candidates": [c.to_dict() for c in self.candidates],
            "chosen_effects": self.chosen, "missing_effect": self.missing_effect,
            "final": {"fitted": self.final.values, "uncertainty": self.final.uncertainties, "nrmse": self.final.nrmse},
            "relative_noise": self.relative_noise, "noise_source": self.noise_source, "notes": self.notes,
        })

    def summary(self) -> str:
        """Text report: the signatures in words, the candidates by step, the chosen model."""
        lines = ["impedance diagnosis"]
        for src, sigs in self.signatures.items():
            lines.append(f"  {src}: " + ("no effect signature: one RC" if not sigs else "signatures:"))
            lines += [f"    - {s.text}" for s in sigs]
        lines.append(f"  baseline fit: NRMSE impedance {self.baseline.nrmse.get('impedance', math.nan):.3g}; noise "
                     f"{self.relative_noise:.3g} |Z| per component ({self.noise_source})")
        for c in self.candidates:
            mark = "significant" if c.significant else "; ".join(c.notes) or "not significant"
            lines.append(f"    step {c.step}: + {c.effect:20s} delta BIC {c.delta_bic:10.4g}  ({mark})")
        lines.append("  chosen: " + (", ".join(self.chosen) if self.chosen else "the baseline (no effect missing)"))
        lines += [f"    - {c.signature}" for c in self.candidates if c.effect in self.chosen and c.signature]
        lines.append("  final: " + ", ".join(f"{k} = {v:.5g} +/- {self.final.uncertainties[k]:.2g}"
                                             for k, v in self.final.values.items()))
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _candidate_effects(model: ActuatorModel, effects) -> list[str]:
    from pyactuator.model.effects import registry

    reg = registry()
    if effects is None or (isinstance(effects, str) and effects.strip() == "all"):
        names = list(reg)
    else:
        names = [e.strip() for e in (effects.split(",") if isinstance(effects, str) else effects) if e.strip()]
        for e in names:
            if e not in reg:
                raise ParameterError(f"effect {e!r}: unknown; allowed: all, " + ", ".join(sorted(reg)))
    return [n for n in names if n not in model.effect_names]


class _Engine:
    """Fits on fixed spectra with one noise setting, and the residual of a model at its start."""

    def __init__(self, records, cells, layout, noise, max_nfev):
        self.records, self.cells, self.layout, self.noise, self.max_nfev = records, cells, layout, noise, max_nfev

    def fit(self, model: ActuatorModel, free: list[str]):
        # the BIC needs chi^2 to ~0.01, not 1e-10 (as the time-domain diagnosis's LINEAR_FTOL)
        res = fit_model(self.records, model, free, cells=self.cells, layout=self.layout, max_nfev=self.max_nfev,
                        impedance_noise=self.noise, ftol=LINEAR_FTOL, xtol=LINEAR_FTOL)
        if res.status == "interrupted":         # Ctrl-C: the whole diagnosis stops, no cut-short ranking
            raise KeyboardInterrupt("diagnosis interrupted during a fit")
        return res

    def residual(self, model: ActuatorModel) -> np.ndarray:
        data = impedance_data(self.records, None, self.noise, [])
        return impedance_residual(data, model_spectra(model, data, self.cells, self.layout))


def _visible(engine: _Engine, model: ActuatorModel, name: str, r0: np.ndarray) -> bool:
    try:
        trial = model.with_effects(name)
        check_linear_model(trial)
        return float(np.sum((engine.residual(trial) - r0) ** 2)) >= SCREEN_MIN_CHI2
    except _FIT_ERRORS:
        return False


def _try(engine: _Engine, model: ActuatorModel, free: list[str], name: str, step: int, current, n: int):
    trial = model.with_effects(name)
    names = free + [f"{name}.{p.name}" for p in trial.effects[-1].parameters]
    try:
        res = engine.fit(trial, names)
    except _FIT_ERRORS as exc:
        return ImpedanceCandidate(name, step, {}, {}, math.inf, math.inf, False, [f"fit failed: {exc}"]), None
    new = [k for k in names if k not in free]
    notes = []
    for k in names:
        v, u = res.values[k], res.uncertainties[k]
        if k in res.at_bound:
            notes.append(f"{k} at its {res.at_bound[k]} bound")
        elif not (math.isfinite(u) and u <= MAX_RELATIVE_UNCERTAINTY * abs(v)):
            notes.append(f"{k} not identifiable ({u:.2g} on {v:.3g})")
    chi2 = 2.0 * res.cost
    delta = chi2 - 2.0 * current.cost + (len(names) - len(current.free)) * math.log(n)
    if delta >= DELTA_BIC_THRESHOLD:
        notes.insert(0, f"delta BIC {delta:.3g} >= {DELTA_BIC_THRESHOLD:g}")
    if res.status != "converged":
        notes.append(f"fit {res.status}")
    cand = ImpedanceCandidate(name, step, {k: res.values[k] for k in new}, {k: res.uncertainties[k] for k in new},
                              float(delta), chi2, not notes, notes)
    if cand.significant:
        cand.signature = effect_signature(name, res.params, res.values)
    return cand, (res, names)


@one_blas_thread
def diagnose_impedance(records: ImpedanceRecord | Sequence[ImpedanceRecord], model: ActuatorModel | ActuatorParameters,
                       effects: str | Sequence[str] = "all", cells: int = 10, steps: int = 3, *,
                       layout: str = "centred", impedance_noise: float | None = None,
                       max_nfev: int = 100) -> ImpedanceDiagnosis:
    """Diagnose impedance spectra against ``model`` (module docstring): the spectra's
    signatures in words, and the candidate effects (``effects``: "all" or names) fitted
    stepwise on top of the baseline, at most ``steps`` chosen."""
    recs = [records] if isinstance(records, ImpedanceRecord) else list(records)
    if not recs:
        raise ParameterError("no impedance record given")
    model = ActuatorModel.from_parameters(model) if isinstance(model, ActuatorParameters) else model
    check_linear_model(model)
    notes: list[str] = []
    for k, rec in enumerate(recs):
        check_sign_convention(rec, rec.source or f"impedance record {k}", notes)
    free = [_R, _C] + ([_ALPHA] if any("tip_per_volt_m_V" in r.channels() for r in recs) else [])
    engine = _Engine(recs, cells, layout, impedance_noise or PROVISIONAL_RELATIVE_NOISE, max_nfev)
    n = sum(2 * len(r.channels()) * r.size for r in recs)
    probe = engine.fit(model, free)
    r0 = engine.residual(probe.model)
    names = []
    for name in _candidate_effects(model, effects):
        if _visible(engine, probe.model, name, r0):
            names.append(name)
        else:
            notes.append(f"{name}: the spectra do not depend on it (not visible)")
    if impedance_noise is None:
        engine = _noise_from_full_model(engine, probe, free, names, notes)
    base = engine.fit(probe.model, free)
    current, chosen, candidates = base, [], []
    for step in range(1, steps + 1):
        tried = [_try(engine, current.model, list(current.free), name, step, current, n)
                 for name in names if name not in chosen]
        candidates += [c for c, _ in tried]
        best = _best(tried, notes)
        if best is None:
            break
        chosen.append(best[0].effect)
        current = best[1][0]
    source = "given" if impedance_noise is not None else "smallest residual of the fitted models"
    return ImpedanceDiagnosis({r.source or f"impedance record {k}": spectrum_signatures(r) for k, r in enumerate(recs)},
                              base, candidates, chosen, current, engine.noise, source, notes)


def _best(tried, notes: list[str]):
    """The significant candidate with the lowest BIC; among those within |DELTA_BIC_THRESHOLD|
    of it (indistinguishable on these data) the one with the fewest parameters (parsimony)."""
    ok = sorted((t for t in tried if t[0].significant), key=lambda t: t[0].delta_bic)
    if not ok:
        return None
    ties = [t for t in ok if t[0].delta_bic - ok[0][0].delta_bic < -DELTA_BIC_THRESHOLD]
    best = min(ties, key=lambda t: (len(t[0].fitted), t[0].delta_bic))
    if len(ties) > 1:
        notes.append(f"step {best[0].step}: {', '.join(t[0].effect for t in ties)} fit these spectra alike (delta BIC "
                     f"within {-DELTA_BIC_THRESHOLD:g} of each other): {best[0].effect} chosen, the one with the "
                     "fewest parameters")
    return best


def _relative_noise_of(engine: _Engine, fit) -> float:
    """Relative noise that makes ``fit``'s reduced chi^2 one (its residual per degree of freedom)."""
    return engine.noise * math.sqrt(2.0 * fit.cost / max(fit.n_residuals - len(fit.free), 1))


def _noise_from_full_model(engine: _Engine, probe, free: list[str], names: list[str], notes: list[str]) -> _Engine:
    """The engine with the relative noise of the smallest residual (per degree of freedom) among
    the full model, the baseline and each visible candidate alone (module docstring): a full
    model that the optimiser could not fit (many parameters at once) must not set a noise
    larger than what a simpler model already achieves."""
    full_model = probe.model.with_effects(*names) if names else probe.model
    full_free = free + [f"{e.name}.{p.name}" for e in full_model.effects[len(probe.model.effects):]
                        for p in e.parameters]
    label = f"the full model (baseline + {', '.join(names) or 'nothing'})"
    estimates = [(_relative_noise_of(engine, probe), "the baseline")]
    try:
        estimates.append((_relative_noise_of(engine, engine.fit(full_model, full_free)), label))
    except _FIT_ERRORS as exc:
        notes.append(f"the full model could not be fitted ({exc})")
    if len(names) > 1:
        for name in names:
            trial = probe.model.with_effects(name)
            try:
                res = engine.fit(trial, free + [f"{name}.{p.name}" for p in trial.effects[-1].parameters])
            except _FIT_ERRORS:
                continue
            estimates.append((_relative_noise_of(engine, res), f"the baseline + {name}"))
    eps, where = min(estimates, key=lambda e: e[0])
    full_eps = next((e for e, w in estimates if w == label), math.nan)
    used = max(eps, NOISE_FLOOR_RELATIVE)
    floor = (f" (floored at {NOISE_FLOOR_RELATIVE:g}: the spectra are fitted to round-off, {eps:.3g})"
             if used > eps else "")
    notes.append(f"noise {used:.3g} |Z| per component{floor}, from the smallest residual of the fitted models: that "
                 f"of {where} (the full model's: {full_eps:.3g}); give impedance_noise (--z-noise) to fix it")
    return _Engine(engine.records, engine.cells, engine.layout, used, engine.max_nfev)
