"""Uncertainties of fitted values: covariance from the SVD of the Jacobian, and warnings.

Covariance (J^T J)^-1 s^2 with s^2 = chi^2 / (n - k) the reduced chi-square (chi^2 of the
whitened residual, so coloured noise is accounted for), from the SVD of J; standard
uncertainties sigma_p = |dp/dx| sigma_x and the correlation matrix.  Warnings: relative
uncertainty above 50 %, |correlation| above 0.995, a rank-deficient or ill-conditioned
Jacobian (condition number above 1e8); parameters that end at a bound are flagged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Uncertainties", "fit_uncertainties", "bound_flags", "RELATIVE_UNCERTAINTY_WARNING",
           "CORRELATION_WARNING", "CONDITION_WARNING"]

#: Warn when a parameter's relative standard uncertainty exceeds this.
RELATIVE_UNCERTAINTY_WARNING = 0.5
#: Warn when two parameters' |correlation| exceeds this.
CORRELATION_WARNING = 0.995
#: Warn when the Jacobian's condition number exceeds this.
CONDITION_WARNING = 1e8


@dataclass
class Uncertainties:
    """Standard uncertainties of the optimiser coordinates (``sigma_x``), correlation,
    condition number and the warnings they raise."""

    sigma_x: np.ndarray
    correlation: np.ndarray
    condition_number: float
    warnings: list[str] = field(default_factory=list)


def _covariance(J: np.ndarray, chi2_reduced: float):
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    cond = float(S[0] / S[-1]) if S[-1] > 0 else math.inf
    good = S > (S[0] * 1e-12 if S[0] > 0 else 0.0)
    inv = np.where(good, 1.0 / np.where(good, S, 1.0) ** 2, 0.0)
    cov = (Vt.T * inv) @ Vt * chi2_reduced
    return cov, Vt, good, cond


def fit_uncertainties(J: np.ndarray, chi2_reduced: float, names: list[str], values: list[float],
                      scales: list[float]) -> Uncertainties:
    """Uncertainties of the coordinates x from the Jacobian ``J`` (n x k) at the best point.

    The covariance is (J^T J)^-1 scaled by ``chi2_reduced``; with ``chi2_reduced`` = 0 (the
    data fitted exactly) the uncertainties are NaN (not determined, with a warning) and the
    correlations those of (J^T J)^-1.

    ``values`` are the parameters' SI values and ``scales`` |d value / d x| (to judge the
    relative uncertainty); both in the order of ``names`` (the columns of J).
    """
    k = J.shape[1]
    if k == 0:
        return Uncertainties(np.zeros(0), np.zeros((0, 0)), math.nan)
    exact = chi2_reduced == 0                # residual 0: the scatter sets no scale (correlations still do)
    cov, Vt, good, cond = _covariance(J, 1.0 if exact else chi2_reduced)
    sx = np.sqrt(np.maximum(np.diag(cov), 0.0))
    null = Vt[~good]
    unidentified = [i for i in range(k) if null.size and np.any(np.abs(null[:, i]) > 1e-3)]
    sx[unidentified] = math.inf
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sx, sx)
    corr[~np.isfinite(corr)] = math.nan
    np.fill_diagonal(corr, 1.0)
    warnings = []
    if not good.all():
        warnings.append("the Jacobian is rank-deficient: the data carry no information on "
                        + ", ".join(names[i] for i in unidentified) + " (not identifiable)")
    elif cond > CONDITION_WARNING:
        weak = Vt[-1]
        involved = [names[i] for i in np.argsort(-np.abs(weak)) if abs(weak[i]) > 0.2]
        warnings.append(f"the Jacobian is ill-conditioned (condition number {cond:.3g}): "
                        f"poorly determined combination of {', '.join(involved)}")
    for i, n in enumerate(names):
        rel = scales[i] * sx[i] / abs(values[i]) if values[i] else math.inf
        if math.isfinite(sx[i]) and rel > RELATIVE_UNCERTAINTY_WARNING:
            warnings.append(f"{n} is not identifiable from these data: relative uncertainty {100 * rel:.3g} % "
                            "(the data barely depend on it)")
    if exact:
        sx = np.where(np.isfinite(sx), math.nan, sx)
        warnings.append("the data are fitted exactly (residual 0, to round-off): the uncertainties are not "
                        "determined (the data show no noise to scale them); give the noise to get them")
    for i in range(k):
        for j in range(i + 1, k):
            if abs(corr[i, j]) > CORRELATION_WARNING:
                warnings.append(f"{names[i]} and {names[j]} are strongly correlated ({corr[i, j]:+.4f}): only "
                                "a combination of them is determined")
    return Uncertainties(sx, corr, cond, warnings)


def bound_flags(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, names: list[str]) -> dict[str, str]:
    """``{name: "lower" | "upper"}`` for coordinates within 1e-6 of the span from a bound."""
    out = {}
    for i, n in enumerate(names):
        span = upper[i] - lower[i]
        if x[i] - lower[i] <= 1e-6 * span:
            out[n] = "lower"
        elif upper[i] - x[i] <= 1e-6 * span:
            out[n] = "upper"
    return out
