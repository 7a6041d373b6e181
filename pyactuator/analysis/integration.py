"""Time integration of the powers: energy time grids and the integration schemes of the bookkeeping.

The energy of a power over one output interval is computed by one of

* ``"exact"``: the exact integral of the quadratic power form along the exact trajectory that
  starts from the sample's state, for a drive linear between samples (Van Loan's integral
  ``W(h) = int_0^h e^{Abar^T s} Q e^{Abar s} ds``, :func:`exact_interval_energies`);
* ``"hermite"``: the corrected trapezoid rule with exact end derivatives (fourth order);
* ``"trapezoid"``: the trapezoid rule;
* ``"mixed"``: hermite for the electrical domain, trapezoid for the beam (whose fast modes are
  not resolved by the samples of a large N);
* ``"auto"``: exact up to 200 states (N <= 65) and 32 distinct step lengths, else mixed.

All need an output grid that contains every breakpoint of the drive (:func:`energy_time_grid`,
:func:`with_breakpoints`), so that the drive is linear between samples.  Powers in W, energies in J,
times in s.
"""

from __future__ import annotations

import math

import numpy as np

from pyactuator.errors import ParameterError

__all__ = ["INTEGRATIONS", "INTEGRATED_POWERS", "energy_time_grid", "with_breakpoints", "check_breakpoints",
           "interval_steps", "check_integration", "resolve_integration", "derivatives_needed",
           "exact_interval_energies", "hermite_intervals", "trapezoid_intervals", "cumulative", "interval_energies"]

INTEGRATIONS = ("auto", "exact", "mixed", "hermite", "trapezoid")

#: The powers whose time integrals are the domain energies (the stored energies come from the states).
INTEGRATED_POWERS = ("e_in", "e_diss", "e_to_mech", "m_in", "m_diss")

_EXACT_MAX_STATES = 200
_EXACT_MAX_CLASSES = 32
_TAYLOR_TERMS = 14          # |Abar h0| <= 1/4: 14 terms of the series reach rounding


# ====================================================================== time grids
def energy_time_grid(wave, duration_s: float, step_s: float) -> np.ndarray:
    """Uniform grid 0 .. duration [s] (step ``step_s`` [s]) merged with the drive's breakpoints.

    On this grid the drive is linear between samples, which the exact energy integration needs.
    """
    from pyactuator.solvers.native import time_grid

    return with_breakpoints(time_grid(duration_s, step_s), wave)


def with_breakpoints(t_s: np.ndarray, wave) -> np.ndarray:
    """The times ``t_s`` [s] with every breakpoint of ``wave`` inside them added.

    A breakpoint closer than 1e-9 of the span to an output time replaces it (either side), so
    the grid has neither near-duplicate points (which would force a tiny step on ngspice) nor a
    missed kink of the drive.
    """
    t = np.asarray(t_s, dtype=float)
    bp = np.asarray(wave.breakpoints(float(t[-1])), dtype=float)
    bp = np.unique(bp[(bp > t[0]) & (bp < t[-1])])
    if bp.size == 0:
        return t
    tol = 1e-9 * (t[-1] - t[0])
    if bp.size > 1:
        bp = bp[np.r_[True, np.diff(bp) > tol]]
    j = np.clip(np.searchsorted(t, bp), 1, t.size - 1)
    near = np.where(np.abs(t[j - 1] - bp) < np.abs(t[j] - bp), j - 1, j)
    close = np.abs(t[near] - bp) <= tol
    keep = np.ones(t.size, dtype=bool)
    keep[near[close]] = False
    keep[0] = keep[-1] = True
    return np.unique(np.r_[t[keep], bp])


def check_breakpoints(t: np.ndarray, wave) -> None:
    """Raise ParameterError when the grid ``t`` [s] misses a breakpoint of ``wave`` (by > 1e-9 t[-1])."""
    bp = np.asarray(wave.breakpoints(float(t[-1])))
    bp = bp[(bp > t[0]) & (bp < t[-1])]
    if not bp.size:
        return
    nearest = t[np.clip(np.searchsorted(t, bp), 0, t.size - 1)]
    gap = np.min(np.abs(nearest - bp))
    missing = bp[np.abs(nearest - bp) > 1e-9 * t[-1]]
    if missing.size:
        raise ParameterError(f"the time grid misses {missing.size} breakpoint(s) of the drive (first at "
                             f"{missing[0]!r} s, gap {gap:.3g} s); build it with energy_time_grid(wave, ...)")


