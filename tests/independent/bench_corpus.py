"""Messier bench-like records: DAC-staircase drives, several sampling rates, more nuisances.

Uses the physics of ``generator.py`` beside this file (ladder, Hermite beam, readout chain,
AR(1) noise) and, like it, never imports pyactuator.  What is new here (README.md, section
"Bench corpus", describes it in full):

* drives from a DAC updated every 1 ms (sine, triangle, multisine, square, steps with ramps),
  a piecewise-constant drive with about 30 000 breakpoints, integrated exactly (vectorised
  eigen-propagation, projected on the readout chain in blocks so that memory stays small);
* sampling at 100, 200, 500 or 1000 Hz, time stamps optionally jittered or with dropped
  samples;
* nuisances: AR(1) noise, offsets, mains pick-up, drift of the displacement zero,
  heteroscedastic current noise, a drive glitch, a 3 ms laser filter;
* outside effects: a drifting through resistance, a drifting capacitance and a leakage that
  grows with the voltage (besides back-relaxation).

Command line: ``bench_corpus.py --out DIR [--seeds K] [--cases CASE ...]``; from Python,
``generate_bench_record(case, seed)`` and ``write_bench_corpus(out_dir, cases, seeds)``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import zlib
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

sys.path.insert(0, str(Path(__file__).resolve().parent))
import generator as gen  # noqa: E402 -- tests/independent is not a package

# ----------------------------------------------------------------------------- protocol

DAC_STEP_S = 1e-3
DAC_LSB_V = 20.0 / 2**16          # 16-bit DAC over +/-10 V
REST_S = 1.0
SEED_SALT = 20251222
SIGMA_VOLTAGE_V = 0.5e-3          # white read-back noise of the voltage column

#: Sampling profiles: rate [Hz], samples, sensor (laser) time constant [s] or None (drawn 0-2 ms).
PROFILES = {
    "100Hz": (100.0, 3101, None),      # 31 s
    "200Hz": (200.0, 3001, None),      # 15 s
    "500Hz": (500.0, 3501, None),      # 7 s
    "1kHz": (1000.0, 25001, 3e-3),     # 25 s, 3 ms first-order laser filter
}

#: Uniform ranges of the effect values, drawn in this order: generator.py's, then the two
#: outside effects of this corpus.
EFFECT_RANGES = {
    **gen.EFFECT_RANGES,
    "resistance_drift": {"relative_rise": (0.15, 0.30)},
    "voltage_leakage": {"leakage_resistance_ohm": (8000.0, 12000.0), "voltage_scale_V": (2.0, 2.5)},
}
PYACTUATOR_EFFECTS = ("leakage", "surface_resistance", "ion_diffusion", "strain_lag",
                      "nonlinear_capacitance")
OUTSIDE = ("back_relaxation", "capacitance_drift", "resistance_drift", "voltage_leakage")
#: The "sample of another size": truth / nominal factors (params.toml stays the paper's sample).
OTHER_SIZE = {"length_m": 1.2, "through_resistance_ohm": 1.0 / 1.2, "capacitance_F": 1.2}
OTHER_SIZE_ALPHA = (0.15, 0.20)   # |alpha / nominal - 1|, random sign

#: case name -> (effects, drive kind, sampling profile, extra nuisances).
CASES = {
    "sine-control": ((), "sine", "100Hz", ("mains50",)),
    "triangle-control": ((), "triangle", "200Hz", ("jitter",)),
    "multisine-control": ((), "multisine", "100Hz", ("heteroscedastic",)),
    "square-control": ((), "square", "1kHz", ("drift_quadratic", "mains60")),
    "steps-control": ((), "steps", "200Hz", ("dropped", "glitch")),
    "sine500-control": ((), "sine", "500Hz", ("drift_linear",)),
    "sine-leakage": (("leakage",), "sine", "100Hz", ("mains50",)),
    "triangle-leakage": (("leakage",), "triangle", "200Hz", ("drift_linear",)),
    "multisine-leakage": (("leakage",), "multisine", "100Hz", ("jitter",)),
    "sine-surface_resistance": (("surface_resistance",), "sine", "500Hz", ("heteroscedastic",)),
    "triangle-surface_resistance": (("surface_resistance",), "triangle", "200Hz", ("dropped",)),
    "multisine-surface_resistance": (("surface_resistance",), "multisine", "100Hz", ("mains60",)),
    "sine-ion_diffusion": (("ion_diffusion",), "sine", "100Hz", ("drift_quadratic",)),
    "triangle-ion_diffusion": (("ion_diffusion",), "triangle", "100Hz", ("heteroscedastic",)),
    "multisine-ion_diffusion": (("ion_diffusion",), "multisine", "100Hz", ("dropped",)),
    "sine-strain_lag": (("strain_lag",), "sine", "200Hz", ("jitter",)),
    "triangle-strain_lag": (("strain_lag",), "triangle", "500Hz", ("mains50",)),
    "multisine-strain_lag": (("strain_lag",), "multisine", "100Hz", ("drift_linear",)),
    "sine-nonlinear_capacitance": (("nonlinear_capacitance",), "sine", "100Hz", ("mains50",)),
    "triangle-nonlinear_capacitance": (("nonlinear_capacitance",), "triangle", "200Hz", ("heteroscedastic",)),
    "multisine-nonlinear_capacitance": (("nonlinear_capacitance",), "multisine", "100Hz", ("jitter",)),
    "sine-leakage+strain_lag": (("leakage", "strain_lag"), "sine", "100Hz", ("mains50", "drift_linear")),
    "multisine-surface_resistance+ion_diffusion": (("surface_resistance", "ion_diffusion"), "multisine",
                                                   "100Hz", ("heteroscedastic",)),
    "square-surface_resistance+strain_lag": (("surface_resistance", "strain_lag"), "square", "200Hz",
                                             ("jitter",)),
    "multisine-leakage+strain_lag+surface_resistance": (("leakage", "strain_lag", "surface_resistance"),
                                                        "multisine", "1kHz", ("mains50", "dropped")),
    "sine-other_size": ((), "sine", "200Hz", ("mains60",)),
    "sine-resistance_drift": (("resistance_drift",), "sine", "100Hz", ("drift_linear",)),
    "triangle-capacitance_drift": (("capacitance_drift",), "triangle", "100Hz", ("jitter",)),
    "steps-voltage_leakage": (("voltage_leakage",), "steps", "100Hz", ("mains50",)),
    "square-back_relaxation": (("back_relaxation",), "square", "200Hz", ("heteroscedastic",)),
}

#: Per-case ranges replacing EFFECT_RANGES' (calibrated with benchmarks/calibrate_bench_corpus.py:
#: these cases' weakest effect is expected at delta BIC -20 .. -100, the others stronger).
CASE_RANGES = {
    "triangle-leakage": {"leakage": {"leakage_resistance_ohm": (42000.0, 55000.0)}},
    "sine-surface_resistance": {"surface_resistance": {"sheet_resistance_ohm_sq": (32.0, 40.0)}},
    "sine-leakage+strain_lag": {"leakage": {"leakage_resistance_ohm": (18000.0, 23000.0)}},
    "multisine-strain_lag": {"strain_lag": {"strain_lag_time_s": (0.011, 0.015)}},
    "sine-nonlinear_capacitance": {"nonlinear_capacitance": {"beta_1_V2": (0.07, 0.095)}},
    "triangle-ion_diffusion": {"ion_diffusion": {"diffusion_fraction": (0.15, 0.19), "diffusion_time_s": (4.0, 7.0)}},
    "multisine-surface_resistance+ion_diffusion": {"surface_resistance": {"sheet_resistance_ohm_sq": (18.0, 28.0)}},
    "square-surface_resistance+strain_lag": {"surface_resistance": {"sheet_resistance_ohm_sq": (80.0, 110.0)}},
}

#: Per-case drive ranges (amplitude, frequency or first multisine tone) of the weak cases: their
#: detectability depends strongly on the drive (e.g. beta's on A^3), so it is held narrow there.
CASE_DRIVE = {
    "triangle-leakage": {"amplitude_V": (1.2, 1.3), "frequency_Hz": (0.14, 0.17)},
    "sine-surface_resistance": {"amplitude_V": (1.3, 1.4), "frequency_Hz": (0.30, 0.34)},
    "triangle-ion_diffusion": {"amplitude_V": (1.2, 1.3), "frequency_Hz": (0.15, 0.17)},
    "sine-nonlinear_capacitance": {"amplitude_V": (1.0, 1.06), "frequency_Hz": (0.06, 0.09)},
    "sine-leakage+strain_lag": {"amplitude_V": (1.3, 1.4), "frequency_Hz": (0.15, 0.20)},
    "multisine-strain_lag": {"amplitude_V": (1.1, 1.3), "frequency_Hz": (0.07, 0.09)},
}


def effect_ranges(case: str, effect: str) -> dict:
    """Uniform ranges of ``effect``'s values in ``case`` (CASE_RANGES, else EFFECT_RANGES)."""
    return CASE_RANGES.get(case, {}).get(effect, EFFECT_RANGES[effect])


