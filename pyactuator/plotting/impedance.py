"""Plots of frequency responses: Nyquist and Bode diagrams of the clamp impedance, Bode of the
tip displacement per volt (:class:`pyactuator.solvers.frequency.FrequencyResponse`)."""

from __future__ import annotations

import numpy as np

from pyactuator.plotting.figures import pyplot

__all__ = ["impedance_plot"]

#: Panel order of :func:`impedance_plot`'s axes.
PANELS = ("nyquist", "z_magnitude", "z_phase", "tip_magnitude", "tip_phase")


def _tip(resp):
    tip = getattr(resp, "tip_per_volt_m_V", None)
    return None if tip is None else np.asarray(tip, dtype=complex)


def make_axes(with_tip: bool, extra_rows: int = 0):
    """Nyquist on the left, the Bode panels (|Z|, phase[, |tip/V|, phase], ``extra_rows`` more) on the
    right sharing their frequency axis; returns [nyquist, bode...]."""
    plt = pyplot()
    rows = (4 if with_tip else 2) + extra_rows
    fig = plt.figure(figsize=(12.0, (7.5 if with_tip else 4.8) + 1.35 * extra_rows))
    gs = fig.add_gridspec(rows, 2, width_ratios=[1.0, 1.15], wspace=0.28, hspace=0.12 + 0.02 * extra_rows)
    nyq = fig.add_subplot(gs[:, 0])
    first = fig.add_subplot(gs[0, 1])
    bode = [first] + [fig.add_subplot(gs[k, 1], sharex=first) for k in range(1, rows)]
    return [nyq] + bode


def _draw(axes, resp, style: dict, label: str) -> None:
    f = np.asarray(resp.frequency_Hz, dtype=float)
    z = np.asarray(resp.impedance_ohm, dtype=complex)
    ok = np.isfinite(z)
    axes[0].plot(z.real[ok], -z.imag[ok], label=label, **style)
    axes[1].loglog(f[ok], np.abs(z[ok]), **style)
    axes[2].semilogx(f[ok], -np.degrees(np.angle(z[ok])), **style)
    tip = _tip(resp)
    if tip is not None and len(axes) > 3:
        axes[3].loglog(f, np.abs(tip) * 1e6, **style)
        axes[4].semilogx(f, np.degrees(np.unwrap(np.angle(tip))), **style)


def impedance_plot(response, axes=None, measured=None):
    """Nyquist (-Im Z against Re Z, equal aspect) beside the Bode diagrams: |Z| [ohm], -phase(Z)
    [degrees], and, when the response has a tip channel, |tip / V| [um/V] and its phase [degrees]
    against frequency (log axes), as impedance spectroscopy and vibration work draw them.

    ``response``: a :class:`~pyactuator.solvers.frequency.FrequencyResponse` (or any object with
    ``frequency_Hz``, ``impedance_ohm`` and optionally ``tip_per_volt_m_V``), drawn as lines;
    ``measured``: an object of the same shape drawn as markers on top (e.g. a potentiostat
    record).  ``axes``: five axes in the order nyquist, |Z|, phase Z, |tip|, phase tip (three
    without a tip channel); created when None.  Returns the list of axes.
    """
    with_tip = _tip(response) is not None or (measured is not None and _tip(measured) is not None)
    axes = list(make_axes(with_tip) if axes is None else axes)
    label = "model" if measured is not None else f"{getattr(response, 'solver', 'model')}"
    cells = getattr(response, "cells", 0)
    if cells:
        label += f", N = {cells}"
    _draw(axes, response, {"color": "C0", "lw": 1.4}, label)
    if measured is not None:
        _draw(axes, measured, {"color": "0.2", "ls": "none", "marker": "o", "ms": 3.0, "mfc": "none"}, "measured")
    nyq = axes[0]
    _nyquist_view(nyq, [response] + ([measured] if measured is not None else []))
    _label_decades(nyq, response)
    nyq.set_xlabel("Re Z [ohm]")
    nyq.set_ylabel("-Im Z [ohm]")
    nyq.axhline(0.0, color="0.6", lw=0.6)
    nyq.legend(fontsize=8, loc="lower right")
    axes[1].set_ylabel("|Z| [ohm]")
    axes[2].set_ylabel("-phase Z [deg]")
    axes[1].set_title("Bode")
    if len(axes) > 3:
        axes[3].set_ylabel("|tip / V| [µm/V]")
        axes[4].set_ylabel("phase tip / V [deg]")
        _mark_modes(axes[3:], response)
    for ax in axes[1:]:
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[1:-1]:
        ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("frequency [Hz]")
    nyq.grid(True, alpha=0.3)
    return axes


