"""Bench method of paper section 3.3 (eqs. 3.2-3.3): the strain-to-charge ratio alpha.

Synthetic bench data (the paper's sample, +/-1.5 V at 0.1 Hz, 30 s at 100 Hz, noise 10 uA and
0.5 um): the current is integrated to the charge density Q / (L w h), the tip displacement
turned into the bending strain h v / (L^2 + v^2) (eq. 3.3 as a fraction), and alpha taken peak
to peak over every half period.  Both strain readings are shown: eq. 3.3 ("arc") and the
small-deflection h v / L^2 ("linear"), which matches the package's linear beam exactly.
"""

from __future__ import annotations

import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.inference.identify import identify_coupling
from pyactuator.io.measurement import Measurement, read_measurement, with_noise
from pyactuator.plotting import save_figure
from pyactuator.plotting.identify import plot_coupling


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    paper = pa.preset("paper-9375x2000x200")
    t = np.arange(0.0, 30.0 + 1e-9, 0.01)
    sol = pa.Simulation(paper, cells=10).solve(pa.SquareWave(1.5, 0.1), t_s=t, fields=False)
    csv = out / "coupling.csv"
    with_noise(Measurement.from_solution(sol), current_A=1e-5, displacement_m=5e-7, seed=3).to_csv(csv)
    meas = read_measurement(csv)
    true = paper.coupling.strain_to_charge_m3_C
    for strain in ("arc", "linear"):
        res = identify_coupling(meas, paper, strain=strain)
        print(res.summary())
        print(f"  true alpha = {true:g} m^3/C: recovered {res.alpha_m3_C:.5g} "
              f"({(res.alpha_m3_C - true) / res.alpha_uncertainty_m3_C:+.2f} sigma)\n")
    res = identify_coupling(meas, paper)
    save_figure(plot_coupling(res)[0].figure, out / "coupling.png")
    (out / "coupling.json").write_text(__import__("json").dumps(res.to_dict(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