def case_category(case: str) -> str:
    """control / single / double / triple / outside (outside: any effect not in pyactuator's list)."""
    effects = CASES[case][0]
    if any(e in OUTSIDE for e in effects):
        return "outside"
    return ("control", "single", "double", "triple")[len(effects)]


def record_rng(case: str, seed: int) -> np.random.Generator:
    """The random generator of record (case, seed), salted differently from generator.py's."""
    return np.random.default_rng([SEED_SALT, zlib.crc32(case.encode()), int(seed)])


# ----------------------------------------------------------------------------- truth

def draw_truth(case: str, rng: np.random.Generator, duration_s: float) -> dict:
    """Nominal values with generator.py's scatter, the case's effects, and (other_size) the
    other sample's geometry and values."""
    effects = CASES[case][0]
    z = rng.standard_normal(len(gen.SCATTER_SIGMA))
    truth = dict(gen.NOMINAL, cells=gen.CELLS, elements=gen.ELEMENTS, effects={}, scatter={})
    for (key, sigma), zk in zip(gen.SCATTER_SIGMA.items(), z, strict=True):
        factor = float(np.clip(1.0 + sigma * zk, 1.0 - gen.SCATTER_CLIP, 1.0 + gen.SCATTER_CLIP))
        truth[key] = gen.NOMINAL[key] * factor
        truth["scatter"][key] = factor
    if case.endswith("other_size"):        # replaces the scatter: every factor is 15-20 % off
        for key, factor in OTHER_SIZE.items():
            truth[key] = gen.NOMINAL[key] * factor
            truth["scatter"][key] = factor
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        factor = 1.0 + sign * rng.uniform(*OTHER_SIZE_ALPHA)
        truth["strain_to_charge_m3_C"] = gen.NOMINAL["strain_to_charge_m3_C"] * factor
        truth["scatter"]["strain_to_charge_m3_C"] = factor
        truth["scatter"]["young_modulus_Pa"] = 1.0
        truth["young_modulus_Pa"] = gen.NOMINAL["young_modulus_Pa"]
    for effect in effects:
        values = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in effect_ranges(case, effect).items()}
        if effect == "ion_diffusion":
            values["diffusion_capacitance_F"] = values["diffusion_fraction"] * truth["capacitance_F"]
        if effect in ("capacitance_drift", "resistance_drift"):
            values["over_s"] = duration_s
        if effect in ("leakage", "surface_resistance"):
            truth.update(values)
        truth["effects"][effect] = values
    return truth


