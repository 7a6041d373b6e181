"""Plots of solutions and measurements (matplotlib imported lazily, Agg backend when headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["pyplot", "plot_signals", "save_figure"]


def pyplot():
    """matplotlib.pyplot, with the non-interactive Agg backend unless one is already chosen."""
    import matplotlib

    if not matplotlib.get_backend() or "inline" not in matplotlib.get_backend():
        try:
            matplotlib.use("Agg", force=False)
        except Exception:  # pragma: no cover - backend already fixed by the user
            pass
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` to ``path`` (150 dpi, tight) and close it."""
    p = Path(path)
    fig.savefig(p, dpi=150, bbox_inches="tight")
    pyplot().close(fig)
    return p


def plot_signals(sig, path=None, axes=None, label=None, style: str = "-"):
    """Three stacked panels: drive voltage [V], clamp current [mA], tip displacement [um].

    ``sig`` is a Solution or a Measurement (anything with t_s, voltage_V, current_A and
    tip_displacement_m).  Returns the three axes.
    """
    plt = pyplot()
    if axes is None:
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    else:
        fig = axes[0].figure
    label = label or getattr(sig, "solver", "") or "signal"
    axes[0].plot(sig.t_s, sig.voltage_V, style, label=label)
    axes[0].set_ylabel("voltage [V]")
    if sig.current_A is not None:
        axes[1].plot(sig.t_s, np.asarray(sig.current_A) * 1e3, style, label=label)
    axes[1].set_ylabel("clamp current [mA]")
    if sig.tip_displacement_m is not None:
        axes[2].plot(sig.t_s, np.asarray(sig.tip_displacement_m) * 1e6, style, label=label)
    axes[2].set_ylabel("tip displacement [um]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[1].legend(loc="best", fontsize=8)
    meta = getattr(sig, "meta", {})
    if meta:
        axes[0].set_title(f"{meta.get('parameters', '')}  {meta.get('drive', '')}", fontsize=9)
    if path is not None:
        save_figure(fig, path)
    return axes
