"""Checks of the bench corpus generator (bench_corpus.py) against closed forms and against
generator.py's own (differently organised) integration.

Every tolerance is about 10x the error achieved (README.md, "Bench corpus", lists them).
Nothing here imports pyactuator.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_corpus as bc  # noqa: E402 -- tests/independent is not a package: sys.path must be set up first
import generator as g  # noqa: E402

STORED = HERE / "bench_records"


def truth(**changes) -> dict:
    """Nominal truth (no scatter) with ``changes``."""
    t = dict(g.NOMINAL, cells=g.CELLS, elements=g.ELEMENTS, effects={}, scatter={})
    t.update(changes)
    return t


def sine_spec(f: float = 0.2, a: float = 1.5, step: float = 1e-3, t_on: float = 1.0003) -> dict:
    return {"kind": "sine", "amplitude_V": a, "frequency_Hz": f, "dac_step_s": step, "dac_lsb_V": 0.0,
            "dac_start_s": t_on}


def current_and_charge(tr: dict, t: np.ndarray, breaks: np.ndarray, levels: np.ndarray):
    """Clamp current [A] and total charge [C] at t of a linear ladder (exact staircase path)."""
    lad = g.build_ladder(tr)
    grid = np.union1d(t, breaks)
    at = np.searchsorted(grid, t)
    pr = bc.linear_projected(lad, np.ones((1, tr["cells"])), grid, breaks, levels)
    return pr["current"][at], pr["u"][0].real[at]


# ----------------------------------------------------------------------------- DAC sine on one RC

def staircase_rc_closed_form(tr: dict, spec: dict, t: np.ndarray) -> np.ndarray:
    """Current of a single RC (no sheet resistance) driven by the sampled-and-held sine
    V_k = A sin(w k T) from t_on, derived independently: the capacitor voltage at the DAC
    instants obeys v_{k+1} = a v_k + (1 - a) V_k (a = e^{-T/RC}), whose solution from rest is
    v_k = Re[H (e^{jwkT} - a^k) A / j] with H = (1 - a) / (e^{jwT} - a); inside step k the
    current is (V_k - v_k) e^{-(t - t_k)/RC} / R."""
    R, C = tr["through_resistance_ohm"], tr["capacitance_F"]
    T, a_amp, w, t_on = spec["dac_step_s"], spec["amplitude_V"], 2 * np.pi * spec["frequency_Hz"], spec["dac_start_s"]
    a = math.exp(-T / (R * C))
    H = (1 - a) / (np.exp(1j * w * T) - a)
    k = np.floor((t - t_on) / T + 1e-12).astype(int)
    k = np.maximum(k, 0)
    v_k = (H * (np.exp(1j * w * k * T) - a**k) * a_amp / 1j).real
    V_k = a_amp * np.sin(w * k * T)
    i = (V_k - v_k) * np.exp(-(t - (t_on + k * T)) / (R * C)) / R
    return np.where(t >= t_on, i, 0.0)


def test_dac_sine_single_rc_matches_discrete_closed_form_and_phasor():
    tr = truth(cells=1)
    spec = sine_spec()
    t = np.arange(3101) / 100.0
    breaks, levels = bc.dac_drive(spec, 31.0)
    i, _ = current_and_charge(tr, t, breaks, levels)
    ref = staircase_rc_closed_form(tr, spec, t)
    scale = np.abs(ref).max()
    assert np.abs(i - ref).max() / scale < 2e-13            # achieved 2.4e-14
    # continuous phasor, after the transient (t > 21 s = 15 RC).  Known O(T) terms: the held
    # level is the sine delta = t - t_k late (t_k the last DAC update), and the capacitor
    # follows the sine T / 2 late (the staircase's mean delay); left is O((w T)^2).
    R, C = tr["through_resistance_ohm"], tr["capacitance_F"]
    w, A, T = 2 * np.pi * spec["frequency_Hz"], spec["amplitude_V"], spec["dac_step_s"]
    wt = w * R * C
    late = t > 21.0
    s = t[late] - spec["dac_start_s"]
    X = np.column_stack([np.sin(w * s), np.cos(w * s)])
    coef, *_ = np.linalg.lstsq(X, i[late], rcond=None)
    amp, phase = math.hypot(*coef), math.atan2(coef[1], coef[0])
    amp_ref = A * w * C / math.sqrt(1 + wt**2)
    phase_ref = math.atan2(1.0, wt)                              # the current leads the voltage
    assert abs(amp / amp_ref - 1) < 2 * w * T                    # achieved 1.5e-4 (w T = 1.3e-3)
    assert abs(phase - phase_ref) < 2 * w * T                    # achieved 8.8e-4 rad
    delta = s - T * np.floor(s / T + 1e-9)
    v_c = A / (1 + wt**2) * (np.sin(w * (s - T / 2)) - wt * np.cos(w * (s - T / 2)))
    i_pred = (A * np.sin(w * (s - delta)) - v_c) / R
    assert np.abs(i[late] - i_pred).max() / amp_ref < 3e-6      # achieved 2.4e-7 ~ (w T)^2 / 6


def test_dac_staircase_converges_to_continuous_sine_at_first_order():
    """Charge of a single RC under the staircase vs the continuous sine's closed form
    q = C A / (1 + (w tau)^2) [sin ws - w tau cos ws + w tau e^{-s/tau}], for T = 4 .. 0.5 ms."""
    tr = truth(cells=1)
    R, C = tr["through_resistance_ohm"], tr["capacitance_F"]
    tau = R * C
    t = np.arange(1501) / 100.0
    errs = []
    for T in (4e-3, 2e-3, 1e-3, 0.5e-3):
        spec = sine_spec(step=T, t_on=1.0)
        breaks, levels = bc.dac_drive(spec, 15.0)
        _, q = current_and_charge(tr, t, breaks, levels)
        w, A = 2 * np.pi * spec["frequency_Hz"], spec["amplitude_V"]
        s = np.maximum(t - 1.0, 0.0)
        exact = C * A / (1 + (w * tau) ** 2) * (np.sin(w * s) - w * tau * np.cos(w * s) + w * tau * np.exp(-s / tau))
        errs.append(np.abs(q - exact).max() / (C * A))
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(order - 1.0) < 0.003), order          # achieved 1.00008-1.00029
    # |V_stair - V| <= A w T and the RC passes at most that: |dq| <= C A w T (1 ms: 1.26e-3)
    assert errs[2] <= 2 * np.pi * 0.2 * 1e-3                   # achieved 3.33e-4 of C A


# ----------------------------------------------------------------------------- against generator.py

def test_vectorised_pipeline_equals_generator_pipeline():
    """Square drive, 240 cells with sheet resistance, diffusion and strain lag: the blocked,
    projected bench path vs generator.py's charges_exact + chain_response on the same grid."""
    tr = truth(sheet_resistance_ohm_sq=35.0, effects={"ion_diffusion": {"diffusion_capacitance_F": 0.8e-3,
                                                                        "diffusion_time_s": 5.0},
                                                      "strain_lag": {"strain_lag_time_s": 0.3}})
    t = np.arange(1201) / 100.0
    breaks, levels = g.square_drive(0.0042)
    breaks, levels = breaks[breaks < 12.0], levels[: np.sum(breaks < 12.0)]
    cols = bc.simulate_bench(tr, 1e-3, t, breaks, levels, 12.0)
    grid = np.union1d(t, breaks)
    at = np.searchsorted(grid, t)
    el = g.electrical_response(g.build_ladder(tr), grid, breaks, levels)
    tip = g.chain_response(g.tip_chain(tr, 1e-3), grid, el["q"], el["dq_left"], el["dq_right"])
    ei = np.abs(cols["current_A"] - el["current"][at]).max() / np.abs(el["current"]).max()
    et = np.abs(cols["tip_displacement_m"] - tip[at]).max() / np.abs(tip).max()
    assert ei < 1e-14 and et < 1e-14                          # achieved 8.3e-16 / 8.3e-16


