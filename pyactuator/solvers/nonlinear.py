"""Non-linear solver path: the physical state equations integrated with a stiff ODE solver.

Start from the linear physical state equations of the discretisation
(:meth:`pyactuator.model.actuator.Discretisation.state_space_charge_form`),

    C_s dv/dt = -G_eff v + b V,      dx_m/dt = A_m x_m + E q(v),

(v the capacitor node voltages, x_m the lag curvatures and beam DOFs / velocities, q the
cell strain charges) and put back the non-linear terms of the active effects:

* voltage-dependent capacitors (``nonlinear_capacitance``, or any effect that gives a
  capacitor ``voltage_coefficients``): C_s becomes C(v) = C_s + sum_k P_k v^k per node, so
  dv/dt = (-G_eff v + b V) / C(v), and the strain charge is q(v) = S v + sum_k Q_k v^(k+1);
* output non-linearities (``large_deflection``) are applied to the beam readout, exactly as
  in the modal solvers (:func:`pyactuator.solvers.native.deflection_readout_plan`).

The resistive network stays linear, so the clamp current and the fields u, i are the same
linear maps of v and V as in the linear model.

Two ways to integrate (``mechanics``):

``"modal"`` (default)
    Only the electrochemical states are integrated (they do not depend on the mechanics:
    the coupling is one-way, eqs. 2.13-2.14); the cell charges q(t) and their rates, taken
    from the integrator's dense output at every output time, drive kink and integrator step
    (and at the midpoints a fast transient needs), drive the linear lag + beam chain through
    its exact modal system, the charges held as their cubic Hermite interpolant
    (:mod:`pyactuator.solvers.hold`; error h^4 |d^4q/dt^4| / 384, so the record's own grid
    suffices), as the co-simulation does with ngspice's charges.  The stiff, lightly damped
    high beam modes never reach the integrator.  The circuit is integrated on its classes of equivalent
    nodes (:func:`node_lumping`): when every cell is identical (no sheet resistance, all
    cells on the clamp node) ONE cell is integrated and replicated, exactly (the subspace
    of equal cell voltages is invariant and the solution starts in it); with sheet
    resistance every node is integrated.  One node under a constant drive (a plateau of a
    square wave, identical cells) has an exact closed form (:class:`ScalarPlateau`: the ODE
    separates), used instead of integrating.  Integration: one run per drive segment (the
    drive is linear between its kinks, the solution smooth) by adaptive Radau IIA
    collocation of order 2s - 1 (:func:`collocate`, s = COLLOCATION_STAGES, analytic
    Jacobian, L-stable), whose step is controlled on the defect of its dense output, so
    the charges between steps are as accurate as the step ends (a few steps per plateau
    instead of scipy's ~30); circuits with more than COLLOCATION_MAX_UNKNOWNS stage
    unknowns go to scipy's Radau.  Within 1e-7 of the peak of the full integration at
    rtol 1e-6 (tests/solvers/test_nonlinear_fast.py).
``"ivp"``
    The full physical state vector (electrical, lag, beam DOFs and velocities) is
    integrated, the literal reading; used to validate the modal path.  Integration:
    :func:`scipy.integrate.solve_ivp` with ``Radau`` (order 5, L-stable, which the lightly
    damped high beam modes need; scipy's ``BDF`` goes unstable on them), analytic Jacobian
    (dense for small systems, scipy.sparse CSC above ``SPARSE_MIN_STATES`` states),
    piecewise between the drive's kinks (collinear samples of a measured drive are merged),
    ``max_step`` equal to the (median) output step for a window after each kink (the fast
    electrical and mechanical transients), free afterwards.

Tolerances are relative (``rtol``) with absolute tolerances scaled by each state's natural
magnitude (drive amplitude, the static curvature and deflection it produces), so they mean
the same for every sample size.

When the state equations are linear (no non-linear effect, or only an output
non-linearity) ``method="auto"`` uses the exact modal :class:`pyactuator.solvers.native.NativeSolver`
instead; ``method="ivp"`` forces the integration (used to validate it: it reproduces the
modal solver to about 1e-7 of the peak).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

import numpy as np

from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.actuator import (
    Discretisation,
    beam_displacement_operator,
    beam_dofs,
    beam_slope_operator,
)
from pyactuator.model.waveforms import Waveform
from pyactuator.solvers.hold import hermite_midpoint, hermite_response
from pyactuator.solvers.native import (
    NativeSolver,
    deflection_readout_plan,
    solution_outputs,
)
from pyactuator.solvers.solution import Solution
from pyactuator.solvers.threads import single_blas_thread

__all__ = ["NonlinearSolver", "ElectricalSystem", "node_lumping", "METHODS", "MECHANICS", "INTEGRATORS",
           "SPARSE_MIN_STATES"]

METHODS = ("auto", "ivp")
MECHANICS = ("modal", "ivp")
#: Only Radau: scipy's BDF (orders up to 5, not A-stable) goes unstable on the lightly damped
#: high beam modes (measured: 9.5 million RHS evaluations, 560 s, for the paper case that
#: Radau does in 0.3 s).
INTEGRATORS = ("Radau",)
#: From this many states on, the Jacobian is handed to the integrator as scipy.sparse CSC.
SPARSE_MIN_STATES = 150
#: More breakpoints than this are not restarted at individually (measured drives): the
#: integration runs through them with max_step no longer than their spacing.
MAX_RESTARTS = 200
#: Relative tolerance to which node_lumping compares the circuit's coefficients.
LUMP_RTOL = 1e-10
#: Stages of the Radau IIA collocation that integrates the circuit alone (mechanics="modal").
COLLOCATION_STAGES = 8
#: Above this many stage unknowns (states x stages) the circuit goes to scipy's Radau instead.
COLLOCATION_MAX_UNKNOWNS = 480
#: How the charges fed to the modal beam are held between the points where they are sampled.
HOLDS = ("hermite", "linear")
#: Halvings of an interval at most, to meet the Hermite hold's tolerance (2^-12 of a step).
HERMITE_MAX_HALVINGS = 12
#: Up to this many states scipy's Radau inverts its Newton matrices (:func:`_small_radau`).
SMALL_RADAU_MAX_STATES = 64

_OUTPUTS = ("current_A", "tip_displacement_m", "u_V", "i_A", "q_C", "v_m", "vdot_m_s", "kappa_1_m",
            "state_V", "slope_rad", "slope_rate_rad_s")


# ---------------------------------------------------------------------- electrical system
@dataclass
class ElectricalSystem:
    """``dv/dt = (A v + B V) C_s / C(v)`` with ``C(v) = C_s + sum_k Pc[:, k-1] v^k``.

    A [1/s] (n x n), B [1/s] (n,), C_s [F] (n,), Pc [F / V^k] (n x K); ``nodes`` names each
    state (for error messages).  Either the capacitor node voltages themselves or, for
    identical cells, one representative per class of equivalent nodes (:func:`node_lumping`).
    """

    A: np.ndarray
    B: np.ndarray
    C_s: np.ndarray
    Pc: np.ndarray
    nodes: list

    @property
    def K(self) -> int:
        """Highest power of v in the capacitance law (0: linear)."""
        return self.Pc.shape[1]

    def capacitance(self, v: np.ndarray) -> np.ndarray:
        """C(v) per state [F] (Horner form)."""
        if not self.K:
            return self.C_s.copy()
        acc = self.Pc[:, -1]
        for k in range(self.K - 2, -1, -1):
            acc = self.Pc[:, k] + v * acc
        return self.C_s + v * acc

    def capacitance_slope(self, v: np.ndarray) -> np.ndarray:
        """dC/dv per state [F/V]."""
        if not self.K:
            return np.zeros_like(self.C_s)
        acc = self.K * self.Pc[:, -1]
        for k in range(self.K - 2, -1, -1):
            acc = (k + 1) * self.Pc[:, k] + v * acc
        return acc

    def check_capacitance(self, C: np.ndarray, v: np.ndarray) -> None:
        """Raise SimulationError when a capacitance is not positive."""
        if C.min() > 0:
            return
        i = int(np.argmin(C))
        raise SimulationError(
            f"capacitance of node {self.nodes[i]} became {C[i]:.3g} F at "
            f"v = {v[i]:.4g} V: the capacitance law must stay positive over the voltages reached "
            "(e.g. nonlinear_capacitance beta_1_V2 >= -1 / v_max^2)")

    def rhs(self, t: float, v: np.ndarray, V: float) -> np.ndarray:
        """dv/dt [V/s] at the voltages ``v`` [V] for the drive ``V`` [V]."""
        g = self.A @ v + self.B * V
        if not self.K:
            return g
        C = self.capacitance(v)
        self.check_capacitance(C, v)
        return g * (self.C_s / C)

    def rhs_many(self, v: np.ndarray, V: np.ndarray) -> np.ndarray:
        """dv/dt [V/s] at several states at once: ``v`` (n, m) [V], drives ``V`` (m,) [V]."""
        g = self.A @ v + self.B[:, None] * V[None, :]
        if not self.K:
            return g
        acc = self.Pc[:, -1:]
        for k in range(self.K - 2, -1, -1):
            acc = self.Pc[:, k:k + 1] + v * acc
        C = self.C_s[:, None] + v * acc
        if C.min() <= 0:
            j = int(np.argmin(C.min(axis=0)))
            self.check_capacitance(C[:, j], v[:, j])
        return g * (self.C_s[:, None] / C)

    def jacobian(self, t: float, v: np.ndarray, V: float) -> np.ndarray:
        """d(rhs)/dv [1/s] (dense)."""
        if not self.K:
            return self.A
        C, dC = self.capacitance(v), self.capacitance_slope(v)
        g = self.A @ v + self.B * V
        J = (self.C_s / C)[:, None] * self.A
        J[np.diag_indices_from(J)] -= g * self.C_s * dC / C**2
        return J

    def lumped(self, labels: np.ndarray) -> "ElectricalSystem":
        """The system on the classes ``labels`` (one per state; an equitable partition):
        state a is the common voltage of the nodes of class a."""
        L = _one_hot(labels)
        count = L.sum(axis=0)
        first = np.array([int(np.flatnonzero(labels == a)[0]) for a in range(L.shape[1])])
        return ElectricalSystem((L.T @ self.A @ L) / count[:, None], (L.T @ self.B) / count,
                                (L.T @ self.C_s) / count, (L.T @ self.Pc) / count[:, None],
                                [self.nodes[i] for i in first])


def _one_hot(labels: np.ndarray) -> np.ndarray:
    """(n, classes) 0/1 matrix of a labelling 0 .. classes-1."""
    labels = np.asarray(labels, dtype=int)
    L = np.zeros((labels.size, int(labels.max()) + 1 if labels.size else 0))
    L[np.arange(labels.size), labels] = 1.0
    return L


def _group_rows(F: np.ndarray) -> np.ndarray:
    """Labels 0, 1, ... of the distinct rows of ``F`` after rounding to integers.

    A value that rounding splits wrongly (it sits on a rounding boundary) only makes the
    partition finer, which stays exact.  Labels follow the rows' lexicographic order, as
    ``np.unique(axis=0)`` numbers them (a dictionary of row tuples: cheaper for small F)."""
    rows = [tuple(r) for r in np.round(F).tolist()]
    rank = {row: k for k, row in enumerate(sorted(set(rows)))}
    return np.array([rank[row] for row in rows], dtype=np.intp)


def node_lumping(system: ElectricalSystem, rtol: float = LUMP_RTOL) -> np.ndarray:
    """Coarsest equitable partition of the states of ``system`` (labels, one per state).

    Nodes in one class have the same capacitance law and drive gain, and every node of a
    class has the same total coupling ``sum_{j in b} A_ij`` to each class b.  The subspace
    "equal voltages within each class" is then invariant, and from rest the solution stays
    in it exactly: identical cells (no sheet resistance, all cells on the clamp node) form
    one class per cell-internal node, and only one cell is integrated.  Values are compared
    to ``rtol`` of their largest magnitude (the matrices come from an LU elimination).
    """
    n = system.B.size
    F = np.column_stack([system.B, system.C_s, system.Pc])
    tol = rtol * np.maximum(np.max(np.abs(F), axis=0), 1e-300)
    labels = _group_rows(F / tol)
    scale = rtol * max(float(np.max(np.abs(system.A))), 1e-300)
    while labels.max() + 1 < n:
        sums = system.A @ _one_hot(labels)
        new = _group_rows(np.column_stack([labels, sums / scale]))
        if new.max() == labels.max():
            break
        labels = new
    return labels


# ---------------------------------------------------------------------- high-order collocation
@dataclass(frozen=True)
class _Collocation:
    """Radau IIA collocation with ``s`` stages on the unit step (nodes ``c``, c_s = 1).

    ``A`` the collocation matrix (Y_i = y0 + h sum_j A_ij f(Y_j)); ``x`` the interpolation
    nodes (0, c_1 .. c_s) of the dense output, ``w`` their barycentric weights; ``L_test``,
    ``D_test`` the interpolation and derivative rows at the defect test points (midpoints
    of consecutive nodes).
    """

    s: int
    c: np.ndarray
    A: np.ndarray
    x: np.ndarray
    w: np.ndarray
    L_test: np.ndarray
    D_test: np.ndarray
    lam: np.ndarray | None = None
    T: np.ndarray | None = None
    T_inv: np.ndarray | None = None

    @classmethod
    def make(cls, s: int) -> "_Collocation":
        """The tables for ``s`` stages (order 2s - 1 at step ends, s + 1 in between)."""
        from numpy.polynomial import legendre as leg

        r = leg.legroots(np.r_[np.zeros(s - 1), -1.0, 1.0])        # P_s - P_{s-1}
        c = np.sort((np.real(r) + 1.0) / 2.0)
        c[-1] = 1.0
        k = np.arange(s)
        coef = np.linalg.inv(c[:, None] ** k[None, :])              # l_j(t) = sum_k coef[k, j] t^k
        A = (c[:, None] ** (k + 1)[None, :] / (k + 1)[None, :]) @ coef
        x = np.r_[0.0, c]
        w = 1.0 / np.array([np.prod(x[j] - np.delete(x, j)) for j in range(s + 1)])
        tt = 0.5 * (x[:-1] + x[1:])
        k2 = np.arange(s + 1)
        coef2 = np.linalg.inv(x[:, None] ** k2[None, :])
        L_test = (tt[:, None] ** k2[None, :]) @ coef2
        D_test = (k2[None, 1:] * tt[:, None] ** (k2[None, 1:] - 1)) @ coef2[1:]
        lam, T = np.linalg.eig(A)                   # A = T diag(lam) T^-1: decouples the stages
        return cls(s, c, A, x, w, L_test, D_test, lam, T, np.linalg.inv(T))

    def basis(self, tau: np.ndarray) -> np.ndarray:
        """(len(tau), s + 1) Lagrange basis of the dense output at unit times ``tau`` in [0, 1]."""
        d = np.asarray(tau, dtype=float)[:, None] - self.x[None, :]
        exact = d == 0.0
        d[exact] = 1.0
        b = self.w[None, :] / d
        b /= b.sum(axis=1, keepdims=True)
        rows = exact.any(axis=1)
        b[rows] = exact[rows]
        return b


_TABLES: dict = {}


def _tables(s: int) -> _Collocation:
    """Cached :class:`_Collocation` for ``s`` stages."""
    if s not in _TABLES:
        _TABLES[s] = _Collocation.make(s)
    return _TABLES[s]


@dataclass
class _Piece:
    """One accepted step: start t0 [s], length h [s], values at the nodes (n, s + 1)."""

    t0: float
    h: float
    Y: np.ndarray


def collocate(system: ElectricalSystem, V, a: float, b: float, y0: np.ndarray, rtol: float,
              atol: np.ndarray, h0: float, stages: int = COLLOCATION_STAGES) -> tuple[list, dict, float]:
    """Integrate ``system`` on [a, b] [s] from ``y0`` with adaptive Radau IIA collocation.

    ``V(t)`` is the drive [V] (vectorised; smooth on [a, b]), ``h0`` the first step to try
    [s].  The step is controlled on the defect of the dense output (the collocation
    polynomial), filtered by (I - h J)^-1 for stiff components, so the dense output, not
    only the step ends, is accurate to ``rtol`` / ``atol``.  Returns the accepted steps
    (:class:`_Piece`), counts (nfev, njev, nlu, steps, rejected; first_rejected: 1 when the
    first step tried was rejected) and the step size [s]
    proposed after the last step that the segment's end did not shorten.
    """
    tab = _tables(stages)
    n, s = y0.size, stages
    stats = {"nfev": 0, "njev": 0, "nlu": 0, "steps": 0, "rejected": 0, "first_rejected": 0}
    pieces: list[_Piece] = []
    t, y, h = a, y0.copy(), h0
    h_next, failure = h0, None
    I = np.eye(n * s)
    while t < b:
        short = h >= b - t or b - (t + h) < 1e-12 * (b - a)
        if short:
            h_try, h = h, b - t
        J = system.jacobian(t, y, V(t))
        stats["njev"] += 1
        guess = _extrapolate(pieces[-1], t + h * tab.c, tab) if pieces else None
        try:    # a Newton iterate may leave the capacitance law's range: retry with a shorter step
            Y, ok = _newton(system, V, t, h, y, J, tab, rtol, atol, I, stats, guess)
            err = _defect(system, V, t, h, y, Y, J, tab, rtol, atol, stats) if ok else np.inf
        except SimulationError as e:
            ok, err, failure = False, np.inf, e
        if not ok or not err <= 1.0:               # a NaN error is a rejection too
            stats["rejected"] += 1
            if not pieces:
                stats["first_rejected"] = 1
            h *= 0.5 if not ok else max(0.1, 0.8 * err ** (-1.0 / (s + 1)))
            if h < 1e-14 * max(abs(b), 1.0):
                raise failure or SimulationError(f"non-linear integration failed at t = {t:.6g} s: step size too small")
            continue
        pieces.append(_Piece(t, h, np.column_stack([y, Y])))
        stats["steps"] += 1
        t = b if short else t + h
        y = Y[:, -1].copy()
        h *= min(10.0, max(0.2, 0.8 * max(err, 1e-30) ** (-1.0 / (s + 1))))
        if t < b and h < 1e-14 * max(abs(b), 1.0):  # accepted steps that keep shrinking: rtol below reach
            raise SimulationError(f"non-linear integration failed at t = {t:.6g} s: step size too small "
                                  f"(rtol {rtol:g} is below what the collocation reaches here; try 1e-10)")
        h_next = max(h_try, h) if short else h
    return pieces, stats, h_next


def _extrapolate(piece: _Piece, t: np.ndarray, tab: _Collocation) -> np.ndarray:
    """The dense-output polynomial of ``piece`` continued to the times ``t`` [s] (a Newton start)."""
    d = (t - piece.t0) / piece.h
    b = tab.w[None, :] / (d[:, None] - tab.x[None, :])
    return piece.Y @ (b / b.sum(axis=1, keepdims=True)).T


def _newton(system, V, t, h, y, J, tab, rtol, atol, I, stats, guess=None) -> tuple[np.ndarray, bool]:
    """Stage values Y (n, s) of one collocation step by simplified Newton (Jacobian J at t),
    from ``guess`` (n, s) or an explicit Euler predictor."""
    s = tab.s
    tc = t + h * tab.c
    Vc = V(tc)
    solve = _newton_solver(h, J, tab, I)
    stats["nlu"] += 1
    if guess is None or not np.all(np.isfinite(guess)):
        guess = y[:, None] + h * system.rhs(t, y, Vc[0])[:, None] * tab.c[None, :]
    Y = guess
    scale = atol[:, None] + rtol * np.abs(Y)
    for _ in range(10):
        F = system.rhs_many(Y, Vc)
        stats["nfev"] += s
        R = Y - y[:, None] - h * F @ tab.A.T
        dY = -solve(R)
        Y = Y + dY
        w = (dY / scale).ravel()
        norm2 = float(w @ w) / w.size
        if not math.isfinite(norm2):                 # an inf or nan in the update
            return Y, False
        if norm2 < 1e-6:                             # RMS scaled update below 1e-3
            return Y, True
    return Y, False


def _newton_solver(h: float, J: np.ndarray, tab: _Collocation, I: np.ndarray):
    """R (n, s) -> (I - h A (x) J)^-1 R for the collocation's Newton steps.

    One node: the s x s matrix inverted.  Several: with A = T diag(lam) T^-1 the system
    splits into the s complex n x n systems (I - h lam_i J) (one batched inverse), instead of
    one real ns x ns inverse (80 x 80 for 10 nodes: ~30x the arithmetic)."""
    n = J.shape[0]
    if n == 1:
        inv = np.linalg.inv(I - h * tab.A * J[0, 0])
        return lambda R: (inv @ R.T).T
    Minv = np.linalg.inv(np.eye(n)[None, :, :] - (h * tab.lam)[:, None, None] * J[None, :, :])
    return lambda R: (tab.T @ np.einsum("ijk,ik->ij", Minv, tab.T_inv @ R.T)).real.T


def _defect(system, V, t, h, y, Y, J, tab, rtol, atol, stats) -> float:
    """Scaled error of the dense output: h x defect at the test points, filtered by (I - h J)^-1."""
    P = np.column_stack([y, Y])
    tt = t + h * 0.5 * (tab.x[:-1] + tab.x[1:])
    u = P @ tab.L_test.T
    d = P @ tab.D_test.T / h - system.rhs_many(u, V(tt))
    stats["nfev"] += tab.s
    e = np.linalg.solve(np.eye(y.size) - h * J, h * d)
    scale = atol[:, None] + rtol * np.maximum(np.abs(u), np.abs(y)[:, None])
    return float(np.max(np.sqrt(np.mean((e / scale) ** 2, axis=0))))


def dense_values(pieces: list, t: np.ndarray, stages: int = COLLOCATION_STAGES) -> np.ndarray:
    """The dense output (n, len(t)) of collocation ``pieces`` at sorted times ``t`` [s]."""
    tab = _tables(stages)
    starts = np.array([p.t0 for p in pieces])
    k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(pieces) - 1)
    out = np.empty((pieces[0].Y.shape[0], t.size))
    bounds = np.r_[0, np.flatnonzero(np.diff(k)) + 1, t.size]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        p = pieces[k[lo]]
        tau = np.clip((t[lo:hi] - p.t0) / p.h, 0.0, 1.0)
        out[:, lo:hi] = p.Y @ tab.basis(tau).T
    return out


# ---------------------------------------------------------------------- one node, constant drive
class ScalarPlateau:
    """Exact solution of one lumped node under a constant drive (``dense`` of a plateau).

    With one state, ``dv/dt = (a v + c) C_s / C(v)`` (a = A[0, 0] < 0, c = B V) separates:
    dt = N(v) dv / D(v) with N = C(v) / C_s and D = a v + c.  Dividing, N = Q D + r (Q a
    polynomial, r a constant), so with y = ln(D(v) / D(v0)), i.e. v = v_eq + (v0 - v_eq) e^y,

        t - t0 = Qint(v) - Qint(v0) + (r / a) y         (Qint' = Q),

    solved for y at every requested time by vectorised Newton (dF/dy = Q(v) (v - v_eq) +
    r / a) from the linear solution y = (a / r)(t - t0); y is well conditioned even where v
    sits at v_eq to rounding.  Exact to rounding: no step, no tolerance.
    """

    def __init__(self, system: ElectricalSystem, V: float, t0: float, v0: float):
        self.system, self.t0, self.v0 = system, float(t0), float(v0)
        a, c = float(system.A[0, 0]), float(system.B[0]) * float(V)
        self.a, self.v_eq = a, -c / a
        N = [1.0] + [float(x) for x in system.Pc[0] / system.C_s[0]]     # N(v) = sum N[k] v^k
        # synthetic division by D = a (v - v_eq): N = Q D + r, Q[k] from the top down
        Q = [0.0] * max(len(N) - 1, 1)
        carry = 0.0
        for k in range(len(N) - 1, 0, -1):
            carry = N[k] + carry * self.v_eq if k < len(N) - 1 else N[k]
            Q[k - 1] = carry / a
        self.r = N[0] + (carry * self.v_eq if len(N) > 1 else 0.0)          # N(v_eq)
        self.Q = Q
        self.Qint = [0.0] + [q / (k + 1) for k, q in enumerate(Q)]
        self.rate = a / self.r if self.r != 0 else -np.inf     # dy/dt of the linear solution
        self.Qint0 = float(_horner(self.Qint, self.v0))
        self._solved: tuple[np.ndarray, np.ndarray] | None = None
        #: () -> dense output of the plateau by collocation, used if the closed form's solve fails
        self.integrate = None
        self.fallback = None

    def _solve_y(self, tau: np.ndarray, dv0: float) -> np.ndarray:
        """y at the elapsed times ``tau`` [s]: Newton on F(y) = t(y) - tau, safeguarded when the
        plain iteration has not converged after PLAIN_NEWTON_ITERATIONS.

        t(y) decreases strictly (dt/dy = N(v) / a < 0 while C(v) > 0) from t(0) = 0, so every
        root is bracketed in [lo, 0] once F(lo) > 0; a Newton step leaving the bracket is
        replaced by bisection.  Raises SimulationError when it does not converge."""
        def F(y):
            v = self.v_eq + dv0 * np.exp(y)
            return _horner(self.Qint, v) - self.Qint0 + y / self.rate - tau, v

        # start: the times already solved, interpolated (y is nearly linear in t), else linear
        y = np.interp(tau, *self._solved) if self._solved is not None else self.rate * tau
        scale = 1.0 + np.abs(self.rate * tau)
        for _ in range(PLAIN_NEWTON_ITERATIONS):        # plain Newton first: the root is unique
            f, v = F(y)
            step = f / (_horner(self.Q, v) * (v - self.v_eq) + 1.0 / self.rate)
            y = np.minimum(y - step, 0.0)
            if np.max(np.abs(step) / scale) < 1e-8:     # quadratic: this step left < 1e-16
                return y
        y = self.rate * tau
        hi, lo = np.zeros_like(tau), np.full_like(tau, -np.inf)     # lo: found by the iterates
        for _ in range(SCALAR_NEWTON_ITERATIONS):
            f, v = F(y)
            hi, lo = np.where(f <= 0, np.minimum(hi, y), hi), np.where(f > 0, np.maximum(lo, y), lo)
            step = f / (_horner(self.Q, v) * (v - self.v_eq) + 1.0 / self.rate)       # dF/dy = N(v) / a
            new = y - step
            outside = (new < lo) | (new > hi)
            if outside.any():          # bisect the bracket, or halve towards hi while lo is unknown
                low = np.where(np.isfinite(lo), lo, y)
                new[outside] = 0.5 * (low[outside] + hi[outside])
            # a Newton step below 1e-8 leaves < 1e-16 (quadratic); a bisected bracket must be rounding-narrow
            done = np.all(np.where(outside, hi - lo <= 1e-13 * scale, np.abs(new - y) < 1e-8 * scale))
            y = new
            if done:
                return y
        raise SimulationError(f"non-linear integration failed after t = {self.t0:.6g} s: the closed form of the "
                              "plateau did not converge")

    @classmethod
    def applies(cls, system: ElectricalSystem) -> bool:
        """One state with a resistive path (a < 0): the closed form holds."""
        return system.B.size == 1 and float(system.A[0, 0]) < 0

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Node voltage (1, len(t)) [V] at the times ``t`` >= t0 [s]."""
        tau = np.asarray(t, dtype=float) - self.t0
        dv0 = self.v0 - self.v_eq
        if dv0 == 0.0 or not np.isfinite(self.rate):
            return np.full((1, tau.size), self.v0)
        if self.fallback is not None:
            return self.fallback(np.asarray(t, dtype=float))
        try:
            y = self._solve_y(tau, dv0)
        except SimulationError:
            if self.integrate is None:
                raise
            self.fallback = self.integrate()        # the plateau by collocation instead
            return self.fallback(np.asarray(t, dtype=float))
        order = np.argsort(tau)
        self._solved = (tau[order], y[order])
        v = self.v_eq + dv0 * np.exp(y)
        C = self.system.capacitance(v)
        if C.min() <= 0:
            self.system.check_capacitance(C[[int(np.argmin(C))]], v[[int(np.argmin(C))]])
        return v[None, :]


class ShortRamp:
    """The lumped circuit over a drive segment much shorter than its time constants (a
    switching ramp): the solution of the equations linearised at the segment's start,

        v(tau) = v0 + tau phi1(J tau) g0 + tau^2 phi2(J tau) g_V s,

    g0 = dv/dt at the start, J = d(dv/dt)/dv there, g_V = d(dv/dt)/dV and s the drive's slope
    [V/s]; with h ||J|| <= SHORT_RAMP_JH the phi functions are their series to (J tau)^2
    (truncation (h ||J||)^3 / 24 < 1e-16), so v is a quartic in tau.  Used when, besides, every
    node moves by at most ``rtol`` of the drive over the segment: the terms the linearisation
    leaves out are products of these two small quantities (h ||J|| times the nodes' change,
    times the relative change of C(v)), below 1e-5 rtol of the drive."""

    def __init__(self, a: float, v0: np.ndarray, coefficients: np.ndarray):
        self.a, self.v0, self.coefficients = a, v0, coefficients        # (n,), (n, 4): tau^1 .. tau^4

    @classmethod
    def make(cls, system: ElectricalSystem, V, a: float, b: float, u: np.ndarray, rtol: float):
        """The linearised ramp on [a, b] [s] from the state ``u`` (n,), or None when it does not apply."""
        h = b - a
        Va, Vb = float(V(a)), float(V(b))
        J = system.jacobian(a, u, Va)
        if not h * float(np.max(np.sum(np.abs(J), axis=1))) <= SHORT_RAMP_JH:
            return None
        g0 = system.rhs(a, u, Va)
        gVs = system.B * system.C_s / system.capacitance(u) * ((Vb - Va) / h)
        Jg, Jc = J @ g0, J @ gVs
        coefficients = np.column_stack([g0, 0.5 * (Jg + gVs), (J @ Jg + Jc) / 6.0, (J @ Jc) / 24.0])
        ramp = cls(a, np.array(u, dtype=float), coefficients)
        scale = max(abs(Va), abs(Vb), float(np.max(np.abs(u))), 1e-3)
        if not float(np.max(np.abs(ramp(np.array([b]))[:, 0] - u))) <= rtol * scale:
            return None
        return ramp

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Node voltages (n, len(t)) [V] at the times ``t`` in the segment [s]."""
        tau = np.asarray(t, dtype=float) - self.a
        powers = tau[None, :] ** np.arange(1, 5)[:, None]                    # (4, T)
        return self.v0[:, None] + self.coefficients @ powers


#: A drive segment is a short ramp for :class:`ShortRamp` when its length times |J| is below this.
SHORT_RAMP_JH = 1e-5


def _collocated_dense(system, V, a: float, b: float, u: np.ndarray, rtol: float, atol: np.ndarray, h0: float):
    """The dense output (callable of t [s]) of :func:`collocate` on [a, b] [s] from ``u``."""
    pieces = collocate(system, V, a, b, u, rtol, atol, h0)[0]
    return functools.partial(dense_values, pieces)


def _horner(coefficients: list[float], v):
    """sum_k coefficients[k] v^k (v a number or an array)."""
    acc = coefficients[-1]
    for c in coefficients[-2::-1]:
        acc = acc * v + c
    return acc


#: Plain Newton iterations of :class:`ScalarPlateau` before the safeguarded ones (3-5 suffice when started well).
PLAIN_NEWTON_ITERATIONS = 12
#: Safeguarded Newton (or bisection) iterations at most of :class:`ScalarPlateau`.
SCALAR_NEWTON_ITERATIONS = 200


class NonlinearSolver:
    """Stiff ODE solver of a :class:`Discretisation` with non-linear effects.

    Same interface as :class:`pyactuator.solvers.native.NativeSolver`: :meth:`solve` returns a
    :class:`Solution`, :meth:`response` a dict of named outputs (rows, T).

    Parameters
    ----------
    disc : the discretisation.
    method : "auto" (modal solver when the state equations are linear) or "ivp" (always
        integrate).
    integrator : "Radau" (the scipy.integrate.solve_ivp method; see INTEGRATORS).
    rtol : relative tolerance; absolute tolerances are ``rtol`` times each state's scale.
    window_steps : with ``mechanics="ivp"``, after each breakpoint max_step = output step for
        this many output steps (at least 10 / gamma of the beam).
    mechanics : "modal" (default): integrate the electrochemical states only and drive the
        (linear) lag + beam chain with the resulting cell charges through the exact modal
        system, as the co-simulation does with ngspice's charges; "ivp": integrate the full
        physical state vector (electrical + lag + beam), the literal reading, slower because
        the lightly damped high beam modes then limit the step.
    hold : with ``mechanics="modal"``, how the charges reach the modal beam between the
        points where they are sampled from the integrator's dense output.  "hermite"
        (default): the cubic Hermite interpolant of the charges and their rates (dq/dt from
        the circuit's equations) on the output times, drive kinks and integrator steps, each
        interval halved until the interpolant meets the dense output at its midpoint to
        ``rtol`` of the static cell charge (error h^4 |d^4q/dt^4| / 384: ~1e-11 of the charge
        for a 10 ms step and the paper's tau = RC = 1.35 s).  "linear": first-order hold on
        points at most ``hold_step_s`` apart (the former default; error ~ h^2 / (8 tau^2) of
        the charge, 7e-8 for h = 1 ms).
    hold_step_s : with ``hold="linear"``, the charges are sampled at least this often [s]
        (plus every output time and drive kink, and 32 points in a short piece such as a
        switching ramp).
    lumping : with ``mechanics="modal"``, integrate the circuit on its classes of
        equivalent nodes (:func:`node_lumping`: one cell when all cells are identical);
        False integrates every node (to validate the shortcut).
    """

    def __init__(self, disc: Discretisation, method: str = "auto", integrator: str = "Radau",
                 rtol: float = 1e-8, window_steps: int = 50, mechanics: str = "modal",
                 hold_step_s: float = 1e-3, lumping: bool = True, hold: str = "hermite"):
        if method not in METHODS:
            raise ParameterError(f"method = {method!r}: unknown; allowed: {', '.join(METHODS)}")
        if mechanics not in MECHANICS:
            raise ParameterError(f"mechanics = {mechanics!r}: unknown; allowed: {', '.join(MECHANICS)}")
        if integrator not in INTEGRATORS:
            raise ParameterError(f"integrator = {integrator!r}: unknown; allowed: {', '.join(INTEGRATORS)}")
        if not (np.isfinite(rtol) and 1e-13 <= rtol <= 1e-2):
            raise ParameterError(f"rtol = {rtol!r}: must be in [1e-13, 1e-2]")
        if int(window_steps) < 1:
            raise ParameterError(f"window_steps = {window_steps!r}: must be >= 1")
        if hold not in HOLDS:
            raise ParameterError(f"hold = {hold!r}: unknown; allowed: {', '.join(HOLDS)}")
        if not (np.isfinite(hold_step_s) and hold_step_s > 0):
            raise ParameterError(f"hold_step_s = {hold_step_s!r}: must be a finite number > 0")
        self.hold_step_s = float(hold_step_s)
        self.hold = hold
        self.lumping = bool(lumping)
        self.disc = disc
        self.method = method
        self.integrator = integrator
        self.rtol = float(rtol)
        self.window_steps = int(window_steps)
        self.mechanics = mechanics
        t0 = time.perf_counter()
        self.linear_dynamics = disc.model.has_linear_dynamics and disc.circuit.is_linear
        self._modal = NativeSolver(disc) if (method == "auto" and self.linear_dynamics) else None
        if self._modal is None:
            self._build()
        self.setup_time_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ assembly
    def _build(self) -> None:
        d = self.disc
        mna = d.mna
        A, B, names, E = d.state_space_charge_form()
        layout = d.state_layout
        el, mech = layout.electrical, layout.mechanical
        ns, n = el.stop, d.cells
        self.state_names = names
        self.ns = ns
        self.size = layout.size
        self.A_ee = A[el, el].copy()
        self.B_e = B[el].copy()
        self.A_mm = A[mech, mech].copy()
        self.E_m = E[mech].copy()
        if np.any(B[mech]):
            raise SimulationError("internal: the drive must enter the electrical states only")
        self.C_s = mna.C_s.copy()
        self.S = d.charge_map.copy()
        # non-linear capacitors: C(v) = C_s + sum_k Pc[:, k-1] v^k; q_nl = sum_k Pq[k-1] @ v^(k+1)
        K = max([len(c.voltage_coefficients) for c, _ in d.nonlinear_capacitors] + [0])
        self.Pc = np.zeros((ns, K))
        self.Pq = np.zeros((K, n, ns))
        for c, i in d.nonlinear_capacitors:
            for k, a in enumerate(c.voltage_coefficients, start=1):
                self.Pc[i, k - 1] += c.C_F * a
                if c.strain and c.cell is not None:
                    self.Pq[k - 1, c.cell, i] += c.C_F * a / (k + 1)
        self.K = K
        self.electrical = ElectricalSystem(self.A_ee, self.B_e, self.C_s, self.Pc, list(mna.state_nodes))
        self._Pq_flat = np.concatenate(list(self.Pq), axis=1) if K else np.zeros((n, 0))
        self.sparse = self.size >= SPARSE_MIN_STATES
        J0 = np.zeros((self.size, self.size))
        J0[ns:, ns:] = self.A_mm
        self._J0 = J0
        self._charge_input_at_0V = self.E_m @ self.S
        # readout maps
        ro = d.electrical_readouts()
        self._electrical = {k: ro[k] for k in ("current_A", "u_V", "i_A")}
        nl = n if d.strain_lag_s is not None else 0
        dofs = beam_dofs(d.beam)
        self._i_lag = slice(ns, ns + nl)
        self._i_q = slice(ns + nl, ns + nl + dofs)
        self._i_w = slice(ns + nl + dofs, ns + nl + 2 * dofs)
        self._disp = beam_displacement_operator(d.beam)
        self._slope = beam_slope_operator(d.beam)
        self.n_integrated = ns if self.mechanics == "modal" else self.size
        if self.mechanics == "modal":
            from pyactuator.solvers.modal import diagonalise_cascade
            from pyactuator.solvers.native import mechanical_blocks

            blocks, self._mech_readouts = mechanical_blocks(d, source=None, first=0)
            self._mech = diagonalise_cascade(blocks)
            self._mech_cache: dict = {}
            self._build_lumping()

    def _build_lumping(self) -> None:
        """The circuit integrated on its node classes (:func:`node_lumping`), and the cell
        classes (cells whose charges are then equal) that drive the modal beam."""
        from pyactuator.solvers.modal import ModalSystem

        labels = node_lumping(self.electrical) if self.lumping else np.arange(self.ns)
        if labels.max() + 1 == self.ns:       # every node distinct (e.g. sheet resistance)
            labels = np.arange(self.ns)
        self.lump = _one_hot(labels)                                    # (ns, classes)
        self.circuit = self.electrical.lumped(labels) if self.lump.shape[1] < self.ns else self.electrical
        rows = np.hstack([self.S @ self.lump] + [Pq @ self.lump for Pq in self.Pq])
        scale = LUMP_RTOL * max(float(np.max(np.abs(rows))), 1e-300)
        cells = _group_rows(rows / scale)
        self._cell_rep = np.array([int(np.flatnonzero(cells == a)[0]) for a in range(cells.max() + 1)])
        rep = self._cell_rep       # the representative cells' charge maps on the lumped voltages
        self._S_lumped = self.S[rep] @ self.lump
        self._Pq_lumped = [Pq[rep] @ self.lump for Pq in self.Pq]
        m = self._mech
        self._mech_lumped = ModalSystem(m.lam, m.B @ _one_hot(cells), m.Y, m.offsets)

    # ------------------------------------------------------------------ equations
    def _capacitance(self, v: np.ndarray) -> np.ndarray:
        """C(v) per state node [F]."""
        return self.electrical.capacitance(v)

    def _capacitance_slope(self, v: np.ndarray) -> np.ndarray:
        """dC/dv per state node [F/V]."""
        return self.electrical.capacitance_slope(v)

    def _charges(self, v: np.ndarray) -> np.ndarray:
        """Cell strain charges q (N,) [C]: S v + sum_k Pq[k-1] v^(k+1)."""
        powers = np.empty(self.K * self.ns)
        p = v
        for k in range(self.K):
            p = p * v
            powers[k * self.ns:(k + 1) * self.ns] = p
        return self.S @ v + self._Pq_flat @ powers

    def _charge_jacobian(self, v: np.ndarray) -> np.ndarray:
        """dq/dv (N, ns) [F]."""
        dq = self.S.copy()
        p = v.copy()
        for k in range(1, self.K + 1):
            dq += (k + 1) * self.Pq[k - 1] * p[None, :]
            p = p * v
        return dq

    def _check_capacitance(self, C: np.ndarray, v: np.ndarray) -> None:
        self.electrical.check_capacitance(C, v)

    def rhs(self, t: float, x: np.ndarray, V: float) -> np.ndarray:
        """dx/dt at state ``x`` for the drive voltage ``V`` [V]."""
        ns = self.ns
        v = x[:ns]
        out = np.empty_like(x)
        g = self.A_ee @ v + self.B_e * V
        if self.K:
            C = self._capacitance(v)
            if C.min() <= 0:
                self._check_capacitance(C, v)
            out[:ns] = g * (self.C_s / C)
            out[ns:] = self.A_mm @ x[ns:] + self.E_m @ self._charges(v)
        else:
            out[:ns] = g
            out[ns:] = self.A_mm @ x[ns:] + self._charge_input_at_0V @ v
        return out

    def rhs_electrical(self, t: float, v: np.ndarray, V: float) -> np.ndarray:
        """dv/dt of the capacitor node voltages alone [V/s] (they do not depend on the mechanics)."""
        return self.electrical.rhs(t, v, V)

    def jacobian_electrical(self, t: float, v: np.ndarray, V: float) -> np.ndarray:
        """d(rhs_electrical)/dv [1/s] (dense)."""
        return self.electrical.jacobian(t, v, V)

    def jacobian(self, t: float, x: np.ndarray, V: float):
        """Analytic d(rhs)/dx (dense, or CSC for large systems)."""
        ns = self.ns
        J = self._J0.copy()
        if self.K:
            v = x[:ns]
            C, dC = self._capacitance(v), self._capacitance_slope(v)
            r = self.C_s / C
            g = self.A_ee @ v + self.B_e * V
            J[:ns, :ns] = r[:, None] * self.A_ee
            J[np.arange(ns), np.arange(ns)] += -g * self.C_s * dC / C**2
            J[ns:, :ns] = self.E_m @ self._charge_jacobian(v)
        else:
            J[:ns, :ns] = self.A_ee
            J[ns:, :ns] = self._charge_input_at_0V
        if self.sparse:
            import scipy.sparse as sp

            return sp.csc_matrix(J)
        return J

    def _scales(self, wave: Waveform, T: float) -> np.ndarray:
        """Natural magnitude of each state (for absolute tolerances)."""
        d = self.disc
        tp = np.linspace(0.0, T, 2001)
        bp = wave.breakpoints(T)
        Vmax = float(max(np.max(np.abs(wave(np.r_[tp, bp]))), 1e-3))
        scale = np.empty(self.size)
        scale[:self.ns] = Vmax
        q_cell = d.params.electrochemical.capacitance_F / d.cells * Vmax
        kappa = abs(d.curvature_per_charge) * q_cell
        L = d.params.geometry.length_m
        scale[self._i_lag] = kappa
        names = self.state_names[self._i_q]
        disp = np.array([kappa * L if n.startswith("psi") else 0.5 * kappa * L**2 for n in names])
        omega1 = float(d.beam.modes[0][0])
        scale[self._i_q] = disp
        scale[self._i_w] = disp * max(omega1, d.beam.decay_rate_1_s)
        return np.maximum(scale, 1e-300)

    # ------------------------------------------------------------------ integration
    def integrate(self, wave: Waveform, t_s: np.ndarray, lumped: bool = False
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Integrate from rest at t = 0: ``(grid, X, V, idx, stats)``.

        X (integrated states, len(grid)) on ``grid`` [s], V the drive there [V], ``idx`` the
        positions of ``t_s`` in ``grid``.  With ``mechanics="ivp"`` the grid is ``t_s`` and X
        the full state; with ``"modal"`` X are the capacitor voltages [V] and the grid adds
        the drive's kinks and the hold points (:func:`_hold_points`) to ``t_s`` (dense
        output there), so that the charges fed to the modal beam are linear between close
        points; ``lumped=True`` returns them per node class (:attr:`lump` maps them to the nodes).
        """
        t_s = np.asarray(t_s, dtype=float)
        if t_s.ndim != 1 or t_s.size < 2 or np.any(np.diff(t_s) <= 0) or t_s[0] < 0:
            raise ParameterError("time grid must be a strictly increasing 1-D array of >= 2 times starting at >= 0")
        drive = _Drive(wave, float(t_s[-1]))
        atol = self.rtol * self._scales(wave, drive.T)[:self.n_integrated]
        if self.mechanics == "ivp":
            grid, X, stats = self._integrate_full(drive, t_s, atol)
        else:
            integrate = self._integrate_lumped if lumped else self._integrate_circuit
            grid, X, stats = integrate(drive, t_s, atol[:self.ns])
        keep = np.r_[True, np.diff(grid) > 0]
        grid, X = grid[keep], X[:, keep]
        idx = np.searchsorted(grid, t_s)
        if not np.array_equal(grid[idx], t_s):
            raise SimulationError("internal: output times missing from the integration grid")
        stats["grid_points"] = int(grid.size)
        return grid, X, drive.values(grid), idx, stats

    def _integrate_full(self, drive: "_Drive", t_s: np.ndarray, atol: np.ndarray) -> tuple:
        """(t_s with 0, full state there, stats): the whole physical state vector, piecewise
        between the drive's kinks, ``max_step`` = output step for a window after each."""
        from scipy.integrate import solve_ivp

        dt_out = float(np.median(np.diff(t_s)))
        gamma = float(self.disc.beam.decay_rate_1_s)
        window = max(self.window_steps * dt_out, 10.0 / gamma if gamma > 0 else 0.0)
        x = np.zeros(self.size)
        times, values = [np.zeros(1)], [np.zeros((self.size, 1))]
        stats = {"nfev": 0, "njev": 0, "nlu": 0, "segments": 0}
        for a, b in drive.segments():
            pieces = [(a, min(b, a + window), dt_out)]
            if a + window < b:
                pieces.append((a + window, b, np.inf))
            if not drive.restart:
                pieces = [(a, b, drive.max_step_all)]
            seg_v = drive.segment(a, b)
            for lo, hi, max_step in pieces:
                te = np.r_[t_s[(t_s > lo) & (t_s < hi)], hi]
                res = solve_ivp(lambda t, y, seg_v=seg_v: self.rhs(t, y, seg_v(t)), (lo, hi), x,
                                method=self.integrator, t_eval=te, rtol=self.rtol, atol=atol,
                                jac=lambda t, y, seg_v=seg_v: self.jacobian(t, y, seg_v(t)),
                                max_step=max_step, first_step=min(dt_out, hi - lo) * 1e-3)
                _check(res, lo, hi)
                times.append(te)
                values.append(res.y)
                x = res.y[:, -1]
                _count(stats, res)
        return np.concatenate(times), np.concatenate(values, axis=1), stats

    def _integrate_circuit(self, drive: "_Drive", t_s: np.ndarray, atol: np.ndarray) -> tuple:
        """(grid, capacitor voltages (ns, grid) [V], stats) from the circuit alone
        (:meth:`_integrate_lumped`, mapped back to every node exactly by the lumping)."""
        grid, U, stats = self._integrate_lumped(drive, t_s, atol)
        return grid, self.lump @ U, stats

    def _integrate_lumped(self, drive: "_Drive", t_s: np.ndarray, atol: np.ndarray) -> tuple:
        """(grid, lumped voltages (classes, grid) [V], stats) of :attr:`circuit`.

        One run per drive segment (the drive is linear on it, the solution smooth), on the
        lumped circuit (one cell when all cells are identical) with its analytic Jacobian:
        high-order Radau IIA collocation (:func:`collocate`) for small circuits, scipy's
        Radau otherwise.  The dense output gives the voltages on the output times, the
        kinks and the hold points.
        """
        sys_ = self.circuit
        atol_c = (self.lump.T @ atol) / self.lump.sum(axis=0)
        dt_out = float(np.median(np.diff(t_s)))
        u = np.zeros(sys_.B.size)
        times, values = [np.zeros(1)], [np.zeros((u.size, 1))]
        stats = {"nfev": 0, "njev": 0, "nlu": 0, "segments": 0, "steps": 0, "rejected": 0}
        colloc = u.size * COLLOCATION_STAGES <= COLLOCATION_MAX_UNKNOWNS and drive.restart
        h0, h_first = dt_out, np.inf
        scalar = colloc and ScalarPlateau.applies(sys_)
        tol = self._hermite_tolerance(drive) if self.hold == "hermite" else None
        for a, b in drive.segments():
            seg_v = drive.segment(a, b)
            knots = np.r_[a, drive.knots(t_s, a, b), b]
            level = drive.constant(a, b) if scalar else None
            short = ShortRamp.make(sys_, seg_v, a, b, u, self.rtol) if colloc and level is None else None
            if level is not None:           # one node, constant drive: the closed form
                dense = ScalarPlateau(sys_, level, a, float(u[0]))
                dense.integrate = functools.partial(_collocated_dense, sys_, seg_v, a, b, u.copy(), self.rtol,
                                                    atol_c, min(h0, h_first))
                end, st, steps = None, {"plateaus": 1}, np.zeros(0)        # end: the grid's last value
            elif short is not None:         # a switching ramp far shorter than the circuit's time constants
                dense, end, st, steps = short, None, {"short_ramps": 1}, np.zeros(0)
            elif colloc:
                pieces, st, h0 = collocate(sys_, seg_v, a, b, u, self.rtol, atol_c, min(h0, h_first))
                if st.pop("first_rejected"):      # the next plateau starts as this one did (periodic drives)
                    h_first = 0.9 * pieces[0].h
                dense, end = (lambda tt, pieces=pieces: dense_values(pieces, tt)), pieces[-1].Y[:, -1]
                steps = np.array([p.t0 for p in pieces[1:]])
            else:
                dense, end, st, steps = self._smooth_segment(sys_, seg_v, a, b, u, atol_c, drive, dt_out, knots)
            if tol is None:
                tg = _hold_points(knots, self.hold_step_s)
                ug = dense(tg)
            else:
                tg, ug = self._hermite_points(dense, seg_v, np.union1d(knots, steps), tol)
            if end is not None:
                ug[:, -1] = end
            u = ug[:, -1].copy()
            times.append(tg)
            values.append(ug)
            for k, v in st.items():
                stats[k] = stats.get(k, 0) + v
            stats["segments"] += 1
        stats["lumped_states"] = int(u.size)
        return np.concatenate(times), np.concatenate(values, axis=1), stats

    def _smooth_segment(self, sys_, seg_v, a, b, u, atol, drive, dt_out, knots) -> tuple:
        """(dense output, state at b or None, counts, step times) of one segment that is not
        split at the drive's kinks (a sampled smooth drive: a kink per sample): the whole
        trajectory by one banded Newton problem (:func:`~pyactuator.solvers.trajectory.integrate_trajectory`)
        on the kinks and output times when the drive is piecewise linear, else (or when its
        error estimate refuses) scipy's Radau."""
        if drive.exact_pwl:
            from pyactuator.solvers.trajectory import integrate_trajectory

            kinks = drive.kinks[(drive.kinks > a) & (drive.kinks < b)]
            grid = np.unique(np.r_[a, knots[(knots > a) & (knots < b)], kinks, b])
            done = integrate_trajectory(sys_, grid, drive.values(grid), u, self.rtol, atol)
            if done is not None:
                return done[0], None, done[1], grid[1:-1]
        dense, end, st = self._radau_segment(sys_, seg_v, a, b, u, atol, drive, dt_out)
        return dense, end, st, dense.ts[1:-1]

    def _radau_segment(self, sys_, seg_v, a, b, u, atol, drive, dt_out) -> tuple:
        """(dense output, state at b, counts) of one scipy Radau run of ``sys_`` on [a, b] [s]."""
        from scipy.integrate import solve_ivp

        method = _small_radau() if u.size <= SMALL_RADAU_MAX_STATES else self.integrator
        res = solve_ivp(lambda t, y: sys_.rhs(t, y, seg_v(t)), (a, b), u, method=method,
                        dense_output=True, rtol=self.rtol, atol=atol,
                        jac=lambda t, y: sys_.jacobian(t, y, seg_v(t)),
                        max_step=drive.max_step_all if not drive.restart else np.inf,
                        first_step=min(dt_out, b - a) * 1e-3)
        _check(res, a, b)
        return res.sol, res.y[:, -1], {k: int(getattr(res, k)) for k in ("nfev", "njev", "nlu")}

    def _hermite_tolerance(self, drive: "_Drive") -> np.ndarray:
        """Largest error [C] allowed to the cubic Hermite hold of each representative cell's
        charge: ``rtol`` times the charge the largest drive puts on it statically."""
        Vmax = float(max(np.max(np.abs(drive.values(np.linspace(0.0, drive.T, 2001)))), 1e-3))
        q = np.abs(self._lumped_charges(np.full((self.lump.shape[1], 1), Vmax)))[:, 0]
        return self.rtol * np.maximum(q, 1e-300)

    def _hermite_points(self, dense, seg_v, tg: np.ndarray, tol: np.ndarray) -> tuple:
        """(times, lumped voltages there) on one drive segment: ``tg`` (from the segment's
        start, which is not returned) plus the midpoints the cubic Hermite hold of the cell
        charges needs.

        An interval is halved while the Hermite interpolant of the charges (values and rates
        at its ends) misses the integrator's dense output at its midpoint by more than
        ``tol`` [C] (the midpoint is where the Hermite error h^4 |d^4q/dt^4| / 384 peaks)."""
        both = np.empty(2 * tg.size - 1)             # one (sorted) call for the points and midpoints
        both[0::2], both[1::2] = tg, 0.5 * (tg[:-1] + tg[1:])
        mid = both[1::2]
        values = dense(both)
        U, Um = values[:, 0::2], values[:, 1::2]
        for _ in range(HERMITE_MAX_HALVINGS):
            q, dq = self._lumped_charges_and_rates(U, seg_v(tg))
            miss = np.abs(self._lumped_charges(Um) - hermite_midpoint(q, dq, tg))
            bad = np.flatnonzero(np.any(miss > tol[:, None], axis=0))
            if bad.size == 0:
                break
            tg = np.insert(tg, bad + 1, mid[bad])
            U = np.insert(U, bad + 1, Um[:, bad], axis=1)
            mid = 0.5 * (tg[:-1] + tg[1:])
            Um = dense(mid)
        return tg[1:], U[:, 1:]

    def _lumped_charges(self, U: np.ndarray) -> np.ndarray:
        """Strain charges [C] of the representative cells (one per cell class) from the lumped
        voltages ``U`` (classes, T) [V]: S v + sum_k Pq[k-1] v^(k+1) with v = lump @ U."""
        q = self._S_lumped @ U
        p = U
        for P in self._Pq_lumped:
            p = p * U
            q += P @ p
        return q

    def _lumped_charges_and_rates(self, U: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(charges [C], their rates [C/s]) of the representative cells from the lumped
        voltages ``U`` (classes, T) [V] with the drive ``V`` (T,) [V] there: dq/dt = dq/dU dU/dt."""
        dU = self.circuit.rhs_many(U, np.broadcast_to(np.asarray(V, dtype=float), U.shape[1:]))
        q, dq = self._S_lumped @ U, self._S_lumped @ dU
        p = U
        for k, P in enumerate(self._Pq_lumped):
            dq += (k + 2) * (P @ (p * dU))
            p = p * U
            q += P @ p
        return q, dq

    def _mechanical_modal(self, grid: np.ndarray, U: np.ndarray, idx: np.ndarray, names: list[str],
                          V: np.ndarray | None = None) -> dict:
        """Beam / lag outputs on grid[idx] from the lumped voltages ``U`` on ``grid`` (exact
        modal; the charges held as the cubic Hermite interpolant of their values and rates,
        :mod:`pyactuator.solvers.hold`, or linear between the points with ``hold="linear"``).

        Cells with equal charges (identical cells) enter once, with their input columns summed.
        """
        names = [n for n in names if n in self._mech_readouts]
        if not names:
            return {}
        key = tuple(names)
        if key not in self._mech_cache:
            Cs = [self._mech.readout(self._mech_readouts[n].block, self._mech_readouts[n].R) for n in names]
            rows = np.cumsum([0] + [c.shape[0] for c in Cs])
            self._mech_cache[key] = (np.vstack(Cs), rows)
        C, rows = self._mech_cache[key]
        if self.hold == "hermite":
            q, dq = self._lumped_charges_and_rates(U, V)
            Y = hermite_response(self._mech_lumped, grid, q, dq, C)[:, idx]
        else:
            Y = self._mech_lumped.simulate(grid, self._lumped_charges(U), C)[:, idx]
        return {n: Y[a:b] for n, a, b in zip(names, rows[:-1], rows[1:])}

    def _readouts(self, X: np.ndarray, V: np.ndarray, names: list[str], grid=None, idx=None) -> dict[str, np.ndarray]:
        """Named outputs on grid[idx] from the integrated states ``X`` (lumped voltages with
        mechanics="modal", the full state otherwise) and the drive ``V`` [V] on ``grid``."""
        d = self.disc
        out: dict[str, np.ndarray] = {}
        if self.mechanics == "modal":
            mech = [n for n in names if n in ("v_m", "tip_displacement_m", "vdot_m_s", "slope_rad", "slope_rate_rad_s")
                    or (n == "kappa_1_m" and d.strain_lag_s is not None)]
            out.update(self._mechanical_modal(grid, X, idx, mech, V))
            names = [n for n in names if n not in mech]
            X = self.lump @ X[:, idx]
        else:
            X = X[:, idx]
        V = V[idx]
        Vs = X[:self.ns]
        q = None
        for n in names:
            if n in self._electrical:
                R, D = self._electrical[n]
                out[n] = R @ Vs + D[:, None] * V[None, :]
            elif n == "state_V":
                out[n] = Vs.copy()
            elif n == "q_C":
                q = d.cell_charges(Vs) if q is None else q
                out[n] = q
            elif n == "kappa_1_m":
                if d.strain_lag_s is not None:
                    out[n] = X[self._i_lag].copy()
                else:
                    q = d.cell_charges(Vs) if q is None else q
                    out[n] = d.curvature_per_charge * q
            elif n == "v_m":
                out[n] = self._disp @ X[self._i_q]
            elif n == "tip_displacement_m":
                out[n] = self._disp[-1:] @ X[self._i_q]
            elif n == "vdot_m_s":
                out[n] = self._disp @ X[self._i_w]
            elif n == "slope_rad":
                out[n] = self._slope @ X[self._i_q]
            elif n == "slope_rate_rad_s":
                out[n] = self._slope @ X[self._i_w]
            else:
                raise ParameterError(f"output {n!r}: unknown; allowed: {', '.join(_OUTPUTS[:9])}")
        return out

    # ------------------------------------------------------------------ public API
    def response(self, wave: Waveform, t_s: np.ndarray, outputs: list[str]) -> dict[str, np.ndarray]:
        """Named outputs on the times ``t_s`` (from rest at t = 0), rows x T, plus ``voltage_V``."""
        if self._modal is not None:
            return self._modal.response(wave, t_s, outputs)
        t_s = np.asarray(t_s, dtype=float)
        inner, finish = deflection_readout_plan(self.disc, list(outputs))
        with single_blas_thread():
            grid, X, V, idx, stats = self.integrate(wave, t_s, lumped=True)
            out = finish(self._readouts(X, V, inner, grid, idx))
        self.last_stats = stats
        out["voltage_V"] = V[idx]
        return out

    def solve(self, wave: Waveform, t_s: np.ndarray, fields: bool | str = "auto") -> Solution:
        """Simulate from rest and return a :class:`Solution` on the times ``t_s`` [s]."""
        if self._modal is not None:
            sol = self._modal.solve(wave, t_s, fields)
            sol.info["method"] = "modal (linear state equations)"
            return sol
        t_s = np.asarray(t_s, dtype=float)
        names = solution_outputs(self.disc, t_s, fields)
        t0 = time.perf_counter()
        out = self.response(wave, t_s, names)
        info = {"setup_time_s": self.setup_time_s, "solve_time_s": time.perf_counter() - t0,
                "integrator": self.integrator, "rtol": self.rtol, "mechanics": self.mechanics, **self.last_stats}
        return Solution.from_arrays(self.disc, t_s, out, wave=wave, solver=f"nonlinear-{self.integrator.lower()}",
                                    info=info)


def _hold_points(knots: np.ndarray, hold_step_s: float, min_points: int = 32) -> np.ndarray:
    """Points after knots[0] subdividing every knot interval into equal parts no longer than
    ``hold_step_s`` (and at least ``min_points`` parts over the whole span, so that a short
    piece such as a 0.1 ms switching ramp is resolved).  Equal parts keep the grid in runs
    of equal steps, which the modal stepper filters fast."""
    knots = np.asarray(knots, dtype=float)
    span = knots[-1] - knots[0]
    h = min(hold_step_s, span / min_points) if span > 0 else hold_step_s
    d = np.diff(knots)
    # output steps that rounding made longer than h by < 1e-9: one part
    k = np.maximum(1, np.ceil(d / h * (1 - 1e-9)).astype(int))
    start = np.repeat(knots[:-1], k)
    frac = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k) + 1) / np.repeat(k, k)
    return start + frac * np.repeat(d, k)


def _kinks(tp: np.ndarray, vp: np.ndarray) -> np.ndarray:
    """Times of a piecewise-linear drive where its slope changes (collinear samples dropped)."""
    tp, vp = np.asarray(tp, dtype=float), np.asarray(vp, dtype=float)
    if tp.size < 3:
        return tp
    tol = 1e-12 * max(float(np.max(np.abs(vp))), 1e-300)
    w = (tp[1:-1] - tp[:-2]) / (tp[2:] - tp[:-2])
    between = vp[:-2] + w * (vp[2:] - vp[:-2])
    keep = np.r_[True, np.abs(vp[1:-1] - between) > tol, True]
    return tp[keep]


def _check(res, lo: float, hi: float) -> None:
    """Raise SimulationError when a solve_ivp run on [lo, hi] s failed."""
    if not res.success:
        raise SimulationError(f"non-linear integration failed on [{lo:.6g}, {hi:.6g}] s: {res.message}")


def _count(stats: dict, res) -> None:
    """Add a solve_ivp run's evaluation counts to ``stats``."""
    for k in ("nfev", "njev", "nlu"):
        stats[k] += int(getattr(res, k))
    stats["segments"] += 1


class _Drive:
    """The drive on [0, T] [s] as the integration sees it: segments between its kinks (or
    one segment when there are more than MAX_RESTARTS), a linear form on each, its values."""

    def __init__(self, wave: Waveform, T: float):
        self.wave, self.T = wave, T
        self.exact_pwl = type(wave).breakpoints is Waveform.breakpoints
        if self.exact_pwl:
            self.tp, self.vp = wave.pwl(T)
            bp = _kinks(self.tp, self.vp)   # collinear samples (plateaus of a sampled drive) need no restart
        else:
            bp = np.asarray(wave.breakpoints(T), dtype=float)
        bp = np.unique(np.r_[0.0, bp[(bp > 0) & (bp < T)], T])
        bp = bp[np.r_[True, np.diff(bp) > 1e-9 * T]]
        bp[-1] = T
        self.kinks = bp
        self.restart = bp.size - 1 <= MAX_RESTARTS
        self.max_step_all = np.inf if self.restart else float(np.min(np.diff(bp)))

    def segments(self) -> list[tuple[float, float]]:
        """(start, end) [s] of each integration run."""
        bp = self.kinks if self.restart else np.array([0.0, self.T])
        return list(zip(bp[:-1].tolist(), bp[1:].tolist()))

    def knots(self, t_s: np.ndarray, a: float, b: float) -> np.ndarray:
        """Output times and kinks strictly inside (a, b) [s], sorted."""
        inside = t_s[(t_s > a) & (t_s < b)]
        if self.restart:
            return inside
        k = self.kinks[(self.kinks > a) & (self.kinks < b)]
        return np.unique(np.r_[inside, k])

    def segment(self, a: float, b: float):
        """V(t) [V] on the segment [a, b] (exactly linear there when the drive is)."""
        if self.exact_pwl and self.restart:
            va, vb = float(np.interp(a, self.tp, self.vp)), float(np.interp(b, self.tp, self.vp))
            slope = (vb - va) / (b - a)
            return lambda t: va + slope * (t - a)
        if self.exact_pwl:
            return lambda t: np.interp(t, self.tp, self.vp)
        return lambda t: np.asarray(self.wave(t), dtype=float)

    def constant(self, a: float, b: float) -> float | None:
        """The drive's value [V] when it is exactly constant on the segment [a, b] [s], else None."""
        if not (self.exact_pwl and self.restart):
            return None
        va, vb = np.interp([a, b], self.tp, self.vp)
        return float(va) if va == vb else None

    def values(self, t: np.ndarray) -> np.ndarray:
        """The drive [V] at the times ``t`` [s]."""
        if self.exact_pwl:
            return np.interp(t, self.tp, self.vp)
        return np.asarray(self.wave(t), dtype=float)


_SMALL_RADAU = None


def _small_radau():
    """scipy's Radau with the Newton matrices inverted once per factorisation: for the small
    dense circuit a matrix product per Newton solve replaces scipy's LU wrappers (their
    Python overhead dominates at a few states)."""
    global _SMALL_RADAU
    if _SMALL_RADAU is None:
        from scipy.integrate import Radau

        class SmallRadau(Radau):
            def __init__(self, *args, **kwargs):
                super().__init__(*args, **kwargs)

                def lu(A):
                    self.nlu += 1
                    return np.linalg.inv(A)

                self.lu, self.solve_lu = lu, (lambda inv, b: inv @ b)

        _SMALL_RADAU = SmallRadau
    return _SMALL_RADAU
