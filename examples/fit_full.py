"""Full-model fit (pyactuator.inference.fit): R, C and alpha fitted jointly to two bench records.

Synthetic bench data from the paper's sample (645 ohm, 2.09 mF, 4.56e-10 m^3/C): +/-1.5 V at
0.1 Hz for 30 s and +/-0.56 V at 0.05 Hz for 40 s, both sampled at 100 Hz (the drive is read
back as the measured voltage, linear between samples), with 10 uA and 0.5 um of noise.  The
fit starts from a wrong guess, prints fitted-vs-true values with standard uncertainties and
correlations, writes the fitted TOML (usable by `pyactuator simulate --params`) and plots the
model against the data with residuals.  A second fit asks for E and xi from the same
quasi-static data and gets the identifiability warning it deserves.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from _common import out_dir

import pyactuator as pa
from pyactuator.inference.fit import fit_model
from pyactuator.io.measurement import Measurement, read_measurement, with_noise
from pyactuator.plotting import save_figure
from pyactuator.plotting.fit import fit_plot

FREE = ["through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C"]


def bench_record(params, amplitude_V: float, frequency_Hz: float, duration_s: float, seed: int) -> Measurement:
    t = np.arange(0.0, duration_s + 1e-9, 0.01)
    drive = pa.PiecewiseLinear(t, pa.SquareWave(amplitude_V, frequency_Hz)(t))   # as a DAQ records it
    sol = pa.Simulation(params, cells=10).solve(drive, t_s=t, fields=False)
    return with_noise(Measurement.from_solution(sol), current_A=1e-5, displacement_m=5e-7, seed=seed)


def main(argv=None) -> int:
    out = out_dir(argv, __doc__.splitlines()[0])
    truth = pa.preset("paper-9375x2000x200")
    files = []
    for k, (amp, freq, dur) in enumerate([(1.5, 0.1, 30.0), (0.56, 0.05, 40.0)]):
        path = out / f"fit_data_{k}.csv"
        bench_record(truth, amp, freq, dur, seed=10 + k).to_csv(path)
        files.append(path)
    meas = [read_measurement(p) for p in files]
    start = pa.ActuatorModel(truth.replace(through_resistance_ohm=1000.0, capacitance_F=1.2e-3,
                                           strain_to_charge_m3_C=8e-10, name="start-guess"))
    res = fit_model(meas, start, FREE, cells=10)
    print(res.summary())
    flat = truth.flat()
    print("\n  parameter                          true         fitted        (fitted - true) / sigma")
    for n in FREE:
        pull = (res.values[n] - flat[n]) / res.uncertainties[n]
        print(f"  {n:32s} {flat[n]:12.5g} {res.values[n]:12.6g}   {pull:+.2f}")
    res.save_params(out / "fitted.toml")
    (out / "fit.json").write_text(json.dumps(res.to_dict(), indent=2))
    save_figure(fit_plot(res).flat[0].figure, out / "fit.png")

    quasi = fit_model(meas[0], pa.ActuatorModel(truth.replace(young_modulus_Pa=3e8, damping_N_s_m2=0.6)),
                      ["young_modulus_Pa", "damping_N_s_m2"], max_nfev=60)
    print("\nE and xi from 0.1 Hz data (quasi-static beam):")
    for w in quasi.warnings:
        print(f"  warning: {w}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