def test_break_state_filter_equals_recursion():
    """The lfilter recursion of a uniform DAC (and the loop used otherwise) vs a plain
    per-breakpoint recursion z_{j+1} = z_ss + e^{-lam dt} (z_j - z_ss)."""
    lam = np.array([0.3, 1.0, 7.0, 40.0])
    w = np.array([1.0, -0.5, 0.2, 2.0])
    breaks, levels = bc.dac_drive(sine_spec(), 20.0)
    ref = np.zeros((breaks.size, lam.size))
    for j in range(breaks.size - 1):
        zss = w * levels[j]
        ref[j + 1] = zss + np.exp(-lam * (breaks[j + 1] - breaks[j])) * (ref[j] - zss)
    fast = bc._break_states(lam, w, breaks, levels)
    assert np.abs(fast - ref).max() < 1e-12 * np.abs(ref).max()        # achieved 3e-15
    uneven = breaks.copy()
    uneven[7] += 1e-4                                                  # not uniform: the loop
    ref2 = np.zeros_like(ref)
    for j in range(breaks.size - 1):
        zss = w * levels[j]
        ref2[j + 1] = zss + np.exp(-lam * (uneven[j + 1] - uneven[j])) * (ref2[j] - zss)
    assert np.array_equal(bc._break_states(lam, w, uneven, levels), ref2)


