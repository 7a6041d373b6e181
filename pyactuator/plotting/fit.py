"""Plots of fits: model against measurement, with residual panels."""

from __future__ import annotations

from pathlib import Path

from pyactuator.plotting import pyplot

__all__ = ["fit_plot"]

_SCALE = {"current_A": (1e3, "mA"), "tip_displacement_m": (1e6, "\u00b5m")}
_RESIDUAL_SCALE = {"current_A": (1e6, "uA")}


def _channels(result) -> list[str]:
    chans: list[str] = []
    for r in result.residuals:
        chans += [c for c in r if c not in chans]
    return chans


def fit_plot(result, axes=None):
    """Measured (grey dots) and fitted model (line, instrument offsets included) per channel,
    residual below each; one column per measurement.  Returns the (2 channels, files) axes."""
    from pyactuator.inference.fit import channel_label

    chans = _channels(result)
    ncol = max(len(result.measurements), 1)
    nrow = 2 * max(len(chans), 1)
    if axes is None:
        fig, axes = pyplot().subplots(nrow, ncol, figsize=(6.5 * ncol, 2.0 * nrow), sharex="col", squeeze=False,
                                      gridspec_kw={"height_ratios": [2, 1] * max(len(chans), 1)})
    else:
        fig = axes.flat[0].figure
    for j, m in enumerate(result.measurements):
        for i, c in enumerate(chans):
            ax, axr = axes[2 * i, j], axes[2 * i + 1, j]
            s, unit = _SCALE.get(c, (1e6, "\u00b5m"))
            rs, runit = _RESIDUAL_SCALE.get(c, (s, unit))
            if c in result.residuals[j]:
                data = result.model_outputs[j][c] - result.residuals[j][c]
                ax.plot(m.t_s, data * s, ".", ms=1.5, color="0.55", label="measured")
                ax.plot(m.t_s, result.model_outputs[j][c] * s, "-", lw=1, color="C3", label="fitted model")
                axr.plot(m.t_s, result.residuals[j][c] * rs, ".", ms=1.5, color="C0")
            ax.set_ylabel(f"{channel_label(c)} [{unit}]")
            axr.set_ylabel(f"resid. [{runit}]")
            ax.grid(True, alpha=0.3)
            axr.grid(True, alpha=0.3)
            if i == 0:
                ax.set_title(Path(m.source).name if m.source else f"measurement {j}", fontsize=9)
                ax.legend(loc="best", fontsize=7)
        axes[-1, j].set_xlabel("time [s]")
    fig.suptitle(", ".join(f"{n} = {result.values[n]:.4g}" for n in result.free) + f"  ({result.status})", fontsize=9)
    fig.tight_layout()
    return axes
