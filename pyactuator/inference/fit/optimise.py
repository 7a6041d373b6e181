"""The optimiser run of a fit: budget, best point, cached residuals, finite-difference Jacobian.

:class:`Optimisation` wraps a :class:`~pyactuator.inference.fit.problem.FitProblem` for
:func:`scipy.optimize.least_squares` (trust-region reflective): it counts model
evaluations against a budget, keeps the best valid point ever seen (so an interrupted or
exhausted run still returns the best parameters, never garbage), replaces parameter sets
that cannot be simulated by a large residual, and builds the Jacobian by forward
differences of step ``diff_step`` (relative for log coordinates), with the exact
strain-to-charge column of a linear model.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

import numpy as np

from pyactuator.inference.fit.problem import Evaluation, FitProblem

__all__ = ["Optimisation", "BudgetSpent", "OutOfReach"]


class BudgetSpent(Exception):
    """Raised inside the objective when the evaluation budget is spent."""


class OutOfReach(Exception):
    """Raised in the Jacobian when the caller's chi^2 goal is out of the fit's reach."""


class Optimisation:
    """One least-squares run over a :class:`FitProblem` (see the module docstring)."""

    def __init__(self, problem: FitProblem, max_nfev: int, diff_step: float,
                 progress: Callable[[dict], Any] | None = None, t_start: float | None = None):
        self.problem = problem
        self.budget = max_nfev
        self.max_nfev = max_nfev
        self.diff_step = diff_step
        self.progress = progress
        self.t_start = time.perf_counter() if t_start is None else t_start
        self.nfev = 0
        self.njev = 0
        self.best: Evaluation | None = None
        self.last: Evaluation | None = None
        self.last_jacobian: tuple[np.ndarray, np.ndarray] | None = None
        self.invalid_residual = 1e6
        self.lower, self.upper = problem.bounds()
        #: (chi^2 goal, factor, window): stop ("out_of_reach") when at two Jacobians in a row
        #: the current chi^2 is at most ``window`` above the goal and, minus ``factor`` times
        #: the reduction a full Gauss-Newton step predicts, still above it (None: never).
        #: Farther above the goal the linear prediction is not trusted.
        self.reach: tuple[float, float, float] | None = None
        self.beyond_reach = 0
        self.reach_note = ""

    # ------------------------------------------------------------------ evaluations
    def evaluate(self, x: np.ndarray, counted: bool = True, base: Evaluation | None = None) -> Evaluation | None:
        """The problem at x, counted against the budget; remembers the best valid point.
        With ``base`` (x differs from it in one drive delay) only that file is simulated."""
        if counted:
            if self.nfev >= self.budget:
                raise BudgetSpent()
            self.nfev += 1
        ev = self.problem.evaluate(x) if base is None else self.problem.evaluate_delay_step(base, x)
        if ev is not None and (self.best is None or ev.cost < self.best.cost):
            self.best = ev
        if self.progress is not None and counted:
            cost = ev.cost if ev is not None else math.inf
            self.progress({"nfev": self.nfev, "cost": cost, "best_cost": self.best.cost if self.best else math.inf,
                           "values": dict(zip([p.name for p in self.problem.free],
                                              self.problem.physics_values(np.asarray(x, dtype=float)))),
                           "elapsed_s": time.perf_counter() - self.t_start})
        return ev

    def _at(self, x: np.ndarray) -> Evaluation | None:
        if self.last is not None and np.array_equal(self.last.x, x):
            return self.last
        self.last = self.evaluate(x)
        return self.last

    def residual(self, x: np.ndarray) -> np.ndarray:
        """Residual vector for the optimiser (a large constant vector where x is invalid)."""
        ev = self._at(np.asarray(x, dtype=float))
        if ev is None:
            return np.full(self.problem.n_residuals, self.invalid_residual)
        return ev.residual

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Forward-difference Jacobian (backward at an upper bound or an invalid step)."""
        self.njev += 1
        x = np.asarray(x, dtype=float)
        base = self._at(x)
        J = np.zeros((self.problem.n_residuals, x.size))
        if base is None:
            return J
        n_phys = self.problem.n_physics        # delays first: they reuse the base's solver
        for i in list(range(n_phys, x.size)) + list(range(n_phys)):
            if i == self.problem.alpha_index:
                J[:, i] = self.problem.alpha_column(base)
                continue
            J[:, i] = self._difference_column(x, i, base)
        self.last_jacobian = (x.copy(), J)
        if self.reach is not None and self.budget != math.inf:
            self._check_reach(J, base.residual)
        return J

    def _check_reach(self, J: np.ndarray, r: np.ndarray) -> None:
        """Raise :class:`OutOfReach` by the rule of ``self.reach`` (unconstrained
        Gauss-Newton: the least-squares remainder of r on the columns of J)."""
        goal, factor, window = self.reach
        chi2 = float(r @ r)
        coef = np.linalg.lstsq(J, r, rcond=None)[0] if J.size else np.zeros(0)
        predicted = chi2 - float(np.sum((r - J @ coef) ** 2))
        if goal < chi2 - factor * predicted and chi2 - goal <= window:
            self.beyond_reach += 1
        else:
            self.beyond_reach = 0
        if self.beyond_reach >= 2:
            self.reach_note = (f"chi^2 {chi2:.6g}; a full Gauss-Newton step would lower it by {predicted:.3g}, and "
                               f"{factor:g} times that leaves it above {goal:.6g}")
            raise OutOfReach()

    def _difference_column(self, x: np.ndarray, i: int, base: Evaluation) -> np.ndarray:
        # a drive delay (in sample intervals) moves breakpoints: steps of 1e-3 dt keep them
        # clear of the solver's merging tolerance; the response is smooth in the delay
        step_size = self.diff_step if i < self.problem.n_physics else max(self.diff_step, 1e-3)
        h = step_size * max(1.0, abs(x[i]))
        step = h if x[i] + h <= self.upper[i] else -h
        for trial in (step, -step):
            xp = x.copy()
            xp[i] += trial
            ev = self.evaluate(xp, base=base if i >= self.problem.n_physics else None)
            if ev is not None:
                return (ev.residual - base.residual) / trial
        return np.zeros(self.problem.n_residuals)

    # ------------------------------------------------------------------ run
    def run(self, x0: np.ndarray, ftol: float, xtol: float) -> tuple[str, str]:
        """Minimise from x0; returns (status, message).  The best point is ``self.best``."""
        from scipy.optimize import least_squares

        start = self.evaluate(x0)
        if start is None:
            return "failed", "the model cannot be evaluated at the start parameters"
        self.last = start
        self.invalid_residual = 1e3 * max(1.0, float(np.sqrt(np.mean(start.residual**2))))
        if x0.size == 0:
            return "converged", "nothing to optimise"
        try:
            res = least_squares(self.residual, x0, jac=self.jacobian, bounds=(self.lower, self.upper), method="trf",
                                x_scale=1.0, ftol=ftol, xtol=xtol, gtol=1e-12, max_nfev=self.max_nfev)
        except BudgetSpent:
            return "max_nfev", f"the budget of {self.max_nfev} model evaluations is spent"
        except OutOfReach:
            return "out_of_reach", f"stopped: the chi^2 goal is out of reach ({self.reach_note})"
        except KeyboardInterrupt:
            return "interrupted", "interrupted (KeyboardInterrupt): best point so far returned"
        status = "converged" if res.status > 0 else ("max_nfev" if res.status == 0 else "failed")
        return status, str(res.message)

    def final_jacobian(self, x: np.ndarray) -> np.ndarray | None:
        """The Jacobian at the best point (reused when already computed there); budget lifted."""
        self.budget = math.inf
        if self.last_jacobian is not None and np.array_equal(self.last_jacobian[0], x):
            return self.last_jacobian[1]
        if self.best is not None and np.array_equal(self.best.x, x):
            self.last = self.best
        return self.jacobian(x)
