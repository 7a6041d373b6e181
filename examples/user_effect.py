"""A user-defined physical effect in one file, without touching pyactuator.

Importing this file registers ``clamp_parasitic``; then ``ActuatorModel(params,
effects=["clamp_parasitic"])`` works with every solver.  Run it to compare both backends:
``python examples/user_effect.py [--out DIR]`` (writes one result CSV per solver).
"""

import sys

import pyactuator as pa
from pyactuator.model.effects import Effect, EffectParameter, register


@register
class ClampParasitic(Effect):
    """Parasitic double layer of the gold clamp pads wetted by the ionic liquid.

    A branch R_p + C_p straight across the drive (clamp to the other electrode) whose charge
    does not bend the beam (``strain=False``): after each switch an extra current
    (dV / R_p) exp(-t / (R_p C_p)) and no displacement.
    """

    name = "clamp_parasitic"
    parameters = (
        EffectParameter("parasitic_resistance_ohm", 1000.0, 1e-2, 1e7, "R_p of the clamp branch [ohm]"),
        EffectParameter("parasitic_capacitance_F", 2e-5, 1e-10, 1e-2, "C_p of the clamp branch [F]"),
    )
    signature = "a fast extra current spike after each switch (time constant R_p C_p), no displacement"

    def modify_circuit(self, circuit, params):
        v = self.values(params)
        circuit.add_resistor("Rp", "clamp", "p", v["parasitic_resistance_ohm"])
        circuit.add_capacitor("Cp", "p", v["parasitic_capacitance_F"], strain=False)


def main(argv=None) -> int:
    from _common import out_dir

    out = out_dir(argv, "the user effect clamp_parasitic in both solvers")
    params, wave = pa.preset("paper-9375x2000x200"), pa.SquareWave(1.5, 0.1)
    for solver in ("native", "ngspice"):
        sol = pa.Simulation(params, solver=solver, effects=["clamp_parasitic"]).solve(wave, 10.0, 1e-3)
        sol.to_csv(out / f"user_effect_{solver}.csv")
        print(f"{solver:8s} peak current {sol.current_A.max() * 1e3:.4f} mA, "
              f"peak tip {sol.tip_displacement_m.max() * 1e6:.3f} um")
    return 0


if __name__ == "__main__":
    sys.exit(main())
