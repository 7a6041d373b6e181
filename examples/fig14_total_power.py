"""Paper fig. 14 a-d: total injected, stored and dissipated powers and energies per domain.

The 9375 um sample, +/-1.5 V square at 0.1 Hz, N = 10, 20 s; sheet resistance 20 ohm/sq
(assumed: the paper never gives it).  Prints the numbers the paper quotes: the total stored
power right after the switch at 5 s (paper -2.8 mW) and when it is positive again (paper 6.3 s).
"""

from __future__ import annotations

import sys

import numpy as np
from _common import energy_example_args

from pyactuator.analysis.paper import paper_case
from pyactuator.plotting import save_figure
from pyactuator.plotting.energy import total_powers_plot


def main(argv=None) -> int:
    out, sheet = energy_example_args(argv, __doc__.splitlines()[0])
    sol, an = paper_case(sheet)
    path = out / "fig14_total_power.png"
    save_figure(total_powers_plot(an)[0, 0].figure, path)
    t, e = an.t_s, an.electrical
    after = (t > 5.0) & (t < 5.5)
    back = t[(t > 5.0) & (e.stored_W > 0)][0]
    print(f"wrote {path}: total stored power after the 5 s switch {np.min(e.stored_W[after]) * 1e3:.3f} mW "
          f"(paper -2.8 mW), positive again at {back:.3f} s (paper 6.3 s); over 20 s the electrical domain "
          f"took {e.injected_J[-1] * 1e3:.3f} mJ and dissipated {e.dissipated_J[-1] * 1e3:.3f} mJ, the beam "
          f"dissipated {an.mechanical.dissipated_J[-1] * 1e9:.3g} nJ; balance residuals "
          f"{an.balance['electrical']['relative']:.1e} (electrical), "
          f"{an.balance['mechanical']['relative']:.1e} (mechanical)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
