"""Diagnose a model against measurements: which physical effect is missing, if any.

:func:`diagnose` fits a baseline, tries every candidate effect on top of it, ranks them by
the Bayesian information criterion and says whether what is left is noise::

    from pyactuator.io.measurement import read_measurement
    from pyactuator.inference.diagnose import diagnose
    d = diagnose([read_measurement("run1.csv")], ActuatorModel(preset("paper-9375x2000x200")))
    print(d.summary()); d.to_dict()     # the ``diagnose --json`` object (docs/formats.md)

The package: :mod:`~.engine` (the procedure), :mod:`~.verdict` (is the residual noise?),
:mod:`~.features` (the residual described in words), :mod:`~.result` (result types),
:mod:`~.thresholds` (every threshold).  The procedure:

1. **The recording.**  Every fit reads the voltage column as the drive that was applied
   (:mod:`pyactuator.io.drive`: steps at a fitted sub-sample instant unless the file says
   ``zoh`` or ``linear``) and fits the instrument's nuisances per file (offsets of every
   channel, the switch instant; :mod:`pyactuator.inference.fit.instrument`).  They are
   reported under ``instrument``, never as physics.
2. **Noise.**  Each channel's noise is an AR(p) process estimated from the data alone
   (:func:`pyactuator.inference.noise.estimate_noise`: the samples between switches minus
   a smooth fit), once, by the baseline fit; the *same* noise models weight every fit, so
   their BIC are comparable.  Fits minimise the whitened (GLS) residual.
3. **Baseline** (:func:`baseline_free`): ``through_resistance_ohm`` and ``capacitance_F``
   when a current is measured, ``strain_to_charge_m3_C`` when a displacement is measured
   (without a current: R and alpha only), plus the parameters of effects already in the
   model that the data see.
4. **Candidates.**  Every registered effect not in the model (or the list given).  Each is
   *screened* (switched on at its start values and with each parameter perturbed: when
   chi^2 moves by less than ``SCREEN_MIN_CHI2`` the data cannot see it, "not visible"),
   else refitted with the baseline parameters.
5. **BIC.**  -2 ln L + k ln n with the AR likelihood at the fixed noise;
   ``delta_bic = bic(candidate) - bic(baseline)``.
6. **Significance.**  A candidate is ``significant`` when delta_bic < ``DELTA_BIC_THRESHOLD``
   (-10: "very strong" on the Kass-Raftery scale, J. Am. Stat. Assoc. 90 (1995) 773), its
   fit converged, its parameters are identifiable (none at a bound, uncertainty below half
   the value), **the baseline's residual is not noise** (:mod:`~.verdict`) and the effect
   removes at least ``MIN_STRUCTURE_SHARE`` (5 %) of the excess chi^2 that residual leaves.
   An effect whose fitted time constant is shorter than the sampling interval is "not
   resolvable at this sampling rate: sensor or timing", never missing physics.
7. **Stepwise** (``steps=K``): the best significant effect joins the model, and the
   candidates run again on top of it while its residual is still not noise, at most K times.
8. **Is the rest noise?**  (``residual_explained``) the tests of :mod:`~.verdict` on the
   chosen model's whitened residual: variance, Ljung-Box whiteness and switch-synchronous
   structure, at a family-wise false-alarm rate of 1 % (Bonferroni).
9. **Features** (:func:`residual_features`): the baseline residual described in words, each
   naming the effect(s) it points at.

Non-linear candidates (``nonlinear_capacitance``) use :data:`pyactuator.solvers.FIT_NONLINEAR_OPTIONS`
(rtol 1e-6: error ~3e-7 of the peak, far below any noise) and a finite-difference step of
1e-4, which makes each evaluation 3-4 times cheaper; ``NONLINEAR_FTOL`` stops the optimiser
(the BIC needs chi^2 to ~0.01, not 1e-10).
"""

from pyactuator.inference.diagnose.engine import DiagnosisEngine, baseline_free, diagnose
from pyactuator.inference.diagnose.features import residual_features
from pyactuator.inference.diagnose.result import CandidateResult, Diagnosis, Feature, Step
from pyactuator.inference.diagnose.thresholds import DELTA_BIC_THRESHOLD, MIN_STRUCTURE_SHARE, SCREEN_MIN_CHI2
from pyactuator.inference.diagnose.verdict import ChannelTests, Verdict, residual_verdict

__all__ = ["diagnose", "Diagnosis", "CandidateResult", "Step", "Feature", "ChannelTests", "Verdict",
           "residual_verdict", "baseline_free", "residual_features", "DiagnosisEngine", "DELTA_BIC_THRESHOLD",
           "SCREEN_MIN_CHI2", "MIN_STRUCTURE_SHARE"]
