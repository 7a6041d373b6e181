"""Bench method of paper section 3.2 (eq. 3.1): R and C from the current under a square voltage.

Synthetic bench data: the paper's 9375 x 2000 x 200 um sample (Table 1: 645 ohm, 2.09 mF),
sheet resistance removed by the gold clamp as in the paper, driven by +/-1.5 V at 0.1 Hz for
30 s and sampled at 100 Hz, with 10 uA of current noise.  A second sample has a leakage
resistance of 20 kohm (the current no longer returns to zero).  Each record is written as a
measurement CSV, read back and identified; the plot shows the exponential fits.
"""

from __future__ import annotations

import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.inference.identify import identify_rc
from pyactuator.io.measurement import Measurement, read_measurement, with_noise
from pyactuator.plotting import save_figure
from pyactuator.plotting.identify import plot_rc


def bench_record(params, seed: int) -> Measurement:
    """+/-1.5 V, 0.1 Hz square, 30 s at 100 Hz, native solver, 10 uA / 0.5 um noise."""
    t = np.arange(0.0, 30.0 + 1e-9, 0.01)
    sol = pa.Simulation(params, cells=10).solve(pa.SquareWave(1.5, 0.1), t_s=t, fields=False)
    return with_noise(Measurement.from_solution(sol), current_A=1e-5, displacement_m=5e-7, seed=seed)


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    paper = pa.preset("paper-9375x2000x200")
    cases = [("clamped", paper, 1), ("leaky", paper.replace(leakage_resistance_ohm=2e4), 2)]
    for name, params, seed in cases:
        csv = out / f"rc_{name}.csv"
        bench_record(params, seed).to_csv(csv)
        res = identify_rc(read_measurement(csv))
        print(res.summary())
        e = params.electrochemical
        print(f"  true: R = {e.through_resistance_ohm:g} ohm, C = {e.capacitance_F * 1e3:g} mF, "
              f"R_cc = {e.leakage_resistance_ohm:g} ohm\n")
        save_figure(plot_rc(res)[0].figure, out / f"rc_{name}.png")
        (out / f"rc_{name}.json").write_text(__import__("json").dumps(res.to_dict(), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
