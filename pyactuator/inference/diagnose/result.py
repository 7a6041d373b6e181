"""Result types of a diagnosis: candidates, steps, features, the Diagnosis itself."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.inference.compare import channel_label
from pyactuator.inference.diagnose.thresholds import (
    DELTA_BIC_THRESHOLD,
    FEATURE_Z,
    MIN_STRUCTURE_SHARE,
)
from pyactuator.inference.diagnose.verdict import ChannelTests
from pyactuator.inference.noise import LJUNG_BOX_LAGS, VERDICT_ALPHA, ARNoise
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel


# ===================================================================== helpers
def _jsonable(obj):
    from pyactuator.inference.identify import _jsonable as j

    return j(obj)


# ===================================================================== result types
@dataclass
class CandidateResult:
    """One candidate effect on top of the baseline.

    ``status``: the fit's status ("converged", "max_nfev", "out_of_reach": stopped where
    its delta BIC could not reach 0, "failed", "interrupted"),
    "not visible" (screened out: the data do not depend on it), "not resolvable" (its time
    constant is below the sampling interval: sensor or timing, not physics), or "error"
    (the model could not be evaluated; ``notes`` says why).
    """

    effect: str
    fitted: dict[str, float]
    uncertainties: dict[str, float]
    nrmse: dict[str, float]
    bic: float
    delta_bic: float
    significant: bool
    identifiable: bool
    status: str
    notes: list[str]
    nfev: int
    elapsed_s: float
    signature: str = ""
    fit: Any = field(default=None, repr=False)
    contribution_sigma: float = math.nan
    #: Share of the baseline's excess chi^2 (chi^2 - (n - k) of its whitened residual) the
    #: effect removes (reported; not a condition of significance).
    structure_share: float = math.nan
    #: The fit stopped at its evaluation budget (its BIC can only fall further).
    budget_hit: bool = False
    #: Why it was taken or left, by the rule that decided (:mod:`~.selection`).
    reason: str = ""

    def to_dict(self) -> dict:
        """The docs/formats.md candidate object, plus extra keys."""
        return _jsonable({
            "effect": self.effect, "fitted": self.fitted, "nrmse": self.nrmse, "delta_bic": self.delta_bic,
            "significant": bool(self.significant),
            "uncertainty": self.uncertainties, "bic": self.bic, "identifiable": bool(self.identifiable),
            "status": self.status, "notes": self.notes, "nfev": self.nfev, "elapsed_s": self.elapsed_s,
            "signature": self.signature, "contribution_sigma": self.contribution_sigma,
            "structure_share": self.structure_share, "budget_hit": bool(self.budget_hit), "reason": self.reason,
        })


@dataclass
class Feature:
    """A residual feature in words, with the effects it points at (may be none)."""

    name: str
    text: str
    effects: list[str]
    value: float
    unit: str
    z: float
    signatures: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return _jsonable(dict(self.__dict__))


@dataclass
class Step:
    """One model of the stepwise path: baseline, + effect, + effect, ..."""

    index: int
    effects: list[str]
    added: str | None
    fit: Any = field(repr=False)
    candidates: list[CandidateResult] = field(default_factory=list, repr=False)
    #: An earlier effect this step removed because the later ones made it redundant.
    dropped: str | None = None
    #: An instrument term this step added (e.g. "zero drift"), not physics.
    instrument: str | None = None

    @property
    def nrmse(self) -> dict[str, float]:
        """NRMSE per channel of this step's fit."""
        return dict(self.fit.nrmse)

    @property
    def bic(self) -> float:
        """BIC of this step's fit."""
        return float(self.fit.bic)

    def to_dict(self, previous_bic: float | None = None) -> dict:
        """JSON-ready dict."""
        return _jsonable({"index": self.index, "effects": self.effects, "added": self.added, "dropped": self.dropped,
                          "instrument_added": self.instrument,
                          "nrmse": self.nrmse, "bic": self.bic,
                          "delta_bic": (self.bic - previous_bic) if previous_bic is not None else None,
                          "fitted": self.fit.values, "uncertainty": self.fit.uncertainties,
                          "chi2_reduced": self.fit.chi2_reduced, "status": self.fit.status,
                          "candidates": [c.to_dict() for c in self.candidates or []]})


