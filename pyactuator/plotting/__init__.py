"""Plots of solutions, measurements and identification results (matplotlib imported lazily, Agg
backend when headless).

One module per result type: :mod:`.signals` (solutions and measurements against time),
:mod:`.identify` (the bench methods of paper section 3), :mod:`.report` (the diagnosis
report).  Every plot function takes the object to draw and ``ax=None`` (or ``axes=None``
for several panels), creates a figure when none is given, and returns the axes; the
caller saves the figure with :func:`save_figure`.
"""

from __future__ import annotations

from pathlib import Path

from pyactuator.plotting.signals import plot_signals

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
