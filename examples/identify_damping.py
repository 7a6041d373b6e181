"""Bench method of paper section 3.4 (eqs. 3.6-3.7): damping from a free decay of the tip.

Two synthetic laser records (10 kHz, 0.5 um noise) of the paper's sample (xi = 0.38 N s/m^2,
gamma = xi / (2 rho A) = 297 1/s):

* release: the beam let go from the static deflection under a 100 uN tip load (the exact modal
  solution of the finite-difference beam, all modes);
* pulse: the native solver driven by a 2 ms, 2 V voltage pulse, the beam ringing about a
  slowly drifting equilibrium (the charge relaxes with R C = 1.35 s).

gamma is fitted with eq. 3.6 (damped cosine, linear baseline) and with ln|peak| over the peaks
(eq. 3.7); xi = 2 rho A gamma.

What the two records teach: every mode of the beam decays at the same gamma, but a one-mode
fit of eq. 3.6 sees the higher modes as structure.  After a tip-load release the second mode
carries 2.5 % of the tip amplitude and the bias is a few tenths of a per cent; the uniform
active curvature of a voltage pulse acts like a tip moment, puts 8 % in the second mode and
biases gamma low by a few per cent.  Excite the first mode (release from a tip load, or a
shaker at the first resonance as in the paper) for this measurement.
"""

from __future__ import annotations

import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.inference.identify import identify_damping, simulate_release
from pyactuator.io.measurement import Measurement, read_measurement, with_noise
from pyactuator.plotting import save_figure
from pyactuator.plotting.identify import plot_damping


def pulse_record(params, t: np.ndarray) -> Measurement:
    wave = pa.PiecewiseLinear(np.array([0.0, 1e-5, 2e-3, 2e-3 + 1e-5, 1.0]), np.array([0.0, 2.0, 2.0, 0.0, 0.0]))
    sol = pa.Simulation(params, cells=10).solve(wave, t_s=t, fields=False)
    m = Measurement.from_solution(sol)
    return Measurement(m.t_s, None, None, m.tip_displacement_m, meta=m.meta)


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    paper = pa.preset("paper-9375x2000x200")
    g, mech = paper.geometry, paper.mechanical
    gamma = mech.damping_N_s_m2 / (2 * mech.density_kg_m3 * g.cross_section_m2)
    t = np.arange(0.0, 0.06, 1e-4)
    records = {
        "release": with_noise(simulate_release(paper, t, tip_force_N=1e-4), displacement_m=5e-7, seed=4),
        "pulse": with_noise(pulse_record(paper, t), displacement_m=2e-9, seed=5),
    }
    for name, rec in records.items():
        csv = out / f"decay_{name}.csv"
        rec.to_csv(csv)
        meas = read_measurement(csv, require_voltage=False)
        start = 2e-3 if name == "pulse" else None      # the decay starts when the pulse ends
        res = identify_damping(meas, paper, start_s=start)
        print(res.summary())
        print(f"  true: gamma = {gamma:.5g} 1/s, xi = {mech.damping_N_s_m2:g} N s/m^2; recovered xi "
              f"{res.damping_N_s_m2:.4g} "
              f"({(res.damping_N_s_m2 - mech.damping_N_s_m2) / res.damping_uncertainty_N_s_m2:+.2f} sigma)\n")
        save_figure(plot_damping(res)[0].figure, out / f"decay_{name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
