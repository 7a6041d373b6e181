"""Diagnose a model against measurements: which physical effect is missing, if any.

:func:`diagnose` fits a baseline, tries every candidate effect on top of it, ranks them by
the Bayesian information criterion and says whether what is left is noise::

    from pyactuator.io.measurement import read_measurement
    from pyactuator.inference.diagnose import diagnose
    d = diagnose([read_measurement("run1.csv")], ActuatorModel(preset("paper-9375x2000x200")))
    print(d.summary()); d.to_dict()     # DESIGN.md section 4: the ``diagnose --json`` object

The procedure (every threshold is a module constant):

1. **Noise.**  Each channel's white-noise sigma is estimated once from the data alone,
   :func:`pyactuator.inference.identify.noise_sigma` (1.4826 MAD of the second differences /
   sqrt(6): the smooth signal contributes little to second differences, the median ignores
   the switches), floored at 1e-9 of the channel's range as the fit does.  The *same*
   sigma weights the baseline and every candidate fit, so their BIC are comparable.
2. **Baseline** (:func:`baseline_free`): the parameters the data can identify are freed:
   ``through_resistance_ohm`` and ``capacitance_F`` when a current is measured,
   ``strain_to_charge_m3_C`` when a displacement is measured (without a current: R and
   alpha only, since a displacement alone fixes R C and alpha C but not C and alpha
   apart), plus the parameters of effects already in the model that the data see (see 3).
   Everything else keeps the model's value.
3. **Candidates.**  Every registered effect not already in the model (or the list given).
   Each is first *screened*: the residual is evaluated with the effect switched on at its
   start values (the effect's values for the baseline's fitted parameters: its defaults,
   or the base parameter when that is set) and with each of its parameters perturbed
   (x 1.5 for log-scale parameters, + 10 % of the bounds' span otherwise).  When neither
   changes chi^2 by ``SCREEN_MIN_CHI2`` (1) the data cannot see the effect: it is reported
   "not identifiable" without a fit (this is what happens to ``timoshenko`` on
   quasi-static data).  Otherwise the baseline parameters and the effect's parameters are
   refitted together, starting from the baseline fit (:func:`pyactuator.inference.fit.fit_model`).
4. **BIC.**  ``bic`` is :attr:`pyactuator.inference.fit.FitResult.bic`, -2 ln L + k ln n with the
   Gaussian likelihood at the fixed, data-estimated noise: chi^2 + sum ln(2 pi sigma_i^2)
   + k ln n (k free parameters, n residuals).  With the same sigma for every fit,
   ``delta_bic = bic(candidate) - bic(baseline) = delta chi^2 + delta k ln n``.
5. **Significance.**  A candidate is ``significant`` when delta_bic < ``DELTA_BIC_THRESHOLD``
   (-10: "very strong" evidence on the Kass-Raftery scale, 2 ln B > 10, J. Am. Stat.
   Assoc. 90 (1995) 773), its fit converged, its parameters are identifiable (none at a
   bound, every uncertainty finite and below half the value, no rank-deficient Jacobian;
   an effect without parameters must change some sample by at least one noise sigma), and
   it is *relevant*: it removes at least ``MIN_EXPLAINED_FRACTION`` (5 %) of the baseline's
   excess chi^2 (chi^2 - (n - k)).  The last rule guards against misspecification: when
   the data carry a large structure that no candidate describes (a drift), the BIC, which
   assumes the model is right, rewards any candidate that bends a little towards it.  Candidates are sorted by delta_bic (best first; failed fits last);
   ``missing_effect`` is the best significant one, or None.
6. **Stepwise** (``steps=K``): add the missing effect to the model (its parameters join the
   free set), run the candidates again on top of it, and repeat while one is significant,
   at most K times; each step records the NRMSE per channel and the BIC.
7. **Is the rest noise?**  (``residual_explained``) For the chosen model (baseline plus the
   effects added) every channel's normalised residual z = r / sigma, pooled over the files,
   must pass two tests (:func:`residual_tests`):

   a. *variance*: chi^2 / n <= 1 + ``RESIDUAL_Z`` s / sqrt(n), where s = 2.4 is the spread
      of chi^2 / n for white noise whose sigma is estimated as in 1 (measured by
      simulation: the MAD estimate of sigma is itself noisy, which dominates the sqrt(2)
      of the chi-square);
   b. *whiteness*: the Ljung-Box statistic of z over lags 1..``WHITENESS_LAGS``
      (Q = n (n + 2) sum rho_k^2 / (n - k), rho without mean removal so that an offset
      counts as structure), summed over files, is below the chi-square quantile of
      1 - ``WHITENESS_ALPHA``.

   Limits: both tests assume white measurement noise.  Coloured noise (a filtered
   amplifier, 1/f drift, mains pick-up) makes the second-difference sigma underestimate the
   noise at low frequencies and fails the whiteness test even for a correct model; a
   residual structure smaller than about the noise (over a record) passes both.  Sampled
   data that resolve the beam's ringing after a switch need a model with the right
   mechanics.
8. **Features** (:func:`residual_features`): the baseline residual and the data described
   in words, each naming the effect(s) it points at: the current left at the end of half
   periods (leakage), a slow tail after the RC decay (ion diffusion), the peak current and
   the early decay shape (contact / surface resistance), the charge per volt across files of
   different amplitude (non-linear capacitance), the lag of displacement behind charge
   (strain lag), a drift, and a periodic disturbance (no built-in effect).

Non-linear candidates (``nonlinear_capacitance``) are fitted with the non-linear solver at
``pyactuator.solvers.FIT_NONLINEAR_OPTIONS`` (rtol 1e-6; its error is ~3e-7 of the peak, far below any noise) and a
finite-difference step of 1e-4 instead of the library defaults (rtol 1e-8, step 1e-6),
which makes each evaluation 3-4 times cheaper; the tolerances of the optimiser are
``NONLINEAR_FTOL`` (the BIC needs chi^2 to ~0.01, not 1e-10).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pyactuator.errors import FitError, ParameterError, SimulationError
from pyactuator.inference.compare import (
    _as_list,
    _as_model,
    channel_label,
    model_outputs,
    with_simplified_drive,
)
from pyactuator.io.measurement import Measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.solvers import FIT_NONLINEAR_OPTIONS

__all__ = ["diagnose", "Diagnosis", "CandidateResult", "Step", "Feature", "ResidualTest", "baseline_free",
           "residual_tests", "residual_features", "DELTA_BIC_THRESHOLD", "SCREEN_MIN_CHI2", "RESIDUAL_Z",
           "WHITENESS_LAGS", "WHITENESS_ALPHA"]

#: delta BIC below which a candidate is significant ("very strong" on the Kass-Raftery scale).
DELTA_BIC_THRESHOLD = -10.0
#: A candidate whose switching on and whose parameter changes move chi^2 by less than this is
#: not visible in the data (not fitted).
SCREEN_MIN_CHI2 = 1.0
#: An effect without parameters is identifiable only when its own contribution (with the fitted
#: parameters, against the same model without it) reaches this many noise sigmas at some sample.
MIN_CONTRIBUTION_SIGMA = 1.0
#: A significant candidate must remove at least this fraction of the baseline's excess chi^2
#: (chi^2 - (n - k): the structure the baseline leaves beyond the noise).
MIN_EXPLAINED_FRACTION = 0.05
#: Largest relative standard uncertainty of an identifiable effect parameter.
MAX_RELATIVE_UNCERTAINTY = 0.5
#: Variance test: chi^2 / n <= 1 + RESIDUAL_Z * VARIANCE_SPREAD / sqrt(n).
RESIDUAL_Z = 3.0
#: Spread (x sqrt(n)) of chi^2 / n for white noise with the MAD-estimated sigma (simulated:
#: 2.47 at n = 1000, 2.38 at n = 3000).
VARIANCE_SPREAD = 2.4
#: Lags of the Ljung-Box whiteness test and its significance level.
WHITENESS_LAGS = 20
WHITENESS_ALPHA = 1e-3
#: A residual feature is reported when its statistic exceeds this many standard errors.
FEATURE_Z = 5.0
#: Non-linear candidate fits: finite-difference step, optimiser tolerance (the solver's own
#: options are :data:`pyactuator.solvers.FIT_NONLINEAR_OPTIONS`).
NONLINEAR_DIFF_STEP = 1e-4
NONLINEAR_FTOL = 1e-6
#: Linear fits: optimiser tolerances (chi^2 converged far beyond what the BIC needs).
LINEAR_FTOL = 1e-8

_R, _C, _ALPHA = "through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"


# ===================================================================== helpers
def _jsonable(obj):
    from pyactuator.inference.identify import _jsonable as j

    return j(obj)


NONLINEAR_SOLVER_OPTIONS = FIT_NONLINEAR_OPTIONS


def _noise_weights(meas: list[Measurement]) -> list[dict[str, float]]:
    """Per file, per channel noise sigma estimated from the data (floored as fit_model does)."""
    from pyactuator.inference.identify import noise_sigma

    out = []
    for m in meas:
        w = {}
        for c, y in m.channels().items():
            s = noise_sigma(y)
            rng = float(np.nanmax(y) - np.nanmin(y))
            floor = 1e-9 * rng if rng > 0 else 1e-30
            w[c] = max(s, floor) if math.isfinite(s) else max(floor, 1e-30)
        out.append(w)
    return out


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


# ===================================================================== result types
@dataclass
class CandidateResult:
    """One candidate effect on top of the baseline.

    ``status``: the fit's status ("converged", "max_nfev", "failed", "interrupted"),
    "not visible" (screened out: the data do not depend on it), or "error" (the model could
    not be evaluated; ``notes`` says why).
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

    def to_dict(self) -> dict:
        """The DESIGN.md section 4 candidate object, plus extra keys."""
        return _jsonable({
            "effect": self.effect, "fitted": self.fitted, "nrmse": self.nrmse, "delta_bic": self.delta_bic,
            "significant": bool(self.significant),
            "uncertainty": self.uncertainties, "bic": self.bic, "identifiable": bool(self.identifiable),
            "status": self.status, "notes": self.notes, "nfev": self.nfev, "elapsed_s": self.elapsed_s,
            "signature": self.signature, "contribution_sigma": self.contribution_sigma,
        })