# ----------------------------------------------------------------------------- RK4 path

def test_rk4_path_linear_matches_exact_staircase():
    """beta = 0 through the RK4 path vs the exact eigen path (sine staircase, one cell)."""
    tr = truth(cells=1)
    t = np.arange(1501) / 100.0
    breaks, levels = bc.dac_drive(sine_spec(), 15.0)
    grid = np.union1d(t, breaks)
    rk = bc.cell_rk4(tr, grid, breaks, levels, 15.0)
    at = np.searchsorted(grid, t)
    i, q = current_and_charge(tr, t, breaks, levels)
    assert np.abs(rk["current"][at] - i).max() / np.abs(i).max() < 5e-13    # achieved 3.6e-14
    assert np.abs(rk["q"][at] - q).max() / np.abs(q).max() < 5e-13          # achieved 5.4e-14


def test_rk4_nonlinear_capacitance_matches_generator_dop853():
    tr = truth(cells=1, effects={"nonlinear_capacitance": {"beta_1_V2": 0.35}})
    t = np.arange(1201) / 100.0
    breaks, levels = g.square_drive(0.0042)
    breaks, levels = breaks[breaks < 12.0], levels[: np.sum(breaks < 12.0)]
    grid = np.union1d(t, breaks)
    rk = bc.cell_rk4(tr, grid, breaks, levels, 12.0)              # 1 ms steps
    x = g.charges_ode(g.build_ladder(tr), grid, breaks, levels)
    q_ref = tr["capacitance_F"] * (x[0] + 0.35 * x[0] ** 3 / 3)
    assert np.abs(rk["q"] - q_ref).max() / (tr["capacitance_F"] * 1.5) < 5e-11    # achieved 5.1e-12 (DOP853's)


def test_drifting_resistance_matches_one_cell_closed_form():
    """R(t) = R (1 + a t / T): V - v = (V - v0) ((1 + a t / T) / (1 + a t0 / T))^(-T / (a R C))."""
    rise, T = 0.25, 30.0
    tr = truth(cells=1, effects={"resistance_drift": {"relative_rise": rise, "over_s": T}})
    R, C, V, t0 = tr["through_resistance_ohm"], tr["capacitance_F"], 1.2, 2.0
    t = np.arange(3001) / 100.0
    breaks, levels = np.array([0.0, t0]), np.array([0.0, V])
    grid = np.union1d(t, breaks)
    rk = bc.cell_rk4(tr, grid, breaks, levels, T)
    g_rate = rise / T
    v = V - V * ((1 + g_rate * grid) / (1 + g_rate * t0)) ** (-1.0 / (g_rate * R * C))
    v = np.where(grid >= t0, v, 0.0)
    i_ref = np.where(grid >= t0, (V - v) / (R * (1 + g_rate * grid)), 0.0)
    assert np.abs(rk["current"] - i_ref).max() / (V / R) < 2e-13          # achieved 1.9e-14
    # and the whole 240-cell record path reduces to the same single cell
    cols = bc.simulate_bench(dict(tr, cells=240), 0.0, t, breaks, levels, T)
    assert np.abs(cols["current_A"] - i_ref[np.searchsorted(grid, t)]).max() / (V / R) < 2e-13


def test_voltage_leakage_plateau():
    """A held V: i -> V / R_cc (1 + (V / V0)^2) once the capacitor has charged (plus the RC
    transient V / R e^{-t/RC}, exact with R_e,t = 0 and no sheet resistance)."""
    R_cc, V0 = 4000.0, 1.0
    tr = truth(effects={"voltage_leakage": {"leakage_resistance_ohm": R_cc, "voltage_scale_V": V0}})
    R, C = tr["through_resistance_ohm"], tr["capacitance_F"]
    t = np.arange(0, 3001) / 50.0
    for V in (0.5, -1.0, 1.5):
        cols = bc.simulate_bench(tr, 0.0, t, np.array([0.0, 1.0]), np.array([0.0, V]), 60.0)
        leak = V / R_cc * (1 + (V / V0) ** 2)
        ref = np.where(t >= 1.0, leak + V / R * np.exp(-(t - 1.0) / (R * C)), 0.0)
        assert np.abs(cols["current_A"] - ref).max() / abs(V / R) < 3e-14   # achieved 2.4e-15
        assert abs(cols["current_A"][-1] / leak - 1) < 1e-12


