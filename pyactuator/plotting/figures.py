"""The matplotlib entry points every plot module uses: :func:`pyplot` (imported lazily, Agg
backend when headless) and :func:`save_figure`."""

from __future__ import annotations

from pathlib import Path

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


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` to ``path`` (150 dpi, tight) and close it."""
    p = Path(path)
    fig.savefig(p, dpi=150, bbox_inches="tight")
    pyplot().close(fig)
    return p