@dataclass
class ResidualTest:
    """Noise-consistency tests of one channel's residual (module docstring, point 7)."""

    channel: str
    samples: int
    chi2_per_sample: float
    chi2_limit: float
    ljung_box_q: float
    ljung_box_limit: float
    lags: int
    p_variance: float
    p_whiteness: float
    consistent: bool

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        d = dict(self.__dict__)
        d["channel"] = channel_label(self.channel)
        return _jsonable(d)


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
        return _jsonable({"index": self.index, "effects": self.effects, "added": self.added,
                          "nrmse": self.nrmse, "bic": self.bic,
                          "delta_bic": (self.bic - previous_bic) if previous_bic is not None else None,
                          "fitted": self.fit.values, "uncertainty": self.fit.uncertainties,
                          "chi2_reduced": self.fit.chi2_reduced, "status": self.fit.status})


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
    residual_test: list[ResidualTest]
    baseline_residual_test: list[ResidualTest]
    features: list[Feature]
    steps: list[Step]
    noise: list[dict[str, float]]
    measurements: list[Measurement] = field(repr=False)
    nfev: int = 0
    elapsed_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    layout: str = "centred"

    # ------------------------------------------------------------------ output
    def to_dict(self) -> dict:
        """The ``diagnose --json`` object: DESIGN.md section 4 exactly, plus extra keys."""
        b = self.baseline
        steps = []
        prev = None
        for s in self.steps:
            steps.append(s.to_dict(prev))
            prev = s.bic
        return _jsonable({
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
            "noise": [{channel_label(c): s for c, s in n.items()} for n in self.noise],
            "noise_nrmse": self.noise_nrmse(),
            "thresholds": {"delta_bic": DELTA_BIC_THRESHOLD, "residual_z": RESIDUAL_Z,
                           "whiteness_lags": WHITENESS_LAGS, "whiteness_alpha": WHITENESS_ALPHA,
                           "feature_z": FEATURE_Z},
            "free": self.free,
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
        if len(self.steps) > 1:
            lines.append("  steps: " + " -> ".join(
                f"{'+' + s.added if s.added else 'baseline'} (NRMSE {_fmt_nrmse(s.nrmse)}, BIC {s.bic:.6g})"
                for s in self.steps))
        verdict = "yes" if self.residual_explained else "NO"
        lines.append(f"  residual consistent with noise after "
                     f"{' + '.join(['baseline'] + self.added_effects)}: {verdict}")
        for t in self.residual_test:
            lines.append(f"    {channel_label(t.channel):20s} chi^2/n {t.chi2_per_sample:.4g} (limit {t.chi2_limit:.4g}), "
                         f"Ljung-Box Q {t.ljung_box_q:.4g} (limit {t.ljung_box_limit:.4g}, {t.lags} lags): "
                         + ("noise" if t.consistent else "structure left"))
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
            for c, s in noise.items():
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
        return compare(self.measurements, fit.model, self.cells, layout=self.layout, outputs=outs)

    def plot_steps(self, path: str | Path | None = None):
        """NRMSE per channel (log scale) and BIC at each step of the stepwise path."""
        from pyactuator.plotting import pyplot, save_figure

        plt = pyplot()
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9.5, 3.6))
        labels = ["baseline"] + [f"+ {s.added}" for s in self.steps[1:]]
        x = np.arange(len(self.steps))
        chans = list(self.steps[0].nrmse)
        noise_level = self.noise_nrmse()
        for i, c in enumerate(chans):
            y = [s.nrmse.get(c, math.nan) for s in self.steps]
            ax1.semilogy(x, y, "o-", color=f"C{i}", label=f"{c}")
            if c in noise_level:
                ax1.axhline(noise_level[c], color=f"C{i}", ls=":", lw=1, label=f"{c}: noise level")
        ax1.set_xticks(x, labels, rotation=15, fontsize=8)
        ax1.set_ylabel("NRMSE (RMS residual / range)")
        ax1.grid(True, which="both", alpha=0.3)
        ax1.legend(fontsize=7)
        ax1.set_title("error at each step", fontsize=9)
        bic = np.array([s.bic for s in self.steps])
        ax2.plot(x, bic - bic[0], "s-", color="C3")
        for k in range(1, len(bic)):
            ax2.annotate(f"{bic[k] - bic[k - 1]:+.4g}", (x[k], bic[k] - bic[0]), fontsize=7,
                         textcoords="offset points", xytext=(4, 6))
        ax2.set_xticks(x, labels, rotation=15, fontsize=8)
        ax2.set_ylabel("BIC - BIC(baseline)")
        ax2.grid(True, alpha=0.3)
        ax2.set_title(f"BIC at each step (significant: delta < {DELTA_BIC_THRESHOLD:g})", fontsize=9)
        if len(x) == 1:
            ax2.text(0.5, 0.5, "no significant effect:\nthe baseline is the model", transform=ax2.transAxes,
                     ha="center", va="center", fontsize=9)
        fig.tight_layout()
        if path is not None:
            save_figure(fig, path)
        return (ax1, ax2)

    def report(self, path: str | Path) -> Path:
        """Write the self-contained HTML report (:func:`pyactuator.plotting.report.write_report`)."""
        from pyactuator.plotting.report import write_report

        return write_report(self, path)


