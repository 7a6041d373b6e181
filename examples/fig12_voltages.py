"""Paper fig. 12: the 6400 um sample at +/-0.56, 1.22, 1.47, 2.06 V square, 0.05 Hz.

Top: clamp current for each voltage; bottom: maximum tip displacement against voltage.
The paper gives only the length of this sample: the preset paper-6400x2000x200 assumes the
first sample's width and thickness and scales R and C with the electrode area. The model is
linear, so the peak displacement is proportional to the voltage (the paper's measured points
are not available to this package, so only the simulation is drawn).
"""

from __future__ import annotations

import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.plotting import pyplot, save_figure

VOLTAGES = (0.56, 1.22, 1.47, 2.06)


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    sim = pa.Simulation(pa.preset("paper-6400x2000x200"), cells=10)
    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 8), constrained_layout=True)
    peaks = []
    for v in VOLTAGES:
        sol = sim.solve(pa.SquareWave(v, 0.05), duration_s=40.0, step_s=2e-3)
        top.plot(sol.t_s, sol.current_A * 1e3, label=f"+/-{v:g} V")
        peaks.append(np.max(np.abs(sol.tip_displacement_m)))
    top.set(xlabel="time [s]", ylabel="clamp current [mA]",
            title="6400 x 2000 x 200 um (assumed width, thickness), 0.05 Hz")
    top.legend()
    bottom.plot(VOLTAGES, np.array(peaks) * 1e6, "o-")
    bottom.set(xlabel="drive amplitude [V]", ylabel="max tip displacement [µm]")
    for a in (top, bottom):
        a.grid(alpha=0.3)
    path = save_figure(fig, out / "fig12_voltages.png")
    peaks_text = ", ".join(f"{v:g} V -> {p * 1e6:.1f} um" for v, p in zip(VOLTAGES, peaks))
    print(f"wrote {path}: max tip displacement {peaks_text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
