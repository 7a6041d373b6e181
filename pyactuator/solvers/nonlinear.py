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
    the coupling is one-way, eqs. 2.13-2.14); the cell charges q(t), sampled from the
    integrator's dense output at every output time and integrator step and at least every
    ``hold_step_s`` (32 points in a short piece such as a switching ramp), drive the linear
    lag + beam chain through its exact modal system (first-order hold), exactly as the
    co-simulation does with ngspice's charges.  The stiff, lightly damped high beam modes
    never reach the integrator: 3x fewer right-hand sides at N = 10, 10-50x faster at
    N = 40, and within 1e-7 of the full integration.
``"ivp"``
    The full physical state vector (electrical, lag, beam DOFs and velocities) is
    integrated, the literal reading; used to validate the modal path.

Integration: :func:`scipy.integrate.solve_ivp` with ``Radau`` (order 5, L-stable, which the
lightly damped high beam modes need; scipy's ``BDF`` goes unstable on them), analytic
Jacobian (dense for small systems, scipy.sparse CSC above ``SPARSE_MIN_STATES`` states),
piecewise between the drive's kinks (the solver restarts at every kink or jump of the
drive, which is linear in between; collinear samples of a measured drive are merged),
``max_step`` equal to the (median) output step for a window after each kink (the fast
electrical and mechanical transients), free afterwards.  Tolerances are relative (``rtol``)
with absolute tolerances scaled by each state's natural magnitude (drive amplitude, the
static curvature and deflection it produces), so they mean the same for every sample size.

