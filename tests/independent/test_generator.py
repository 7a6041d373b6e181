"""Closed-form checks of the independent record generator, and of the stored corpus.

Every tolerance is about 10x the error achieved (README.md lists the achieved numbers).
Nothing here imports pyactuator.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import linalg
from scipy.optimize import brentq

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import generator as g  # noqa: E402 -- tests/independent is not a package: sys.path must be set up first

RECORDS = HERE / "records"
V = 1.5


def truth(**changes) -> dict:
    """Nominal truth (no scatter) with ``changes``; ``effects`` is a dict of effect values."""
    t = dict(g.NOMINAL, cells=g.CELLS, elements=g.ELEMENTS, effects={}, scatter={})
    t.update(changes)
    return t


def step(lad: g.Ladder, t: np.ndarray, t_on: float = 0.0) -> dict:
    """Response of a ladder to a step 0 -> V at ``t_on`` (a grid instant)."""
    return g.electrical_response(lad, t, np.array([0.0, t_on]) if t_on else np.array([0.0]),
                                 np.array([0.0, V]) if t_on else np.array([V]))


# ----------------------------------------------------------------------------- ladder

def single_rc_errors() -> tuple[float, float]:
    """Worst relative error of i(t) = V/R e^(-t/RC) and of q(t) = C V (1 - e^(-t/RC)) with no
    sheet resistance, over cells 1, 7, 240 and 2 R_e,t 0 or 10 % of R_t (no leakage)."""
    t = np.linspace(0.0, 40.0, 2001)
    ei = eq = 0.0
    for cells in (1, 7, 240):
        for r_et in (0.0, 64.5):
            tr = truth(cells=cells, electrode_through_resistance_ohm=r_et)
            R, C = tr["through_resistance_ohm"], tr["capacitance_F"]
            r = step(g.build_ladder(tr), t)
            ei = max(ei, np.abs(r["current"] - V / R * np.exp(-t / (R * C))).max() / (V / R))
            eq = max(eq, np.abs(r["q"].sum(axis=0) - C * V * (1 - np.exp(-t / (R * C)))).max() / (C * V))
    return ei, eq


def test_single_rc_step_is_exact_for_any_cell_count():
    ei, eq = single_rc_errors()
    assert ei < 7e-14             # 6.9e-15 with OpenBLAS's Prescott / Sandybridge kernels, 2.5e-15 with Haswell
    assert eq < 6e-14             # includes the plateau C V (t = 40 s = 30 R C)


def line_impedance_errors(cells=(30, 60, 120, 240)) -> np.ndarray:
    """|Z_ladder / Z_line - 1| at 0.1 and 1 Hz for R_sq = 35 ohm/sq, rows = cell counts;
    Z_line = sqrt(z / y) coth(L sqrt(z y)), z = 2 R_sq / w, y = 1 / ((R_t + 1/(j w C)) L)."""
    rsq, om = 35.0, 2 * np.pi * np.array([0.1, 1.0])
    out = []
    for n in cells:
        tr = truth(cells=n, sheet_resistance_ohm_sq=rsq)
        L = tr["length_m"]
        z = 2 * rsq / tr["width_m"]
        y = 1.0 / ((tr["through_resistance_ohm"] + 1.0 / (1j * om * tr["capacitance_F"])) * L)
        exact = np.sqrt(z / y) / np.tanh(L * np.sqrt(z * y))
        out.append(np.abs(g.ladder_impedance(g.build_ladder(tr), om) / exact - 1.0))
    return np.array(out)


def test_transmission_line_impedance_converges_as_cells_squared():
    err = line_impedance_errors()
    order = np.log2(err[:-1] / err[1:])
    assert np.all(np.abs(order - 2.0) < 1e-4)
    assert err[-1].max() < 1.5e-5


def dc_resistance_error(cells: int = 240) -> float:
    """Low-frequency limit of Re Z of the ladder, u'C G^-1 C u / (u'C u)^2 with u = G^-1 b,
    against its exact discrete value R_t + R (1/3 + 1/(6 N^2)), R = 2 R_sq L / w."""
    tr = truth(cells=cells, sheet_resistance_ohm_sq=35.0)
    lad = g.build_ladder(tr)
    u = np.linalg.solve(lad.G, lad.b)
    cu = lad.C0 * u
    r_eff = cu @ np.linalg.solve(lad.G, cu) / (u @ cu) ** 2
    R = 2 * 35.0 * tr["length_m"] / tr["width_m"]
    return abs(r_eff / (tr["through_resistance_ohm"] + R * (1 / 3 + 1 / (6 * cells**2))) - 1.0)


def test_dc_series_resistance_is_third_of_line_plus_second_order_error():
    assert dc_resistance_error() < 4e-11


def ion_diffusion_errors() -> tuple[float, float]:
    """(2 R_e,t = 0, 240 cells, with leakage) i = V/R e^(-t/RC) + V/R_d e^(-t/tau_d) + V/R_cc;
    (2 R_e,t = 64.5 ohm, 1 cell) the two-pole closed form of R_a + [(R+1/sC) || (R_d+1/sC_d)]:
    relative errors of the current."""
    t = np.linspace(0.0, 40.0, 2001)
    fx = {"ion_diffusion": {"diffusion_capacitance_F": 0.8e-3, "diffusion_time_s": 5.0}}
    tr = truth(effects=fx, leakage_resistance_ohm=3000.0)
    R, C, Rd = tr["through_resistance_ohm"], tr["capacitance_F"], 5.0 / 0.8e-3
    i = step(g.build_ladder(tr), t)["current"]
    exact = V / R * np.exp(-t / (R * C)) + V / Rd * np.exp(-t / 5.0) + V / 3000.0
    e0 = np.abs(i - exact).max() / (V / R)
    Ra, Re, Cd = 64.5, 645.0 - 64.5, 0.8e-3
    a1, a2 = Re * C, Rd * Cd
    A2, B = a1 * a2 + Ra * (a1 * Cd + a2 * C), a1 + a2 + Ra * (C + Cd)
    poles = np.roots([A2, B, 1.0])
    exact = sum(V * ((C + Cd) + p * (a1 * Cd + a2 * C)) / (2 * A2 * p + B) * np.exp(p * t) for p in poles)
    i = step(g.build_ladder(truth(cells=1, effects=fx, electrode_through_resistance_ohm=Ra)), t)["current"]
    return e0, np.abs(i - exact).max() / (V / R)


def test_ion_diffusion_closed_forms():
    e0, e1 = ion_diffusion_errors()
    assert e0 < 3e-13             # 2.8e-14 with OpenBLAS's Prescott / Sandybridge kernels, 1.0e-14 with Haswell
    assert e1 < 1.5e-14


def test_leakage_divides_the_voltage_behind_the_electrode_resistance():
    tr = truth(cells=50, leakage_resistance_ohm=3000.0, electrode_through_resistance_ohm=64.5)
    r = step(g.build_ladder(tr), np.linspace(0.0, 60.0, 601))
    assert r["current"][-1] == pytest.approx(V / (64.5 + 3000.0), rel=7e-14)        # achieved 7.1e-15
    assert r["q"][:, -1].sum() == pytest.approx(tr["capacitance_F"] * V * 3000.0 / 3064.5, rel=2e-14)


def test_ladder_is_reciprocal():
    tr = truth(sheet_resistance_ohm_sq=35.0, contact_resistance_ohm=5.0, leakage_resistance_ohm=3000.0,
               electrode_through_resistance_ohm=64.5,
               effects={"ion_diffusion": {"diffusion_capacitance_F": 0.8e-3, "diffusion_time_s": 5.0}})
    lad = g.build_ladder(tr)
    assert np.abs(lad.c + lad.b).max() < 1e-14 * np.abs(lad.b).max()
    assert np.linalg.eigvalsh(lad.G).min() > 0


# ----------------------------------------------------------------------------- ODE path

def ode_errors() -> dict[str, float]:
    """DOP853 path against: the exact linear path (beta = 0, square drive); the separable
    non-linear single RC t(v) = R C0 [-(1 + beta V^2) ln(1 - v/V) - beta (v^2/2 + V v)];
    the drifting single RC q(t) = V/(R g (a+1)) [(1+gt) - (1+gt0)^(a+1) (1+gt)^-a],
    g = drift / T, a = 1 / (R C0 g).  Errors relative to V resp. C0 V."""
    out = {}
    t = np.arange(g.N_SAMPLES) / g.SAMPLE_RATE_HZ
    breaks, levels = g.square_drive(0.0042)
    grid = np.union1d(t, breaks)
    lad = g.build_ladder(truth(cells=3))
    out["linear"] = np.abs(g.charges_ode(lad, grid, breaks, levels)
                           - g.charges_exact(lad, grid, breaks, levels)).max() / V
    beta = 0.33
    tr = truth(cells=3, effects={"nonlinear_capacitance": {"beta_1_V2": beta}})
    R, C0 = tr["through_resistance_ohm"], tr["capacitance_F"]
    tt = np.linspace(0.0, 20.0, 2001)
    lad = g.build_ladder(tr)
    x = g.capacitor_voltage(lad, step(lad, tt)["q"], tt)[0]
    t_of_v = R * C0 * (-(1 + beta * V**2) * np.log(1 - x / V) - beta * (x**2 / 2 + V * x))
    out["nonlinear"] = np.abs((t_of_v - tt) * (V - x) / (R * C0 * (1 + beta * x**2))).max() / V
    out["nonlinear_plateau"] = abs(step(g.build_ladder(tr), np.linspace(0.0, 120.0, 61))["q"][:, -1].sum()
                                   / (C0 * (V + beta * V**3 / 3)) - 1.0)
    rise, t0 = 0.15, 1.0
    tr = truth(cells=3, effects={"capacitance_drift": {"relative_rise": rise, "over_s": g.RECORD_S}})
    tt = np.union1d(t, [t0])
    q = step(g.build_ladder(tr), tt, t_on=t0)["q"].sum(axis=0)
    gg = rise / g.RECORD_S
    a = 1.0 / (R * C0 * gg)
    exact = V / (R * gg * (a + 1)) * ((1 + gg * tt) - (1 + gg * t0) ** (a + 1) * (1 + gg * tt) ** -a)
    exact[tt < t0] = 0.0
    out["drift"] = np.abs(q - exact).max() / (C0 * V)
    return out


def test_ode_path_against_closed_forms():
    e = ode_errors()
    assert e["linear"] < 2e-11
    assert e["nonlinear"] < 2e-11
    # DOP853 at rtol 1e-12 sets this error, not round-off: which steps the controller takes
    # follows the last bits of the BLAS kernels (1.5e-14 here, 7.9e-13 with OpenBLAS's
    # Prescott / Sandybridge kernels)
    assert e["nonlinear_plateau"] < 8e-12
    assert e["drift"] < 1.5e-11


# ----------------------------------------------------------------------------- beam

def beam_static_errors() -> tuple[float, float, float]:
    """Tip under uniform free curvature vs kappa L^2 / 2 (K solve, and the readout chain's DC
    gain), and under a linearly varying charge vs int kappa(x) (L - x) dx (K solve)."""
    tr = truth()
    L, w, h = tr["length_m"], tr["width_m"], tr["thickness_m"]
    n, M = tr["cells"], tr["elements"]
    K, _ = g.hermite_beam(tr, M)
    F = g.curvature_load(tr, M)
    q = np.full(n, 1e-5)
    kappa = 2 * tr["strain_to_charge_m3_C"] * q / (w * h**2 * L / n)
    tip = kappa[0] * L**2 / 2
    e_solve = abs(np.linalg.solve(K, F @ q)[2 * M - 2] / tip - 1)
    chain = g.tip_chain(tr, 1e-3)
    e_chain = abs((-(chain.weights @ q) / chain.poles).sum().real / tip - 1)
    x = np.linspace(0.0, L, n + 1)
    q = 1e-5 * (1 + 0.5 * (x[1:] + x[:-1]) / L)
    kappa = 2 * tr["strain_to_charge_m3_C"] * q / (w * h**2 * L / n)
    tip = np.sum(kappa * ((L - x[:-1]) ** 2 - (L - x[1:]) ** 2) / 2)
    e_lin = abs(np.linalg.solve(K, F @ q)[2 * M - 2] / tip - 1)
    return e_solve, e_chain, e_lin


def test_static_tip_is_exact():
    e_solve, e_chain, e_lin = beam_static_errors()
    assert e_solve < 7e-10
    assert e_chain < 7e-10
    assert e_lin < 7e-10


def first_frequency_errors(elements=(4, 8, 16, 30)) -> np.ndarray:
    """Relative error of the first natural frequency vs (beta_1 L)^2 / (2 pi) sqrt(EI / (rho A L^4)),
    beta_1 L the first root of 1 + cos x cosh x = 0."""
    tr = truth()
    b1 = brentq(lambda x: 1 + np.cos(x) * np.cosh(x), 1.5, 2.5, xtol=1e-15)
    EI = tr["young_modulus_Pa"] * tr["width_m"] * tr["thickness_m"] ** 3 / 12
    rhoA = tr["density_kg_m3"] * tr["width_m"] * tr["thickness_m"]
    f1 = b1**2 / (2 * np.pi) * np.sqrt(EI / (rhoA * tr["length_m"] ** 4))
    return np.array([g.beam_modes(tr, m)[0][0] / (2 * np.pi) / f1 - 1 for m in elements])


def test_first_frequency_converges_fourth_order():
    err = first_frequency_errors()
    order = np.log(err[:-1] / err[1:]) / np.log(np.array([8, 16, 30]) / np.array([4, 8, 16]))
    assert np.all(np.abs(order - 4.0) < 0.15)
    assert 0 < err[-1] < 1.2e-8


def test_every_mode_decays_at_half_the_mass_damping_rate():
    tr = truth()
    chain = g.tip_chain(tr, 0.0)
    gamma = tr["damping_N_s_m2"] / (2 * tr["density_kg_m3"] * tr["width_m"] * tr["thickness_m"])
    assert np.allclose(chain.poles.real, -gamma, rtol=1e-12)


# ----------------------------------------------------------------------------- readout chain

def chain_reference_error() -> float:
    """Tip from the partial-fraction chain vs a dense matrix-exponential propagation of the
    whole coupled system (ladder, strain lag on the load, beam, back-relaxation, sensor lag),
    6 cells, 4 elements, a soft beam (so expm is accurate); relative to the tip range."""
    fx = {"ion_diffusion": {"diffusion_capacitance_F": 0.8e-3, "diffusion_time_s": 5.0},
          "strain_lag": {"strain_lag_time_s": 0.3}, "back_relaxation": {"fraction": 0.25, "time_s": 4.0}}
    tr = truth(cells=6, elements=4, sheet_resistance_ohm_sq=35.0, young_modulus_Pa=2e4,
               damping_N_s_m2=3.8e-3, effects=fx)
    sensor = 1.5e-3
    breaks, levels = np.array([0.0, 0.2035, 1.2035, 2.2035]), np.array([0.0, V, -V, V])
    grid = np.union1d(np.arange(301) / 100.0, breaks)
    el = g.electrical_response(g.build_ladder(tr), grid, breaks, levels)
    tip = g.chain_response(g.tip_chain(tr, sensor), grid, el["q"], el["dq_left"], el["dq_right"])

    lad = g.build_ladder(tr)
    s, n, M = lad.C0.size, tr["cells"], tr["elements"]
    K, Mass = g.hermite_beam(tr, M)
    nd = 2 * M
    c = tr["damping_N_s_m2"] / (tr["density_kg_m3"] * tr["width_m"] * tr["thickness_m"])
    N = s + 3 * nd + 2                      # x, lagged load, displacement, velocity, LP, sensor
    A, b = np.zeros((N, N)), np.zeros(N)
    ix, iF, idd, iv = slice(0, s), slice(s, s + nd), slice(s + nd, s + 2 * nd), slice(s + 2 * nd, s + 3 * nd)
    A[ix, ix], b[ix] = -lad.G / lad.C0[:, None], lad.b / lad.C0
    load = g.curvature_load(tr, M) @ np.kron(np.ones((1, s // n)), np.eye(n)) * lad.C0
    A[iF, iF], A[iF, ix] = -np.eye(nd) / 0.3, load / 0.3
    Minv = np.linalg.inv(Mass)
    A[idd, iv], A[iv, idd], A[iv, iv], A[iv, iF] = np.eye(nd), -Minv @ K, -c * np.eye(nd), Minv
    A[N - 2, s + nd + 2 * M - 2], A[N - 2, N - 2] = 1 / 4.0, -1 / 4.0
    A[N - 1, s + nd + 2 * M - 2], A[N - 1, N - 2], A[N - 1, N - 1] = 1 / sensor, -0.25 / sensor, -1 / sensor
    z, ref = np.zeros(N), [0.0]
    for k in range(grid.size - 1):
        aug = np.zeros((N + 1, N + 1))
        aug[:N, :N], aug[:N, N] = A, b * g.drive_at(grid[k:k + 1], breaks, levels)[0]
        E = linalg.expm(aug * (grid[k + 1] - grid[k]))
        z = E[:N, :N] @ z + E[:N, N]
        ref.append(z[N - 1])
    ref = np.array(ref)
    return np.abs(tip - ref).max() / np.ptp(ref)


def test_readout_chain_matches_dense_matrix_exponential():
    assert chain_reference_error() < 2e-10


def phi_function_error() -> float:
    """Worst relative error of phi_0 .. phi_4 against the top row of expm of the (5 x 5)
    matrix [[z, 1, 0, ...], [0, 0, 1, ...], ...], on both sides of the |z| = 1 switch."""
    z = np.array([0.0, 1e-3, 0.5 - 0.2j, 0.999, 1.001, -1.001, -3 + 7.6j, -0.02, 40j - 3, -1e3])
    phis = g.phi_functions(z)
    worst = 0.0
    for k, zk in enumerate(z):
        A = np.diag(np.ones(4, dtype=complex), 1)
        A[0, 0] = zk
        ref = linalg.expm(A)[0]
        got = np.array([phis[j][k] for j in range(5)])
        worst = max(worst, np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1e-300)))
    return worst


def test_phi_functions_match_matrix_exponential():
    assert phi_function_error() < 4e-14


# ----------------------------------------------------------------------------- recording

def ar1_errors(n: int = 200_000, phi: float = 0.45, sigma: float = 2e-6) -> tuple[float, float]:
    """(phi_hat - phi) / SE and (sigma_hat / sigma - 1) / SE of one long AR(1) series."""
    x = g.ar1(np.random.default_rng(7), n, phi, sigma)
    phi_hat = np.dot(x[1:], x[:-1]) / np.dot(x, x)
    se_phi = np.sqrt((1 - phi**2) / n)
    se_sig = np.sqrt((1 + phi**2) / (2 * n * (1 - phi**2)))
    return (phi_hat - phi) / se_phi, (x.std() / sigma - 1) / se_sig


def test_ar1_recovers_phi_and_marginal_sigma():
    z_phi, z_sig = ar1_errors()
    assert abs(z_phi) < 4 and abs(z_sig) < 4


def test_ar1_is_stationary_from_the_first_sample():
    x0 = np.array([g.ar1(np.random.default_rng(k), 2, 0.6, 1.0)[0] for k in range(4000)])
    assert abs(x0.std() - 1.0) < 4 * np.sqrt(0.5 / 4000)


def test_square_drive_switches_between_samples():
    breaks, levels = g.square_drive(0.0063)
    assert np.allclose(breaks[1:], 1.0063 + 5.0 * np.arange(6))
    assert list(levels) == [0.0, V, -V, V, -V, V, -V]
    t = np.arange(g.N_SAMPLES) / g.SAMPLE_RATE_HZ
    assert t[-1] == 31.0 and g.drive_at(t, breaks, levels)[100] == 0.0
    assert g.drive_at(t, breaks, levels)[101] == V and g.drive_at(t, breaks, levels)[601] == -V


# ----------------------------------------------------------------------------- stored corpus

def manifest() -> dict:
    """The stored manifest.json."""
    return json.loads((RECORDS / "manifest.json").read_text())


def test_corpus_layout():
    m = manifest()
    assert list(m) == list(g.CASES)
    for case, entry in m.items():
        assert entry["effects"] == list(g.case_effects(case))
        assert entry["outside_list"] == any(e in g.OUTSIDE_LIST for e in entry["effects"])
        assert (RECORDS / case / "params.toml").read_text() == g.NOMINAL_TOML
        assert sorted(entry["records"]) == ["seed0.csv", "seed1.csv", "seed2.csv"]
        for name in entry["records"]:
            head = [ln for ln in (RECORDS / case / name).read_text().splitlines()[:3]]
            assert head[:2] == [f"# {k} = {v}" for k, v in g.CSV_METADATA]
            assert head[2] == "time_s,voltage_V,current_A,tip_displacement_m"


#: Regenerated vs stored record, per channel, relative to the channel's peak.  The CSV holds
#: %.9g, which rounds each value by at most 5e-9 of itself (so of the peak); the generator
#: itself reproduces the physics to about 1e-12 on another BLAS / LAPACK build (README.md), far
#: below that.  Worst achieved over the probes (OpenBLAS kernels, threads, numpy features,
#: lowest numpy / scipy): 3.3e-9 (the voltage channel: print rounding, the same on every probe).
RECORD_TOL = 1e-8


@pytest.mark.parametrize("case, seed", [("surface_resistance+ion_diffusion", 1), ("nonlinear_capacitance", 2)])
def test_stored_record_is_reproduced(case, seed):
    cols, meta = g.generate_record(case, seed)
    path = RECORDS / case / f"seed{seed}.csv"
    # the header is fixed text (no computed number): identical
    assert path.read_text().splitlines()[:3] == g.csv_text({k: v[:0] for k, v in cols.items()}).splitlines()
    stored = np.loadtxt(path, delimiter=",", comments="#", skiprows=3)
    for j, name in enumerate(("time_s", "voltage_V", "current_A", "tip_displacement_m")):
        err = np.max(np.abs(cols[name] - stored[:, j])) / np.max(np.abs(stored[:, j]))
        assert err <= RECORD_TOL, (name, err)
    # the manifest entry is bit-for-bit: numpy's Generator draws and correctly rounded scalar
    # arithmetic (uniform scaling, 1 + sigma z, clip, products), no BLAS or LAPACK; libm enters
    # only the normal ziggurat's accept test (exp), which a last-bit difference could flip only
    # for a draw within an ulp of the boundary
    assert json.loads(json.dumps(meta)) == manifest()[case]["records"][f"seed{seed}.csv"]


def test_stored_noise_matches_its_manifest():
    """Stored record minus its noise-free twin: mean = offset, std = sigma, lag 1 = phi."""
    case, seed = "control", 0
    clean, _ = g.generate_record(case, seed, noise_free=True)
    inst = manifest()[case]["records"][f"seed{seed}.csv"]["instrument"]
    data = np.loadtxt(RECORDS / case / f"seed{seed}.csv", delimiter=",", comments="#", skiprows=3)
    n = data.shape[0]
    for col, key, off, phi in ((2, "current_A", "current_offset_A", "phi_current"),
                               (3, "tip_displacement_m", "displacement_offset_m", "phi_tip")):
        r = data[:, col] - clean[key]
        sigma, p = inst["noise"]["sigma_" + ("current_A" if col == 2 else "tip_m")], inst["noise"][phi]
        rc = r - r.mean()
        assert abs(r.mean() - inst[off]) < 4 * sigma * np.sqrt((1 + p) / ((1 - p) * n))
        assert abs(rc.std() / sigma - 1) < 4 * np.sqrt((1 + p**2) / (2 * n * (1 - p**2)))
        assert abs(np.dot(rc[1:], rc[:-1]) / np.dot(rc, rc) - p) < 4 * np.sqrt((1 - p**2) / n)
    v = data[:, 1] - clean["voltage_V"]
    assert abs(v.std() / inst["noise"]["sigma_voltage_V"] - 1) < 4 / np.sqrt(2 * n)
