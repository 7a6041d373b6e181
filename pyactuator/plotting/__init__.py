"""Plots of solutions, measurements and identification results (matplotlib imported lazily, Agg
backend when headless).

One module per result type: :mod:`.signals` (solutions and measurements against time),
:mod:`.identify` (the bench methods of paper section 3), :mod:`.report` (the diagnosis
report).  Every plot function takes the object to draw and ``ax=None`` (or ``axes=None``
for several panels), creates a figure when none is given, and returns the axes; the
caller saves the figure with :func:`save_figure`.  :func:`pyplot` and :func:`save_figure`
live in :mod:`.figures` (re-exported here), so that plot modules import them without
importing this package's ``__init__``.
"""

from __future__ import annotations

from pyactuator.plotting.figures import pyplot, save_figure
from pyactuator.plotting.signals import plot_signals

__all__ = ["pyplot", "plot_signals", "save_figure"]
