"""Plots of batches: a sweep's metric against its varied keys, and the spread of per-sample fits."""

from __future__ import annotations

import math

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.plotting.figures import pyplot

__all__ = ["sweep_plot", "fit_each_plot"]

#: Most lines drawn by :func:`sweep_plot` (one per value of the other keys).
MAX_LINES = 12


def _columns(table, keys=None) -> tuple[list[str], dict[str, np.ndarray]]:
    """(varied keys, name -> column) of a SweepTable, a structured array or a pandas DataFrame."""
    from pyactuator.batch.metrics import METRICS

    if hasattr(table, "columns") and isinstance(table.columns, dict):          # SweepTable
        return list(keys or table.keys), dict(table.columns)
    if isinstance(table, np.ndarray) and table.dtype.names:
        names = list(table.dtype.names)
        cols = {n: np.asarray(table[n]) for n in names if n != "error"}
    else:                                                                    # a DataFrame
        names = [str(c) for c in table.columns]
        cols = {n: np.asarray(table[n]) for n in names if n != "error"}
        keys = keys or getattr(table, "attrs", {}).get("keys")
    return list(keys or [n for n in names if n not in METRICS and n != "error"]), cols


def _is_geometric(v: np.ndarray) -> bool:
    u = np.unique(v[np.isfinite(v)])
    if u.size < 3 or np.any(u <= 0):
        return False
    r = u[1:] / u[:-1]
    return bool(np.allclose(r, r[0], rtol=1e-6) and r[0] > 1.5)


def _is_grid(cols, keys) -> bool:
    n = math.prod(np.unique(cols[k]).size for k in keys)
    return n == len(cols[keys[0]]) and len({tuple(cols[k][i] for k in keys) for i in range(n)}) == n


def sweep_plot(table, metric: str, ax=None, keys=None, style: str = "auto"):
    """Draw ``metric`` of a sweep table against its varied keys; returns the axes.

    ``table``: :class:`pyactuator.batch.sweep.SweepTable`, the structured array or DataFrame of
    :func:`pyactuator.sweep`.  ``style`` "auto": one key -> a line (points for a random sample,
    coloured by the metric over the first two keys when there are two or more);
    two keys of a complete grid -> a heat map; otherwise ``"lines"``: the metric against the first
    key, one line per value of the other keys (at most :data:`MAX_LINES`).  Failed points (NaN)
    leave gaps.  Geometric axes are drawn on a log scale.
    """
    keys, cols = _columns(table, keys)
    if metric not in cols:
        raise ParameterError(f"metric {metric!r}: not in the table; allowed: "
                             f"{', '.join(n for n in cols if n not in keys)}")
    if not keys:
        raise ParameterError("the table has no varied key to plot against")
    if ax is None:
        _, ax = pyplot().subplots(figsize=(6.5, 4.5))
    meta = getattr(table, "meta", None) or getattr(table, "attrs", None) or {}
    grid = meta.get("mode") != "sample" and _is_grid(cols, keys)
    if style == "auto":
        style = "heatmap" if (len(keys) == 2 and grid) else ("lines" if grid else "points")
    if style == "heatmap":
        _heatmap(ax, cols, keys[:2], metric)
    elif style == "points":
        _points(ax, cols, keys, metric)
    elif style == "lines":
        _lines(ax, cols, keys, metric)
    else:
        raise ParameterError(f"style = {style!r}: allowed: auto, lines, heatmap, points")
    return ax


def _lines(ax, cols, keys, metric):
    x = cols[keys[0]]
    groups: dict[tuple, list[int]] = {}
    for i in range(x.size):
        groups.setdefault(tuple(cols[k][i] for k in keys[1:]), []).append(i)
    for label, idx in list(groups.items())[:MAX_LINES]:
        idx = sorted(idx, key=lambda i: x[i])
        text = ", ".join(f"{k} = {v:.4g}" for k, v in zip(keys[1:], label)) or None
        ax.plot(x[idx], cols[metric][idx], "o-", ms=3, lw=1, label=text)
    if len(keys) > 1:
        ax.legend(fontsize=8, title=None if len(groups) <= MAX_LINES else f"first {MAX_LINES} of {len(groups)}")
    _axis(ax, x, keys[0], metric)


