"""A tour of the built-in physical effects on the paper's 9375 x 2000 x 200 um sample.

Each effect, with its default parameters, is switched on alone and driven like the paper
(+/-1.5 V square at 0.1 Hz, 10 cells): one row per effect shows the clamp current and the
tip displacement against the baseline, and their difference in % of the baseline peak
(timoshenko and large_deflection are tiny at this drive, so only the difference shows
them).  A last row sweeps the amplitude (the paper's fig. 12 voltages) to show the two
non-linear effects: the plateau charge of nonlinear_capacitance grows faster than the
drive, the tip of large_deflection slower (with a 20x stronger coupling to make it visible).

Usage: ``python examples/effects_tour.py [--out DIR]`` writes ``DIR/effects_tour.png``
(default directory ``demo-output``) and prints one line per effect: peak current, peak tip
displacement, and the largest change of each.
"""

from __future__ import annotations

import sys

import numpy as np

import pyactuator as pa
from pyactuator.model.effects import registry
from pyactuator.plotting import pyplot, save_figure

BUILTIN = ("leakage", "surface_resistance", "contact_resistance", "ion_diffusion",
           "nonlinear_capacitance", "strain_lag", "timoshenko", "large_deflection")


def run(params, effects=(), wave=None, duration_s=20.0):
    wave = wave or pa.SquareWave(1.5, 0.1)
    return pa.Simulation(params, effects=effects).solve(wave, duration_s, 1e-3, fields=False)


def main(argv=None) -> int:
    from _common import out_dir

    path = out_dir(argv, "tour of the built-in physical effects") / "effects_tour.png"
    params = pa.preset("paper-9375x2000x200")
    base = run(params)
    plt = pyplot()
    fig, axes = plt.subplots(len(BUILTIN) + 1, 3, figsize=(13, 2.2 * (len(BUILTIN) + 1)))
    t = base.t_s
    print(f"{'effect':22s} {'peak i [mA]':>11s} {'max change':>10s} {'peak tip [um]':>13s} {'max change':>10s}")
    print(f"{'(baseline)':22s} {base.current_A.max() * 1e3:11.4f} {'':>10s} "
          f"{base.tip_displacement_m.max() * 1e6:13.3f}")
    for row, name in zip(axes, BUILTIN):
        sol = run(params, [name])
        di = (sol.current_A - base.current_A) / np.abs(base.current_A).max() * 100
        dv = (sol.tip_displacement_m - base.tip_displacement_m) / np.abs(base.tip_displacement_m).max() * 100
        row[0].plot(t, base.current_A * 1e3, color="0.6", label="baseline")
        row[0].plot(t, sol.current_A * 1e3, label=name)
        row[1].plot(t, base.tip_displacement_m * 1e6, color="0.6")
        row[1].plot(t, sol.tip_displacement_m * 1e6)
        row[2].plot(t, di, label="current")
        row[2].plot(t, dv, label="tip")
        row[0].legend(loc="upper right", fontsize=7)
        row[0].set_ylabel("i [mA]")
        row[1].set_ylabel("tip [µm]")
        row[2].set_ylabel("change [% of peak]")
        row[1].set_title(registry()[name].signature, fontsize=7)
        print(f"{name:22s} {sol.current_A.max() * 1e3:11.4f} {np.abs(di).max():9.5f}% "
              f"{sol.tip_displacement_m.max() * 1e6:13.3f} {np.abs(dv).max():9.5f}%")
    row[2].legend(loc="upper right", fontsize=7)
    # amplitude sweep: the two non-linear effects
    amps = np.array([0.56, 1.22, 1.47, 2.06])
    strong = params.replace(strain_to_charge_m3_C=20 * params.coupling.strain_to_charge_m3_C)
    last = axes[-1]
    q = {e: [] for e in ("baseline", "nonlinear_capacitance")}
    tip = {e: [] for e in ("baseline", "large_deflection")}
    for a in amps:
        step = pa.StepWave(a)
        for e in q:
            s = pa.Simulation(params, effects=() if e == "baseline" else [e]).solve(step, 30.0, 1e-2)
            q[e].append(s.q_C[:, -1].sum())
        for e in tip:
            s = pa.Simulation(strong, effects=() if e == "baseline" else [e]).solve(step, 30.0, 1e-2)
            tip[e].append(s.tip_displacement_m[-1])
    for e, vals in q.items():
        last[0].plot(amps, np.array(vals) * 1e3, "o-", label=e)
    last[0].set_xlabel("step amplitude [V]")
    last[0].set_ylabel("plateau charge [mC]")
    last[0].legend(fontsize=7)
    for e, vals in tip.items():
        last[1].plot(amps, np.array(vals) * 1e3, "o-", label=e)
    last[1].set_xlabel("step amplitude [V]")
    last[1].set_ylabel("tip [mm], 20x coupling")
    last[1].legend(fontsize=7)
    last[2].plot(amps, np.array(q["nonlinear_capacitance"]) / np.array(q["baseline"]), "o-", label="charge ratio")
    last[2].plot(amps, np.array(tip["large_deflection"]) / np.array(tip["baseline"]), "s-", label="tip ratio")
    last[2].set_xlabel("step amplitude [V]")
    last[2].set_ylabel("effect / baseline")
    last[2].legend(fontsize=7)
    for ax in axes[:-1, :].ravel():
        ax.set_xlabel("time [s]")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
    fig.suptitle("pyactuator effects, paper sample, +/-1.5 V square at 0.1 Hz (defaults of each effect)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    save_figure(fig, path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
