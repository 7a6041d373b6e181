"""Plots of a diagnosis: the error and the BIC along the stepwise path."""

from __future__ import annotations

import math

import numpy as np

from pyactuator.plotting import pyplot

__all__ = ["steps_plot"]


def steps_plot(diagnosis, axes=None):
    """NRMSE per channel (log scale, with the noise level dotted) and BIC - BIC(baseline) at
    each step of ``diagnosis.steps``; returns the two axes."""
    from pyactuator.inference.diagnose.thresholds import DELTA_BIC_THRESHOLD

    if axes is None:
        fig, axes = pyplot().subplots(1, 2, figsize=(9.5, 3.6))
    ax1, ax2 = axes
    fig = ax1.figure
    labels = ["baseline"] + [f"+ {s.added}" if s.added else f"- {s.dropped}" for s in diagnosis.steps[1:]]
    x = np.arange(len(diagnosis.steps))
    chans = list(diagnosis.steps[0].nrmse)
    noise_level = diagnosis.noise_nrmse()
    for i, c in enumerate(chans):
        y = [s.nrmse.get(c, math.nan) for s in diagnosis.steps]
        ax1.semilogy(x, y, "o-", color=f"C{i}", label=f"{c}")
        if c in noise_level:
            ax1.axhline(noise_level[c], color=f"C{i}", ls=":", lw=1, label=f"{c}: noise level")
    ax1.set_xticks(x, labels, rotation=15, fontsize=8)
    ax1.set_ylabel("NRMSE (RMS residual / range)")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=7)
    ax1.set_title("error at each step", fontsize=9)
    bic = np.array([s.bic for s in diagnosis.steps])
    ax2.plot(x, bic - bic[0], "s-", color="C3")
    for k in range(1, len(bic)):                  # the step's change, inside the axes (left of the last point)
        last = k == len(bic) - 1
        ax2.annotate(f"\u0394BIC {bic[k] - bic[k - 1]:+.4g}", (x[k], bic[k] - bic[0]), fontsize=7,
                     textcoords="offset points", xytext=(-6 if last else 6, 6), ha="right" if last else "left",
                     annotation_clip=False)
    ax2.set_xlim(x[0] - 0.3, x[-1] + 0.3)
    lo, hi = min(0.0, float(np.min(bic - bic[0]))), max(0.0, float(np.max(bic - bic[0])))
    ax2.set_ylim(lo - 0.12 * (hi - lo or 1.0), hi + 0.12 * (hi - lo or 1.0))
    ax2.set_xticks(x, labels, rotation=15, fontsize=8)
    ax2.set_ylabel("BIC - BIC(baseline)")
    ax2.grid(True, alpha=0.3)
    ax2.set_title(f"BIC at each step (significant: delta < {DELTA_BIC_THRESHOLD:g})", fontsize=9)
    if len(x) == 1:
        ax2.text(0.5, 0.5, "no significant effect:\nthe baseline is the model", transform=ax2.transAxes,
                 ha="center", va="center", fontsize=9)
    fig.tight_layout()
    return (ax1, ax2)
