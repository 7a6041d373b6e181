"""Paper fig. 13 a-f: power maps over x and t for the 9375 um sample, +/-1.5 V, 0.1 Hz, N = 10, 20 s.

(a) injected electrical power along the electrodes P_i = u i, (b) injected mechanical power (the
coupling source's work on the beam), (c) stored electrochemical, (d) stored mechanical,
(e) dissipated electrochemical, (f) dissipated mechanical -- per cell (electrical) or beam node
(mechanical), in W, not per unit length.

Assumption: the electrodes' sheet resistance, which the paper never gives, is 20 ohm/sq
(``pyactuator.analysis.paper.PAPER_SHEET_RESISTANCE_OHM_SQ``).  With 0 ohm/sq every cell sees the clamp
voltage: the maps (a), (c), (e) become uniform along x and (a) is V i_clamp everywhere.
"""

from __future__ import annotations

import sys

from _common import energy_example_args

from pyactuator.analysis.paper import paper_case
from pyactuator.plotting import save_figure
from pyactuator.plotting.energy import power_maps_plot


def main(argv=None) -> int:
    out, sheet = energy_example_args(argv, __doc__.splitlines()[0])
    sol, an = paper_case(sheet)
    path = out / "fig13_power_maps.png"
    save_figure(power_maps_plot(an)[0, 0].figure, path)
    ce = an.summary()["cell_extremes"]
    st, di = ce["electrical_stored_min"], ce["electrical_dissipated_max"]
    print(f"wrote {path}: per cell, stored electrochemical power min {st['value_W'] * 1e3:.3f} mW "
          f"(x = {st['x_m'] * 1e3:.2f} mm, t = {st['t_s']:.4g} s; paper -1.11 mW), dissipated max "
          f"{di['value_W'] * 1e3:.3f} mW (x = {di['x_m'] * 1e3:.2f} mm, t = {di['t_s']:.4g} s; paper 3.27 mW); "
          f"sheet resistance {sheet:g} ohm/sq (assumed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
