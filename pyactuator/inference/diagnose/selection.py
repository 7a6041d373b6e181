"""The selection rule of the diagnosis: which candidate is taken, why the others are left,
when the stepwise path stops, and how far the base parameters moved at the last step.

Every fit of a diagnosis is weighted by the same noise models, estimated from the data
alone (between the switches of a stepped drive, from the spectrum of high differences for
any other: :mod:`pyactuator.inference.model_free_noise`), so their BIC are comparable and
the evidence is their difference.  The rule:

* A candidate is **taken** (``significant``) when its delta BIC is below
  :data:`~.thresholds.DELTA_BIC_THRESHOLD` (-10: "very strong" evidence), its fit did not
  fail, its parameters are determined (none at a bound, relative uncertainty below
  :data:`~.thresholds.MAX_RELATIVE_UNCERTAINTY`) and its time constants are resolvable at
  the sampling rate.  A fit that stopped at its evaluation budget counts with the BIC it
  reached (the optimum can only be lower): the result says the budget was hit.  A fit that
  stopped because a delta BIC of 0 was out of its reach (status "out_of_reach",
  :data:`~.thresholds.REACH_FACTOR`) counts the same way and says so.
* Nothing else vetoes decisive evidence: neither a residual that already passes the
  whiteness tests (they are weaker than a likelihood ratio) nor the share of the excess
  chi^2 the candidate removes (reported, ``structure_share``, not a condition).
* The **stepwise path** goes on while the best candidate of a step is taken, up to the step
  cap (:data:`~.thresholds.DEFAULT_STEP_CAP` unless ``steps`` is given).  The residual is
  called *explained* only when its tests pass **and** no candidate of the last step
  examined was taken.
* :func:`base_shift` measures how far R, C and alpha moved in the last step, in the
  standard uncertainties of the final fit.
"""

from __future__ import annotations

import math

from pyactuator.inference.diagnose.thresholds import DELTA_BIC_THRESHOLD, SHIFT_SIGMA

__all__ = ["decide", "base_shift", "budget_note"]


def budget_note(status: str, continued: int) -> str:
    """The note of a fit that hit its evaluation budget (empty otherwise)."""
    if status != "max_nfev":
        return ""
    more = f" after {continued} continuation(s) from where it stopped" if continued else ""
    return f"evaluation budget hit{more}: its BIC can only fall further, its uncertainties are approximate"


def decide(delta_bic: float, status: str, identifiable: bool, artefact: str | None,
           shift_sigma: float = math.nan) -> tuple[bool, str]:
    """(taken, reason) for one fitted candidate by the rule of the module docstring;
    ``shift_sigma`` is the largest move of a base parameter the candidate causes, in the
    uncertainties of the model without it."""
    if status in ("failed", "error"):
        return False, f"left: the fit {status}"
    if not math.isfinite(delta_bic):
        return False, "left: no BIC (the model could not be evaluated)"
    moves = math.isfinite(shift_sigma) and shift_sigma >= SHIFT_SIGMA and delta_bic < 0
    if delta_bic >= DELTA_BIC_THRESHOLD and not moves:
        return False, f"left: delta BIC {delta_bic:.4g} >= {DELTA_BIC_THRESHOLD:g} (evidence not decisive)"
    if artefact:
        return False, f"left: {artefact}"
    if not identifiable:
        return False, f"left: delta BIC {delta_bic:.4g}, but its parameters are not determined by the data"
    if delta_bic >= DELTA_BIC_THRESHOLD:
        return True, (f"taken: the BIC prefers it (delta BIC {delta_bic:.4g}) and without it the base parameters sit "
                      f"{shift_sigma:.3g} sigma from where it puts them (>= {SHIFT_SIGMA:g})")
    return True, f"taken: delta BIC {delta_bic:.4g} < {DELTA_BIC_THRESHOLD:g} with determined parameters"


def base_shift(previous, fit, names: list[str], against: str = "final") -> dict[str, float]:
    """|value in ``fit`` - value in ``previous``| / uncertainty, the uncertainty of ``fit``
    (``against="final"``) or of ``previous`` (``"previous"``), for each of ``names`` both
    fits have (NaN where the uncertainty is not finite)."""
    ref = fit if against == "final" else previous
    out = {}
    for n in names:
        if n in fit.values and n in previous.values:
            u = ref.uncertainties.get(n, math.nan)
            d = abs(fit.values[n] - previous.values[n])
            out[n] = d / u if (math.isfinite(u) and u > 0) else math.nan
    return out