def _fmt_nrmse(n: dict) -> str:
    return ", ".join(f"{k} {v:.3g}" for k, v in n.items())


def _fmt_u(v: float, u: float) -> str:
    if not math.isfinite(v):
        return f"{v}"
    if math.isfinite(u) and u > 0:
        return f"{v:.4g} +/- {u:.2g}"
    return f"{v:.4g} (+/- ?)"


# ===================================================================== residual tests
def _ljung_box(z: np.ndarray, lags: int) -> float:
    z = np.where(np.isfinite(z), z, 0.0)
    n = int(np.count_nonzero(z))
    if n <= lags + 1:
        return math.nan
    den = float(z @ z)
    if den <= 0:
        return 0.0
    q = 0.0
    for k in range(1, lags + 1):
        rho = float(z[:-k] @ z[k:]) / den
        q += rho * rho / (n - k)
    return n * (n + 2) * q


def residual_tests(fit, lags: int = WHITENESS_LAGS) -> list[ResidualTest]:
    """Variance and whiteness tests of a fit's residual per channel, pooled over files.

    Uses ``fit.residuals`` (model - data) and ``fit.noise_sigma`` (the weights of the fit).
    """
    from scipy import stats

    chans: list[str] = []
    for r in fit.residuals:
        for c in r:
            if c not in chans:
                chans.append(c)
    out = []
    for c in chans:
        chi2, n, q, files = 0.0, 0, 0.0, 0
        for r, s in zip(fit.residuals, fit.noise_sigma):
            if c not in r:
                continue
            z = r[c] / s[c]
            ok = np.isfinite(z)
            chi2 += float(np.sum(z[ok] ** 2))
            n += int(ok.sum())
            qq = _ljung_box(z, lags)
            if math.isfinite(qq):
                q += qq
                files += 1
        if n == 0:
            continue
        ratio = chi2 / n
        limit = 1.0 + RESIDUAL_Z * VARIANCE_SPREAD / math.sqrt(n)
        p_var = float(stats.norm.sf((ratio - 1.0) / (VARIANCE_SPREAD / math.sqrt(n))))
        dof = lags * max(files, 1)
        q_lim = float(stats.chi2.isf(WHITENESS_ALPHA, dof))
        p_white = float(stats.chi2.sf(q, dof)) if files else math.nan
        ok = ratio <= limit and (files == 0 or q <= q_lim)
        out.append(ResidualTest(c, n, ratio, limit, q, q_lim, lags, p_var, p_white, bool(ok)))
    return out


# ===================================================================== features
def _half_periods(m: Measurement):
    """[(switch, first sample, last sample)] of the full half periods (length within 10 % of the median)."""
    from pyactuator.inference.identify import find_switches

    sw = find_switches(m.t_s, m.voltage_V, 0.05)
    segs = []
    for j, s in enumerate(sw):
        a = s.last + 1
        b = sw[j + 1].first if j + 1 < len(sw) else m.t_s.size - 1
        segs.append((s, a, b))
    if not segs:
        return [], math.nan
    lengths = [m.t_s[b] - m.t_s[a] for _, a, b in segs]
    full_len = np.median(lengths[:-1]) if len(lengths) > 1 else lengths[0]
    full = [(s, a, b) for (s, a, b), L in zip(segs, lengths) if L >= 0.9 * full_len and b - a >= 20]
    return full, float(full_len)


def _sig(effects: Sequence[str]) -> dict[str, str]:
    from pyactuator.model.effects import registry

    reg = registry()
    return {e: reg[e].signature for e in effects if e in reg and reg[e].signature}


def _tau_fit(model: ActuatorModel) -> float:
    p = model.effective_params
    return (p.electrochemical.through_resistance_ohm + p.flat()["contact_resistance_ohm"]) * p.electrochemical.capacitance_F


def _fold(y: np.ndarray, segs, sign_of) -> tuple[np.ndarray, int]:
    """Mean over half periods of sign * y, aligned at the first sample after the switch."""
    L = min(b - a for _, a, b in segs) + 1
    acc = np.zeros(L)
    cnt = np.zeros(L)
    for s, a, b in segs:
        seg = sign_of(s) * y[a:a + L]
        ok = np.isfinite(seg)
        acc[ok] += seg[ok]
        cnt[ok] += 1
    with np.errstate(invalid="ignore"):
        return acc / np.where(cnt > 0, cnt, np.nan), int(cnt.max())


def _alike(segs):
    """The half periods whose voltage step is the most common one (drops the first one from rest)."""
    if not segs:
        return segs
    steps = [abs(sw.after_V - sw.before_V) for sw, _, _ in segs]
    ref = float(np.median(steps))
    return [seg for seg, st in zip(segs, steps) if abs(st - ref) <= 0.05 * ref]


