"""Paper fig. 15 a-c: instantaneous efficiencies (electrochemical, mechanical, global).

eta_e = E_e,stored / E_e,injected, eta_m = E_m,stored / E_m,injected, eta_g = E_m,stored /
E_e,injected, energies since t = 0 (``pyactuator.analysis.power``).  The 9375 um sample, +/-1.5 V,
0.1 Hz, N = 10, 20 s, sheet resistance 20 ohm/sq (assumed).  Both coupling readings are shown
for the global efficiency: the mesh-independent free curvature (default) and the literal
eq. 2.13, whose active moment is 6 dx / h = 28 times larger at N = 10 (mechanical energies 790x).
"""

from __future__ import annotations

import sys

from _common import energy_example_args

from pyactuator.analysis.paper import paper_case
from pyactuator.plotting import save_figure
from pyactuator.plotting.energy import efficiencies_plot


def main(argv=None) -> int:
    out, sheet = energy_example_args(argv, __doc__.splitlines()[0])
    sol, an = paper_case(sheet)
    _, lit = paper_case(sheet, coupling="paper")
    path = out / "fig15_efficiency.png"
    axes = efficiencies_plot(an)
    axes[2].plot(lit.t_s, 100 * lit.efficiency_global, "r:", label="literal eq. 2.13 coupling")
    axes[2].set_yscale("log")
    axes[2].set_ylim(1e-7, 1)
    axes[2].legend(fontsize=8)
    save_figure(axes[0].figure, path)
    s, sl = an.summary()["efficiency"], lit.summary()["efficiency"]
    print(f"wrote {path}: maximum efficiencies electrochemical {100 * s['electrochemical']['max']:.3g} % "
          f"(at the end {100 * s['electrochemical']['final']:.3g} %; paper 7 %), mechanical "
          f"{100 * s['mechanical']['max']:.4g} % (paper 75 %), global {100 * s['global']['max']:.3g} % "
          f"(literal eq. 2.13: {100 * sl['global']['max']:.3g} %; paper 0.01 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
