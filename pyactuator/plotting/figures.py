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


def save_figure(fig, path: str | Path) -> Path:
    """Save ``fig`` to ``path`` atomically (150 dpi, tight; format from the suffix) and close it."""
    p = Path(path)
    try:
        with atomic_path(p) as tmp:
            fig.savefig(tmp, dpi=150, bbox_inches="tight", format=p.suffix.lstrip(".").lower() or None)
    finally:
        pyplot().close(fig)
    return p
