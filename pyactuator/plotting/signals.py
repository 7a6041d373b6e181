"""Signals against time: a :class:`~pyactuator.solvers.solution.Solution` or a
:class:`~pyactuator.io.measurement.Measurement` (anything with ``t_s``, ``voltage_V``,
``current_A`` and ``tip_displacement_m``).

:func:`plot_signals` draws voltage, clamp current and tip displacement in three panels;
:func:`plot_displacements` the displacement channels of a record in one panel;
:func:`plot_measurement` picks between them (a mechanical record has no voltage).
"""

from __future__ import annotations

import numpy as np

__all__ = ["plot_signals", "plot_displacements", "plot_measurement"]


def plot_signals(sig, axes=None, label: str | None = None, style: str = "-"):
    """Three stacked panels: drive voltage [V], clamp current [mA], tip displacement [um] against time [s].

    ``sig`` is a Solution or a Measurement; ``axes`` three axes to draw into (a new figure
    when None); ``label`` names the lines (default: the solver name).  A missing current or
    displacement leaves its panel empty.  Returns the three axes.
    """
    from pyactuator.plotting.figures import pyplot

    if axes is None:
        _, axes = pyplot().subplots(3, 1, sharex=True, figsize=(8, 7))
    label = label or getattr(sig, "solver", "") or "signal"
    axes[0].plot(sig.t_s, sig.voltage_V, style, label=label)
    axes[0].set_ylabel("voltage [V]")
    if sig.current_A is not None:
        axes[1].plot(sig.t_s, np.asarray(sig.current_A) * 1e3, style, label=label)
    axes[1].set_ylabel("clamp current [mA]")
    if sig.tip_displacement_m is not None:
        axes[2].plot(sig.t_s, np.asarray(sig.tip_displacement_m) * 1e6, style, label=label)
    axes[2].set_ylabel("tip displacement [µm]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    _zoom_long_record(sig, axes)
    axes[1].legend(loc="best", fontsize=8)
    meta = getattr(sig, "meta", {})
    if meta:
        axes[0].set_title(f"{meta.get('parameters', '')}  {meta.get('drive', '')}", fontsize=9)
    return axes


def _zoom_long_record(sig, axes) -> None:
    """On a long record (thousands of seconds of switching) each panel gets a zoomed inset of the
    last switches, instead of only a solid block."""
    from pyactuator.plotting.figures import add_zoom_inset, zoom_window

    window = zoom_window(sig.t_s, sig.voltage_V)
    if window is None:
        return
    series = (sig.voltage_V, None if sig.current_A is None else np.asarray(sig.current_A) * 1e3,
              None if sig.tip_displacement_m is None else np.asarray(sig.tip_displacement_m) * 1e6)
    for ax, y in zip(axes, series):
        if y is not None:
            add_zoom_inset(ax, window, [(sig.t_s, y, {"lw": 0.8})])


def plot_displacements(meas, ax=None, label: str | None = None):
    """Tip displacement and every ``displacement_m@X`` column of a Measurement [um] against time [s].

    ``label`` names the tip line (default "tip").  Returns the axes.
    """
    from pyactuator.plotting.figures import pyplot

    if ax is None:
        _, ax = pyplot().subplots(1, 1, figsize=(8, 3.5))
    if meas.tip_displacement_m is not None:
        ax.plot(meas.t_s, meas.tip_displacement_m * 1e6, label=label or "tip")
    for x in meas.positions_m:
        ax.plot(meas.t_s, meas.displacements_m[x] * 1e6, label=f"x = {x * 1e3:g} mm")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("displacement [µm]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return ax


def plot_measurement(meas, axes=None, label: str | None = None):
    """A Measurement: :func:`plot_signals` (dots for fewer than 200 samples), or, for a record
    without voltage (a mechanical free decay), :func:`plot_displacements` in one panel.

    ``axes``: three axes (or, without voltage, a sequence whose first axes is used).
    Returns the axes drawn into (a list of one for a record without voltage).
    """
    if meas.voltage_V is not None:
        return plot_signals(meas, axes=axes, label=label or "measurement",
                            style=".-" if meas.t_s.size < 200 else "-")
    return [plot_displacements(meas, ax=None if axes is None else axes[0], label=label)]
