"""Stage 3, solvers: a discretised model plus a drive -> a :class:`Solution`.

``native`` (exact modal solution of the linear coupled system), ``nonlinear`` (stiff
integration for non-linear circuit elements), ``cosim`` (ngspice circuit, exact modal
beam), ``transformer`` (energy-consistent two-way coupling), ``modal`` (the exact
piecewise-linear recursion they share), ``solution`` (the result object), ``threads``
(single-threaded BLAS for small dense work).
"""