def _points(ax, cols, keys, metric):
    x = cols[keys[0]]
    if len(keys) >= 2:
        sc = ax.scatter(x, cols[keys[1]], c=cols[metric], s=14, cmap="viridis")
        ax.figure.colorbar(sc, ax=ax, label=metric)
        ax.set_ylabel(keys[1])
        ax.set_xlabel(keys[0])
        ax.grid(True, alpha=0.3)
        return
    ax.plot(x, cols[metric], "o", ms=3)
    _axis(ax, x, keys[0], metric)


def _heatmap(ax, cols, keys, metric):
    xs, ys = np.unique(cols[keys[0]]), np.unique(cols[keys[1]])
    z = np.full((ys.size, xs.size), np.nan)
    for i in range(cols[metric].size):
        z[np.searchsorted(ys, cols[keys[1]][i]), np.searchsorted(xs, cols[keys[0]][i])] = cols[metric][i]
    mesh = ax.pcolormesh(_edges(xs), _edges(ys), np.ma.masked_invalid(z), cmap="viridis", shading="flat")
    ax.figure.colorbar(mesh, ax=ax, label=metric)
    for v, setter in ((xs, ax.set_xscale), (ys, ax.set_yscale)):
        if _is_geometric(v):
            setter("log")
    ax.set_xlabel(keys[0])
    ax.set_ylabel(keys[1])


def _edges(v: np.ndarray) -> np.ndarray:
    """Cell edges around the values ``v`` (geometric midpoints on a geometric axis)."""
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if v[0] else np.array([-0.5, 0.5])
    if _is_geometric(v):
        mid = np.sqrt(v[1:] * v[:-1])
        return np.concatenate([[v[0] ** 2 / mid[0]], mid, [v[-1] ** 2 / mid[-1]]])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _axis(ax, x, key, metric):
    if _is_geometric(x):
        ax.set_xscale("log")
    ax.set_xlabel(key)
    ax.set_ylabel(metric)
    ax.grid(True, alpha=0.3)


def fit_each_plot(table, ax=None):
    """Spread of the fitted parameters over the samples of a ``fit --each`` / ``diagnose --each``
    table (:class:`pyactuator.batch.each.EachTable`): per parameter, each sample's value relative
    to the mean over the samples [%], with its standard uncertainty as an error bar; the legend
    gives the mean and the relative standard deviation.  Returns the axes."""
    if ax is None:
        _, ax = pyplot().subplots(figsize=(max(5.0, 0.6 * len(table) + 3), 4.0))
    x = np.arange(len(table))
    names = table.parameter_names()
    spread = table.spread()
    width = 0.6 / max(1, len(names))
    for j, name in enumerate(names):
        v, u, st = table.values(name), table.uncertainties(name), spread[name]
        if not (st["n"] and st["mean"]):
            continue
        rel = 100 * (v / st["mean"] - 1)
        err = np.where(np.isfinite(u), 100 * u / abs(st["mean"]), 0.0)
        sd = 100 * st["relative_sd"] if math.isfinite(st["relative_sd"]) else math.nan
        ax.errorbar(x + (j - (len(names) - 1) / 2) * width, rel, yerr=err, fmt="o", ms=4, capsize=2,
                    label=f"{name}: mean {st['mean']:.4g}, sd {sd:.2g} %")
    ax.axhline(0.0, color="0.5", lw=0.8)
    slant = len(table) > 6 or sum(len(s) for s in table.samples) > 40      # long names would collide
    ax.set_xticks(x, table.samples, rotation=30 if slant else 0, ha="right" if slant else "center")
    ax.set_ylabel("fitted value / mean - 1 [%]")
    ax.set_title(f"{table.kind} --each: {len(table)} samples, {sum(1 for e in table.errors if e)} failed", fontsize=9)
    ax.grid(True, alpha=0.3)
    if names:
        ax.legend(fontsize=7)
    return ax
