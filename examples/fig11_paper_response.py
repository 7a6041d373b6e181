"""Paper fig. 11 a-d: the 9375 x 2000 x 200 um sample under +/-1.5 V, 0.1 Hz, N = 10.

(a) current along the length i(x, t), (b) clamp current, (c) displacement along the length
v(x, t), (d) tip displacement.

Assumptions, because the paper does not give everything:
* the electrodes' sheet resistance is never given, yet fig. 11a depends on it: 20 ohm/sq is
  assumed here (with 0 ohm/sq, as Table 1 was measured, every cell takes the same current);
* the coupling is the mesh-independent free curvature (docs/formats.md); the literal eq. 2.13 gives a
  tip displacement 6 dx / h = 28 times larger at N = 10 and is drawn for comparison in (d).
"""

from __future__ import annotations

import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.plotting import pyplot, save_figure

SHEET_OHM_SQ = 20.0  # assumption: not given in the paper


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    params = pa.preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=SHEET_OHM_SQ)
    wave = pa.SquareWave(1.5, 0.1)
    sol = pa.Simulation(params, cells=10).solve(wave, duration_s=20.0, step_s=1e-3, fields=True)
    flat = pa.Simulation(pa.preset("paper-9375x2000x200"), cells=10).solve(wave, duration_s=20.0, step_s=1e-3)
    literal = pa.Simulation(params, cells=10, coupling="paper").solve(wave, duration_s=20.0, step_s=1e-3)
    plt = pyplot()
    fig, ax = plt.subplots(2, 2, figsize=(12, 8), constrained_layout=True)
    t = sol.t_s
    for k in range(0, 10, 2):
        ax[0, 0].plot(t, sol.i_A[k] * 1e3, label=f"x = {sol.x_cells_m[k] * 1e3:.2f} mm")
    ax[0, 0].set(title=f"(a) current along the length (sheet {SHEET_OHM_SQ:g} ohm/sq, assumed)",
                 xlabel="time [s]", ylabel="i(x, t) [mA]")
    ax[0, 0].legend(fontsize=8)
    ax[0, 1].plot(t, sol.current_A * 1e3, label=f"sheet {SHEET_OHM_SQ:g} ohm/sq")
    ax[0, 1].plot(t, flat.current_A * 1e3, "--", label="sheet 0 ohm/sq (single RC, eq. 3.1)")
    ax[0, 1].set(title="(b) clamp current i(0, t)", xlabel="time [s]", ylabel="current [mA]")
    ax[0, 1].legend(fontsize=8)
    for j in range(2, 11, 2):
        ax[1, 0].plot(t, sol.v_m[j] * 1e6, label=f"x = {sol.x_nodes_m[j] * 1e3:.2f} mm")
    ax[1, 0].set(title="(c) displacement along the length v(x, t)", xlabel="time [s]", ylabel="v [µm]")
    ax[1, 0].legend(fontsize=8)
    ax[1, 1].plot(t, sol.tip_displacement_m * 1e6, label="free-curvature coupling (default)")
    ax[1, 1].plot(t, literal.tip_displacement_m * 1e6 / 28.125, ":",
                  label="literal eq. 2.13 / 28.1 (it is 28x larger at N = 10)")
    ax[1, 1].set(title="(d) tip displacement v(L, t)", xlabel="time [s]", ylabel="v(L) [µm]")
    ax[1, 1].legend(fontsize=8)
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle("paper fig. 11: 9375 x 2000 x 200 um, +/-1.5 V square, 0.1 Hz, N = 10")
    path = save_figure(fig, out / "fig11_paper_response.png")
    ratio = np.max(np.abs(literal.tip_displacement_m)) / np.max(np.abs(sol.tip_displacement_m))
    print(f"wrote {path}: peak clamp current {np.abs(sol.current_A).max() * 1e3:.2f} mA "
          f"(sheet 0: {np.abs(flat.current_A).max() * 1e3:.2f} mA), tip {sol.tip_displacement_m.max() * 1e6:.1f} um, "
          f"literal coupling / default = {ratio:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
