"""Paper fig. 15 a-c: instantaneous efficiencies (electrochemical, mechanical, global).

eta_e = E_e,stored / E_e,injected, eta_m = E_m,stored / E_m,injected, eta_g = E_m,stored /
E_e,injected, energies since t = 0 (``pyactuator.energy``).  The 9375 um sample, +/-1.5 V,
0.1 Hz, N = 10, 20 s, sheet resistance 20 ohm/sq (assumed).  Both coupling readings are shown
for the global efficiency: the mesh-independent free curvature (default) and the literal
eq. 2.13, whose active moment is 6 dx / h = 28 times larger at N = 10 (mechanical energies 790x).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pyactuator.energy import PAPER_SHEET_RESISTANCE_OHM_SQ, paper_case, plot_efficiencies


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="demo-output", help="directory for the figure (default demo-output)")
    p.add_argument("--sheet-resistance", type=float, default=PAPER_SHEET_RESISTANCE_OHM_SQ, metavar="OHM_SQ",
                   help=f"assumed sheet resistance (default {PAPER_SHEET_RESISTANCE_OHM_SQ:g} ohm/sq)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sol, an = paper_case(args.sheet_resistance)
    _, lit = paper_case(args.sheet_resistance, coupling="paper")
    path = out / "fig15_efficiency.png"
    axes = plot_efficiencies(an)
    axes[2].plot(lit.t_s, 100 * lit.efficiency_global, "r:", label="literal eq. 2.13 coupling")
    axes[2].set_yscale("log")
    axes[2].set_ylim(1e-7, 1)
    axes[2].legend(fontsize=8)
    from pyactuator.plotting import save_figure

    save_figure(axes[0].figure, path)
    s, sl = an.summary()["efficiency"], lit.summary()["efficiency"]
    print(f"wrote {path}: maximum efficiencies electrochemical {100 * s['electrochemical']['max']:.3g} % "
          f"(at the end {100 * s['electrochemical']['final']:.3g} %; paper 7 %), mechanical "
          f"{100 * s['mechanical']['max']:.4g} % (paper 75 %), global {100 * s['global']['max']:.3g} % "
          f"(literal eq. 2.13: {100 * sl['global']['max']:.3g} %; paper 0.01 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
