"""Instrument candidates of the stepwise diagnosis: a drifting sensor zero, a sensor low-pass.

Some misfits are the recording's, not the sample's: a laser sensor's zero that creeps over
the record, or its output filter (a first-order low-pass of a few ms that a 1 kHz record
resolves).  Each is offered at every step beside the physical candidates and weighed by
the same BIC (one more fitted quantity per drift column, one for the sensor time); when
it is the strongest candidate taken, it joins the *instrument* (reported apart, never a
missing effect, not counted in the step cap):

* **zero drift** (:data:`DRIFT_CANDIDATE`): Legendre polynomials of the time on the
  channels whose residual holds a trend (:func:`~.nuisance_search.search_drift`),
  profiled with the offsets;
* **sensor lag** (:data:`SENSOR_CANDIDATE`): a first-order lag tau of every displacement
  channel (:func:`pyactuator.inference.fit.instrument.first_order_lag`), tau found by a
  bounded search of the chi^2 at the current physics over [dt / 2, min(50 dt, 20 ms)],
  then the physics refitted at it.  Offered only when the user gave no sensor time and a
  displacement is measured.

Each returns (the instrument with the term, the fit, its :class:`~.result.CandidateResult`)
or None when the residual asks for nothing of the kind.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from pyactuator.inference.diagnose.result import CandidateResult
from pyactuator.inference.diagnose.thresholds import DELTA_BIC_THRESHOLD

__all__ = ["DRIFT_CANDIDATE", "SENSOR_CANDIDATE", "INSTRUMENT_CANDIDATES", "drift_candidate",
           "sensor_lag_candidate"]

#: Names of the instrument candidates in a step's candidate list.
DRIFT_CANDIDATE = "zero_drift (instrument)"
SENSOR_CANDIDATE = "sensor_lag (instrument)"
INSTRUMENT_CANDIDATES = (DRIFT_CANDIDATE, SENSOR_CANDIDATE)
#: Longest sensor time searched [s].
MAX_SENSOR_TIME_S = 20e-3


def _candidate(name: str, res, fit, extra_k: int, what: str, signature: str, t0: float) -> CandidateResult:
    n = max(res.n_residuals, 2)
    bic = float(res.bic) + extra_k * math.log(n)
    delta = bic - float(fit.bic)
    taken = delta < DELTA_BIC_THRESHOLD
    reason = (f"taken: delta BIC {delta:.4g} < {DELTA_BIC_THRESHOLD:g}: {what}, instrument, not physics" if taken
              else f"left: delta BIC {delta:.4g} >= {DELTA_BIC_THRESHOLD:g} ({what})")
    return CandidateResult(name, dict(res.values), dict(res.uncertainties), dict(res.nrmse), bic, delta, taken,
                           True, res.status, [reason], res.nfev, time.perf_counter() - t0, signature, res,
                           reason=reason)


def drift_candidate(engine, fit, model, free: list[str]):
    """A zero drift on the channels whose residual holds one (module docstring)."""
    from pyactuator.inference.diagnose.nuisance_search import search_drift

    t0 = time.perf_counter()
    terms, orders = search_drift(fit, engine.instrument.linear)
    if not orders:
        return None
    inst = dataclasses.replace(engine.instrument, linear=terms)
    res = engine.fit_with(inst, model, free, label="zero drift (instrument)")
    what = "a drifting sensor zero (" + ", ".join(f"{c} order {d}" for c, d in orders.items()) + ")"
    return inst, res, _candidate(DRIFT_CANDIDATE, res, fit, 0, what,
                                 "a slow trend of a channel's zero over the record", t0)


def _displacement_channels(fit) -> list[str]:
    return sorted({c for w in fit.whitened_residuals for c in w if c != "current_A"})


def sensor_lag_candidate(engine, fit, model, free: list[str]):
    """A first-order sensor lag of the displacement channels (module docstring)."""
    inst0 = engine.instrument
    if inst0.sensor_time_s > 0 or "sensor_time_s" in inst0.fixed or not _displacement_channels(fit):
        return None
    t0 = time.perf_counter()
    dt = min(m.sample_step_s for m in engine.meas)
    lo, hi = 0.5 * dt, min(50.0 * dt, MAX_SENSOR_TIME_S)
    if not hi > lo:
        return None

    def chi2(log_tau: float) -> float:
        inst = dataclasses.replace(inst0, sensor_time_s=float(math.exp(log_tau)))
        return 2.0 * engine.at_with(inst, fit.model).cost

    grid = np.linspace(math.log(lo), math.log(hi), 7)
    values = [chi2(g) for g in grid]
    k = int(np.argmin(values))
    if not values[k] < 2.0 * fit.cost + DELTA_BIC_THRESHOLD:      # not even 10 better at the current physics
        return None
    from scipy.optimize import minimize_scalar

    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    best = minimize_scalar(chi2, bounds=(a, b), method="bounded", options={"xatol": 0.02})
    tau = float(math.exp(best.x if best.fun < values[k] else grid[k]))
    inst = dataclasses.replace(inst0, sensor_time_s=tau)
    res = engine.fit_with(inst, fit.model, free, label="sensor lag (instrument)")
    return inst, res, _candidate(SENSOR_CANDIDATE, res, fit, 1, f"a first-order sensor lag of {tau * 1e3:.3g} ms",
                                 "the displacement lags by a few samples, the same after every change", t0)
