"""Expected delta BIC of each bench-corpus case: the true effect set against every set with
one effect fewer, from noise-free records (seed 0 by default).

For a noise-free record the expected BIC difference between the true model T and a reduced
model R (one effect e fewer, k_e fewer parameters) is

    E[BIC_T - BIC_R] = (chi2_T - chi2_R) + k_e ln n,

with chi2 the whitened (GLS) residual sum of squares of pyactuator's best fit at the record's
known AR(1) noise (the noise term is the same for both models and cancels). chi2_T is not
exactly 0: it measures pyactuator's own model error on this independent simulator (cells,
drive reading). The target of tests/independent/bench_corpus.py's effect ranges is
delta BIC <= -20 for every reduced model.

    .venv/bin/python benchmarks/calibrate_bench_corpus.py [--cases CASE ...] [--seed 0] [--cells 10]

Uses pyactuator (the corpus generator itself never does).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "independent"))

import bench_corpus as bc  # noqa: E402 -- the corpus folder is not a package

#: Each pyactuator effect's parameters and the truth value that starts the fit.
EFFECT_PARAMS = {
    "leakage": {"leakage.leakage_resistance_ohm": lambda t: t["effects"]["leakage"]["leakage_resistance_ohm"]},
    "surface_resistance": {"surface_resistance.sheet_resistance_ohm_sq":
                           lambda t: t["effects"]["surface_resistance"]["sheet_resistance_ohm_sq"]},
    "ion_diffusion": {"ion_diffusion.diffusion_capacitance_F":
                      lambda t: t["effects"]["ion_diffusion"]["diffusion_capacitance_F"],
                      "ion_diffusion.diffusion_time_s": lambda t: t["effects"]["ion_diffusion"]["diffusion_time_s"]},
    "strain_lag": {"strain_lag.strain_lag_time_s": lambda t: t["effects"]["strain_lag"]["strain_lag_time_s"]},
    "nonlinear_capacitance": {"nonlinear_capacitance.beta_1_V2":
                              lambda t: t["effects"]["nonlinear_capacitance"]["beta_1_V2"]},
}
BASE = ("through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C")


def noise_models(inst: dict, current: np.ndarray):
    """One {channel: ARNoise} for the record: its drawn AR(1) phi and marginal sigma (the
    heteroscedastic current noise as its RMS sigma over the record)."""
    from pyactuator.inference.noise import ARNoise

    nz = inst["noise"]["drawn"]
    s_i = nz["sigma_current_A"]
    if "current_ref_A" in nz:
        s_i = s_i * math.sqrt(float(np.mean(1.0 + (current / nz["current_ref_A"]) ** 2)))
    out = {}
    for ch, phi, sigma in (("current_A", nz["phi_current"], s_i),
                           ("tip_displacement_m", nz["phi_tip"], nz["sigma_tip_m"])):
        out[ch] = ARNoise((phi,), sigma * math.sqrt(1.0 - phi**2))
    return out


#: Number of values of each outside effect (for its k ln n).
OUTSIDE_K = {"resistance_drift": 1, "capacitance_drift": 1, "voltage_leakage": 2, "back_relaxation": 2}


def fit_chi2(meas, params, effects, truth, noise, cells, drive_hold=None):
    """(chi2, n, seconds, status) of pyactuator's fit with ``effects`` (starts at the truth;
    an effect the truth does not have starts at pyactuator's default value)."""
    from pyactuator.inference.fit import fit_model
    from pyactuator.model.actuator import ActuatorModel

    model = ActuatorModel(params).with_effects(*effects) if effects else ActuatorModel(params)
    free = list(BASE)
    start = {k: float(truth[k]) for k in BASE}
    for e in effects:
        for name, value in EFFECT_PARAMS[e].items():
            free.append(name)
            if e in truth["effects"]:
                start[name] = float(value(truth))
    t0 = time.perf_counter()
    res = fit_model(meas, model, free, cells=cells, start=start, noise=[noise], drive_hold=drive_hold)
    chi2 = sum(float(np.nansum(r**2)) for r in res.whitened_residuals[0].values())
    return chi2, res.n_residuals, time.perf_counter() - t0, res.status


