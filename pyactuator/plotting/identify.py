"""Drawings of the bench identifications of paper section 3 (:mod:`pyactuator.inference.identify`).

One function per result, each taking the result and ``axes=None`` (a new figure when
None) and returning the axes it drew into:

====================  ==========================================================  ======
function              panels                                                       axes
====================  ==========================================================  ======
:func:`plot_rc`       clamp current [mA] with the eq. 3.1 fits; residual [uA]      2
:func:`plot_coupling` charge density and strain against time; strain against       2 (+1
                      charge density with the alpha line (eq. 3.2)                 twin)
:func:`plot_stiffness` force [uN] against displacement [um] with the line (eq.     2
                      3.4); residual [uN]
:func:`plot_damping`  decay [um] with the eq. 3.6 fit and the peaks; |peak -       2
                      baseline| on a log scale with the eq. 3.7 envelope
====================  ==========================================================  ======

:func:`plot_identification` picks the function for a result (the ``identify --plot``
command).
"""

from __future__ import annotations

import numpy as np

__all__ = ["plot_rc", "plot_coupling", "plot_stiffness", "plot_damping", "plot_identification"]


def _axes_or_new(axes, rows: int, cols: int, **kwargs):
    """``axes`` when given, else a new figure's ``rows`` x ``cols`` axes; (axes, True when the figure is new)."""
    if axes is not None:
        return axes, False
    from pyactuator.plotting.figures import pyplot

    _, axes = pyplot().subplots(rows, cols, **kwargs)
    return axes, True