When the state equations are linear (no non-linear effect, or only an output
non-linearity) ``method="auto"`` uses the exact modal :class:`pyactuator.solvers.native.NativeSolver`
instead; ``method="ivp"`` forces the integration (used to validate it: it reproduces the
modal solver to about 1e-7 of the peak).
"""

from __future__ import annotations

import time

import numpy as np

from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.actuator import (
    Discretisation,
    beam_displacement_operator,
    beam_dofs,
    beam_slope_operator,
)
from pyactuator.model.waveforms import Waveform
from pyactuator.solvers.native import (
    NativeSolver,
    deflection_readout_plan,
    solution_outputs,
)
from pyactuator.solvers.solution import Solution

__all__ = ["NonlinearSolver", "METHODS", "MECHANICS", "INTEGRATORS", "SPARSE_MIN_STATES"]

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
MAX_RESTARTS = 2000

_OUTPUTS = ("current_A", "tip_displacement_m", "u_V", "i_A", "q_C", "v_m", "vdot_m_s", "kappa_1_m",
            "state_V", "slope_rad", "slope_rate_rad_s")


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
    window_steps : after each breakpoint, max_step = output step for this many output steps
        (at least 10 / gamma of the beam).
    mechanics : "modal" (default): integrate the electrochemical states only and drive the
        (linear) lag + beam chain with the resulting cell charges through the exact modal
        system, as the co-simulation does with ngspice's charges; "ivp": integrate the full
        physical state vector (electrical + lag + beam), the literal reading, slower because
        the lightly damped high beam modes then limit the step.
    hold_step_s : with ``mechanics="modal"``, the charges are sampled from the integrator's
        dense output at least this often [s] (plus every output time and integrator step);
        the modal beam holds them linear in between (error ~ h^2 / (8 tau^2) of the charge,
        7e-8 for h = 1 ms and the paper's tau = RC = 1.35 s).
    """

    def __init__(self, disc: Discretisation, method: str = "auto", integrator: str = "Radau",
                 rtol: float = 1e-8, window_steps: int = 50, mechanics: str = "modal",
                 hold_step_s: float = 1e-3):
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
        if not (np.isfinite(hold_step_s) and hold_step_s > 0):
            raise ParameterError(f"hold_step_s = {hold_step_s!r}: must be a finite number > 0")
        self.hold_step_s = float(hold_step_s)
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
        ns, n = len(mna.state_nodes), d.cells
        self.state_names = names
        self.ns = ns
        self.size = A.shape[0]
        self.A_ee = A[:ns, :ns].copy()
        self.B_e = B[:ns].copy()
        self.A_mm = A[ns:, ns:].copy()
        self.E_m = E[ns:].copy()
        if np.any(B[ns:]):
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
        self._Pq_flat = np.concatenate(list(self.Pq), axis=1) if K else np.zeros((n, 0))
        self.sparse = self.size >= SPARSE_MIN_STATES
        J0 = np.zeros((self.size, self.size))
        J0[ns:, ns:] = self.A_mm
        self._J0 = J0
        self._EmS = self.E_m @ self.S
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

    # ------------------------------------------------------------------ equations
    def _capacitance(self, v: np.ndarray) -> np.ndarray:
        """C(v) per state node [F] (Horner form of C_s + sum_k Pc[:, k-1] v^k)."""
        acc = self.Pc[:, -1]
        for k in range(self.K - 2, -1, -1):
            acc = self.Pc[:, k] + v * acc
        return self.C_s + v * acc

    def _capacitance_slope(self, v: np.ndarray) -> np.ndarray:
        """dC/dv per state node [F/V]."""
        acc = self.K * self.Pc[:, -1]
        for k in range(self.K - 2, -1, -1):
            acc = (k + 1) * self.Pc[:, k] + v * acc
        return acc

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
        i = int(np.argmin(C))
        raise SimulationError(
            f"capacitance of node {self.disc.mna.state_nodes[i]} became {C[i]:.3g} F at "
            f"v = {v[i]:.4g} V: the capacitance law must stay positive over the voltages reached "
            "(e.g. nonlinear_capacitance beta_1_V2 >= -1 / v_max^2)")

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
            out[ns:] = self.A_mm @ x[ns:] + self._EmS @ v
        return out

    def rhs_electrical(self, t: float, v: np.ndarray, V: float) -> np.ndarray:
        """dv/dt of the capacitor node voltages alone (they do not depend on the mechanics)."""
        g = self.A_ee @ v + self.B_e * V
        if not self.K:
            return g
        C = self._capacitance(v)
        if C.min() <= 0:
            self._check_capacitance(C, v)
        return g * (self.C_s / C)

    def jacobian_electrical(self, t: float, v: np.ndarray, V: float) -> np.ndarray:
        """d(rhs_electrical)/dv (dense)."""
        if not self.K:
            return self.A_ee
        C, dC = self._capacitance(v), self._capacitance_slope(v)
        g = self.A_ee @ v + self.B_e * V
        J = (self.C_s / C)[:, None] * self.A_ee
        J[np.arange(self.ns), np.arange(self.ns)] += -g * self.C_s * dC / C**2
        return J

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
            J[ns:, :ns] = self._EmS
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
    def integrate(self, wave: Waveform, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Integrate from rest at t = 0: ``(grid, X, V, idx, stats)``.

        X (integrated states, len(grid)) on ``grid`` [s], V the drive there, ``idx`` the
        positions of ``t_s`` in ``grid``.  With ``mechanics="ivp"`` the grid is ``t_s`` and X
        the full state; with ``"modal"`` X are the capacitor voltages and the grid adds the
        integrator's own steps and the drive's kinks to ``t_s`` (dense output there), so
        that the charges fed to the modal beam are linear between close points.
        """
        from scipy.integrate import solve_ivp

        t_s = np.asarray(t_s, dtype=float)
        if t_s.ndim != 1 or t_s.size < 2 or np.any(np.diff(t_s) <= 0) or t_s[0] < 0:
            raise ParameterError("time grid must be a strictly increasing 1-D array of >= 2 times starting at >= 0")
        T = float(t_s[-1])
        dt_out = float(np.median(np.diff(t_s)))     # the typical output step
        exact_pwl = type(wave).breakpoints is Waveform.breakpoints
        if exact_pwl:
            tp, vp = wave.pwl(T)
            bp = _kinks(tp, vp)        # collinear samples (plateaus of a sampled drive) need no restart
        else:
            bp = np.asarray(wave.breakpoints(T), dtype=float)
        bp = np.unique(np.r_[0.0, bp[(bp > 0) & (bp < T)], T])
        bp = bp[np.r_[True, np.diff(bp) > 1e-9 * T]]
        if bp[-1] != T:
            bp[-1] = T
        if exact_pwl:
            vfun = (lambda t: float(np.interp(t, tp, vp)))
        else:
            vfun = (lambda t: float(wave(t)))
        restart_limit = bp.size - 1 <= MAX_RESTARTS
        if not restart_limit:
            max_step_all = float(np.min(np.diff(bp)))
            bp = np.array([0.0, T])
        gamma = float(self.disc.beam.decay_rate_1_s)
        window = max(self.window_steps * dt_out, 10.0 / gamma if gamma > 0 else 0.0)
        full = self.mechanics == "ivp"
        n_x = self.n_integrated
        atol = self.rtol * self._scales(wave, T)[:n_x]
        fun = self.rhs if full else self.rhs_electrical
        jac = self.jacobian if full else self.jacobian_electrical
        x = np.zeros(n_x)
        times, values = [np.zeros(1)], [np.zeros((n_x, 1))]
        stats = {"nfev": 0, "njev": 0, "nlu": 0, "segments": 0}
        for a, b in zip(bp[:-1], bp[1:]):
            pieces = [(a, min(b, a + window), dt_out)]
            if a + window < b:
                pieces.append((a + window, b, np.inf))
            if not restart_limit:
                pieces = [(a, b, max_step_all)]
            if exact_pwl and restart_limit:   # linear drive on the segment: evaluate it exactly
                va, vb = float(np.interp(a, tp, vp)), float(np.interp(b, tp, vp))
                slope = (vb - va) / (b - a)
                seg_v = (lambda t, va=va, slope=slope, a=a: va + slope * (t - a))
            else:
                seg_v = vfun
            for lo, hi, max_step in pieces:
                te = t_s[(t_s > lo) & (t_s < hi)]
                res = solve_ivp(lambda t, y: fun(t, y, seg_v(t)), (lo, hi), x, method=self.integrator,
                                t_eval=None if not full else np.r_[te, hi], dense_output=not full,
                                rtol=self.rtol, atol=atol, jac=lambda t, y: jac(t, y, seg_v(t)),
                                max_step=max_step, first_step=min(dt_out, hi - lo) * 1e-3)
                if not res.success:
                    raise SimulationError(f"non-linear integration failed on [{lo:.6g}, {hi:.6g}] s: {res.message}")
                if full:
                    tg, xg = np.r_[te, hi], res.y
                else:
                    tg = np.unique(np.r_[res.t[1:], _hold_points(np.r_[lo, te, hi], self.hold_step_s)])
                    xg = res.sol(tg)
                    xg[:, -1] = res.y[:, -1]
                times.append(tg)
                values.append(xg)
                x = res.y[:, -1]
                for k in ("nfev", "njev", "nlu"):
                    stats[k] += int(getattr(res, k))
                stats["segments"] += 1
        grid = np.concatenate(times)
        X = np.concatenate(values, axis=1)
        keep = np.r_[True, np.diff(grid) > 0]
        grid, X = grid[keep], X[:, keep]
        idx = np.searchsorted(grid, t_s)
        if not np.array_equal(grid[idx], t_s):
            raise SimulationError("internal: output times missing from the integration grid")
        V = np.interp(grid, tp, vp) if exact_pwl else np.asarray(wave(grid), dtype=float)
        stats["grid_points"] = int(grid.size)
        return grid, X, V, idx, stats

    def _mechanical_modal(self, grid: np.ndarray, Vs: np.ndarray, idx: np.ndarray, names: list[str]) -> dict:
        """Beam / lag outputs on grid[idx] from the charges on ``grid`` (exact modal, first-order hold)."""
        names = [n for n in names if n in self._mech_readouts]
        if not names:
            return {}
        key = tuple(names)
        if key not in self._mech_cache:
            Cs = [self._mech.readout(self._mech_readouts[n].block, self._mech_readouts[n].R) for n in names]
            rows = np.cumsum([0] + [c.shape[0] for c in Cs])
            self._mech_cache[key] = (np.vstack(Cs), rows)
        C, rows = self._mech_cache[key]
        Y = self._mech.simulate(grid, self.disc.cell_charges(Vs), C)[:, idx]
        return {n: Y[a:b] for n, a, b in zip(names, rows[:-1], rows[1:])}

    def _readouts(self, X: np.ndarray, V: np.ndarray, names: list[str], grid=None, idx=None) -> dict[str, np.ndarray]:
        d = self.disc
        out: dict[str, np.ndarray] = {}
        if self.mechanics == "modal":
            mech = [n for n in names if n in ("v_m", "tip_displacement_m", "vdot_m_s", "slope_rad", "slope_rate_rad_s")
                    or (n == "kappa_1_m" and d.strain_lag_s is not None)]
            out.update(self._mechanical_modal(grid, X, idx, mech))
            names = [n for n in names if n not in mech]
        X, V = X[:, idx], V[idx]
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
        grid, X, V, idx, stats = self.integrate(wave, t_s)
        self.last_stats = stats
        inner, finish = deflection_readout_plan(self.disc, list(outputs))
        out = finish(self._readouts(X, V, inner, grid, idx))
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
    k = np.maximum(1, np.ceil(d / h * (1 - 1e-12)).astype(int))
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