@dataclass
class Diagnosis:
    """Result of :func:`diagnose`: see the module docstring for every definition.

    ``baseline`` is the baseline :class:`~pyactuator.inference.fit.FitResult`, ``candidates`` the
    first round's :class:`CandidateResult` list (best first), ``chosen`` the fit of the
    final model (baseline plus ``added_effects``), ``steps`` the stepwise path (step 0 is
    the baseline).
    """

    model: ActuatorModel
    cells: int
    free: list[str]
    baseline: Any
    candidates: list[CandidateResult]
    missing_effect: str | None
    residual_explained: bool
    chosen: Any
    added_effects: list[str]
    residual_test: list[ChannelTests]
    baseline_residual_test: list[ChannelTests]
    features: list[Feature]
    steps: list[Step]
    noise: list[dict[str, ARNoise]]
    measurements: list[Measurement] = field(repr=False)
    nfev: int = 0
    elapsed_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    layout: str = "centred"
    #: The starting model with only the instrument nuisances fitted (its error before any fit).
    nominal: Any = field(default=None, repr=False)
    #: Most effects the path could add (``steps``).
    step_cap: int = 1
    #: |move| of each base parameter at the last step, in the final fit's uncertainties.
    last_step_shift: dict = field(default_factory=dict)
    #: True when the last step examined took no candidate (the search ended by evidence,
    #: not by the cap).
    search_complete: bool = True

    def output_model(self) -> tuple[ActuatorModel, str]:
        """(model, sentence) for ``--out``: the chosen model, unless the starting values have
        the higher likelihood on the data (same noise models and instrument, so -2 ln L
        differs by chi^2 alone): then the starting model.  The sentence gives both models'
        per-channel NRMSE."""
        chosen = self.chosen
        if self.nominal is None or not math.isfinite(self.nominal.cost):
            return chosen.model, ""
        both = (f"NRMSE chosen {_fmt_nrmse(chosen.nrmse)}; start values {_fmt_nrmse(self.nominal.nrmse)}")
        if self.nominal.cost < chosen.cost:
            return self.nominal.model, (f"the start values fit the data better than the chosen model (chi^2 "
                                        f"{2 * self.nominal.cost:.6g} < {2 * chosen.cost:.6g}): written instead; "
                                        + both)
        return chosen.model, both

    def error_path(self) -> dict[str, dict[str, float]]:
        """NRMSE per channel of the nominal model, the baseline fit, the chosen model and pure noise."""
        out = {"baseline": dict(self.baseline.nrmse), "chosen": dict(self.chosen.nrmse), "noise": self.noise_nrmse()}
        if self.nominal is not None:
            out = {"nominal": dict(self.nominal.nrmse), **out}
        return out

    # ------------------------------------------------------------------ output
    def to_dict(self) -> dict:
        """The ``diagnose --json`` object: docs/formats.md exactly, plus extra keys."""
        b = self.baseline
        steps = []
        prev = None
        for s in self.steps:
            steps.append(s.to_dict(prev))
            prev = s.bic
        return _jsonable({
            "nrmse_path": self.error_path(),
            "baseline": {"fitted": dict(b.values), "nrmse": dict(b.nrmse), "bic": float(b.bic),
                         "uncertainty": dict(b.uncertainties), "chi2_reduced": b.chi2_reduced,
                         "status": b.status, "effects": self.model.effect_names},
            "candidates": [c.to_dict() for c in self.candidates],
            "missing_effect": self.missing_effect,
            "residual_explained": bool(self.residual_explained),
            "added_effects": self.added_effects,
            "chosen": {"effects": self.chosen.model.effect_names, "fitted": dict(self.chosen.values),
                       "uncertainty": dict(self.chosen.uncertainties), "nrmse": dict(self.chosen.nrmse),
                       "bic": float(self.chosen.bic), "chi2_reduced": self.chosen.chi2_reduced},
            "residual_test": [t.to_dict() for t in self.residual_test],
            "baseline_residual_test": [t.to_dict() for t in self.baseline_residual_test],
            "features": [f.to_dict() for f in self.features],
            "steps": steps,
            "noise": [{channel_label(c): s.to_dict() for c, s in n.items()} for n in self.noise],
            "noise_nrmse": self.noise_nrmse(),
            "thresholds": {"delta_bic": DELTA_BIC_THRESHOLD, "structure_share": MIN_STRUCTURE_SHARE,
                           "whiteness_lags": LJUNG_BOX_LAGS, "verdict_alpha": VERDICT_ALPHA,
                           "feature_z": FEATURE_Z},
            "instrument": {(f.source or f"measurement {k}"): f.to_dict() for k, f in enumerate(self.chosen.instrument)},
            "baseline_instrument": {(f.source or f"measurement {k}"): f.to_dict()
                                    for k, f in enumerate(self.baseline.instrument)},
            "free": self.free,
            "step_cap": self.step_cap,
            "last_step_shift_sigma": self.last_step_shift,
            "search_complete": bool(self.search_complete),
            "cells": self.cells,
            "model_evaluations": self.nfev,
            "elapsed_s": self.elapsed_s,
            "measurements": [m.source or f"measurement {k}" for k, m in enumerate(self.measurements)],
            "notes": self.notes,
        })

    def summary(self) -> str:
        """Human-readable verdict, ranking, features and the error at each step."""
        b = self.baseline
        lines = [f"diagnosis of {len(self.measurements)} file(s), model {self.cells} cells "
                 f"({', '.join(self.model.effect_names) or 'no effects'}); {self.nfev} model evaluations, "
                 f"{self.elapsed_s:.3g} s",
                 "  baseline: free " + ", ".join(self.free) + "; NRMSE " + _fmt_nrmse(b.nrmse)
                 + f"; reduced chi^2 {b.chi2_reduced:.4g}; BIC {b.bic:.6g}"]
        lines.append("  NRMSE " + "; ".join(
            f"{ch}: " + " -> ".join(f"{stage} {path[stage].get(ch, math.nan):.3g}" for stage in path)
            for path in [self.error_path()] for ch in path["baseline"]))
        lines.append(f"  {'candidate':24s} {'delta BIC':>12s} {'signif.':>8s}  {'NRMSE':30s} effect parameters")
        for c in self.candidates:
            eff = "; ".join(f"{k.split('.', 1)[1]} = {_fmt_u(v, c.uncertainties.get(k, math.nan))}"
                            for k, v in c.fitted.items() if "." in k)
            flag = "yes" if c.significant else "no"
            why = "" if c.significant or not c.notes else f"  [{c.notes[0]}]"
            lines.append(f"  {c.effect:24s} {c.delta_bic:12.5g} {flag:>8s}  {_fmt_nrmse(c.nrmse):30s} {eff}{why}")
        if self.missing_effect:
            sig = next((c.signature for c in self.candidates if c.effect == self.missing_effect), "")
            lines.append(f"  missing effect: {self.missing_effect}" + (f" (looks like: {sig})" if sig else ""))
        else:
            lines.append("  missing effect: none (no candidate is significant at delta BIC < "
                         f"{DELTA_BIC_THRESHOLD:g})")
        for st in self.steps[1:]:
            if st.candidates:
                lines.append(f"  on top of {_step_label(st)}: " + "; ".join(
                    f"{c.effect} {c.delta_bic:.4g}" + (" (taken)" if c.significant and c.reason.startswith("taken")
                                                       else "") + (" [budget hit]" if c.budget_hit else "")
                    for c in st.candidates if c.status != "not visible"))
        if len(self.steps) > 1:
            lines.append("  steps: " + " -> ".join(
                f"{_step_label(s)} (NRMSE {_fmt_nrmse(s.nrmse)}, BIC {s.bic:.6g})"
                for s in self.steps))
        verdict = "yes" if self.residual_explained else "NO"
        lines.append(f"  residual consistent with noise after "
                     f"{' + '.join(['baseline'] + self.added_effects)}: {verdict}")
        for t in self.residual_test:
            lines.append(f"    {channel_label(t.channel):20s} " + t.describe())
        lines += ["  instrument (not physics): " + inst.describe() for inst in self.chosen.instrument]
        if self.features:
            lines.append("  residual features (baseline):")
            for f in self.features:
                lines.append(f"    - {f.text}")
        else:
            lines.append("  residual features (baseline): none beyond the noise")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def noise_nrmse(self) -> dict[str, float]:
        """The NRMSE that pure noise would give, per channel label: RMS of the data-estimated sigmas
        over the pooled measured range (the floor that ``chosen.nrmse`` should reach)."""
        s2: dict[str, float] = {}
        cnt: dict[str, int] = {}
        lo: dict[str, float] = {}
        hi: dict[str, float] = {}
        for m, noise in zip(self.measurements, self.noise):
            for c, model in noise.items():
                s = model.sigma
                y = m.channels()[c]
                lab = channel_label(c)
                k = int(np.isfinite(y).sum())
                s2[lab] = s2.get(lab, 0.0) + k * s * s
                cnt[lab] = cnt.get(lab, 0) + k
                lo[lab] = min(lo.get(lab, math.inf), float(np.nanmin(y)))
                hi[lab] = max(hi.get(lab, -math.inf), float(np.nanmax(y)))
        return {k: math.sqrt(s2[k] / cnt[k]) / (hi[k] - lo[k]) if hi[k] > lo[k] else math.inf for k in s2}

    def comparison(self, which: str = "baseline"):
        """:class:`pyactuator.inference.compare.Comparison` of the "baseline" or the "chosen" fit with the data."""
        from pyactuator.inference.compare import compare

        fit = self.baseline if which == "baseline" else self.chosen
        if which not in ("baseline", "chosen"):
            raise ParameterError(f"which = {which!r}: allowed: baseline, chosen")
        outs = [dict(o) for o in fit.model_outputs]
        cmp = compare(self.measurements, fit.model, self.cells, layout=self.layout, outputs=outs, noise=fit.noise)
        cmp.instrument = list(fit.instrument)
        return cmp


def _step_label(step) -> str:
    if step.added:
        return "+" + step.added
    if step.instrument:
        return "+" + step.instrument + " (instrument)"
    return "-" + step.dropped + " (redundant)" if step.dropped else "baseline"


def _fmt_nrmse(n: dict) -> str:
    return ", ".join(f"{k} {v:.3g}" for k, v in n.items())


def _fmt_u(v: float, u: float) -> str:
    if not math.isfinite(v):
        return f"{v}"
    if math.isfinite(u) and u > 0:
        return f"{v:.4g} +/- {u:.2g}"
    return f"{v:.4g} (+/- ?)"