def _tail_fits(tt: np.ndarray, y: np.ndarray, sigma: float, tau0: float) -> dict | None:
    """Fit the folded current per volt with one and with two exponentials plus a constant.

    ``P + B1 exp(-t / tau1)`` (an RC decay to a plateau P: leakage) and
    ``P + B1 exp(-t / tau1) + B2 exp(-t / tau2)`` (a second time constant: a slow tail).
    Returns the parameters, their standard errors and both chi^2, or None when a fit fails.
    """
    from scipy.optimize import curve_fit

    ok = np.isfinite(y)
    tt, y = tt[ok], y[ok]
    if tt.size < 30:
        return None
    sig = np.full(tt.size, sigma)
    end = float(np.mean(y[-max(3, y.size // 10):]))

    def f1(t, P, B1, t1):
        return P + B1 * np.exp(-t / t1)

    def f2(t, P, B1, t1, B2, t2):
        return P + B1 * np.exp(-t / t1) + B2 * np.exp(-t / t2)

    T = float(tt[-1])
    try:
        p1, c1 = curve_fit(f1, tt, y, p0=[0.5 * end, y[0], tau0], sigma=sig, absolute_sigma=True, maxfev=5000,
                           bounds=([-np.inf, -np.inf, 0.01 * tau0], [np.inf, np.inf, 1e3 * T]))
        p2, c2 = curve_fit(f2, tt, y, p0=[0.5 * end, y[0], tau0, 0.1 * y[0], 3 * tau0], sigma=sig,
                           absolute_sigma=True, maxfev=20000,
                           bounds=([-np.inf, -np.inf, 0.01 * tau0, -np.inf, 0.01 * tau0],
                                   [np.inf, np.inf, 1e3 * T, np.inf, 1e3 * T]))
    except (RuntimeError, ValueError):
        return None
    if p2[4] < p2[2]:                       # order the two exponentials: tau1 < tau2
        p2 = p2[[0, 3, 4, 1, 2]]
        c2 = c2[np.ix_([0, 3, 4, 1, 2], [0, 3, 4, 1, 2])]
    e1 = np.sqrt(np.abs(np.diag(c1)))
    e2 = np.sqrt(np.abs(np.diag(c2)))
    chi1 = float(np.sum(((f1(tt, *p1) - y) / sigma) ** 2))
    chi2 = float(np.sum(((f2(tt, *p2) - y) / sigma) ** 2))
    return {"one": p1, "one_err": e1, "chi_one": chi1, "two": p2, "two_err": e2, "chi_two": chi2, "n": tt.size,
            "end": end, "t_max": 1e3 * T}


def residual_features(measurements, fit, outside_fit=None, outside: bool = True) -> list[Feature]:
    """Features of the residual of ``fit`` (normally the baseline) in words (module docstring, point 8).

    Each is reported only when its statistic exceeds ``FEATURE_Z`` standard errors.  The
    features that point at no built-in effect (a drift, a periodic disturbance) are computed
    on ``outside_fit`` when given (the chosen model: what its effects do not explain), else
    on ``fit``; ``outside=False`` skips them (diagnose does when the chosen model's residual
    is consistent with the noise).
    """
    meas = _as_list(measurements)
    feats: list[Feature] = []
    tau = _tau_fit(fit.model)
    R = fit.model.effective_params.electrochemical.through_resistance_ohm
    # ---------------------------------------------------------------- per-file current features
    peak_d, peak_m, peak_sig = [], [], []
    early1, early2, n1, n2, sig_i = [], [], 0, 0, []
    tails = []
    lag_rows = []
    charge_rows = []
    disp_rows = []
    dt_all = []
    for j, m in enumerate(meas):
        segs, half = _half_periods(m)
        if not segs:
            continue
        dt = float(np.median(np.diff(m.t_s)))
        dt_all.append(dt)
        ch = m.channels()
        mo = fit.model_outputs[j]
        sig = fit.noise_sigma[j]
        if "current_A" in ch:
            y, ym, s_i = ch["current_A"], mo["current_A"], sig["current_A"]
            sig_i.append(s_i)
            d = y - ym
            for s, a, b in segs:
                step = s.after_V - s.before_V
                sgn = math.copysign(1.0, step)
                if np.isfinite(y[a]):
                    peak_d.append(sgn * y[a] / abs(step))
                    peak_m.append(sgn * ym[a] / abs(step))
                    peak_sig.append(s_i / abs(step))
                tt = m.t_s[a:b + 1] - m.t_s[a]
                w1 = tt < tau / 3
                w2 = (tt >= tau / 3) & (tt < 2 * tau)
                seg = sgn * d[a:b + 1]
                early1.append(float(np.nansum(seg[w1])))
                early2.append(float(np.nansum(seg[w2])))
                n1 += int(np.isfinite(seg[w1]).sum())
                n2 += int(np.isfinite(seg[w2]).sum())
            # plateau and slow tail: exponential fits of the folded current per volt of step
            def per_volt(sw):
                return math.copysign(1.0, sw.after_V - sw.before_V) / abs(sw.after_V - sw.before_V)

            alike = _alike(segs)
            if alike:
                fy, nh = _fold(y, alike, per_volt)
                step_V = float(np.mean([abs(sw.after_V - sw.before_V) for sw, _, _ in alike]))
                level_V = float(np.mean([abs(sw.after_V) for sw, _, _ in alike]))
                fits = _tail_fits(np.arange(fy.size) * dt, fy, s_i / step_V / math.sqrt(max(nh, 1)), tau)
                if fits is not None:
                    tails.append((fits, step_V, level_V, nh, m.source or f"file {j}"))
        # ------------------------------------------------------------ displacement vs charge lag
        disp_name = "tip_displacement_m" if "tip_displacement_m" in ch else next(
            (c for c in ch if c.startswith("displacement_m@")), None)
        if "current_A" in ch and disp_name is not None:
            from scipy.integrate import cumulative_trapezoid

            y = np.nan_to_num(ch["current_A"])
            v = ch[disp_name]
            ym, vm = mo["current_A"], mo[disp_name]
            for s, a, b in segs:
                tt = m.t_s[a - 1:b + 1]
                row = []
                for cur, disp in ((y, v), (ym, vm)):
                    q = cumulative_trapezoid(cur[a - 1:b + 1], tt, initial=0.0)
                    dd = disp[a - 1:b + 1] - disp[a - 1]
                    t50q = _t50(tt, q)
                    t50v = _t50(tt, dd)
                    row.append(t50v - t50q)
                lag_rows.append(row)
        # ------------------------------------------------------------ amplitude dependence
        amp = float(np.median([abs(s.after_V) for s, _, _ in segs]))
        for cname, rows in (("current_A", charge_rows), (disp_name, disp_rows)):
            if cname is None or cname not in ch:
                continue
            yy, yyM = ch[cname], mo[cname]
            vals, valsM, errs = [], [], []
            for s, a, b in segs:
                step = s.after_V - s.before_V
                if cname == "current_A":
                    from scipy.integrate import trapezoid

                    seg, segM = np.nan_to_num(yy[a - 1:b + 1]), yyM[a - 1:b + 1]
                    tt = m.t_s[a - 1:b + 1]
                    vals.append(trapezoid(seg, tt) / step)
                    valsM.append(trapezoid(segM, tt) / step)
                    errs.append(sig["current_A"] * dt * math.sqrt(seg.size) / abs(step))
                else:
                    k = max(3, (b - a + 1) // 10)
                    sw = (np.nanmean(yy[b - k + 1:b + 1]) - yy[a - 1]) / step
                    swM = (np.mean(yyM[b - k + 1:b + 1]) - yyM[a - 1]) / step
                    vals.append(sw)
                    valsM.append(swM)
                    errs.append(sig[cname] * math.sqrt(1 + 1 / k) / abs(step))
            rows.append((amp, float(np.mean(vals)), float(np.mean(valsM)),
                         float(np.sqrt(np.sum(np.square(errs)))) / len(errs), m.source or f"file {j}"))
    # ---------------------------------------------------------------- plateau current and slow tail
    best_tail, best_plateau = None, None
    plateaus = []
    for fits, step_V, level_V, nh, src in tails:
        gain = fits["chi_one"] - fits["chi_two"]
        P2, B2, t2 = fits["two"][0], fits["two"][3], fits["two"][4]
        t1 = fits["two"][2]
        z_tail = math.sqrt(max(gain, 0.0))          # likelihood-ratio: chi^2 gain of 2 parameters
        t_max = fits["t_max"]
        if z_tail >= FEATURE_Z and t2 > 1.5 * t1 and B2 > 0 and t2 < 0.5 * t_max:
            if best_tail is None or z_tail > best_tail[0]:
                best_tail = (z_tail, fits, src)
        else:
            P, sP = fits["one"][0], fits["one_err"][0]
            z = P / sP if sP > 0 else 0.0
            # the plateau means something only when one exponential to a plateau describes the fold
            good = fits["chi_one"] <= fits["n"] + FEATURE_Z * math.sqrt(2.0 * fits["n"])
            if good:
                plateaus.append((P, sP))
            if good and abs(z) >= FEATURE_Z and (best_plateau is None or abs(z) > abs(best_plateau[0])):
                best_plateau = (z, fits, step_V, level_V, src)
    if best_plateau is not None and len(plateaus) >= 2:
        # a leakage current is proportional to the drive: the plateau per volt must agree across files
        P_ = np.array([p for p, _ in plateaus])
        w_ = 1.0 / np.square([e for _, e in plateaus])
        mean = float(np.sum(w_ * P_) / np.sum(w_))
        chi = float(np.sum(w_ * (P_ - mean) ** 2))
        dof = len(plateaus) - 1
        if chi > dof + FEATURE_Z * math.sqrt(2.0 * dof):
            best_plateau = None
    if best_tail is not None:
        z_tail, fits, src = best_tail
        t1, t2, st2 = fits["two"][2], fits["two"][4], fits["two_err"][4]
        known = math.isfinite(st2) and st2 < 0.5 * t2
        where = f" ({src})" if len(meas) > 1 else ""
        effs = ["ion_diffusion"]
        feats.append(Feature(
            "slow_tail",
            f"slow tail: after the RC decay (time constant {t1:.3g} s) the measured current{where} decays with a "
            + (f"second, longer time constant of ~{t2:.3g} s (+/- {st2:.2g} s)" if known else
               f"second, longer time constant (> {1.5 * t1:.2g} s; not resolved within a half period)")
            + f"; one exponential to a plateau leaves chi^2 larger by {fits['chi_one'] - fits['chi_two']:.0f} "
            f"({z_tail:.0f} sigma): a second, slower charging path (ion_diffusion)",
            effs, float(t2), "s", float(z_tail), _sig(effs)))
    elif best_plateau is not None:
        z, fits, step_V, level_V, src = best_plateau
        P = fits["one"][0]
        where = f" ({src})" if len(meas) > 1 else ""
        end_uA = fits["end"] * step_V * 1e6
        plateau = P * step_V        # P is per volt of step; the plateau is in the direction of the level
        if P > 0:
            effs = ["leakage"]
            feats.append(Feature(
                "end_current",
                f"the current does not return to zero at the end of half periods{where}: it decays to a plateau "
                f"of {plateau * 1e6:.3g} uA at the +/-{level_V:.3g} V level (V / I = {level_V / plateau:.3g} ohm; "
                f"mean {end_uA:.3g} uA over the last 10 % of the half periods, RC tail included; {z:.0f} sigma): "
                "a steady current through the membrane (leakage)",
                effs, float(plateau), "A", float(z), _sig(effs)))
        else:
            feats.append(Feature(
                "end_current",
                f"the current overshoots zero at the end of half periods{where}: it decays to "
                f"{plateau * 1e6:.3g} uA, against the drive level ({-z:.0f} sigma)",
                [], float(plateau), "A", float(z), {}))
    # ---------------------------------------------------------------- peak current
    if peak_d:
        pd_, pm_ = float(np.mean(peak_d)), float(np.mean(peak_m))
        err = float(np.sqrt(np.sum(np.square(peak_sig)))) / len(peak_sig)
        z = (pd_ - pm_) / err if err > 0 else 0.0
        rel = pd_ / pm_ - 1.0 if pm_ else math.nan
        if abs(z) >= FEATURE_Z and abs(rel) > 0.005:
            lower = rel < 0
            effs = ["contact_resistance", "surface_resistance"] if lower else []
            feats.append(Feature(
                "peak_current",
                f"peak current (first sample after each switch) is {abs(rel) * 100:.2g} % "
                f"{'lower' if lower else 'higher'} than the fitted model's: {pd_ * 1e3:.4g} against "
                f"{pm_ * 1e3:.4g} mA per volt of step (1/R_fit = {1e3 / R:.4g} mA/V; {abs(z):.0f} sigma)"
                + (": a resistance in series with the double layer that the fit cannot place (contact or "
                   "surface resistance)" if lower else ""),
                effs, rel, "", float(z), _sig(effs)))
    # ---------------------------------------------------------------- early decay shape
    if n1 and n2 and sig_i:
        s_i = float(np.mean(sig_i))
        m1, m2 = float(np.sum(early1) / n1), float(np.sum(early2) / n2)
        z1, z2 = m1 / (s_i / math.sqrt(n1)), m2 / (s_i / math.sqrt(n2))
        if z1 <= -FEATURE_Z and z2 >= FEATURE_Z:
            effs = ["surface_resistance", "contact_resistance"]
            feats.append(Feature(
                "early_decay",
                f"the early decay is not one exponential: the measured current falls faster than the model's "
                f"right after the switch ({m1 * 1e6:.3g} uA over the first {tau / 3:.2g} s, {z1:.0f} sigma) and "
                f"more slowly afterwards ({m2 * 1e6:+.3g} uA from {tau / 3:.2g} to {2 * tau:.2g} s, {z2:.0f} sigma): "
                "resistance distributed along or in series with the electrodes (surface or contact resistance), unless "
                "the baseline bends this way to fit another missing effect",
                effs, m1, "A", float(min(abs(z1), z2)), _sig(effs)))
        elif z1 >= FEATURE_Z and z2 <= -FEATURE_Z:
            feats.append(Feature(
                "early_decay",
                f"the early decay is not one exponential: the measured current stays above the model's right "
                f"after the switch ({m1 * 1e6:+.3g} uA over the first {tau / 3:.2g} s) and falls below it later "
                f"({m2 * 1e6:.3g} uA from {tau / 3:.2g} to {2 * tau:.2g} s)",
                [], m1, "A", float(min(z1, -z2)), {}))
    # ---------------------------------------------------------------- displacement lag
    if len(lag_rows) >= 2:
        L = np.asarray(lag_rows)
        dl = L[:, 0] - L[:, 1]
        ok = np.isfinite(dl)
        if ok.sum() >= 2:
            mean = float(np.mean(dl[ok]))
            se = float(np.std(dl[ok], ddof=1) / math.sqrt(ok.sum()))
            dtm = float(np.median(dt_all))
            se = max(se, dtm / math.sqrt(12 * ok.sum()))
            z = mean / se
            if abs(z) >= FEATURE_Z and abs(mean) > 2 * dtm:
                if mean > 0:
                    effs = ["strain_lag"]
                    text = (f"displacement lags charge by ~{mean:.3g} s beyond the model (half-rise of the displacement "
                            f"after the half-rise of the delivered charge; model lag {np.nanmean(L[:, 1]):.3g} s, "
                            f"{z:.0f} sigma): the strain follows the charge with a delay (strain_lag)")
                else:
                    effs = ["leakage"]
                    text = (f"displacement leads the delivered charge by ~{-mean:.3g} s beyond the model ({-z:.0f} "
                            "sigma): part of the charge keeps flowing without straining (leakage)")
                feats.append(Feature("displacement_lag", text, effs, mean, "s", float(z), _sig(effs)))
    # ---------------------------------------------------------------- amplitude dependence
    for rows, what, unit_scale, unit, effs in ((charge_rows, "charge per volt of step in a half period", 1e3, "mC/V",
                                                ["nonlinear_capacitance"]),
                                               (disp_rows, "displacement swing per volt", 1e6, "um/V",
                                                ["large_deflection", "nonlinear_capacitance"])):
        amps = sorted({round(r[0], 6) for r in rows})
        if len(amps) < 2:
            continue
        lo = [r for r in rows if round(r[0], 6) == amps[0]]
        hi = [r for r in rows if round(r[0], 6) == amps[-1]]
        vd = np.mean([r[1] for r in hi]) - np.mean([r[1] for r in lo])
        vm = np.mean([r[2] for r in hi]) - np.mean([r[2] for r in lo])
        err = math.hypot(np.mean([r[3] for r in hi]), np.mean([r[3] for r in lo]))
        ref = np.mean([r[1] for r in lo])
        z = (vd - vm) / err if err > 0 else 0.0
        if abs(z) >= FEATURE_Z and ref:
            if what.startswith("displacement") and any(f.name == "amplitude_dependence" for f in feats):
                effs = ["nonlinear_capacitance"]
            feats.append(Feature(
                "amplitude_dependence" if what.startswith("charge") else "amplitude_dependence_displacement",
                f"shape depends on amplitude: the {what} is {np.mean([r[1] for r in lo]) * unit_scale:.4g} {unit} at "
                f"{amps[0]:g} V and {np.mean([r[1] for r in hi]) * unit_scale:.4g} {unit} at {amps[-1]:g} V "
                f"({100 * vd / ref:+.2f} %; the fitted linear model: {100 * vm / ref:+.2f} %; {abs(z):.0f} sigma)"
                + (": a voltage-dependent capacitance (nonlinear_capacitance)" if what.startswith("charge") else
                   (": sub-linear displacement at large amplitude (large_deflection)" if vd < 0 and
                    "large_deflection" in effs else "")),
                effs, float(vd / ref), "", float(z), _sig(effs)))
    # ---------------------------------------------------------------- drift and periodic disturbance
    other = fit if outside_fit is None else outside_fit
    prefix = ""
    if other is not fit:
        prefix = f"after adding {', '.join(e for e in other.model.effect_names if e not in fit.model.effect_names)}: "
    if outside:
        feats += _drift_features(meas, other, prefix)
        feats += _periodic_features(meas, other, prefix)
    return feats


def _t50(t: np.ndarray, y: np.ndarray) -> float:
    """Time at which y first crosses half of its final value (mean of the last 10 %), linear between samples."""
    k = max(3, y.size // 10)
    final = float(np.nanmean(y[-k:]))
    if not (np.isfinite(final) and final != 0):
        return math.nan
    f = y / final
    idx = np.flatnonzero(np.isfinite(f) & (f >= 0.5))
    if idx.size == 0 or idx[0] == 0:
        return math.nan
    i = idx[0]
    f0, f1 = f[i - 1], f[i]
    if not np.isfinite(f0) or f1 == f0:
        return float(t[i])
    return float(t[i - 1] + (0.5 - f0) / (f1 - f0) * (t[i] - t[i - 1]))


def _drift_features(meas: list[Measurement], fit, prefix: str = "") -> list[Feature]:
    """Trend of the per-half-period mean residual over alike half periods (same level, same step).

    A wrong model of the actuator gives every alike half period the same residual (periodic
    steady state), so only a drift changes it from one to the next; it needs at least two
    alike half periods of a sign (two full drive periods after the first half period).
    """
    out = []
    for c_kind in ("current_A", "displacement"):
        slopes, errs, spans, sigs = [], [], [], []
        for j, m in enumerate(meas):
            segs, _ = _half_periods(m)
            ch = m.channels()
            names = [c for c in ch if (c == "current_A") == (c_kind == "current_A")]
            for c in names:
                d = -fit.residuals[j][c]          # data - model
                s = fit.noise_sigma[j][c]
                span_V = float(np.max(m.voltage_V) - np.min(m.voltage_V)) or 1.0
                groups: dict[tuple, list] = {}
                for (sw, a, b) in segs:
                    # half periods alike: same level and same step (the first one, from rest, differs)
                    key = (round(sw.after_V / (0.02 * span_V)), round((sw.after_V - sw.before_V) / (0.02 * span_V)))
                    groups.setdefault(key, []).append((0.5 * (m.t_s[a] + m.t_s[b]), float(np.nanmean(d[a:b + 1])),
                                                       s / math.sqrt(b - a + 1)))
                for key, pts in groups.items():
                    if key[0] == 0 or len(pts) < 2:
                        continue
                    tt = np.array([p[0] for p in pts])
                    yy = np.array([p[1] for p in pts])
                    ee = np.array([p[2] for p in pts])
                    w = 1 / ee**2
                    tm = np.sum(w * tt) / np.sum(w)
                    sxx = np.sum(w * (tt - tm) ** 2)
                    if sxx <= 0:
                        continue
                    slope = float(np.sum(w * (tt - tm) * (yy - np.sum(w * yy) / np.sum(w))) / sxx)
                    slopes.append(slope)
                    errs.append(1 / math.sqrt(sxx))
                    spans.append(float(tt[-1] - tt[0]))
                    sigs.append(s)
        if not slopes:
            continue
        w = 1 / np.square(errs)
        slope = float(np.sum(w * np.array(slopes)) / np.sum(w))
        err = float(1 / math.sqrt(np.sum(w)))
        z = slope / err
        # a consistent trend in every group (periodic model errors cancel within one group)
        same_sign = all(np.sign(s) == np.sign(slope) for s in slopes)
        if abs(z) >= FEATURE_Z and same_sign:
            span = max(spans)
            if c_kind == "current_A":
                scale, unit, what = 1e6, "uA", "current"
            else:
                scale, unit, what = 1e6, "um", "displacement"
            out.append(Feature(
                f"{what}_drift",
                f"{prefix}the {what} drifts relative to the model: {slope * span * scale:+.3g} {unit} over {span:.3g} s, "
                f"the same trend in positive and negative half periods ({abs(z):.0f} sigma): a slow baseline drift "
                "that the drive does not explain (thermal creep, sensor drift; no built-in effect describes it)",
                [], slope, f"{unit[0] if unit != 'um' else 'm'}/s", float(z), {}))
    return out


def _drive_synchronous(t: np.ndarray, r: np.ndarray, t0: float, period: float) -> np.ndarray:
    """r minus its average over the drive periods, from the second period after t0 on.

    The rest before t0 and the first period (the start-up from rest) are set to NaN: they
    are not periodic, so no drive-locked average describes them.
    """
    out = np.array(r, dtype=float)
    if not (math.isfinite(period) and period > 0):
        return out
    dt = float(np.median(np.diff(t)))
    t0 = t0 + period
    if t[-1] - t0 < 1.5 * period:
        return out
    out[t < t0] = np.nan
    after = t >= t0
    k = np.floor((t[after] - t0) / period + 1e-9).astype(int)
    i = np.round(((t[after] - t0) - k * period) / dt).astype(int)
    n_i = int(round(period / dt)) + 1
    i = np.clip(i, 0, n_i - 1)
    vals = np.where(np.isfinite(out[after]), out[after], 0.0)
    cnt = np.bincount(i, weights=np.isfinite(out[after]).astype(float), minlength=n_i)
    acc = np.bincount(i, weights=vals, minlength=n_i)
    sync = np.where(cnt >= 2, acc / np.where(cnt > 0, cnt, 1.0), 0.0)
    out[after] = out[after] - sync[i]
    return out


def _periodic_features(meas: list[Measurement], fit, prefix: str = "") -> list[Feature]:
    """A spectral line in the residual that is not locked to the drive.

    The drive-synchronous part of the residual (its average over the drive periods: what a
    wrong model of the actuator leaves) is removed first; the periodogram of the rest,
    normalised by the noise, is searched above 3 / T for a bin that stands out from the
    noise floor (white noise: P / mean ~ Exp(1), so the largest of M bins exceeds
    ln M + 12 with probability ~6e-6) and from its neighbours (a line, not a hump).
    """
    from pyactuator.inference.identify import find_switches

    out = []
    for j, m in enumerate(meas):
        _, half = _half_periods(m)
        sw = find_switches(m.t_s, m.voltage_V, 0.05)
        f_drive = 1.0 / (2 * half) if math.isfinite(half) and half > 0 else math.nan
        dt = float(np.median(np.diff(m.t_s)))
        for c, r in fit.residuals[j].items():
            z = r / fit.noise_sigma[j][c]
            if sw and math.isfinite(half):
                z = _drive_synchronous(m.t_s, z, sw[0].time_s, 2 * half)
            okz = np.isfinite(z)
            n = z.size
            if okz.sum() < 64:
                continue
            z = np.where(okz, z - np.mean(z[okz]), 0.0)
            P = np.abs(np.fft.rfft(z)) ** 2 / okz.sum()
            f = np.fft.rfftfreq(n, dt)
            mask = f > 3.0 / (okz.sum() * dt)
            if mask.sum() < 16:
                continue
            floor = float(np.median(P[mask])) / math.log(2)       # exponential: median = mean ln 2
            k = int(np.flatnonzero(mask)[np.argmax(P[mask])])
            ratio = P[k] / floor if floor > 0 else 0.0
            thresh = math.log(mask.sum()) + 12.0
            nb = P[max(k - 8, 0):max(k - 2, 0)].tolist() + P[k + 3:k + 9].tolist()
            local = float(np.median(nb)) if nb else floor
            if ratio >= thresh and P[k] >= 8 * local:
                # amplitude of a sine whose power is split over (at most) the two nearest bins
                left = P[k - 1] if k > 0 else 0.0
                right = P[k + 1] if k + 1 < P.size else 0.0
                side = 1 if right >= left else -1
                # frequency between the two largest bins (rectangular window: amplitude ratio)
                a0, a1 = math.sqrt(P[k]), math.sqrt(max(left, right))
                f_line = float(f[k] + side * (f[1] - f[0]) * a1 / (a0 + a1)) if a0 + a1 > 0 else float(f[k])
                # amplitude: least-squares sine at that frequency on the samples used
                tt = m.t_s[okz]
                X = np.column_stack([np.sin(2 * math.pi * f_line * tt), np.cos(2 * math.pi * f_line * tt)])
                coef = np.linalg.lstsq(X, z[okz], rcond=None)[0]
                amp = float(math.hypot(*coef)) * fit.noise_sigma[j][c]
                scale, unit = (1e6, "uA") if c == "current_A" else (1e6, "um")
                src = f" ({m.source})" if len(meas) > 1 and m.source else ""
                harmonic = ""
                if math.isfinite(f_drive):
                    harmonic = f", not locked to the drive ({f_drive:.3g} Hz)"
                out.append(Feature(
                    "periodic_disturbance",
                    f"{prefix}periodic component at {f_line:.3g} Hz in the {channel_label(c)} residual{src} (amplitude "
                    f"~{amp * scale:.3g} {unit}, {ratio:.0f} x the noise floor){harmonic}: a disturbance no "
                    "built-in effect describes (pick-up, vibration)",
                    [], f_line, "Hz", float(ratio), {}))
    return out


# ===================================================================== the engine
class _Engine:
    """Fits and screens with fixed data, noise weights and evaluation bookkeeping."""

    def __init__(self, meas: list[Measurement], cells: int, layout: str, weights, progress, max_nfev: int,
                 channels):
        self.meas = meas
        self.cells = cells
        self.layout = layout
        self.weights = weights
        self.progress = progress
        self.max_nfev = max_nfev
        self.channels = channels
        self.nfev = 0
        self.t0 = time.perf_counter()

    def report(self, **info) -> None:
        if self.progress is not None:
            info.setdefault("elapsed_s", time.perf_counter() - self.t0)
            info.setdefault("nfev", self.nfev)
            self.progress(info)

    def fit(self, model: ActuatorModel, free: list[str], nonlinear: bool, label: str, candidate: bool = False, **kw):
        from pyactuator.inference.fit import fit_model

        def prog(info):
            self.report(stage="fit", label=label, fit_nfev=info["nfev"], nfev=self.nfev + info["nfev"])

        opts = dict(cells=self.cells, weights=self.weights, progress=prog if self.progress else None,
                    layout=self.layout, channels=self.channels)
        if nonlinear:
            opts.update(diff_step=NONLINEAR_DIFF_STEP, ftol=NONLINEAR_FTOL, xtol=NONLINEAR_FTOL,
                        max_nfev=max(20, self.max_nfev // 5))
            res = fit_model(self.meas, model, free, **opts, **kw, solver_options=NONLINEAR_SOLVER_OPTIONS)
        else:
            opts.update(ftol=LINEAR_FTOL, xtol=LINEAR_FTOL, max_nfev=self.max_nfev)
            res = fit_model(self.meas, model, free, **opts, **kw)
        self.nfev += res.nfev
        return res

    def residual_vector(self, model: ActuatorModel) -> np.ndarray:
        """Normalised residual (model - data) / sigma over every finite sample, as the fit orders it."""
        if model.has_linear_dynamics and model.is_linear:
            outs = model_outputs(self.meas, model, self.cells, self.layout)
        else:
            from pyactuator.solvers import make_solver

            solver = make_solver(model, self.cells, self.layout, options=NONLINEAR_SOLVER_OPTIONS)
            outs = model_outputs(self.meas, model, self.cells, self.layout, solver=solver)
        self.nfev += 1
        parts = []
        for m, o, w in zip(self.meas, outs, self.weights):
            for c, y in m.channels().items():
                if self.channels is not None and c not in self.channels:
                    continue
                ok = np.isfinite(y)
                parts.append((o[c][ok] - y[ok]) / w[c])
        return np.concatenate(parts)


def _fit_residual_vector(fit, channels=None) -> np.ndarray:
    parts = []
    for r, s in zip(fit.residuals, fit.noise_sigma):
        for c, v in r.items():
            if channels is not None and c not in channels:
                continue
            ok = np.isfinite(v)
            parts.append(v[ok] / s[c])
    return np.concatenate(parts)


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


def _screen(engine: _Engine, base_model: ActuatorModel, base_r: np.ndarray, effect) -> tuple[bool, float, str, float]:
    """(visible, chi^2 with the effect on at its start, note, largest |change| of a sample in sigmas)."""
    model_on = base_model.with_effects(effect)
    r_on = engine.residual_vector(model_on)
    d_on = float(np.sum((r_on - base_r) ** 2))
    chi2_on = float(r_on @ r_on)
    peak = float(np.max(np.abs(r_on - base_r))) if r_on.size else math.nan
    if d_on >= SCREEN_MIN_CHI2:
        return True, chi2_on, "", peak
    start = effect.values(model_on.params)
    biggest = 0.0
    for spec in effect.parameters:
        v = _perturbed(effect, spec, start[spec.name])
        p = model_on.params.with_effect_parameters(effect.name, **{spec.name: v})
        r_p = engine.residual_vector(model_on.with_params(p))
        biggest = max(biggest, float(np.sum((r_p - r_on) ** 2)))
        if biggest >= SCREEN_MIN_CHI2:
            return True, chi2_on, "", peak
    return False, chi2_on, (f"the data do not depend on it: switching it on changes chi^2 by {d_on:.2g}, changing its "
                            f"parameters by {biggest:.2g} (< {SCREEN_MIN_CHI2:g})"), peak


def _contribution(engine: _Engine, fit, effect) -> float:
    """Largest |model with the effect - same parameters without it| over all samples, in noise sigmas."""
    effects = tuple(e for e in fit.model.effects if e.name != effect.name)
    without = ActuatorModel(fit.model.params, effects, fit.model.coupling)
    try:
        r_off = engine.residual_vector(without)
    except (SimulationError, ParameterError, np.linalg.LinAlgError, ValueError):
        return math.nan
    r_on = _fit_residual_vector(fit, engine.channels)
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
    if any("rank-deficient" in w for w in fit.warnings):
        notes.append("rank-deficient Jacobian")
    return not notes, notes


def _run_candidates(engine: _Engine, base_fit, base_model: ActuatorModel, free: list[str], names: list[str],
                    step: int) -> list[CandidateResult]:
    from pyactuator.model.effects import get_effect

    base_r = _fit_residual_vector(base_fit, engine.channels)
    n_res = base_r.size
    const = base_fit.bic - float(base_r @ base_r) - len(free) * math.log(n_res)
    out = []
    for i, name in enumerate(names):
        eff = get_effect(name)
        engine.report(stage="candidate", effect=name, index=i + 1, total=len(names), step=step)
        t0 = time.perf_counter()
        nfev0 = engine.nfev
        extra = _effect_free(eff)
        nonlinear = not (eff.linear and eff.has_linear_dynamics)
        try:
            model_c = ActuatorModel(base_fit.params, base_model.effects + (eff,), base_model.coupling)
            visible, chi2_on, note, peak = _screen(engine, ActuatorModel(base_fit.params, base_model.effects,
                                                                   base_model.coupling), base_r, eff)
            if not visible:
                start = eff.values(model_c.params)
                fitted = dict(base_fit.values)
                fitted.update({f"{name}.{k}": v for k, v in start.items()})
                unc = dict(base_fit.uncertainties)
                unc.update({f"{name}.{k}": math.inf for k in start})
                bic = chi2_on + const + (len(free) + len(extra)) * math.log(n_res)
                out.append(CandidateResult(name, fitted, unc, dict(base_fit.nrmse), bic, bic - base_fit.bic, False,
                                           False, "not visible", [note], engine.nfev - nfev0,
                                           time.perf_counter() - t0, eff.signature, None, peak))
                continue
            res = engine.fit(model_c, free + extra, nonlinear, label=name, candidate=True)
        except (FitError, SimulationError, ParameterError, np.linalg.LinAlgError, ValueError) as exc:
            out.append(CandidateResult(name, {}, {}, {}, math.nan, math.nan, False, False, "error",
                                       [f"{type(exc).__name__}: {exc}"], engine.nfev - nfev0,
                                       time.perf_counter() - t0, eff.signature, None))
            continue
        ident, notes = _identifiable(res, extra)
        contribution = _contribution(engine, res, eff)
        if not extra:
            # nothing to judge by uncertainties: the effect's own contribution must reach the noise
            ident = contribution >= MIN_CONTRIBUTION_SIGMA
            if not ident:
                notes.append(f"its largest contribution to any sample is {contribution:.2g} sigma "
                             f"(< {MIN_CONTRIBUTION_SIGMA:g}): below the noise")
        delta = float(res.bic - base_fit.bic)
        converged = res.status == "converged"
        if not converged:
            notes.insert(0, f"fit {res.status}")
        excess = max(float(base_r @ base_r) - (n_res - len(free)), 0.0)
        gain = float(base_r @ base_r) - 2.0 * res.cost
        relevant = gain >= MIN_EXPLAINED_FRACTION * excess
        if delta < DELTA_BIC_THRESHOLD and not relevant:
            notes.append(f"explains only {100 * gain / excess:.2g} % of the structure the baseline leaves (excess "
                         f"chi^2 {excess:.4g}; at least {100 * MIN_EXPLAINED_FRACTION:g} % needed): it bends to "
                         "something else")
        significant = bool(delta < DELTA_BIC_THRESHOLD and converged and ident and relevant)
        if delta >= DELTA_BIC_THRESHOLD:
            notes.insert(0, f"delta BIC {delta:.3g} >= {DELTA_BIC_THRESHOLD:g}")
        out.append(CandidateResult(name, dict(res.values), dict(res.uncertainties), dict(res.nrmse), float(res.bic),
                                   delta, significant, ident, res.status, notes, engine.nfev - nfev0,
                                   time.perf_counter() - t0, eff.signature, res, contribution))
    out.sort(key=lambda c: (not math.isfinite(c.delta_bic), c.delta_bic if math.isfinite(c.delta_bic) else 0.0))
    return out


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


def diagnose(measurements, model, effects: str | Sequence[str] = "all", cells: int = 10, steps: int = 1,
             progress: Callable[[dict], Any] | None = None, *, layout: str = "centred",
             channels: Sequence[str] | None = None, max_nfev: int = 300) -> Diagnosis:
    """Which effect is the model missing?  (Procedure and thresholds: the module docstring.)

    Parameters
    ----------
    measurements : one :class:`Measurement` or a list (fitted jointly, e.g. several amplitudes).
    model : the starting :class:`ActuatorModel` (or :class:`ActuatorParameters`); its
        parameters are the fits' start values, its effects stay in every model.
    effects : "all" (every registered effect not in the model) or a list / comma-separated
        string of effect names.
    cells : finite-difference cells N of the fitted models.
    steps : at most this many effects are added stepwise (>= 1).
    progress : called with a dict at each stage (``stage`` "baseline", "candidate" with
        ``effect``, ``index``, ``total``, ``step``; "fit" with ``label`` and ``fit_nfev``;
        "done"), plus ``nfev`` and ``elapsed_s``.
    layout : ladder layout.
    channels : channels to use (default every one present).
    max_nfev : model-evaluation budget of each linear fit (a fifth of it, at least 20, for a
        non-linear fit: one evaluation costs 20-50 times more).
    """
    t_start = time.perf_counter()
    meas = [with_simplified_drive(m) for m in _as_list(measurements)]
    model = _as_model(model)
    if int(steps) < 1:
        raise ParameterError(f"steps = {steps!r}: must be >= 1")
    if int(cells) < 1:
        raise ParameterError(f"cells = {cells!r}: must be >= 1")
    names, notes = _candidate_names(model, effects)
    weights = _noise_weights(meas)
    if channels is not None:
        channels = list(channels)
    engine = _Engine(meas, int(cells), layout, weights, progress, int(max_nfev), channels)
    # ---------------------------------------------------------------- baseline
    free = baseline_free(meas, model)
    engine.report(stage="baseline", free=list(free))
    nonlinear_base = not (model.is_linear and model.has_linear_dynamics)
    if model.effects:
        # parameters of effects already in the model: freed when the data see them
        probe = engine.fit(model, free, nonlinear_base, label="baseline (model's effects fixed)")
        r0 = _fit_residual_vector(probe, channels)
        for eff in model.effects:
            start = eff.values(probe.params)
            for spec in eff.parameters:
                v = _perturbed(eff, spec, start[spec.name])
                p = probe.params.with_effect_parameters(eff.name, **{spec.name: v})
                rp = engine.residual_vector(probe.model.with_params(p))
                if float(np.sum((rp - r0) ** 2)) >= SCREEN_MIN_CHI2:
                    free.append(f"{eff.name}.{spec.name}")
                else:
                    notes.append(f"{eff.name}.{spec.name} kept at {start[spec.name]:.4g}: the data do not depend on it")
        model = probe.model
    base = engine.fit(model, free, nonlinear_base, label="baseline")
    if base.status not in ("converged",):
        notes.append(f"the baseline fit ended with status {base.status!r}: {base.message}")
    # ---------------------------------------------------------------- rounds
    step_list = [Step(0, list(model.effect_names), None, base)]
    current_fit, current_model, current_free = base, model, list(free)
    remaining = list(names)
    first_round: list[CandidateResult] | None = None
    added: list[str] = []
    for s in range(1, int(steps) + 1):
        if not remaining:
            break
        cands = _run_candidates(engine, current_fit, current_model, current_free, remaining, s)
        step_list[-1].candidates = cands
        if first_round is None:
            first_round = cands
        best = next((c for c in cands if c.significant), None)
        if best is None:
            break
        added.append(best.effect)
        current_fit = best.fit
        current_model = best.fit.model
        current_free = list(best.fit.free)
        remaining = [n for n in remaining if n != best.effect]
        step_list.append(Step(s, list(current_model.effect_names), best.effect, current_fit))
    first_round = first_round or []
    missing = next((c.effect for c in first_round if c.significant), None)
    tests = residual_tests(current_fit)
    base_tests = residual_tests(base) if current_fit is not base else tests
    explained = bool(tests) and all(t.consistent for t in tests)
    feats = residual_features(meas, base, current_fit, outside=not explained)
    engine.report(stage="done")
    return Diagnosis(model=model, cells=int(cells), free=list(free), baseline=base, candidates=first_round,
                     missing_effect=missing, residual_explained=explained, chosen=current_fit, added_effects=added,
                     residual_test=tests, baseline_residual_test=base_tests, features=feats, steps=step_list,
                     noise=weights, measurements=meas, nfev=engine.nfev, elapsed_s=time.perf_counter() - t_start,
                     notes=notes, layout=layout)
