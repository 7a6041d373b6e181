"""Diagnose a model against measurements: which physical effect is missing, if any.

:func:`diagnose` fits a baseline, tries every candidate effect on top of it, ranks them by
the Bayesian information criterion and says whether what is left is noise::

    from pyactuator.io.measurement import read_measurement
    from pyactuator.inference.diagnose import diagnose
    d = diagnose([read_measurement("run1.csv")], ActuatorModel(preset("paper-9375x2000x200")))
    print(d.summary()); d.to_dict()     # the ``diagnose --json`` object (docs/formats.md)

The package: :mod:`~.engine` (the procedure), :mod:`~.selection` (which candidate is
taken, when the path stops), :mod:`~.nuisance_search` (mains lines and zero drift, by
evidence), :mod:`~.verdict` (is the residual noise?), :mod:`~.features` (the residual
described in words), :mod:`~.result` (result types), :mod:`~.thresholds` (every
threshold).  The procedure:

1. **The recording.**  Every fit reads the voltage column as the drive that was applied
   (:mod:`pyactuator.io.drive`: steps at a fitted sub-sample instant unless the file says
   ``zoh`` or ``linear``) and fits the instrument's nuisances per file (offsets of every
   channel, the switch instant; :mod:`pyactuator.inference.fit.instrument`), on the file's
   own time stamps.  They are reported under ``instrument``, never as physics.
2. **Noise.**  Each channel's noise is an AR(p) process estimated from the data alone, for
   any drive: between the switches of a stepped drive (:func:`pyactuator.inference.noise.estimate_noise`:
   the samples between switches minus a smooth fit), from the spectrum of the data's
   second differences for any other (:func:`pyactuator.inference.model_free_noise.spectral_noise`:
   a sine, a triangle, a chirp or a measured drive leaves no plateau, and a noise taken
   from a fit's residual would absorb the misfit).  Once, by the baseline fit; the *same*
   noise models weight every fit, so their BIC are comparable.  Fits minimise the
   whitened (GLS) residual.
3. **Baseline** (:func:`baseline_free`): ``through_resistance_ohm`` and ``capacitance_F``
   when a current is measured, ``strain_to_charge_m3_C`` when a displacement is measured
   (without a current: R and alpha only), plus the parameters of effects already in the
   model that the data see.  **Mains lines** in its residual (50 / 60 Hz and harmonics,
   folded by the sampling; :mod:`~.nuisance_search`) become profiled instrument terms of
   every later fit, and the noise is estimated again without them.
4. **Candidates.**  Every registered effect not in the model (or the list given), and a
   **zero drift** of a channel (instrument, :mod:`pyactuator.inference.fit.linear_nuisances`).
   Each effect is *screened* (switched on at its start values and with each parameter
   perturbed: when chi^2 moves by less than ``SCREEN_MIN_CHI2`` the data cannot see it,
   "not visible"), else refitted with the baseline parameters.
5. **BIC.**  -2 ln L + k ln n with the AR likelihood at the fixed noise (every profiled
   offset, line and drift column counted in k); ``delta_bic = bic(candidate) - bic(current)``.
6. **Selection** (:mod:`~.selection`).  A candidate is taken (``significant``) when
   delta_bic < ``DELTA_BIC_THRESHOLD`` (-10: "very strong" on the Kass-Raftery scale, J.
   Am. Stat. Assoc. 90 (1995) 773), its fit did not fail, its parameters are determined
   (none at a bound, uncertainty below half the value) and its time constants are
   resolvable at the sampling rate; or when the BIC prefers it (delta_bic < 0) and it moves
   R, C or alpha by ``SHIFT_SIGMA`` (5) of their uncertainties in the model without it.
   Neither residual whiteness nor the share of the excess chi^2 removed vetoes decisive
   evidence (both are reported).  Every candidate carries the ``reason`` it was taken or
   left, and ``budget_hit`` when its fit stopped at its evaluation budget.
7. **Stepwise** (``steps=K``, default 3): the best candidate taken joins the model (a zero
   drift joins the instrument, not counted in K), the candidates run again on top of it,
   while one is taken; an earlier effect the later ones make redundant is dropped.  The
   result reports how far R, C and alpha moved at the last step (``last_step_shift``).
8. **Is the rest noise?**  (``residual_explained``) the tests of :mod:`~.verdict` on the
   chosen model's whitened residual: variance (allowing for the estimated noise
   variance's own uncertainty), Ljung-Box whiteness and switch-synchronous structure, at
   a family-wise false-alarm rate of 1 % (Bonferroni).  The path ends by evidence (no
   candidate taken in its last step) unless the step cap stops it (``search_complete``).
9. **Features** (:func:`residual_features`): the baseline residual described in words, each
   naming the effect(s) it points at.

Non-linear candidates (``nonlinear_capacitance``) use :data:`pyactuator.solvers.FIT_NONLINEAR_OPTIONS`
(rtol 1e-6: error ~3e-7 of the peak, far below any noise) and a finite-difference step of
1e-4, which makes each evaluation 3-4 times cheaper; ``NONLINEAR_FTOL`` stops the optimiser
(the BIC needs chi^2 to ~0.01, not 1e-10).
"""

from pyactuator.inference.diagnose.engine import DRIFT_CANDIDATE, DiagnosisEngine, baseline_free, diagnose
from pyactuator.inference.diagnose.features import residual_features
from pyactuator.inference.diagnose.result import CandidateResult, Diagnosis, Feature, Step
from pyactuator.inference.diagnose.thresholds import DELTA_BIC_THRESHOLD, MIN_STRUCTURE_SHARE, SCREEN_MIN_CHI2
from pyactuator.inference.diagnose.verdict import ChannelTests, Verdict, residual_verdict

__all__ = ["diagnose", "Diagnosis", "CandidateResult", "Step", "Feature", "ChannelTests", "Verdict",
           "residual_verdict", "baseline_free", "residual_features", "DiagnosisEngine", "DELTA_BIC_THRESHOLD",
           "SCREEN_MIN_CHI2", "MIN_STRUCTURE_SHARE", "DRIFT_CANDIDATE"]