# ----------------------------------------------------------------------------- nuisances

def nuisance_only(case: str, seed: int) -> tuple[dict, dict]:
    """Zero physics at the record's instants plus its deterministic nuisances (mains, drift)."""
    su = bc.bench_setup(case, seed)
    t = su["t"]
    cols = {"time_s": t, "voltage_V": np.zeros_like(t), "current_A": np.zeros_like(t),
            "tip_displacement_m": np.zeros_like(t)}
    bc.add_deterministic(cols, su["instrument"])
    return cols, su


def test_mains_recovered_at_its_frequency_or_alias():
    """Fitted amplitude and (apparent) frequency of the mains pick-up alone."""
    from scipy.optimize import least_squares

    for case in ("square-control", "multisine-surface_resistance", "sine-control"):
        cols, su = nuisance_only(case, 0)
        d, t = cols["current_A"], cols["time_s"]
        rate = su["instrument"]["sample_rate_Hz"]
        mn = su["instrument"]["mains"]
        f_true = mn["frequency_Hz"]
        f_alias = abs(f_true - rate * round(f_true / rate))        # 60 Hz at 100 Hz -> 40 Hz
        if f_alias == rate / 2:                                     # 50 Hz at 100 Hz: (-1)^k A sin(phase)
            k = np.round(t * rate)
            alias = (-1.0) ** k * mn["amplitude_A"] * math.sin(mn["phase_rad"])
            assert np.abs(d - alias).max() < 1e-9 * mn["amplitude_A"]      # achieved 1e-13
            continue
        spec = np.abs(np.fft.rfft(d))
        f0 = np.fft.rfftfreq(d.size, 1.0 / rate)[spec.argmax()]
        fit = least_squares(lambda p, t=t, d=d: p[0] * np.sin(2 * np.pi * p[1] * t + p[2]) - d,
                            [np.abs(d).max(), f0, 0.0], x_scale=[1e-6, 1e-3, 1.0], xtol=1e-15, ftol=1e-15)
        amp, freq = abs(fit.x[0]), fit.x[1]
        assert abs(freq - f_alias) < 1e-9                          # achieved 1e-13 Hz
        assert abs(amp / mn["amplitude_A"] - 1) < 1e-8             # achieved 1e-12
        assert 5e-6 <= mn["amplitude_A"] <= 10e-6


def test_displacement_drift_shape():
    for case in ("sine500-control", "square-control"):
        cols, su = nuisance_only(case, 1)
        dr = su["instrument"]["displacement_drift"]
        p = 1 if dr["shape"] == "linear" else 2
        t = cols["time_s"]
        assert 2e-6 <= abs(dr["total_m"]) <= 5e-6
        assert math.isclose(cols["tip_displacement_m"][-1], dr["total_m"], rel_tol=1e-14)
        mid = np.argmin(np.abs(t - t[-1] / 2))
        assert math.isclose(cols["tip_displacement_m"][mid], dr["total_m"] / 2**p, rel_tol=1e-12)


def test_jittered_and_dropped_time_stamps():
    su = bc.bench_setup("triangle-control", 2)
    inst, t = su["instrument"], su["t"]
    dt = 1.0 / inst["sample_rate_Hz"]
    frac = inst["jitter"]["fraction_of_interval"]
    k = np.arange(t.size)
    assert t.size == inst["samples_nominal"] and np.all(np.diff(t) > 0)
    assert 0.02 <= frac <= 0.04
    assert np.abs(t - k * dt).max() <= frac * dt * (1 + 1e-6)    # |jitter| <= frac of the interval
    assert np.abs(t - k * dt).max() > 0.9 * frac * dt            # really jittered (uniform)
    for case in ("steps-control", "triangle-surface_resistance", "multisine-ion_diffusion"):
        su = bc.bench_setup(case, 0)
        inst, t = su["instrument"], su["t"]
        dt = 1.0 / inst["sample_rate_Hz"]
        gaps = np.round(np.diff(t) / dt).astype(int)
        assert np.all(np.diff(t) > 0) and gaps.max() <= 4          # at most 3 consecutive samples dropped
        dropped = inst["samples_nominal"] - t.size
        assert dropped == inst["dropped"]["count"] == round(inst["dropped"]["fraction"] * inst["samples_nominal"])
        assert 0.02 <= dropped / inst["samples_nominal"] <= 0.04
        assert t[0] == 0.0 and math.isclose(t[-1], (inst["samples_nominal"] - 1) * dt)


