"""Model against a measured spectrum with its residual: Nyquist and Bode
(:func:`pyactuator.plotting.impedance.impedance_plot`) plus a panel of the relative residual
of a fit or comparison (:class:`pyactuator.inference.fit.impedance.ImpedanceFit`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from pyactuator.plotting.impedance import impedance_plot, make_axes

__all__ = ["impedance_residual_plot"]


def impedance_residual_plot(fit, response=None, axes=None):
    """Nyquist and Bode of the model (lines: ``response``, e.g. a dense
    :class:`~pyactuator.solvers.frequency.FrequencyResponse`; default the model at the measured
    frequencies) over the measured spectrum (markers), and below the Bode panels the relative
    residual 100 (model - data) / |data| [%], real and imaginary parts, against frequency, with
    the +/- 2 eps band of the noise model when it was given or estimated.

    ``fit``: an :class:`~pyactuator.inference.fit.impedance.ImpedanceFit` (``FitResult.impedance[k]``,
    ``ImpedanceComparison.fits[k]``).  ``axes``: nyquist, |Z|, phase Z, [|tip|, phase tip],
    residual; created when None.  Returns the list of axes.
    """
    tip = "tip_per_volt_m_V" in fit.data
    f = np.asarray(fit.frequency_Hz, dtype=float)
    measured = SimpleNamespace(frequency_Hz=f, impedance_ohm=fit.data["impedance_ohm"],
                               tip_per_volt_m_V=fit.data.get("tip_per_volt_m_V"))
    if response is None:
        response = SimpleNamespace(frequency_Hz=f, impedance_ohm=fit.model["impedance_ohm"],
                                   tip_per_volt_m_V=fit.model.get("tip_per_volt_m_V"))
    elif not tip:                          # draw what was measured: Z only
        response = SimpleNamespace(frequency_Hz=response.frequency_Hz, impedance_ohm=response.impedance_ohm,
                                   cells=getattr(response, "cells", 0))
    axes = list(make_axes(tip, extra_rows=1) if axes is None else axes)
    impedance_plot(response, axes=axes[:-1], measured=measured)
    ax = axes[-1]
    order = np.argsort(f)
    for c, marker in (("impedance_ohm", "o"), ("tip_per_volt_m_V", "s")):
        if c not in fit.residual:
            continue
        res, mag = np.asarray(fit.residual[c][order]), np.abs(np.asarray(fit.data[c][order]))
        ok = np.isfinite(mag) & (mag > 0) & np.isfinite(res)      # missing points (NaN) stay gaps
        rel = np.full(res.shape, np.nan + 1j * np.nan)
        rel[ok] = 100.0 * res[ok] / mag[ok]
        name = "Z" if c == "impedance_ohm" else "tip/V"
        ax.semilogx(f[order], rel.real, marker=marker, ms=3, lw=0.8, color="C0", label=f"Re, {name}")
        ax.semilogx(f[order], rel.imag, marker=marker, ms=3, lw=0.8, color="C1", label=f"Im, {name}")
        noise = fit.noise.get(c)
        if noise is not None and noise.source != "provisional":
            ax.axhspan(-200 * noise.relative, 200 * noise.relative, color="0.85", zorder=0)
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_ylabel("residual [% of |data|]")
    ax.set_xlabel("frequency [Hz]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="best")
    axes[-2].set_xlabel("")
    axes[-2].tick_params(labelbottom=False)
    return axes
