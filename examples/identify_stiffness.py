"""Bench method of paper section 3.4 (eqs. 3.4-3.5): stiffness and Young's modulus (flexure test).

Synthetic FemtoTools-like ramp: the probe pushes the tip 100 um in 10 um steps; the force is
F = k v with k = 3 E I / L^3 (E = 200 MPa, the paper's sample) plus 0.2 uN of noise, written
in the bench's units (um, mN) and read back.  A second ramp goes beyond the linear range
(a stiffening of 30 % at 100 um) to show the linearity check.
"""

from __future__ import annotations

import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.inference.identify import identify_stiffness
from pyactuator.io.measurement import read_force_displacement
from pyactuator.plotting import save_figure
from pyactuator.plotting.identify import plot_stiffness


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    paper = pa.preset("paper-9375x2000x200")
    g = paper.geometry
    k = 3 * paper.mechanical.young_modulus_Pa * g.second_moment_m4 / g.length_m**3
    rng = np.random.default_rng(7)
    x = np.arange(1, 11) * 10e-6
    for name, stiffening in (("linear", 0.0), ("beyond_linear", 0.3)):
        F = k * x * (1 + stiffening * x / x.max()) + rng.normal(0, 0.2e-6, x.size)
        csv = out / f"flexure_{name}.csv"
        csv.write_text("# probe = FemtoTools FT-S (synthetic)\ndisplacement_um,force_mN\n"
                       + "".join(f"{a * 1e6!r},{b * 1e3!r}\n" for a, b in zip(x.tolist(), F.tolist())))
        res = identify_stiffness(read_force_displacement(csv), geometry=paper)
        print(res.summary())
        print(f"  true: k = {k:.5g} N/m, E = {paper.mechanical.young_modulus_Pa / 1e6:g} MPa\n")
        save_figure(plot_stiffness(res)[0].figure, out / f"flexure_{name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