def _nyquist_view(ax, responses) -> None:
    """Equal-aspect square window on the high-frequency part of the Nyquist curve.

    A blocking electrode's capacitive tail runs to -Im Z = 1 / (omega C) at the lowest frequency,
    which would squeeze the resistive features (series resistance, the 45-degree line of the
    electrodes' sheet resistance, a leakage arc) into a vertical line; the window is three
    times the spread of Re Z wide (at least 10 % of Re Z), as impedance software zooms."""
    z = np.concatenate([np.asarray(r.impedance_ohm, dtype=complex) for r in responses])
    z = z[np.isfinite(z)]
    if not z.size:
        return
    lo, hi = float(np.min(z.real)), float(np.max(z.real))
    top = float(np.max(-z.imag))
    width = max(3.0 * (hi - lo), 0.1 * max(abs(hi), abs(lo)), 1e-12)
    width = min(width, max(hi - lo, top, 1e-12) * 1.05)
    ax.set_xlim(lo - 0.08 * width, lo + 1.02 * width)
    ax.set_ylim(-0.08 * width, 1.02 * width)
    ax.set_aspect("equal", adjustable="box")
    clipped = top > 1.02 * width
    ax.set_title("Nyquist" + (f" (high-frequency part; -Im Z reaches {top:.3g} ohm)" if clipped else ""),
                 fontsize=10)


def _label_decades(ax, response) -> None:
    """Mark the points at whole decades of frequency on the Nyquist curve, as impedance plots do."""
    f = np.asarray(response.frequency_Hz, dtype=float)
    z = np.asarray(response.impedance_ohm, dtype=complex)
    ok = (f > 0) & np.isfinite(z)
    if not ok.any():
        return
    dec = np.log10(f[ok])
    near = np.abs(dec - np.round(dec)) < 1e-9
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    last = None
    for fk, zk in zip(f[ok][near], z[ok][near]):
        if x0 <= zk.real <= x1 and y0 <= -zk.imag <= y1:
            if last is not None and abs(zk - last) < 0.04 * (x1 - x0):
                continue                         # too close to the previous label to read
            last = zk
            ax.plot(zk.real, -zk.imag, "o", ms=3, color="C0")
            ax.annotate(f"{fk:g} Hz", (zk.real, -zk.imag), xytext=(5, 0), textcoords="offset points",
                        fontsize=7, color="0.3", va="center")


def _mark_modes(axes, response) -> None:
    """Dotted lines at the beam's natural frequencies (``info["mode_frequencies_Hz"]``) in range."""
    modes = np.asarray(getattr(response, "info", {}).get("mode_frequencies_Hz", ()), dtype=float)
    f = np.asarray(response.frequency_Hz, dtype=float)
    for k, fm in enumerate(modes):
        if f.min() <= fm <= f.max():
            for ax in axes:
                ax.axvline(fm, color="C3", ls=":", lw=1.0)
            axes[0].annotate(f"mode {k + 1}: {fm:.4g} Hz", (fm, 0.9 - 0.12 * k), xycoords=("data", "axes fraction"),
                             xytext=(-4, 0), textcoords="offset points", ha="right", fontsize=7, color="C3")