# ----------------------------------------------------------------------------- drive

def draw_drive(kind: str, rng: np.random.Generator, duration_s: float, case: str = "") -> dict:
    """Waveform parameters (amplitude 1-1.5 V; frequencies 0.05-0.5 Hz, at least about 1.5
    periods in the record; narrower for the cases in CASE_DRIVE) and the DAC start offset
    (0, 1 ms) from t = REST_S."""
    drive_s = duration_s - REST_S
    over = CASE_DRIVE.get(case, {})
    spec = {"kind": kind, "amplitude_V": float(rng.uniform(*over.get("amplitude_V", (1.0, 1.5)))),
            "dac_step_s": DAC_STEP_S, "dac_lsb_V": DAC_LSB_V}
    f_lo = max(0.05, 1.5 / drive_s)
    if kind in ("sine", "triangle"):
        spec["frequency_Hz"] = float(rng.uniform(*over.get("frequency_Hz", (f_lo, min(0.5, max(0.25, 4 * f_lo))))))
    elif kind == "multisine":
        f1 = float(rng.uniform(*over.get("frequency_Hz", (max(0.05, 1.2 / drive_s), 0.12))))
        spec["frequencies_Hz"] = [f1 * r for r in (1.0, math.sqrt(5.0), math.pi)]
    elif kind == "square":
        spec["half_period_s"] = round(float(rng.uniform(1.0, min(5.0, drive_s / 3))) / DAC_STEP_S) * DAC_STEP_S
    elif kind == "steps":
        spec["ramp_s"] = float(rng.uniform(0.1, 0.5))
        spec["hold_s"] = float(rng.uniform(2.0, 4.0))
        n = int(drive_s // (spec["ramp_s"] + spec["hold_s"])) + 1
        mags = rng.uniform(0.3, 1.0, n)
        spec["hold_levels"] = [float(m * (-1) ** k) for k, m in enumerate(mags)]
    else:
        raise ValueError(f"drive kind {kind!r}")
    delay = rng.uniform(0.0, DAC_STEP_S)
    while not 1e-6 < delay < DAC_STEP_S - 1e-6:   # never (numerically) on a 1 ms sample
        delay = rng.uniform(0.0, DAC_STEP_S)
    spec["dac_start_s"] = REST_S + float(delay)
    return spec


def waveform(spec: dict, tau: np.ndarray) -> np.ndarray:
    """Intended drive [V] at time tau [s] after the DAC start."""
    a, kind = spec["amplitude_V"], spec["kind"]
    if kind == "sine":
        return a * np.sin(2 * np.pi * spec["frequency_Hz"] * tau)
    if kind == "triangle":
        return a * (4.0 * np.abs(np.mod(spec["frequency_Hz"] * tau - 0.25, 1.0) - 0.5) - 1.0)
    if kind == "multisine":
        s = sum(np.sin(2 * np.pi * f * tau) for f in spec["frequencies_Hz"])
        fine = np.linspace(0.0, 60.0, 600001)
        peak = np.abs(sum(np.sin(2 * np.pi * f * fine) for f in spec["frequencies_Hz"])).max()
        return a * s / peak
    if kind == "square":
        return a * np.where(np.floor(tau / spec["half_period_s"] + 1e-9) % 2 == 0, 1.0, -1.0)
    if kind == "steps":               # hold k starts after k ramps; ramp k joins hold k-1 to k
        r, h = spec["ramp_s"], spec["hold_s"]
        holds = np.array(spec["hold_levels"]) * a
        knots_t = [0.0]
        knots_v = [0.0]
        for k, v in enumerate(holds):
            t0 = k * (r + h)
            knots_t += [t0 + r, t0 + r + h]
            knots_v += [v, v]
        return np.interp(tau, knots_t, knots_v)
    raise ValueError(f"drive kind {kind!r}")


def dac_drive(spec: dict, record_s: float, glitch: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Breakpoints [s] and levels [V] of the DAC staircase: 0 V from t = 0, then the waveform
    at every DAC update (quantised to the LSB), each held for one DAC step."""
    t_on, step = spec["dac_start_s"], spec["dac_step_s"]
    k = np.arange(int(math.ceil((record_s - t_on) / step)) + 1)
    tb = t_on + k * step
    tb = tb[tb < record_s]
    levels = waveform(spec, tb - t_on)
    if spec["dac_lsb_V"] > 0:                  # 0: no quantisation (tests)
        levels = np.round(levels / spec["dac_lsb_V"]) * spec["dac_lsb_V"]
    if glitch is not None:
        j = int(round((glitch["time_s"] - t_on) / step))
        levels[j] = glitch["level_V"]
    return np.concatenate([[0.0], tb]), np.concatenate([[0.0], levels])


# ----------------------------------------------------------------------------- instrument

def draw_instrument(case: str, rng: np.random.Generator, spec: dict) -> dict:
    """Sampling, noise and the case's extra nuisances (every value drawn is recorded)."""
    _, _, profile, extras = CASES[case]
    rate, n, sensor = PROFILES[profile]
    inst = {
        "sample_rate_Hz": rate, "samples_nominal": n,
        "sensor_time_s": float(sensor if sensor is not None else rng.uniform(0.0, 2e-3)),
        "current_offset_A": float(rng.uniform(-5e-6, 5e-6)),
        "displacement_offset_m": float(rng.uniform(-10e-6, 10e-6)),
        "noise": {"model": "AR(1)", "phi_current": float(rng.uniform(0.3, 0.6)),
                  "phi_tip": float(rng.uniform(0.3, 0.6)),
                  "sigma_current_A": float(rng.uniform(15e-6, 20e-6)),
                  "sigma_tip_m": float(rng.uniform(1.5e-6, 2.0e-6)),
                  "sigma_voltage_V": SIGMA_VOLTAGE_V},
        "nuisances": list(extras),
    }
    record_s = (n - 1) / rate
    for extra in extras:
        if extra.startswith("mains"):
            inst["mains"] = {"frequency_Hz": float(extra[5:]), "amplitude_A": float(rng.uniform(5e-6, 10e-6)),
                             "phase_rad": float(rng.uniform(0.0, 2 * np.pi))}
        elif extra.startswith("drift"):
            sign = 1.0 if rng.uniform() < 0.5 else -1.0
            inst["displacement_drift"] = {"shape": extra[6:], "total_m": float(sign * rng.uniform(2e-6, 5e-6)),
                                          "over_s": record_s}
        elif extra == "heteroscedastic":
            inst["noise"]["model"] = "AR(1), heteroscedastic current"
            inst["noise"]["sigma_current_A"] = float(rng.uniform(8e-6, 12e-6))
            inst["noise"]["current_ref_A"] = 1e-3
        elif extra == "jitter":
            inst["jitter"] = {"fraction_of_interval": float(rng.uniform(0.02, 0.04))}
        elif extra == "dropped":
            inst["dropped"] = {"fraction": float(rng.uniform(0.02, 0.04)), "max_run": 3}
        elif extra == "glitch":
            t_on = spec["dac_start_s"]
            j = int(rng.integers(int(2.0 / DAC_STEP_S), int((record_s - t_on - 1.0) / DAC_STEP_S)))
            intended = float(np.round(waveform(spec, np.array([j * DAC_STEP_S]))[0] / DAC_LSB_V) * DAC_LSB_V)
            jump = float(rng.uniform(0.5, 1.0)) * (1.0 if intended <= 0 else -1.0)
            inst["glitch"] = {"time_s": t_on + j * DAC_STEP_S, "intended_V": intended,
                              "level_V": float(np.round((intended + jump) / DAC_LSB_V) * DAC_LSB_V)}
        else:
            raise ValueError(f"nuisance {extra!r}")
    return inst


def sample_times(inst: dict, rng: np.random.Generator) -> np.ndarray:
    """The true sampling instants [s], as written (rounded to 9 digits): nominal k / rate,
    jittered by up to +/- the jitter fraction of the interval, or with samples dropped
    (runs of at most ``max_run``; the first and last sample are kept)."""
    rate, n = inst["sample_rate_Hz"], inst["samples_nominal"]
    t = np.arange(n) / rate
    if "jitter" in inst:
        t = t + rng.uniform(-1.0, 1.0, n) * inst["jitter"]["fraction_of_interval"] / rate
        t[0] = 0.0
    keep = np.ones(n, dtype=bool)
    if "dropped" in inst:
        target = int(round(inst["dropped"]["fraction"] * n))
        run = inst["dropped"]["max_run"]
        dropped = 0
        while dropped < target:
            k = int(rng.integers(1, n - 1))
            if not keep[k]:
                continue
            lo = k
            while lo - 1 >= 0 and not keep[lo - 1]:
                lo -= 1
            hi = k
            while hi + 1 < n and not keep[hi + 1]:
                hi += 1
            if hi - lo + 1 > run:
                continue
            keep[k] = False
            dropped += 1
        inst["dropped"]["count"] = dropped
    return np.array([float(f"{v:.9g}") for v in t[keep]])


# ----------------------------------------------------------------------------- simulation

def _reduced_ok(truth: dict) -> bool:
    """No sheet / contact / electrode resistance: every cell has the same state."""
    return (truth["sheet_resistance_ohm_sq"] == 0 and truth["contact_resistance_ohm"] == 0
            and truth["electrode_through_resistance_ohm"] == 0)


def _break_states(lam: np.ndarray, w_ss: np.ndarray, breaks: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Eigen-coordinates z at every breakpoint (rows), from rest at breaks[0]:
    z_{j+1} = z_ss,j + e^{-lam dt_j} (z_j - z_ss,j) with z_ss,j = w_ss V_j.

    When the breakpoints after the first are uniformly spaced (a DAC; spacing equal to 1e-9
    relative), the recursion is a first-order linear filter per mode (scipy lfilter); else a
    loop over the breakpoints.
    """
    zb = np.zeros((breaks.size, lam.size))
    dt = np.diff(breaks)
    z = np.zeros(lam.size)
    start = 1
    if breaks.size > 3 and np.ptp(dt[1:]) <= 1e-9 * dt[1]:
        zss = w_ss * levels[0]
        zb[1] = zss + np.exp(-lam * dt[0]) * (z - zss)
        step = (breaks[-1] - breaks[1]) / (breaks.size - 2)
        e = np.exp(-lam * step)
        for m in range(lam.size):          # z_{j+1} = e z_j + (1 - e) w V_j, j >= 1
            y, _ = lfilter([(1.0 - e[m]) * w_ss[m]], [1.0, -e[m]], levels[1:-1], zi=[e[m] * zb[1, m]])
            zb[2:, m] = y
        return zb
    for j in range(start, breaks.size + 1):
        zb[j - 1] = z
        if j < breaks.size:
            zss = w_ss * levels[j - 1]
            z = zss + np.exp(-lam * dt[j - 1]) * (z - zss)
    return zb


def linear_projected(lad: gen.Ladder, W: np.ndarray, grid: np.ndarray, breaks: np.ndarray,
                     levels: np.ndarray, block: int = 4096) -> dict:
    """Exact response of a linear ladder from rest to a piecewise-constant drive, projected on
    the readout filters: u = W q, d_right = W dq/dt (level after the instant), d_left (level
    before), and the clamp current, at every instant of ``grid``.

    Same eigen-propagation as generator.charges_exact, with the states at the breakpoints
    computed by one recursion and the grid evaluated in blocks (no states x grid array).
    """
    s = 1.0 / np.sqrt(lad.C0)
    lam, U = np.linalg.eigh(s[:, None] * lad.G * s[None, :])
    w_ss = (U.T @ (s * lad.b)) / lam                   # steady state per volt
    Mx = s[:, None] * U                                # x = Mx z
    cells = lad.cells
    csum = np.tile(np.eye(cells), (1, lad.C0.size // cells))   # cell charge from states
    Aq = W @ (csum @ (lad.C0[:, None] * Mx))
    Ad = W @ (csum @ (-(lad.G @ Mx)))
    wb = W @ (csum @ lad.b)
    cz = lad.c @ Mx
    zb = _break_states(lam, w_ss, breaks, levels)
    seg_all = np.searchsorted(breaks, grid, side="right") - 1
    v_right = levels[np.clip(seg_all, 0, None)]
    v_left = levels[np.clip(np.searchsorted(breaks, grid, side="left") - 1, 0, None)]
    nf = W.shape[0]
    out = {"u": np.empty((nf, grid.size), complex), "d_right": np.empty((nf, grid.size), complex),
           "d_left": np.empty((nf, grid.size), complex), "current": np.empty(grid.size)}
    for a in range(0, grid.size, block):
        sl = slice(a, min(a + block, grid.size))
        seg = seg_all[sl]
        zss = w_ss[:, None] * levels[seg][None, :]
        Z = zss + np.exp(-np.outer(lam, grid[sl] - breaks[seg])) * (zb[seg].T - zss)
        dz = Ad.real @ Z + 1j * (Ad.imag @ Z)
        out["u"][:, sl] = Aq.real @ Z + 1j * (Aq.imag @ Z)
        out["d_right"][:, sl] = dz + wb[:, None] * v_right[sl]
        out["d_left"][:, sl] = dz + wb[:, None] * v_left[sl]
        out["current"][sl] = cz @ Z + lad.d * v_right[sl]
    return out


def _cell_rhs_factory(truth: dict, duration_s: float):
    """Whole-sample (one-cell) charge equations of a ladder with no sheet resistance:
    q' = f(t, q, V) and i = h(t, q, V), with non-linear capacitance, drifting capacitance or
    drifting through resistance; plain floats (one state)."""
    R = truth["through_resistance_ohm"]
    C0 = truth["capacitance_F"]
    fx = truth["effects"]
    if "ion_diffusion" in fx or truth["leakage_resistance_ohm"] is not None:
        raise ValueError("the time-varying / non-linear path has one capacitor and no leakage")
    beta = fx.get("nonlinear_capacitance", {}).get("beta_1_V2", 0.0)
    c_rise = fx.get("capacitance_drift", {}).get("relative_rise", 0.0) / duration_s
    r_rise = fx.get("resistance_drift", {}).get("relative_rise", 0.0) / duration_s
    rb = math.sqrt(beta)

    def volt(t, q):
        u = q / (C0 * (1.0 + c_rise * t))
        return 2.0 / rb * math.sinh(math.asinh(1.5 * rb * u) / 3.0) if beta > 0 else u

    def rhs(t, q, V):
        return (V - volt(t, q)) / (R * (1.0 + r_rise * t))

    return rhs, volt


def cell_rk4(truth: dict, grid: np.ndarray, breaks: np.ndarray, levels: np.ndarray,
             duration_s: float, substeps: int = 1, max_step_s: float = DAC_STEP_S) -> dict:
    """Whole-sample charge q [C] and dq/dt [A] (left / right) on ``grid`` (which holds every
    breakpoint) by classical RK4 over each grid interval (constant drive inside), at least
    ``substeps`` steps per interval and steps of at most ``max_step_s``: steps <= 1 ms against
    time constants >= 1 s make the local error of order (h / tau)^5 / 120 ~ 1e-17 of the
    charge."""
    rhs, volt = _cell_rhs_factory(truth, duration_s)
    seg = np.searchsorted(breaks, grid, side="right") - 1
    v_right = levels[np.clip(seg, 0, None)]
    v_left = levels[np.clip(np.searchsorted(breaks, grid, side="left") - 1, 0, None)]
    q = np.zeros(grid.size)
    qq = 0.0
    tl, vr = grid.tolist(), v_right.tolist()
    for n in range(grid.size - 1):
        t0, V = tl[n], vr[n]
        steps = max(substeps, math.ceil((tl[n + 1] - t0) / max_step_s - 1e-6))
        h = (tl[n + 1] - t0) / steps
        for m in range(steps):
            t = t0 + m * h
            k1 = rhs(t, qq, V)
            k2 = rhs(t + 0.5 * h, qq + 0.5 * h * k1, V)
            k3 = rhs(t + 0.5 * h, qq + 0.5 * h * k2, V)
            k4 = rhs(t + h, qq + h * k3, V)
            qq += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        q[n + 1] = qq
    dq_r = np.array([rhs(t, a, v) for t, a, v in zip(tl, q.tolist(), vr, strict=True)])
    dq_l = np.array([rhs(t, a, v) for t, a, v in zip(tl, q.tolist(), v_left.tolist(), strict=True)])
    return {"q": q, "dq_left": dq_l, "dq_right": dq_r, "current": dq_r}


def chain_projected(poles: np.ndarray, grid: np.ndarray, u: np.ndarray, d_right: np.ndarray,
                    d_left: np.ndarray, block: int = 4096) -> np.ndarray:
    """generator.chain_response for inputs already projected on the filters (u = W q, ...),
    in blocks of grid intervals."""
    x = np.zeros(poles.size, dtype=complex)
    tip = np.zeros(grid.size)
    for a in range(0, grid.size - 1, block):
        b = min(a + block, grid.size - 1)
        h = np.diff(grid[a:b + 1])[None, :]
        u0, u1 = u[:, a:b], u[:, a + 1:b + 1]
        d0, d1 = d_right[:, a:b], d_left[:, a + 1:b + 1]
        delta = u1 - u0
        p0, p1, p2, p3, p4 = gen.phi_functions(poles[:, None] * h)
        g = h * (u0 * p1 + d0 * h * p2 + 2.0 * (3.0 * delta - (2.0 * d0 + d1) * h) * p3
                 + 6.0 * ((d0 + d1) * h - 2.0 * delta) * p4)
        p0t, gt = p0.T.copy(), g.T.copy()
        for n in range(b - a):
            x = p0t[n] * x + gt[n]
            tip[a + n + 1] = x.sum().real
    return tip


def simulate_bench(truth: dict, sensor_time_s: float, t: np.ndarray, breaks: np.ndarray,
                   levels: np.ndarray, duration_s: float) -> dict[str, np.ndarray]:
    """Noise-free columns at the instants ``t``: DAC level, clamp current, measured tip."""
    if gen.threadpool_limits is not None:
        with gen.threadpool_limits(limits=1):
            return _simulate_bench(truth, sensor_time_s, t, breaks, levels, duration_s)
    return _simulate_bench(truth, sensor_time_s, t, breaks, levels, duration_s)


def _simulate_bench(truth, sensor_time_s, t, breaks, levels, duration_s):
    grid = np.union1d(t, breaks)
    at = np.searchsorted(grid, t)
    chain = gen.tip_chain(truth, sensor_time_s)
    fx = truth["effects"]
    if any(e in fx for e in ("nonlinear_capacitance", "capacitance_drift", "resistance_drift")):
        if not _reduced_ok(truth):
            raise ValueError("the non-linear / time-varying path needs no sheet, contact or electrode resistance")
        el = cell_rk4(truth, grid, breaks, levels, duration_s)
        w1 = chain.weights.sum(axis=1) / truth["cells"]          # uniform cell charge q / N
        proj = {k: w1[:, None] * el[k][None, :] for k in ("q", "dq_right", "dq_left")}
        tip = chain_projected(chain.poles, grid, proj["q"], proj["dq_right"], proj["dq_left"])
        current = el["current"]
    else:
        lad = gen.build_ladder(truth)
        pr = linear_projected(lad, chain.weights, grid, breaks, levels)
        tip = chain_projected(chain.poles, grid, pr["u"], pr["d_right"], pr["d_left"])
        current = pr["current"]
    v = gen.drive_at(t, breaks, levels)
    current = current[at]
    if "voltage_leakage" in fx:       # R_e,t = 0, no sheet resistance: the leak sees the drive
        if not _reduced_ok(truth):
            raise ValueError("voltage_leakage needs no sheet, contact or electrode resistance")
        p = fx["voltage_leakage"]
        current = current + v / p["leakage_resistance_ohm"] * (1.0 + (v / p["voltage_scale_V"]) ** 2)
    return {"time_s": t, "voltage_V": v, "current_A": current, "tip_displacement_m": tip[at]}


# ----------------------------------------------------------------------------- records

def bench_setup(case: str, seed: int) -> dict:
    """Every draw of record (case, seed), without simulating: truth, drive spec, instrument,
    sampling instants, DAC breakpoints and levels, duration, and the rng (positioned for the
    noise draws)."""
    if case not in CASES:
        raise ValueError(f"case {case!r}: unknown; allowed: {', '.join(CASES)}")
    _, kind, profile, _ = CASES[case]
    rate, n, _ = PROFILES[profile]
    duration = (n - 1) / rate
    rng = record_rng(case, seed)
    truth = draw_truth(case, rng, duration)
    spec = draw_drive(kind, rng, duration, case)
    inst = draw_instrument(case, rng, spec)
    t = sample_times(inst, rng)
    inst["samples"] = int(t.size)
    breaks, levels = dac_drive(spec, duration, inst.get("glitch"))
    return {"truth": truth, "drive": spec, "instrument": inst, "t": t, "breaks": breaks,
            "levels": levels, "duration_s": duration, "rng": rng}


def generate_bench_record(case: str, seed: int, noise_free: bool = False,
                          keep: tuple[str, ...] = ()) -> tuple[dict, dict]:
    """One record: (columns, {"truth", "instrument", "drive"}).  ``noise_free`` keeps every
    draw (truth, drive, sampling instants, sensor lag, glitch) but adds no noise, offsets,
    mains or drift, except the deterministic nuisances named in ``keep`` ("mains",
    "displacement_drift")."""
    su = bench_setup(case, seed)
    inst = su["instrument"]
    cols = simulate_bench(su["truth"], inst["sensor_time_s"], su["t"], su["breaks"], su["levels"],
                          su["duration_s"])
    meta = {"truth": su["truth"], "instrument": inst, "drive": su["drive"]}
    if noise_free:
        inst.update(current_offset_A=0.0, displacement_offset_m=0.0)
        inst["noise"] = {"model": "none", "drawn": inst["noise"]}
        for k in ("mains", "displacement_drift"):
            if k not in keep:
                inst.pop(k, None)
        add_deterministic(cols, inst)
        return cols, meta
    add_noise(cols, inst, su["rng"])
    add_deterministic(cols, inst)
    return cols, meta


def add_noise(cols: dict, inst: dict, rng: np.random.Generator) -> None:
    """Voltage read-back noise, current and tip offsets and AR(1) noise (the current's scaled
    by s0 sqrt(1 + (i / i_ref)^2) of the true current when heteroscedastic), in place."""
    nz = inst["noise"]
    m = cols["time_s"].size
    cols["voltage_V"] = cols["voltage_V"] + rng.standard_normal(m) * nz["sigma_voltage_V"]
    i_noise = gen.ar1(rng, m, nz["phi_current"], 1.0)
    if "current_ref_A" in nz:
        i_noise *= nz["sigma_current_A"] * np.sqrt(1.0 + (cols["current_A"] / nz["current_ref_A"]) ** 2)
    else:
        i_noise *= nz["sigma_current_A"]
    cols["current_A"] = cols["current_A"] + inst["current_offset_A"] + i_noise
    cols["tip_displacement_m"] = (cols["tip_displacement_m"] + inst["displacement_offset_m"]
                                  + gen.ar1(rng, m, nz["phi_tip"], nz["sigma_tip_m"]))


def add_deterministic(cols: dict, inst: dict) -> None:
    """Add the mains pick-up (the true sinusoid at the sampling instants, aliased as it falls)
    to the current and the zero drift (t / T or (t / T)^2) to the displacement, if present."""
    t = cols["time_s"]
    if "mains" in inst:
        mn = inst["mains"]
        cols["current_A"] = cols["current_A"] + mn["amplitude_A"] * np.sin(2 * np.pi * mn["frequency_Hz"] * t
                                                                            + mn["phase_rad"])
    if "displacement_drift" in inst:
        dr = inst["displacement_drift"]
        cols["tip_displacement_m"] = (cols["tip_displacement_m"]
                                      + dr["total_m"] * (t / dr["over_s"]) ** (1 if dr["shape"] == "linear" else 2))


def drive_text(spec: dict) -> str:
    """The CSV's drive line."""
    a = spec["amplitude_V"]
    what = {"sine": lambda: f"sine {a:.3g} V at {spec.get('frequency_Hz', 0):.3g} Hz",
            "triangle": lambda: f"triangle {a:.3g} V at {spec.get('frequency_Hz', 0):.3g} Hz",
            "multisine": lambda: "multisine {:.3g} V peak, tones ".format(a)
            + ", ".join(f"{f:.3g}" for f in spec.get("frequencies_Hz", ())) + " Hz",
            "square": lambda: f"square +/-{a:.3g} V, half period {spec.get('half_period_s', 0):.4g} s",
            "steps": lambda: f"steps up to {a:.3g} V with {spec.get('ramp_s', 0):.2g} s ramps"}[spec["kind"]]()
    return what + ", 1 ms DAC, after about 1 s at rest"


def nominal_toml(case: str) -> str:
    """params.toml of a case: the paper's nominal sample; for other_size, the sample's own
    measured geometry (a user measures the length with calipers) with the paper's nominal
    R, C and alpha, which are then 15-20 % off the truth."""
    if not case.endswith("other_size"):
        return gen.NOMINAL_TOML
    length = gen.NOMINAL["length_m"] * OTHER_SIZE["length_m"]
    return (gen.NOMINAL_TOML.replace("length_m = 9.375e-3", f"length_m = {length!r}")
            .replace('name = "nominal-9375x2000x200"', f'name = "nominal-{length * 1e6:.0f}x2000x200"'))


def csv_text(cols: dict, spec: dict) -> str:
    """Same layout as generator.csv_text (two metadata lines, header, %.9g)."""
    names = ("time_s", "voltage_V", "current_A", "tip_displacement_m")
    lines = [f"# sample = {gen.CSV_METADATA[0][1]}", f"# drive = {drive_text(spec)}", ",".join(names)]
    data = np.column_stack([cols[k] for k in names])
    lines += [",".join(f"{v:.9g}" for v in row) for row in data]
    return "\n".join(lines) + "\n"


def write_bench_corpus(out_dir: str | Path, cases=tuple(CASES), seeds=range(3)) -> Path:
    """Write ``<case>/params.toml``, ``<case>/seed<k>.csv`` and merge ``manifest.json``."""
    out = Path(out_dir)
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    for case in cases:
        effects, kind, profile, extras = CASES[case]
        folder = out / case
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "params.toml").write_text(nominal_toml(case))
        records = {}
        for seed in seeds:
            cols, meta = generate_bench_record(case, seed)
            (folder / f"seed{seed}.csv").write_text(csv_text(cols, meta["drive"]))
            records[f"seed{seed}.csv"] = meta
        manifest[case] = {"effects": list(effects), "category": case_category(case),
                          "outside_list": any(e in OUTSIDE for e in effects),
                          "drive": kind, "sampling": profile, "nuisances": list(extras),
                          "nominal_params": "params.toml", "records": records}
    manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest_path


def main(argv: list[str] | None = None) -> int:
    """Command line: ``bench_corpus.py --out DIR [--seeds K] [--cases CASE ...]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 .. K-1 per case (default 3)")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES), metavar="CASE",
                    help="cases to write (default: all): " + ", ".join(CASES))
    args = ap.parse_args(argv)
    print(write_bench_corpus(args.out, args.cases, range(args.seeds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