def calibrate(case: str, seed: int, cells: int) -> dict:
    from pyactuator.io.measurement import read_measurement
    from pyactuator.model.parameters import load_parameters

    cols, meta = bc.generate_bench_record(case, seed, noise_free=True)
    with tempfile.TemporaryDirectory() as tmp:
        csv = Path(tmp) / "r.csv"
        csv.write_text(bc.csv_text(cols, meta["drive"]))
        toml = Path(tmp) / "params.toml"
        toml.write_text(bc.nominal_toml(case))
        meas = read_measurement(csv)
        params = load_parameters(toml)
    truth = meta["truth"]
    effects = [e for e in bc.CASES[case][0] if e in EFFECT_PARAMS]
    noise = noise_models(meta["instrument"], cols["current_A"])
    from pyactuator.errors import MeasurementError

    hold = None
    try:
        chi2_t, n, sec_t, st_t = fit_chi2(meas, params, effects, truth, noise, cells)
    except MeasurementError as err:      # the "auto" drive reading refuses some staircases
        print(f"  {case}: {err}; fitted with drive_hold = linear", flush=True)
        hold = "linear"
        chi2_t, n, sec_t, st_t = fit_chi2(meas, params, effects, truth, noise, cells, hold)
    row = {"case": case, "n": n, "chi2_true": chi2_t, "seconds": sec_t, "status": st_t, "reduced": {},
           "drive_hold": hold or "auto"}
    if bc.case_category(case) == "outside":
        # chi2_true is pyactuator's base model here; a model with the outside effect (k values,
        # chi2 ~ 0) would win by -chi2 + k ln n over it, and over base + each pyactuator effect:
        k = sum(OUTSIDE_K[e] for e in bc.CASES[case][0])
        row["outside_vs_base"] = -chi2_t + k * math.log(n)
        row["with_effect"] = {}
        for e in EFFECT_PARAMS:
            chi2_e, _, sec, st = fit_chi2(meas, params, [e], truth, noise, cells, hold)
            row["with_effect"][e] = {"chi2": chi2_e, "seconds": sec, "status": st}
        return row
    for e in effects:
        fewer = [x for x in effects if x != e]
        chi2_r, _, sec, st = fit_chi2(meas, params, fewer, truth, noise, cells, hold)
        k = len(EFFECT_PARAMS[e])
        row["reduced"][e] = {"chi2": chi2_r, "delta_bic": chi2_t - chi2_r + k * math.log(n),
                             "seconds": sec, "status": st}
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = [c for c in bc.CASES if bc.case_category(c) in ("single", "double", "triple")]
    ap.add_argument("--all", action="store_true", help="every case: controls (chi2 of the true model) "
                    "and outside cases (base model and base + each pyactuator effect) too")
    ap.add_argument("--cases", nargs="+", default=default, choices=list(bc.CASES), metavar="CASE")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cells", type=int, default=10)
    ap.add_argument("--json", help="also write the rows to this JSON file")
    args = ap.parse_args(argv)
    if args.all:
        args.cases = list(bc.CASES)
    from pyactuator.solvers.threads import single_blas_thread

    rows = []
    print(f"{'case':48s} {'n':>6s} {'chi2_true':>10s}  without effect: delta BIC (chi2)", flush=True)
    with single_blas_thread():
        for case in args.cases:
            row = calibrate(case, args.seed, args.cells)
            rows.append(row)
            red = "  ".join(f"{e}: {r['delta_bic']:.4g} ({r['chi2']:.4g})" for e, r in row["reduced"].items())
            if "outside_vs_base" in row:
                red = f"outside model vs base: {row['outside_vs_base']:.4g}; chi2 with " + ", ".join(
                    f"{e}: {r['chi2']:.4g}" for e, r in row["with_effect"].items())
            print(f"{case:48s} {row['n']:6d} {row['chi2_true']:10.4g}  {red}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