def test_heteroscedastic_current_noise_grows_with_current():
    """multisine-control's noise on a stand-in current (the DAC level / 600 ohm): the noise /
    sigma_k is unit AR(1) noise in every |i| tercile, while its raw std follows
    s0 sqrt(1 + (i / i_ref)^2)."""
    su = bc.bench_setup("multisine-control", 0)
    inst, t = su["instrument"], su["t"]
    i_true = g.drive_at(t, su["breaks"], su["levels"]) / 600.0
    cols = {"time_s": t, "voltage_V": np.zeros_like(t), "current_A": i_true.copy(),
            "tip_displacement_m": np.zeros_like(t)}
    bc.add_noise(cols, inst, su["rng"])
    nz = inst["noise"]
    e = cols["current_A"] - i_true - inst["current_offset_A"]
    sig = nz["sigma_current_A"] * np.sqrt(1 + (i_true / nz["current_ref_A"]) ** 2)
    order = np.argsort(np.abs(i_true))
    phi = nz["phi_current"]
    parts = np.array_split(order, 3)
    for part in parts:
        n_eff = part.size * (1 - phi) / (1 + phi)                  # AR(1) effective sample size
        assert abs(np.std(e[part] / sig[part]) - 1) < 4 / math.sqrt(2 * n_eff)
        assert abs(np.std(e[part]) / np.sqrt(np.mean(sig[part] ** 2)) - 1) < 4 / math.sqrt(2 * n_eff)
    assert np.std(e[parts[-1]]) > 1.3 * np.std(e[parts[0]])


def test_glitch_is_one_dac_step_at_the_wrong_level():
    spec = bc.draw_drive("steps", bc.record_rng("steps-control", 0), 15.0)
    inst = bc.draw_instrument("steps-control", bc.record_rng("steps-control", 0), spec)
    clean = bc.dac_drive(spec, 15.0)
    bad = bc.dac_drive(spec, 15.0, inst["glitch"])
    diff = np.flatnonzero(clean[1] != bad[1])
    assert diff.size == 1 and math.isclose(bad[0][diff[0]], inst["glitch"]["time_s"], abs_tol=1e-12)
    assert 0.5 - bc.DAC_LSB_V <= abs(bad[1][diff[0]] - clean[1][diff[0]]) <= 1.0 + bc.DAC_LSB_V


# ----------------------------------------------------------------------------- corpus

def test_every_case_is_well_formed():
    cats = {bc.case_category(c) for c in bc.CASES}
    assert cats == {"control", "single", "double", "triple", "outside"}
    for effects, kind, profile, _ in bc.CASES.values():
        assert all(e in bc.EFFECT_RANGES for e in effects)
        assert profile in bc.PROFILES and kind in ("sine", "triangle", "multisine", "square", "steps")


#: Regenerated vs stored bench record, per channel, relative to the channel's peak: the CSV
#: holds %.9g (rounding of at most 5e-9 of the peak), so text equality is not a property of
#: the generator (with OPENBLAS_CORETYPE=Prescott one value's 9th digit flipped); the physics
#: reproduces far below that.  Worst measured: see the test.
BENCH_RECORD_TOL = 1e-8


@pytest.mark.skipif(not (STORED / "manifest.json").exists(), reason="no stored bench records")
def test_stored_bench_records_regenerate():
    """Three of the six stored records (one per code path: linear with diffusion and
    heteroscedastic noise; glitch and dropped samples; the RK4 path), to keep this fast:
    the metadata and header lines as text, the numbers within BENCH_RECORD_TOL of each
    channel's peak (measured 5.0e-9 with the default and the Prescott kernels: the print
    rounding), the manifest entry exactly (draws and scalar arithmetic, no BLAS)."""
    manifest = json.loads((STORED / "manifest.json").read_text())
    assert len([r for e in manifest.values() for r in e["records"]]) <= 6
    for case in ("multisine-surface_resistance+ion_diffusion", "steps-control", "sine-nonlinear_capacitance"):
        entry = manifest[case]
        for name, meta in entry["records"].items():
            seed = int(name[4:-4])
            cols, fresh = bc.generate_bench_record(case, seed)
            path = STORED / case / name
            assert bc.csv_text(cols, fresh["drive"]).splitlines()[:3] == path.read_text().splitlines()[:3]
            stored = np.loadtxt(path, delimiter=",", comments="#", skiprows=3)
            for j, col in enumerate(("time_s", "voltage_V", "current_A", "tip_displacement_m")):
                err = np.max(np.abs(cols[col] - stored[:, j])) / np.max(np.abs(stored[:, j]))
                assert err <= BENCH_RECORD_TOL, (case, name, col, err)
            assert json.loads(json.dumps(fresh)) == meta