def plot_rc(result, axes=None):
    """Measured clamp current [mA] with the fitted exponentials of eq. 3.1, and the residuals [uA].

    ``result`` is an :class:`~pyactuator.inference.identify.RCResult`; without its
    measurement only the labels are drawn.  Returns the two axes.
    """
    axes, _ = _axes_or_new(axes, 2, 1, sharex=True, figsize=(8, 6), gridspec_kw={"height_ratios": [2, 1]})
    m = result.measurement
    if m is not None:
        axes[0].plot(m.t_s, m.current_A * 1e3, ".", ms=2, color="0.5", label="measured")
        for k, s in enumerate(result.segments):
            sel = (m.t_s > s.t_switch_s) & (m.t_s <= s.t_end_s)
            tt = m.t_s[sel]
            axes[0].plot(tt, s.current_A(tt) * 1e3, "-", color="C1", label="fit eq. 3.1" if k == 0 else None)
            axes[1].plot(tt, (m.current_A[sel] - s.current_A(tt)) * 1e6, ".", ms=2, color="C0")
    axes[0].set_ylabel("clamp current [mA]")
    leak = f", R_cc = {result.leakage_resistance_ohm:.3g} ohm" if result.leakage_detected else ""
    axes[0].set_title(f"R = {result.resistance_ohm:.4g} ohm, C = {result.capacitance_F * 1e3:.4g} mF{leak}",
                      fontsize=9)
    axes[0].legend(loc="best", fontsize=8)
    axes[1].set_ylabel("residual [uA]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return axes


def plot_coupling(result, axes=None):
    """Charge density [MC/m^3] and bending strain [1e-3] against time (strain on a twin axis), and
    strain against charge density with the line of slope alpha (eq. 3.2).

    ``result`` is a :class:`~pyactuator.inference.identify.CouplingResult`.  Returns the two
    main axes (the twin axis is ``axes[0]``'s only twin).
    """
    axes, new = _axes_or_new(axes, 1, 2, figsize=(11, 4))
    series = result.series
    if series:
        t, density, strain = series["t_s"], series["charge_density_C_m3"], series["strain"]
        ax = axes[0]
        ax.plot(t, density * 1e-6, color="C0")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("charge density [MC/m^3]", color="C0")
        twin = ax.twinx()
        twin.plot(t, strain * 1e3, color="C1", lw=0.8)
        twin.set_ylabel("bending strain [1e-3]", color="C1")
        ax.grid(True, alpha=0.3)
        axes[1].plot(density * 1e-6, strain * 1e3, ".", ms=2, color="0.5", label="samples")
        ends = np.array([np.nanmin(density), np.nanmax(density)])
        axes[1].plot(ends * 1e-6, result.alpha_m3_C * ends * 1e3, "C3-", label=f"alpha = {result.alpha_m3_C:.4g} m^3/C")
    axes[1].set_xlabel("charge density [MC/m^3]")
    axes[1].set_ylabel("bending strain [1e-3]")
    axes[1].legend(loc="best", fontsize=8)
    axes[1].grid(True, alpha=0.3)
    if new:
        axes[0].figure.tight_layout()
    return axes


def plot_stiffness(result, axes=None):
    """Force [uN] against displacement [um] with the fitted line F = k v + F_0 (eq. 3.4), and the residuals.

    ``result`` is a :class:`~pyactuator.inference.identify.StiffnessResult`.  Returns the two axes.
    """
    axes, _ = _axes_or_new(axes, 2, 1, sharex=True, figsize=(7, 6), gridspec_kw={"height_ratios": [2, 1]})
    x, F = result.displacement_m, result.force_N
    if x is not None:
        line = result.intercept_N + result.stiffness_N_m * x
        axes[0].plot(x * 1e6, F * 1e6, "o", label="measured")
        axes[0].plot(x * 1e6, line * 1e6, "-", label=f"k = {result.stiffness_N_m:.4g} N/m")
        axes[1].plot(x * 1e6, (F - line) * 1e6, "o")
    axes[0].set_ylabel("force [µN]")
    e_mpa, de_mpa = result.young_modulus_Pa / 1e6, result.young_modulus_uncertainty_Pa / 1e6
    axes[0].set_title(f"E = {e_mpa:.4g} +/- {de_mpa:.2g} MPa", fontsize=9)
    axes[0].legend(loc="best", fontsize=8)
    axes[1].set_ylabel("residual [µN]")
    axes[1].set_xlabel("displacement [µm]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return axes


def plot_damping(result, axes=None):
    """The decay [um] against time [ms] with the fitted eq. 3.6 and the peaks; |peak - baseline| [um]
    on a log scale with the envelope exp(-gamma t) (eq. 3.7).

    ``result`` is a :class:`~pyactuator.inference.identify.DampingResult`.  Returns the two axes.
    """
    axes, new = _axes_or_new(axes, 2, 1, figsize=(8, 6.5))
    if result.decay_t_s is not None:
        t, v = result.decay_t_s, result.decay_m
        axes[0].plot(t * 1e3, v * 1e6, ".", ms=2, color="0.5", label="measured")
        sel = t >= result.start_s
        axes[0].plot(t[sel] * 1e3, result.model_m(t[sel]) * 1e6, "C1-", lw=1, label="fit eq. 3.6")
        peak_times = result.peak_times_s
        axes[0].plot(peak_times * 1e3, (result.peak_values_m + result.baseline_m(peak_times)) * 1e6, "rv",
                     label="peaks")
        peaks = np.abs(result.peak_values_m)
        axes[1].semilogy(peak_times * 1e3, peaks * 1e6, "o", label="|peak|")
        tt = np.linspace(result.start_s, float(peak_times.max()) if peaks.size else result.start_s, 50)
        axes[1].semilogy(tt * 1e3, result.envelope_m(tt) * 1e6, "C1-",
                         label=f"exp(-gamma t), gamma = {result.gamma_1_s:.4g} 1/s")
    axes[0].set_xlabel("time [ms]")
    axes[0].set_ylabel("tip displacement [µm]")
    axes[0].legend(loc="best", fontsize=8)
    axes[1].set_xlabel("time [ms]")
    axes[1].set_ylabel("|peak - baseline| [µm]")
    axes[1].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3, which="both")
    if new:
        axes[0].figure.tight_layout()
    return axes


def plot_identification(result, axes=None):
    """The drawing of any bench result (:func:`plot_rc`, :func:`plot_coupling`, :func:`plot_stiffness`,
    :func:`plot_damping`, chosen by the result's type); returns its axes."""
    from pyactuator.inference.identify import (
        CouplingResult,
        DampingResult,
        RCResult,
        StiffnessResult,
    )

    for kind, plot in ((RCResult, plot_rc), (CouplingResult, plot_coupling), (StiffnessResult, plot_stiffness),
                       (DampingResult, plot_damping)):
        if isinstance(result, kind):
            return plot(result, axes=axes)
    raise TypeError(f"no drawing for a {type(result).__name__}")
