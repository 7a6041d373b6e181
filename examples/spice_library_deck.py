"""The actuator as a SPICE library element: write actuator.lib (.subckt IPA clamp ret tip) and a
deck that drives it from a 1 V pulse through a 20 ohm resistor, run the deck with `ngspice -b`,
and compare clamp current and tip (V(tip), 1 V = 1 um) with the native solver, in which the
resistor is the contact resistance.  9375 um sample, N = 10 (docs/netlist.md shows both files).

Writes actuator.lib, library_deck.cir, library_deck.out.txt and spice_library_deck.png.
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.model.actuator import ActuatorModel
from pyactuator.plotting import pyplot, save_figure
from pyactuator.spice.library import PulseSource, library_deck, library_text
from pyactuator.spice.netlist import write_netlist

R_SERIES_OHM = 20.0
PULSE = PulseSource(v1_V=0.0, v2_V=1.0, delay_s=1e-3, rise_s=1e-3, fall_s=1e-3, width_s=20e-3)
DURATION_S, MAX_STEP_S = 0.06, 1e-5


def native(params, t_s):
    """Clamp current [A] and tip [um] of the native solver with the series resistor as contact resistance."""
    model = ActuatorModel(params.with_effect_parameters("contact_resistance", contact_resistance_ohm=R_SERIES_OHM),
                          ("contact_resistance",))
    sol = pa.Simulation(model, 10, "native").solve(pa.PiecewiseLinear(*PULSE.corners()), t_s=t_s)
    return sol.current_A, 1e6 * sol.tip_displacement_m


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    params = pa.preset("paper-9375x2000x200")
    disc = ActuatorModel(params).discretise(10)
    write_netlist(out / "actuator.lib", library_text(disc, "IPA"))
    write_netlist(out / "library_deck.cir", library_deck("actuator.lib", "IPA", PULSE, R_SERIES_OHM, DURATION_S,
                                                         MAX_STEP_S, output_name="library_deck.out.txt"))
    print(f"wrote {out / 'actuator.lib'} and {out / 'library_deck.cir'}")
    if shutil.which("ngspice") is None:
        print("ngspice is not installed (make ngspice): the deck was not run")
        return 0
    proc = subprocess.run(["ngspice", "-b", "library_deck.cir"], cwd=out, capture_output=True, text=True, timeout=120)
    if proc.returncode != 0:
        print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
        return 1
    t, i_sp, tip_sp = np.loadtxt(out / "library_deck.out.txt", skiprows=1).T
    i_nat, tip_nat = native(params, t)
    ei = np.abs(i_sp - i_nat).max() / np.abs(i_nat).max()
    et = np.abs(tip_sp - tip_nat).max() / np.abs(tip_nat).max()
    print(f"ngspice library deck vs native: clamp current {ei:.2g} of its peak, tip {et:.2g} of its peak")
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    ax[0].plot(1e3 * t, 1e3 * i_nat, "k", lw=3, alpha=0.3, label="native solver")
    ax[0].plot(1e3 * t, 1e3 * i_sp, "b", lw=1, label="ngspice, library element")
    ax[0].set_ylabel("clamp current [mA]")
    ax[0].legend()
    ax[1].plot(1e3 * t, tip_nat, "k", lw=3, alpha=0.3, label="native solver")
    ax[1].plot(1e3 * t, tip_sp, "r", lw=1, label="ngspice V(tip) [1 V = 1 µm]")
    ax[1].set_ylabel("tip displacement [µm]")
    ax[1].set_xlabel("time [ms]")
    ax[1].legend()
    fig.suptitle(f"IPA library element, 1 V pulse through {R_SERIES_OHM:g} ohm: errors {ei:.1g} (current), "
                 f"{et:.1g} (tip) of peak")
    save_figure(fig, out / "spice_library_deck.png")
    print(f"wrote {out / 'spice_library_deck.png'}")
    return 0 if max(ei, et) < 1e-3 else 1


if __name__ == "__main__":
    sys.exit(main())
