"""Benchmark of diagnose: timing on one 30 s record, and the confusion table over hidden effects.

Target (issue 6): ``diagnose --effects all`` on one 30 s record at 100 Hz (3001 samples of
current and of tip displacement) in under 30 s on the 2-core machine.  The record is a
synthetic bench measurement (pyactuator.inference.synthetic.make_measurement: the paper's 9375 um
sample scattered 5 % around the preset, 40 cells, 5 uA / 0.3 um of white noise, 2 s of rest,
then +/-1.5 V at 0.1 Hz) with a hidden ion diffusion.  A warm-up diagnose of a 4 s record
excludes imports and first-call set-up; the model evaluations (all fits, screens and
contribution checks) are counted.

Then every hidden-effect case, at the full 30 s / 100 Hz with every registered effect as a
candidate: none (control), leakage, surface_resistance, contact_resistance (on a sample
whose 20 ohm/sq sheet resistance is known: without it a contact resistance is the same as a
larger through resistance), ion_diffusion, strain_lag, nonlinear_capacitance (three
records at 0.5, 1.0 and 1.5 V), and two structures outside the built-in effects
(displacement_drift, current_disturbance).  Printed: the confusion table (true vs
diagnosed), whether the residual of the chosen model is consistent with the noise, and the
NRMSE before (baseline) and after adding the diagnosed effect(s).
"""

from __future__ import annotations

import argparse
import sys
import time

CASES = ["none", "leakage", "surface_resistance", "contact_resistance", "ion_diffusion", "strain_lag",
         "nonlinear_capacitance", "displacement_drift", "current_disturbance"]


def records(case: str, seed: int, duration_s: float = 30.0, sample_rate_Hz: float = 100.0):
    import pyactuator as pa
    from pyactuator.inference.synthetic import make_measurement, make_measurements

    nominal = pa.preset("paper-9375x2000x200")
    if case == "contact_resistance":
        nominal = nominal.replace(sheet_resistance_ohm_sq=20.0)
    hidden = None if case == "none" else case
    if case == "nonlinear_capacitance":
        ms = make_measurements(nominal, (0.5, 1.0, 1.5), hidden_effect=hidden, seed=seed, duration_s=duration_s,
                               sample_rate_Hz=sample_rate_Hz)
    else:
        ms = [make_measurement(nominal, hidden, seed=seed, duration_s=duration_s, sample_rate_Hz=sample_rate_Hz)]
    return nominal, ms


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=1, help="seeds per hidden-effect case (default 1)")
    p.add_argument("--timing-only", action="store_true", help="skip the confusion table")
    args = p.parse_args(argv)

    import pyactuator as pa
    from pyactuator.inference.diagnose import diagnose

    # ------------------------------------------------------------------ timing
    nominal, ms = records("ion_diffusion", seed=100)
    _, warm = records("none", seed=101, duration_s=4.0, sample_rate_Hz=25.0)
    diagnose(warm, pa.ActuatorModel(nominal), effects="leakage,nonlinear_capacitance")   # warm-up
    t0 = time.perf_counter()
    d = diagnose(ms, pa.ActuatorModel(nominal), effects="all")
    wall = time.perf_counter() - t0
    per = ", ".join(f"{c.effect} {c.elapsed_s:.2f} s/{c.nfev}" for c in d.candidates)
    print(f"diagnose --effects all on {ms[0].t_s.size} samples x 2 channels (N = 10, {len(d.candidates)} candidates): "
          f"{wall:.2f} s, {d.nfev} model evaluations (baseline {d.baseline.nfev}); target < 30 s: "
          f"{'met' if wall < 30.0 else 'MISSED'}")
    print(f"  per candidate (time / evaluations): {per}")
    print(f"  diagnosed {d.missing_effect}, residual explained {d.residual_explained}")
    if args.timing_only:
        return 0

    # ------------------------------------------------------------------ confusion table
    rows = []
    for case in CASES:
        for seed in range(1, args.seeds + 1):
            nominal, ms = records(case, seed=seed)
            t0 = time.perf_counter()
            d = diagnose(ms, pa.ActuatorModel(nominal), effects="all")
            rows.append((case, seed, d, time.perf_counter() - t0))
            print(f"  {case:22s} seed {seed}: diagnosed {str(d.missing_effect):22s} explained "
                  f"{str(d.residual_explained):5s} {time.perf_counter() - t0:6.1f} s", flush=True)
    diagnosed = sorted({str(r[2].missing_effect) for r in rows} | {"None"})
    print("\nconfusion table (rows: true hidden structure; columns: diagnosed missing_effect; counts)")
    width = max(len(x) for x in diagnosed) + 2
    print(" " * 24 + "".join(f"{c[:width]:>{width}s}" for c in diagnosed))
    for case in CASES:
        counts = [sum(1 for r in rows if r[0] == case and str(r[2].missing_effect) == c) for c in diagnosed]
        print(f"{case:24s}" + "".join(f"{n:>{width}d}" for n in counts))
    print("\nbefore / after adding the diagnosed effect(s) (NRMSE = RMS residual / range; noise / range in brackets)")
    print(f"{'true':22s} {'seed':>4s} {'diagnosed':22s} {'explained':9s} {'current':>28s} {'tip_displacement':>28s}")
    for case, seed, d, dt in rows:
        floor = d.noise_nrmse()
        cols = [f"{d.baseline.nrmse[k]:.3g} -> {d.chosen.nrmse[k]:.3g} ({floor[k]:.3g})"
                for k in ("current", "tip_displacement")]
        print(f"{case:22s} {seed:4d} {'+'.join(d.added_effects) or 'none':22s} {str(d.residual_explained):9s} "
              f"{cols[0]:>28s} {cols[1]:>28s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
