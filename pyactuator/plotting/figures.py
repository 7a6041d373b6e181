"""The matplotlib entry points every plot module uses: :func:`pyplot` (imported lazily, Agg
backend when headless) and :func:`save_figure`."""

from __future__ import annotations

from pathlib import Path

from pyactuator.atomic import atomic_path

__all__ = ["pyplot", "save_figure"]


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


_MICRO_UNITS = {"um": "\u00b5m", "uA": "\u00b5A", "uN": "\u00b5N", "um/V": "\u00b5m/V", "uW": "\u00b5W",
                "uJ": "\u00b5J", "us": "\u00b5s", "u": "\u00b5"}


def unit_text(unit: str) -> str:
    """A unit as drawn on a figure: the ASCII micro prefix of the text outputs becomes µ (um -> µm)."""
    return _MICRO_UNITS.get(unit, unit)


#: A record with more drive switches than this is "long": its panels get a zoomed inset.
ZOOM_MIN_SWITCHES = 30


def zoom_window(t_s, voltage_V, switches: int = 4) -> tuple[float, float] | None:
    """The time window [s] of a zoomed view of a long record: the last ``switches`` drive switches
    and the settling after them; None for a record short enough to read whole.

    A switch is a voltage change larger than 20 % of the drive's range between two samples or
    over a ramp (a sine counts its zero crossings); a record is long when it has more than
    :data:`ZOOM_MIN_SWITCHES` of them.
    """
    import numpy as np

    t, v = np.asarray(t_s, float), np.asarray(voltage_V, float)
    span = float(np.ptp(v)) if v.size else 0.0
    if v.size < 100 or span == 0.0:
        return None
    level = np.where(v > v.min() + 0.6 * span, 1, np.where(v < v.min() + 0.4 * span, -1, 0))
    held = level[level != 0]
    t_held = t[level != 0]
    edges = t_held[1:][np.diff(held) != 0]
    if edges.size <= ZOOM_MIN_SWITCHES:
        return None
    t0 = float(edges[-switches - 1]) if edges.size > switches else float(t[0])
    return t0 - 0.1 * (edges[-1] - t0) / switches, float(t[-1])


def add_zoom_inset(ax, window: tuple[float, float], lines, bounds=(1.04, 0.0, 0.36, 1.0)):
    """A zoom panel of ``ax`` over ``window``, beside it on the right (``bounds`` in axes fractions):
    ``lines`` are (t, y, style dict) drawn again in it, on the same y scale."""
    import numpy as np

    inset = ax.inset_axes(bounds)
    lo, hi = window
    for t, y, style in lines:
        t, y = np.asarray(t), np.asarray(y)
        keep = (t >= lo) & (t <= hi)
        inset.plot(t[keep], y[keep], **style)
    inset.set_xlim(lo, hi)
    inset.set_ylim(ax.get_ylim())
    inset.tick_params(labelsize=6)
    inset.yaxis.tick_right()
    inset.set_title(f"zoom: {lo:.5g} .. {hi:.5g} s", fontsize=7, pad=2)
    ax.indicate_inset((lo, ax.get_ylim()[0], hi - lo, ax.get_ylim()[1] - ax.get_ylim()[0]), inset,
                      edgecolor="0.3", alpha=0.6)
    inset.grid(True, alpha=0.3)
    return inset


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` to ``path`` atomically (150 dpi, tight; format from the suffix) and close it."""
    p = Path(path)
    try:
        with atomic_path(p) as tmp:
            fig.savefig(tmp, dpi=150, bbox_inches="tight", format=p.suffix.lstrip(".").lower() or None)
    finally:
        pyplot().close(fig)
    return p
