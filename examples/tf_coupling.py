"""Both coupling readings side by side: the paper's modulated source (MSe) and the
energy-consistent transformer (TF, pyactuator.solvers.transformer), for the paper's case.

With the MSe the beam's power is not drawn from the electrical port: "stored mechanical" is the
strain energy of the total curvature, 1/2 E I kappa^2.  With the TF (modulus chosen so that the
charge acts on the beam exactly as the MSe does) the electrical side delivers what the beam
receives, and the free curvature causes no stress: a free beam stores (almost) no elastic
energy, what the coupling delivers goes into kinetic energy and damping -- the efficiencies
become true conversion ratios.  9375 um sample, +/-1.5 V square, 0.1 Hz, N = 10, 20 s, sheet
resistance 20 ohm/sq (assumed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pyactuator.analysis.energy import PAPER_SHEET_RESISTANCE_OHM_SQ, paper_case
from pyactuator.plotting import pyplot, save_figure


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="demo-output", help="directory for the figure (default demo-output)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {port: paper_case(PAPER_SHEET_RESISTANCE_OHM_SQ, port=port) for port in ("mse", "tf")}
    plt = pyplot()
    fig, ax = plt.subplots(2, 2, figsize=(12, 8), constrained_layout=True)
    for col, (port, (_sol, an)) in enumerate(runs.items()):
        m = an.mechanical
        a = ax[0, col]
        a.plot(an.t_s, 1e9 * m.injected_J, "b", label="injected (coupling port)")
        a.plot(an.t_s, 1e9 * m.stored_J, "g", label="stored")
        a.plot(an.t_s, 1e9 * m.dissipated_J, "r", label="dissipated (damping)")
        if port == "tf":
            a.plot(an.t_s, 1e9 * an.electrical.transferred_J, "m--", label="drawn from the electrical side")
        a.set(title=f"{port.upper()}: mechanical energies", xlabel="time [s]", ylabel="energy [nJ]")
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    for port, (_sol, an) in runs.items():
        ax[1, 0].semilogy(an.t_s, 100 * np.abs(an.efficiency_global), label=f"{port.upper()}: E_m,st / E_e,in")
        ax[1, 0].semilogy(an.t_s, 100 * np.abs(an.efficiency_conversion), "--",
                          label=f"{port.upper()}: E_m,in / E_e,in")
    ax[1, 0].set(title="global and conversion efficiencies", xlabel="time [s]", ylabel="[%]", ylim=(1e-9, 1e-2))
    ax[1, 0].legend(fontsize=8)
    ax[1, 0].grid(alpha=0.3)
    (s_mse, a_mse), (s_tf, a_tf) = runs["mse"], runs["tf"]
    ax[1, 1].plot(s_mse.t_s, 1e3 * (s_tf.current_A - s_mse.current_A) * 1e6, "k")
    ax[1, 1].set(title="back-coupling: clamp current TF - MSe", xlabel="time [s]", ylabel="difference [nA]")
    ax[1, 1].grid(alpha=0.3)
    fig.suptitle("modulated source (the paper) vs energy-consistent transformer coupling", fontsize=10)
    path = save_figure(fig, out / "tf_coupling.png")
    print(f"wrote {path}")
    print(f"{'':34s}{'MSe (paper)':>14s}{'TF':>14s}")
    rows = [
        ("electrical injected [mJ]", lambda a: 1e3 * a.electrical.injected_J[-1]),
        ("electrical dissipated [mJ]", lambda a: 1e3 * a.electrical.dissipated_J[-1]),
        ("drawn by the coupling [nJ]", lambda a: 1e9 * a.electrical.transferred_J[-1]),
        ("mechanical injected [nJ]", lambda a: 1e9 * a.mechanical.injected_J[-1]),
        ("mechanical stored, max [nJ]", lambda a: 1e9 * a.mechanical.stored_J.max()),
        ("mechanical dissipated [nJ]", lambda a: 1e9 * a.mechanical.dissipated_J[-1]),
        ("max global efficiency [%]", lambda a: 100 * np.nanmax(a.efficiency_global)),
        ("max conversion efficiency [%]", lambda a: 100 * np.nanmax(a.efficiency_conversion)),
        ("balance across domains (rel.)", lambda a: a.balance.get("total", a.balance["electrical"])["relative"]),
    ]
    for name, fn in rows:
        print(f"{name:34s}{fn(a_mse):14.5g}{fn(a_tf):14.5g}")
    dI = np.max(np.abs(s_tf.current_A - s_mse.current_A)) / np.max(np.abs(s_mse.current_A))
    tip_mse = s_mse.tip_displacement_m
    d_tip = np.max(np.abs(s_tf.tip_displacement_m - tip_mse)) / np.max(np.abs(tip_mse))
    print(f"the back-coupling changes the clamp current by {dI:.2g} (relative) and the tip displacement by "
          f"{d_tip:.2g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