# ====================================================================== scheme choice
def interval_steps(t: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step lengths h [s] and drive slopes dV/dt [V/s] of the intervals of ``t``."""
    h = np.diff(t)
    if np.any(h <= 0):
        raise ParameterError("energy analysis: time must be strictly increasing")
    slope = np.diff(V) / h
    return h, slope


def _step_classes(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct step lengths (to 1e-9 of the largest) and the class of every interval."""
    key = np.round(h / h.max() * 1e9).astype(np.int64)
    classes, inv = np.unique(key, return_inverse=True)
    return classes, inv


def check_integration(integration: str) -> None:
    """Raise ParameterError unless ``integration`` is one of :data:`INTEGRATIONS`."""
    if integration not in INTEGRATIONS:
        raise ParameterError(f"integration = {integration!r}: unknown; allowed: {', '.join(INTEGRATIONS)}")


def resolve_integration(integration: str, n_states: int, h: np.ndarray) -> str:
    """The scheme ``"auto"`` stands for (exact up to 200 states and 32 step lengths, else mixed)."""
    check_integration(integration)
    if integration != "auto":
        return integration
    classes, _ = _step_classes(h)
    return "exact" if (n_states <= _EXACT_MAX_STATES and classes.size <= _EXACT_MAX_CLASSES) else "mixed"


def derivatives_needed(integration: str, powers) -> set[str]:
    """The powers whose exact time derivatives the scheme needs (corrected trapezoid rule)."""
    return {"hermite": set(powers), "mixed": {"e_in", "e_diss", "e_to_mech"}}.get(integration, set())


# ====================================================================== exact integration
def _augmented_system(pm, X: np.ndarray, V: np.ndarray, t: np.ndarray):
    """``z = [x; V; dV/dt]`` at the start of every interval and ``Abar`` with ``dz/dt = Abar z``."""
    h, slope = interval_steps(t, V)
    n = pm.nx + 2
    Z = np.vstack([X[:, :-1], V[None, :-1], slope[None, :]])            # (n, T-1)
    Abar = np.zeros((n, n))
    Abar[:pm.nx, :pm.nx] = pm.A
    Abar[:pm.nx, pm.nx] = pm.B
    Abar[pm.nx, pm.nx + 1] = 1.0
    return h, Z, Abar


def _padded_form(pm, name: str, L: dict, n: int) -> np.ndarray:
    """The quadratic form of product ``name`` on ``z = [x; V; dV/dt]`` (zero on dV/dt)."""
    Q = np.zeros((n, n))
    Q[:pm.nx + 1, :pm.nx + 1] = pm.quadratic_form(name, L)
    return Q


def _taylor_gramians(Ah: np.ndarray, Qst: np.ndarray, h0: float) -> tuple[np.ndarray, np.ndarray]:
    """``Phi = e^{Ah h0}`` and ``W = int_0^h0 e^{Ah^T s} Q e^{Ah s} ds`` for the stacked forms ``Qst``.

    Taylor series (``|Ah h0| <= 1/4``): ``W = sum_m C_m h0^(m+1) / (m+1)!``, ``C_0 = Q``,
    ``C_m = Ah^T C_(m-1) + C_(m-1) Ah``.
    """
    n = Ah.shape[0]
    AhT = Ah.T
    Phi = np.eye(n)
    term = np.eye(n)
    Cm = Qst.copy()
    W = Cm * h0
    fac = h0
    for m in range(1, _TAYLOR_TERMS):
        term = term @ Ah * (h0 / m)
        Phi = Phi + term
        Cm = AhT @ Cm + Cm @ Ah                               # batched over the q forms
        fac = fac * h0 / (m + 1)
        W = W + Cm * fac
    return Phi, W


def _balanced_scaling(Abar: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Diagonal similarity that scales z to the data and balances Abar (small norm, few doublings)."""
    from scipy.linalg import matrix_balance

    s = np.max(np.abs(Z), axis=1)
    s[s == 0] = 1.0
    _, (d, _) = matrix_balance(Abar * s[None, :] / s[:, None], permute=False, separate=True)
    return s * d


def _quadratic_integrals(Abar: np.ndarray, Qs: dict[str, np.ndarray], Z: np.ndarray, h: np.ndarray
                         ) -> dict[str, np.ndarray]:
    """``int_0^h_n z^T Q z`` along ``dz/dt = Abar z`` from each column z_n of Z, for every Q.

    ``W(h)`` from a Taylor series on h / 2^k and k doublings ``W(2h) = W(h) + e^{Abar^T h}
    W(h) e^{Abar h}`` (plain matrix products), after :func:`_balanced_scaling`.  One W per
    distinct step length.
    """
    n = Abar.shape[0]
    s = _balanced_scaling(Abar, Z)
    Zh = Z / s[:, None]
    Ah = Abar * s[None, :] / s[:, None]
    names = list(Qs)
    scaled = [Q * s[:, None] * s[None, :] for Q in Qs.values()]
    qns = np.array([float(np.max(np.abs(Qh))) for Qh in scaled])
    Qst = np.stack([Qh / qn if qn > 0 else Qh for Qh, qn in zip(scaled, qns)])   # (q, n, n), max 1 each
    out = {name: np.zeros(h.size) for name in names}
    norm = float(np.max(np.sum(np.abs(Ah), axis=1)))
    classes, inv = _step_classes(h)
    for c in range(classes.size):
        sel = np.flatnonzero(inv == c)
        hc = h[sel[0]]
        k = max(0, int(math.ceil(math.log2(max(norm * hc, 1e-300) / 0.25))))
        P, W = _taylor_gramians(Ah, Qst, hc / 2.0 ** k)
        for _ in range(k):
            W = W + P.T @ W @ P
            P = P @ P
        W = 0.5 * (W + np.swapaxes(W, 1, 2)) * qns[:, None, None]
        z = Zh if sel.size == h.size else Zh[:, sel]
        vals = np.einsum("qit,it->qt", (W.reshape(-1, n) @ z).reshape(len(names), n, -1), z)
        for q, nm in enumerate(names):
            if sel.size == h.size:
                out[nm] = vals[q]
            else:
                out[nm][sel] = vals[q]
    return out


def _closed_state_subset(Q: np.ndarray, depends: np.ndarray) -> tuple:
    """Indices of the states Q reads and every state they depend on (closed under ``depends``)."""
    need = np.any(Q != 0, axis=0) | np.any(Q != 0, axis=1)
    while True:
        more = need | np.any(depends[need], axis=0)
        if np.array_equal(more, need):
            return tuple(np.flatnonzero(need))
        need = more


def exact_interval_energies(pm, names: list[str], X: np.ndarray, V: np.ndarray, t: np.ndarray,
                            method: str = "doubling") -> dict[str, np.ndarray]:
    """Exact interval energies [J] (T-1,) of the summed products ``names`` along the model's trajectory.

    On each interval ``z = [x; V; dV/dt]`` obeys ``dz/dt = Abar z`` (the state equations with
    V linear), so the energy is ``z_n^T W(h) z_n`` with ``W(h) = int_0^h e^{Abar^T s} Q
    e^{Abar s} ds`` (Van Loan's integral): ``method="doubling"`` (:func:`_quadratic_integrals`)
    or ``"vanloan"`` (block exponential ``expm([[-Abar^T, Q], [0, Abar]] h)``, a slower check).
    ``pm`` is a :class:`pyactuator.analysis.power_model.PowerModel`.
    """
    if method == "vanloan":
        return _vanloan_energies(pm, names, X, V, t)
    h, Z, Abar = _augmented_system(pm, X, V, t)
    n = Abar.shape[0]
    L = pm.fields(np.eye(pm.nx + 1))
    depends = np.abs(Abar) > 0
    groups: dict[tuple, dict[str, np.ndarray]] = {}
    for name in names:
        Q = _padded_form(pm, name, L, n)
        # only the states that feed the ones Q reads matter (MSe: the electrical quantities do not
        # depend on the beam), so integrate on that closed subset
        groups.setdefault(_closed_state_subset(Q, depends), {})[name] = Q
    out: dict[str, np.ndarray] = {}
    for key, Qs in groups.items():
        idx = np.array(key, dtype=int)
        if idx.size == 0:
            out.update({nm: np.zeros(h.size) for nm in Qs})
            continue
        sub = np.ix_(idx, idx)
        out.update(_quadratic_integrals(Abar[sub], {nm: Q[sub] for nm, Q in Qs.items()}, Z[idx], h))
    return out


def _vanloan_energies(pm, names: list[str], X: np.ndarray, V: np.ndarray, t: np.ndarray
                      ) -> dict[str, np.ndarray]:
    """Exact interval energies by Van Loan's block exponential ``expm([[-A^T, Q], [0, A]] h)``."""
    from scipy.linalg import expm

    h, Z, Abar = _augmented_system(pm, X, V, t)
    n = Abar.shape[0]
    s = np.max(np.abs(Z), axis=1)
    s[s == 0] = 1.0
    Zh = Z / s[:, None]
    Ah = Abar * s[None, :] / s[:, None]
    L = pm.fields(np.eye(pm.nx + 1))
    classes, inv = _step_classes(h)
    out = {}
    for name in names:
        Qh = _padded_form(pm, name, L, n) * s[:, None] * s[None, :]
        qn = np.max(np.abs(Qh))
        e = np.zeros(h.size)
        out[name] = e
        if qn == 0:
            continue
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = -Ah.T
        M[:n, n:] = Qh / qn
        M[n:, n:] = Ah
        for c in range(classes.size):
            sel = np.flatnonzero(inv == c)
            F = expm(M * h[sel[0]])
            W = F[n:, n:].T @ F[:n, n:]
            W = 0.5 * (W + W.T)
            z = Zh[:, sel]
            e[sel] = qn * np.einsum("it,it->t", W @ z, z)
    return out


# ====================================================================== quadrature
def hermite_intervals(P: np.ndarray, dP_x: np.ndarray, dP_V: np.ndarray, h: np.ndarray,
                      slope: np.ndarray) -> np.ndarray:
    """Interval integrals (rows, T-1) by the corrected trapezoid rule with exact end derivatives.

    ``P`` [W] and its derivative ``dP = dP_x + dV/dt * dP_V`` [W/s], with dV/dt [V/s] the slope of
    the interval (one-sided at each end); ``h`` the step lengths [s].
    """
    d0 = dP_x[:, :-1] + slope[None, :] * dP_V[:, :-1]
    d1 = dP_x[:, 1:] + slope[None, :] * dP_V[:, 1:]
    return 0.5 * h * (P[:, :-1] + P[:, 1:]) + h * h / 12.0 * (d0 - d1)


def trapezoid_intervals(P: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Interval integrals (..., T-1) of ``P`` [W] by the trapezoid rule over the steps ``h`` [s]."""
    return 0.5 * h * (P[..., :-1] + P[..., 1:])


def cumulative(e: np.ndarray) -> np.ndarray:
    """``E(t_n) = sum_{m < n} e_m``: the running energy [J] from interval energies, starting at 0."""
    return np.concatenate([[0.0], np.cumsum(e)])


def interval_energies(pm, integration: str, totals: dict, d_states: dict, d_drive: dict,
                      X: np.ndarray, V: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
    """Energies [J] over every interval of the :data:`INTEGRATED_POWERS` with the chosen scheme.

    ``totals`` are the summed powers [W] (T,); ``d_states`` / ``d_drive`` their exact time
    derivatives through the states and per unit dV/dt (needed by "hermite" and "mixed").
    """
    h, slope = interval_steps(t, V)
    if integration == "exact":
        names = [k for k in INTEGRATED_POWERS if not (k == "e_to_mech" and pm.port == "mse")]
        energies = exact_interval_energies(pm, names, X, V, t)
        energies.setdefault("e_to_mech", np.zeros(t.size - 1))
        return energies
    if integration in ("hermite", "mixed"):
        # "mixed": the beam's unresolved fast modes make derivative corrections noise, so m_in and
        # m_diss use the trapezoid rule (and their derivatives are not computed: never read them)
        corrected = derivatives_needed(integration, INTEGRATED_POWERS)
        return {k: hermite_intervals(totals[k][None], d_states[k][None], d_drive[k][None], h, slope)[0]
                if k in corrected else trapezoid_intervals(totals[k], h) for k in INTEGRATED_POWERS}
    return {k: trapezoid_intervals(totals[k], h) for k in INTEGRATED_POWERS}
