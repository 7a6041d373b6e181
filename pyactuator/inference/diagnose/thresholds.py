"""Every threshold of the diagnosis, in one place (module docstring of :mod:`pyactuator.inference.diagnose`)."""


#: delta BIC below which a candidate is significant ("very strong" on the Kass-Raftery scale).
DELTA_BIC_THRESHOLD = -10.0
#: A candidate whose switching on and whose parameter changes move chi^2 by less than this is
#: not visible in the data (not fitted).
SCREEN_MIN_CHI2 = 1.0
#: An effect without parameters is identifiable only when its own contribution (with the fitted
#: parameters, against the same model without it) reaches this many noise sigmas at some sample.
MIN_CONTRIBUTION_SIGMA = 1.0
#: The share of the excess chi^2 of the baseline's whitened residual (chi^2 - (n - k)) a
#: candidate removes is reported against this value; it is no longer a condition of
#: significance (:mod:`~pyactuator.inference.diagnose.selection`).
MIN_STRUCTURE_SHARE = 0.05
#: Effects added stepwise at most, when ``steps`` is not given.
DEFAULT_STEP_CAP = 3
#: Evaluation budget of a linear fit when the user gives none (a fifth for non-linear fits).
DEFAULT_MAX_NFEV = 300
#: Continuations of a fit that hit that default budget while its BIC still fell.
BUDGET_CONTINUATIONS = 3
#: A candidate's fit stops ("out_of_reach") when at two Jacobians in a row its chi^2 minus
#: this many times the reduction a full Gauss-Newton step predicts stays above the chi^2 at
#: which its delta BIC would be 0 (it could then be neither decisive nor taken for moving
#: the base parameters).
REACH_FACTOR = 3.0
#: ... and only while its chi^2 is at most this far above that chi^2 (farther, the fit is
#: still finding its way from its start and the linear prediction is not trusted).
REACH_WINDOW = 50.0
#: A continuation follows only when the budget before it lowered the BIC by at least this
#: much: a tenth of the decision threshold, so three more budgets at that pace could not
#: change a decision by more than a third of it.
CONTINUE_MIN_BIC_GAIN = 1.0
#: Largest relative standard uncertainty of an identifiable effect parameter.
MAX_RELATIVE_UNCERTAINTY = 0.5
#: A residual feature is reported when its statistic exceeds this many standard errors.
FEATURE_Z = 5.0
#: Non-linear candidate fits: finite-difference step, optimiser tolerance (the solver's own
#: options are :data:`pyactuator.solvers.FIT_NONLINEAR_OPTIONS`).
NONLINEAR_DIFF_STEP = 1e-4
NONLINEAR_FTOL = 1e-6
#: Linear fits: optimiser tolerances.  chi^2 is then converged to 1e-6 of itself (0.006 for a
#: 6000-sample record), far below the BIC threshold of 10: against 1e-8, the candidates' delta
#: BIC moved by at most 0.004 on s1_control, s2_leakage and the corpus's surface_resistance
#: record, with 5-13 % fewer evaluations.
LINEAR_FTOL = 1e-6

_R, _C, _ALPHA = "through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"


#: A candidate with delta BIC < 0 that moves a base parameter by at least this many of its
#: uncertainties (in the model without it) is taken (:mod:`~pyactuator.inference.diagnose.selection`).
SHIFT_SIGMA = 5.0
