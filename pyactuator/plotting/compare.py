"""Plots of comparisons: model against data per channel, residual with its noise band."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pyactuator.inference.compare import PHASES, DrivePhases, _scales, channel_label
from pyactuator.plotting.figures import add_zoom_inset, pyplot, unit_text, zoom_window

__all__ = ["comparison_plot"]

_PHASE_COLOURS = {"after switch": "#d95f02", "plateau": "#7570b3", "rest": "#1b9e77"}


def comparison_plot(cmp, axes=None, title: str | None = None):
    """Model against data per channel of a :class:`~pyactuator.inference.compare.Comparison`,
    with a residual panel under each: raw residual (dots), smoothed residual (line), the noise
    band of the smoothed residual (shaded, from the channel's AR noise) and the regions
    beyond it (coloured by drive phase).  "after switch" windows are tinted in the signal
    panels, "rest" in grey.  One column per file; returns the (2 channels, files) axes."""
    chans: list[str] = []
    for f in cmp.files:
        for c in f.data:
            if c not in chans:
                chans.append(c)
    ncol = len(cmp.files)
    nrow = 2 * len(chans)
    if axes is None:
        _, axes = pyplot().subplots(nrow, ncol, figsize=(max(10.0, 6.5 * ncol), 2.1 * nrow + 0.6), sharex="col",
                                    squeeze=False, gridspec_kw={"height_ratios": [1.6, 1.0] * len(chans)})
    fig = axes.flat[0].figure
    for j, f in enumerate(cmp.files):
        t = f.t_s
        spans = _phase_spans(t, f.phases)
        for i, c in enumerate(chans):
            ax, axr = axes[2 * i, j], axes[2 * i + 1, j]
            s, unit, rs, ru = _scales(c)
            if c not in f.data:
                ax.set_visible(False)
                axr.set_visible(False)
                continue
            for (a, b, ph) in spans:
                if ph == "after switch":
                    ax.axvspan(a, b, color="#fff2cc", lw=0, zorder=0)
                elif ph == "rest":
                    ax.axvspan(a, b, color="#e8e8e8", lw=0, zorder=0)
            ax.plot(t, f.data[c] * s, ".", ms=1.6, color="0.45", label="measured")
            ax.plot(t, f.model[c] * s, "-", lw=1.1, color="C3", label="model")
            ax.set_ylabel(f"{channel_label(c)} [{unit_text(unit)}]", fontsize=8)
            window = zoom_window(t, f.voltage_V)
            if window is not None:           # a long record: the last switches zoomed in
                add_zoom_inset(ax, window, [(t, f.data[c] * s, {"ls": "", "marker": ".", "ms": 1.2, "color": "0.45"}),
                                            (t, f.model[c] * s, {"lw": 0.9, "color": "C3"})])
            ax.grid(True, alpha=0.3)
            cc = f.channels[c]
            half = (cc.band_halfwidth if math.isfinite(cc.band_halfwidth)
                    else cmp.band_sigma * cc.noise_sigma / math.sqrt(f.window))
            band = half * rs
            axr.axhspan(-band, band, color="#c9e7c9", lw=0, zorder=0,
                        label=f"noise band \u00b1{cmp.band_sigma:g}\u03c3 (smoothed over {f.window} samples)")
            axr.plot(t, f.residual[c] * rs, ".", ms=1.0, color="#9ab8d8", zorder=1)
            axr.plot(t, f.smoothed[c] * rs, "-", lw=0.9, color="C0", zorder=2,
                     label="residual (model - data), smoothed")
            finite = f.smoothed[c][np.isfinite(f.smoothed[c])]
            lim = max(4 * band, 1.3 * float(np.max(np.abs(finite))) * rs if finite.size else 4 * band)
            axr.set_ylim(-lim, lim)
            regs = sorted(cc.regions, key=lambda r: -r.z)
            seen = set()
            for k, r in enumerate(regs):
                col = _PHASE_COLOURS[r.phase]
                lab = None
                if r.phase not in seen:
                    seen.add(r.phase)
                    lab = f"beyond the noise: {r.phase}"
                axr.axvspan(r.start_s, r.end_s, color=col, alpha=0.22, lw=0, zorder=0, label=lab)
                if k < 3:
                    axr.annotate(f"{r.phase}: {r.mean_residual * rs:+.3g} {unit_text(ru)}",
                                 (0.5 * (r.start_s + r.end_s), 0.0),
                                 xytext=(0.5 * (r.start_s + r.end_s),
                                         (1 if r.mean_residual < 0 else -1) * (0.82 if k != 1 else 0.6) * lim),
                                 fontsize=6.5, ha="center", va="center", color=col,
                                 bbox=dict(boxstyle="round,pad=0.15", fc="white", ec=col, lw=0.5, alpha=0.9))
            axr.set_ylabel(f"resid. [{unit_text(ru)}]", fontsize=8)
            axr.grid(True, alpha=0.3)
            name = Path(f.source).name if f.source else f"file {j}"
            stats = (f"NRMSE {cc.nrmse:.3g}, max |err| {cc.max_abs_error * rs:.3g} {unit_text(ru)} at "
                     f"{cc.time_of_max_s:.2f} s ({cc.phase_of_max}); {len(cc.regions)} region(s) beyond noise")
            if ncol > 1:
                ax.set_title(f"{name}: {channel_label(c)}\n{stats}", fontsize=7)
            else:
                ax.set_title(f"{name}: {channel_label(c)} {stats}", fontsize=8)
        axes[-1, j].set_xlabel("time [s]")
    eff = ", ".join(cmp.model.effect_names) or "no effects"
    fig.suptitle(title or f"model ({cmp.cells} cells, {eff}) vs measurement", fontsize=9)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], ls="", marker=".", color="0.45", label="measured"),
               Line2D([], [], color="C3", label="model"),
               Patch(color="#fff2cc", label="after switch (signal panels)"),
               Patch(color="#e8e8e8", label="rest (signal panels)"),
               Line2D([], [], color="C0", label="residual = model - data (smoothed; dots: raw)"),
               Patch(color="#c9e7c9", label=f"noise band \u00b1{cmp.band_sigma:g}\u03c3 of the smoothed residual")]
    handles += [Patch(color=col, alpha=0.35, label=f"beyond the noise: {ph}") for ph, col in _PHASE_COLOURS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=5 if ncol > 1 else 3, fontsize=7, frameon=False)
    rows = 2 if ncol > 1 else 3
    height_in = fig.get_size_inches()[1]
    fig.tight_layout(rect=(0, (0.17 * rows + 0.12) / height_in, 1, 1))
    return axes


def _phase_spans(t: np.ndarray, phases: DrivePhases) -> list[tuple[float, float, str]]:
    lab = phases.labels
    out = []
    k = 0
    n = lab.size
    while k < n:
        m = k
        while m + 1 < n and lab[m + 1] == lab[k]:
            m += 1
        out.append((float(t[k]), float(t[min(m + 1, n - 1)]), PHASES[int(lab[k])]))
        k = m + 1
    return out
