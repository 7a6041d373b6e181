"""Plots of an energy analysis (:class:`pyactuator.analysis.power.EnergyAnalysis`): figs. 13-15.

Each function takes the analysis and ``axes=None`` (the panels to draw into; a new figure is
created when None) and returns the axes; saving is the caller's (:func:`pyactuator.plotting.save_figure`).
"""

from __future__ import annotations

import math

import numpy as np

from pyactuator.plotting.figures import pyplot, unit_text

__all__ = ["power_maps_plot", "total_powers_plot", "efficiencies_plot", "MAX_MAP_COLUMNS"]

#: At most this many time columns are drawn per map (blocks of samples keep their largest magnitude).
MAX_MAP_COLUMNS = 1500

_MILLI, _NANO = 1e3, 1e9


def _mesh(ax, x_mm, t, Z, label, cmap="RdBu_r", symmetric=True):
    """One power map over (t, x) with its colour bar; symmetric colour limits for signed powers."""
    vmax = np.nanmax(np.abs(Z)) if symmetric else None
    kw = {"vmin": -vmax, "vmax": vmax} if symmetric and vmax else {}
    im = ax.pcolormesh(t, x_mm, Z, shading="auto", cmap=cmap, rasterized=True, **kw)
    cb = ax.figure.colorbar(im, ax=ax)
    cb.set_label(label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("x [mm]")
    return im


def _decimation(t: np.ndarray) -> int:
    """Samples per drawn column so that at most :data:`MAX_MAP_COLUMNS` columns are drawn."""
    return max(1, int(math.ceil(t.size / MAX_MAP_COLUMNS)))


def _peaks(Z: np.ndarray, step: int) -> np.ndarray:
    """Columns reduced by ``step``: in each block the value of largest magnitude (keeps the peaks)."""
    if step == 1:
        return Z
    n = (Z.shape[1] // step) * step
    Zb = Z[:, :n].reshape(Z.shape[0], -1, step)
    idx = np.argmax(np.abs(Zb), axis=2)[..., None]
    return np.take_along_axis(Zb, idx, axis=2)[..., 0]


def power_maps_plot(an, axes=None):
    """Fig. 13 a-f: power maps over x [mm] and t [s], per cell [mW] / beam node [nW].

    (a) injected electrical line power P_i = u i, (b) injected mechanical, (c) stored
    electrochemical, (d) stored mechanical, (e) dissipated electrochemical, (f) dissipated
    mechanical.  ``axes``: a 3 x 2 array of axes (None: a new figure).  Returns the axes.
    """
    if axes is None:
        fig, axes = pyplot().subplots(3, 2, figsize=(12, 10), constrained_layout=True)
    else:
        fig = axes[0, 0].figure
    step = _decimation(an.t_s)
    t = an.t_s[:(an.t_s.size // step) * step:step] if step > 1 else an.t_s
    xb, xc, xn = 1e3 * an.x_boundaries_m, 1e3 * an.x_cells_m, 1e3 * an.x_nodes_m
    panels = [
        (axes[0, 0], xb, _MILLI * _peaks(an.e_line_W, step), "(a) injected electrical, line power P_i = u i",
         "line power [mW]", False),
        (axes[0, 1], xn, _NANO * _peaks(an.m_injected_nodes_W, step), "(b) injected mechanical (coupling source)",
         "power per node [nW]", True),
        (axes[1, 0], xc, _MILLI * _peaks(an.e_stored_cells_W, step), "(c) stored electrochemical",
         "power per cell [mW]", True),
        (axes[1, 1], xn, _NANO * _peaks(an.m_stored_nodes_W, step), "(d) stored mechanical (strain + kinetic)",
         "power per node [nW]", True),
        (axes[2, 0], xc, _MILLI * _peaks(an.e_dissipated_cells_W, step), "(e) dissipated electrochemical",
         "power per cell [mW]", False),
        (axes[2, 1], xn, _NANO * _peaks(an.m_dissipated_nodes_W, step), "(f) dissipated mechanical (damping)",
         "power per node [nW]", False),
    ]
    for ax, x, Z, title, label, signed in panels:
        _mesh(ax, x, t, Z, label, cmap="RdBu_r" if signed else "viridis", symmetric=signed)
        ax.set_title(title, fontsize=10)
    c = an.meta
    fig.suptitle(f"Power maps per cell/node ({an.port} port): {c.get('parameters', '')}, {c.get('cells', '')} cells, "
                 f"R_sq = {c.get('sheet_resistance_ohm_sq', '')} ohm/sq, {c.get('drive', '')}", fontsize=10)
    return axes


def _domain_curves(ax, t, values, scale: float) -> None:
    """Injected (blue), stored (green), dissipated (red) and, when non-zero, passed-on (magenta) curves."""
    injected, stored, dissipated, transferred = values
    ax.plot(t, scale * injected, "b", label="injected")
    ax.plot(t, scale * stored, "g", label="stored")
    ax.plot(t, scale * dissipated, "r", label="dissipated")
    if np.any(transferred):
        ax.plot(t, scale * transferred, "m--", label="passed to the beam (TF)")
    ax.legend(fontsize=8)


def total_powers_plot(an, axes=None):
    """Fig. 14 a-d: total injected, stored, dissipated powers [mW, nW] and energies [mJ, nJ] per domain.

    Top row powers, bottom row energies; left electrical (milli), right mechanical (nano).
    ``axes``: a 2 x 2 array of axes (None: a new figure).  Returns the axes.
    """
    if axes is None:
        fig, axes = pyplot().subplots(2, 2, figsize=(12, 8), sharex=True, constrained_layout=True)
    else:
        fig = axes[0, 0].figure
    t = an.t_s
    for col, dom, scale, prefix in ((0, an.electrical, _MILLI, "m"), (1, an.mechanical, _NANO, "n")):
        ax = axes[0, col]
        _domain_curves(ax, t, (dom.injected_W, dom.stored_W, dom.dissipated_W, dom.transferred_W), scale)
        ax.set_ylabel(f"power [{unit_text(prefix)}W]")
        ax.set_title(f"({'ab'[col]}) {dom.name} powers", fontsize=10)
        ax = axes[1, col]
        _domain_curves(ax, t, (dom.injected_J, dom.stored_J, dom.dissipated_J, dom.transferred_J), scale)
        ax.set_ylabel(f"energy [{unit_text(prefix)}J]")
        ax.set_xlabel("time [s]")
        ax.set_title(f"({'cd'[col]}) {dom.name} energies", fontsize=10)
    for ax in axes.flat:
        ax.grid(True, alpha=0.3)
    r_sq = an.meta.get("sheet_resistance_ohm_sq", "")
    fig.suptitle(f"Total powers and energies ({an.port} port), R_sq = {r_sq} ohm/sq", fontsize=10)
    return axes


def efficiencies_plot(an, axes=None):
    """Fig. 15 a-c: instantaneous efficiencies [%] (ratios of energies since t = 0) against t [s].

    (a) electrochemical, (b) mechanical, (c) global (and, for the TF port, the conversion
    efficiency dashed).  ``axes``: 3 axes (None: a new figure).  Returns the axes.
    """
    if axes is None:
        fig, axes = pyplot().subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    else:
        fig = axes[0].figure
    t = an.t_s
    data = [("(a) electrochemical  E_e,st / E_e,in", an.efficiency_electrochemical),
            ("(b) mechanical  E_m,st / E_m,in", an.efficiency_mechanical),
            ("(c) global  E_m,st / E_e,in", an.efficiency_global)]
    for ax, (title, eta) in zip(axes, data):
        ax.plot(t, 100 * eta, "k")
        ax.set_ylabel("efficiency [%]")
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
    if an.port == "tf":
        axes[2].plot(t, 100 * an.efficiency_conversion, "m--", label="conversion E_m,in / E_e,in")
        axes[2].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Instantaneous efficiencies ({an.port} port)", fontsize=10)
    return axes
