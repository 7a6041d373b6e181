"""Independent simulator and recorder of bench-like trilayer-bender records.

Shares no code with pyactuator (it never imports it); see README.md beside this file for the
full description.  In short, for a PEDOT / PEO-NBR / PEDOT trilayer cantilever (SI units):

* electrical: a cell-centred RC ladder of ``cells`` cells, capacitor voltages as states,
  the rail nodes eliminated per record (tridiagonal KCL); integrated exactly with a
  symmetric eigendecomposition for linear circuits, with DOP853 at rtol 1e-12 for a
  voltage-dependent (``nonlinear_capacitance``) or time-dependent (``capacitance_drift``)
  capacitance;
* coupling: free curvature kappa = 2 alpha q / (w h^2 dx) of the charge q of each cell;
* beam: Euler-Bernoulli cantilever with Hermite cubic finite elements (consistent mass,
  mass-proportional viscous damping, exact work-equivalent load of the cell curvatures);
* readout: the tip transverse DOF, through the optional strain lag, back-relaxation and
  sensor lag, all written as one sum of first-order modal filters (partial fractions per
  beam mode) and integrated exactly for a cubic-Hermite interpolated cell charge (q and
  dq/dt are known exactly at every sample and switch instant);
* recording: 100 Hz, ideal voltage steps between samples, AR(1) noise and offsets.

Run ``python generator.py --out records`` to write a corpus; ``generate_record(case, seed)``
makes one record in memory.
"""

from __future__ import annotations

import argparse
import json
import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import linalg, sparse

try:                                  # optional: BLAS threads only slow these small problems
    from threadpoolctl import threadpool_limits
except ImportError:                   # pragma: no cover
    threadpool_limits = None
from scipy.integrate import solve_ivp
from scipy.signal import lfilter

# ----------------------------------------------------------------------------- protocol

SAMPLE_RATE_HZ = 100.0
N_SAMPLES = 3101                 # t = 0, 0.01, ..., 31.00 s
RECORD_S = (N_SAMPLES - 1) / SAMPLE_RATE_HZ
REST_S = 1.0                     # 0 V until REST_S + drive delay
AMPLITUDE_V = 1.5
HALF_PERIOD_S = 5.0              # 0.1 Hz square wave
CELLS = 240
ELEMENTS = 30
ODE_RTOL = 1e-12                 # DOP853 for the non-linear / time-varying ladder
SEED_SALT = 20240611             # part of every record's seed (see record_rng)

NOMINAL = {
    "length_m": 9.375e-3,
    "width_m": 2.0e-3,
    "thickness_m": 2.0e-4,
    "through_resistance_ohm": 645.0,
    "electrode_through_resistance_ohm": 0.0,   # 2 R_e,t; all of R_t is R_EHM
    "capacitance_F": 2.09e-3,
    "sheet_resistance_ohm_sq": 0.0,
    "leakage_resistance_ohm": None,            # None = no leakage (infinite R_cc)
    "contact_resistance_ohm": 0.0,
    "strain_to_charge_m3_C": 4.56e-10,
    "young_modulus_Pa": 2.0e8,
    "damping_N_s_m2": 0.38,
    "density_kg_m3": 1600.0,
}

NOMINAL_TOML = """\
name = "nominal-9375x2000x200"
[geometry]
length_m = 9.375e-3
width_m = 2.0e-3
thickness_m = 2.0e-4
[electrochemical]
through_resistance_ohm = 645.0
capacitance_F = 2.09e-3
sheet_resistance_ohm_sq = 0.0
leakage_resistance_ohm = inf
[coupling]
strain_to_charge_m3_C = 4.56e-10
[mechanical]
young_modulus_Pa = 2.0e8
damping_N_s_m2 = 0.38
density_kg_m3 = 1600.0
"""

CSV_METADATA = (
    ("sample", "PEDOT/PEO-NBR trilayer, 9375 x 2000 x 200 um"),
    ("drive", "square +/-1.5 V at 0.1 Hz after about 1 s at rest"),
)

#: Uniform ranges (low, high) of each effect's values, drawn in this order.
EFFECT_RANGES = {
    "leakage": {"leakage_resistance_ohm": (2000.0, 4000.0)},
    "surface_resistance": {"sheet_resistance_ohm_sq": (25.0, 45.0)},
    "ion_diffusion": {"diffusion_fraction": (0.3, 0.5), "diffusion_time_s": (3.0, 8.0)},
    "strain_lag": {"strain_lag_time_s": (0.2, 0.5)},
    "nonlinear_capacitance": {"beta_1_V2": (0.25, 0.4)},
    "back_relaxation": {"fraction": (0.2, 0.3), "time_s": (3.0, 6.0)},
    "capacitance_drift": {"relative_rise": (0.10, 0.20)},
}
OUTSIDE_LIST = ("back_relaxation", "capacitance_drift")
CASES = (
    "control", "leakage", "surface_resistance", "ion_diffusion", "strain_lag",
    "nonlinear_capacitance", "surface_resistance+ion_diffusion", "leakage+strain_lag",
    "back_relaxation", "capacitance_drift",
)
#: Scatter of the sample about the nominal values: relative sigma of a normal factor.
SCATTER_SIGMA = {"through_resistance_ohm": 0.06, "capacitance_F": 0.06,
                 "strain_to_charge_m3_C": 0.06, "young_modulus_Pa": 0.03}
SCATTER_CLIP = 0.15
NOISE_SIGMA = {"current_A": 20e-6, "tip_m": 2e-6, "voltage_V": 0.3e-3}


# ----------------------------------------------------------------------------- truth

def case_effects(case: str) -> tuple[str, ...]:
    """The effect names of a case folder name ("control" has none); unknown names raise."""
    if case not in CASES:
        raise ValueError(f"case {case!r}: unknown; allowed: {', '.join(CASES)}")
    return () if case == "control" else tuple(case.split("+"))


def record_rng(case: str, seed: int) -> np.random.Generator:
    """The random generator of record (case, seed): crc32 of the case name, seed and a salt."""
    return np.random.default_rng([SEED_SALT, zlib.crc32(case.encode()), int(seed)])


def draw_truth(case: str, rng: np.random.Generator, scatter: bool = True) -> dict:
    """Physical truth of one record: nominal values with scatter, plus the case's effects.

    The scatter normals are always drawn (so ``scatter=False`` changes nothing else).
    """
    z = rng.standard_normal(len(SCATTER_SIGMA))
    truth = dict(NOMINAL, cells=CELLS, elements=ELEMENTS, effects={}, scatter={})
    for (key, sigma), zk in zip(SCATTER_SIGMA.items(), z, strict=True):
        factor = float(np.clip(1.0 + sigma * zk, 1.0 - SCATTER_CLIP, 1.0 + SCATTER_CLIP)) if scatter else 1.0
        truth[key] = NOMINAL[key] * factor
        truth["scatter"][key] = factor
    for effect in case_effects(case):
        values = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in EFFECT_RANGES[effect].items()}
        if effect == "ion_diffusion":
            values["diffusion_capacitance_F"] = values["diffusion_fraction"] * truth["capacitance_F"]
        if effect == "capacitance_drift":
            values["over_s"] = RECORD_S
        if effect in ("leakage", "surface_resistance"):
            truth.update(values)                     # these act through base keys
        truth["effects"][effect] = values
    return truth


def draw_instrument(rng: np.random.Generator) -> dict:
    """Recording nuisances of one record (drive delay, sensor lag, offsets, AR(1) noise)."""
    delay = rng.uniform(0.0, 0.01)
    while not 1e-6 < delay < 0.01 - 1e-6:          # never (numerically) on a sample
        delay = rng.uniform(0.0, 0.01)
    return {
        "drive_delay_s": float(delay),
        "sensor_time_s": float(rng.uniform(0.0, 2e-3)),
        "current_offset_A": float(rng.uniform(-5e-6, 5e-6)),
        "displacement_offset_m": float(rng.uniform(-10e-6, 10e-6)),
        "noise": {
            "model": "AR(1)",
            "phi_current": float(rng.uniform(0.3, 0.6)),
            "phi_tip": float(rng.uniform(0.3, 0.6)),
            "sigma_current_A": NOISE_SIGMA["current_A"],
            "sigma_tip_m": NOISE_SIGMA["tip_m"],
            "sigma_voltage_V": NOISE_SIGMA["voltage_V"],
        },
    }


# ----------------------------------------------------------------------------- drive

def square_drive(delay_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Breakpoints [s] and levels [V]: level k holds from breakpoint k to breakpoint k + 1."""
    t_on = REST_S + delay_s
    switches = t_on + HALF_PERIOD_S * np.arange(int((RECORD_S - t_on) // HALF_PERIOD_S) + 1)
    switches = switches[switches < RECORD_S]
    levels = AMPLITUDE_V * (-1.0) ** np.arange(switches.size)
    return np.concatenate([[0.0], switches]), np.concatenate([[0.0], levels])


def drive_at(t: np.ndarray, breaks: np.ndarray, levels: np.ndarray, side: str = "right") -> np.ndarray:
    """Applied voltage [V] just after (side="right") or just before ("left") each instant t."""
    k = np.searchsorted(breaks, t, side=side) - 1
    return levels[np.clip(k, 0, None)]


# ----------------------------------------------------------------------------- ladder

@dataclass(frozen=True)
class Ladder:
    """The cell-centred RC ladder in capacitor-voltage coordinates x [V].

    States are the voltages of the double-layer capacitors C_k (first ``cells`` entries) and,
    with ion diffusion, of the diffusion capacitors C_d,k (next ``cells``).  Capacitor
    currents i_cap = -G x + b V [A]; clamp current i = c . x + d V [A]; the charge law of
    state j is q = C0_j (1 + drift_j t / RECORD_S) (x + beta_j x^3 / 3) [C].
    """

    G: np.ndarray         # (s, s) symmetric positive definite [S]
    b: np.ndarray         # (s,) [S]
    c: np.ndarray         # (s,) [S]
    d: float              # [S]
    C0: np.ndarray        # (s,) [F]
    beta: np.ndarray      # (s,) [1/V^2]
    drift: np.ndarray     # (s,) [-]
    cells: int

    @property
    def is_linear(self) -> bool:
        """True when every capacitor is constant (exact eigen-propagation applies)."""
        return not (self.beta.any() or self.drift.any())

    def cell_charge(self, q: np.ndarray) -> np.ndarray:
        """Straining charge of each cell [C]: C_k's charge plus C_d,k's (axis 0 = states)."""
        return q.reshape((-1, self.cells) + q.shape[1:]).sum(axis=0)


def _shunt_cell(truth: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """One cell's shunt 2 R_e,t + [R_cc || (R_EHM + C) (|| (R_d + C_d))], cell values.

    Returns the capacitances C0 [F] and the coefficients [S] of the capacitor currents
    i_cap = P u + Q x and of the current leaving the rail, i_shunt = sigma_u u - sigma_x . x
    (u the rail voltage, x the cell's capacitor voltages; R_e,t = 0 makes node m the rail).
    """
    n = truth["cells"]
    r_a = truth["electrode_through_resistance_ohm"] * n
    g = [1.0 / ((truth["through_resistance_ohm"] - truth["electrode_through_resistance_ohm"]) * n)]
    C0 = [truth["capacitance_F"] / n]
    diffusion = truth["effects"].get("ion_diffusion")
    if diffusion:
        C_d = diffusion["diffusion_capacitance_F"]
        g.append(C_d / (diffusion["diffusion_time_s"] * n))     # 1 / (R_d n), R_d = tau_d / C_d
        C0.append(C_d / n)
    g, C0 = np.array(g), np.array(C0)
    leak = truth["leakage_resistance_ohm"]
    g_cc = 0.0 if leak is None else 1.0 / (leak * n)
    if r_a > 0:                                    # node m between 2 R_e,t and the branches
        g_a = 1.0 / r_a
        g_m = g_a + g_cc + g.sum()
        mu_u, mu = g_a / g_m, g / g_m
        sigma_u, sigma_x = g_a * (1.0 - mu_u), g_a * mu
    else:                                          # m is the rail node itself
        mu_u, mu = 1.0, np.zeros_like(g)
        sigma_u, sigma_x = g_cc + g.sum(), g
    P = g * mu_u
    Q = g[:, None] * (mu[None, :] - np.eye(g.size))
    return C0, P, Q, sigma_u, sigma_x


def build_ladder(truth: dict) -> Ladder:
    """The ladder of ``truth`` (keys as in NOMINAL plus cells and effects); see README.md.

    Rail: half a series resistor r_s / 2 (+ contact resistance) from the clamp to cell 0's
    centre, r_s = 2 R_sq dx / w between neighbouring centres, none beyond the last cell.
    """
    n = truth["cells"]
    C0, P, Q, sigma_u, sigma_x = _shunt_cell(truth)
    kinds = C0.size
    r_s = 2.0 * truth["sheet_resistance_ohm_sq"] * truth["length_m"] / n / truth["width_m"]
    r_first = 0.5 * r_s + truth["contact_resistance_ohm"]
    S = np.kron(sigma_x[None, :], np.eye(n))                 # (n, s): sigma_x . x_k
    if r_first == 0.0:                                       # every rail node is the clamp
        Uv, Ux = np.ones(n), np.zeros((n, kinds * n))
        c, d = -S.sum(axis=0), n * sigma_u
    else:
        nodes = n if r_s > 0 else 1
        E = np.eye(n) if r_s > 0 else np.ones((n, 1))        # cell -> rail node
        T = np.diag(E.T @ np.full(n, sigma_u))
        if nodes > 1:
            lap = np.diag(np.r_[1.0, np.full(n - 2, 2.0), 1.0]) - np.eye(n, k=1) - np.eye(n, k=-1)
            T += lap / r_s
        T[0, 0] += 1.0 / r_first
        rhs = np.column_stack([np.eye(nodes)[:, 0] / r_first, E.T @ S])
        sol = E @ np.linalg.solve(T, rhs)
        Uv, Ux = sol[:, 0], sol[:, 1:]
        c, d = -Ux[0] / r_first, (1.0 - Uv[0]) / r_first
    cell = np.tile(np.arange(n), kinds)
    P_state = np.repeat(P, n)
    A = np.kron(Q, np.eye(n)) + P_state[:, None] * Ux[cell]
    G = -A
    if not np.allclose(G, G.T, rtol=1e-10, atol=1e-14 * np.abs(G).max()):
        raise RuntimeError("ladder conductance matrix is not symmetric")
    beta = np.zeros(kinds * n)
    drift = np.zeros(kinds * n)
    beta[:n] = truth["effects"].get("nonlinear_capacitance", {}).get("beta_1_V2", 0.0)
    drift[:n] = truth["effects"].get("capacitance_drift", {}).get("relative_rise", 0.0)
    return Ladder(0.5 * (G + G.T), P_state * Uv[cell], c, float(d), np.repeat(C0, n), beta, drift, n)


def ladder_impedance(lad: Ladder, omega_rad_s: np.ndarray) -> np.ndarray:
    """Small-signal clamp impedance Z(j omega) [ohm] of a linear ladder."""
    z = []
    for w in np.atleast_1d(omega_rad_s):
        x = np.linalg.solve(1j * w * np.diag(lad.C0) + lad.G, lad.b)
        z.append(1.0 / (lad.d + lad.c @ x))
    return np.array(z)


def capacitor_voltage(lad: Ladder, q: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Voltages x [V] of the capacitor charges q [C] (axis 0 = states) at time(s) t [s].

    Inverts q = C0 (1 + drift t / T) (x + beta x^3 / 3) in closed form
    (x = 2 / sqrt(beta) sinh(asinh(1.5 sqrt(beta) u) / 3) with u = q / (C0 (1 + drift t / T))).
    """
    shape = (-1,) + (1,) * (np.ndim(q) - 1)
    cap = lad.C0.reshape(shape) * (1.0 + lad.drift.reshape(shape) * np.asarray(t) / RECORD_S)
    u = q / cap
    beta = np.broadcast_to(lad.beta.reshape(shape), u.shape)
    x = u.copy()
    nl = beta > 0
    rb = np.sqrt(beta[nl])
    x[nl] = 2.0 / rb * np.sinh(np.arcsinh(1.5 * rb * u[nl]) / 3.0)
    return x


def charges_exact(lad: Ladder, grid: np.ndarray, breaks: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """Capacitor voltages [V] at the instants ``grid`` [s] of a linear ladder from rest.

    Piecewise-constant drive (``levels`` from ``breaks`` on), propagated exactly in the
    eigenbasis of C^-1/2 G C^-1/2 (one symmetric eigendecomposition).
    """
    s = 1.0 / np.sqrt(lad.C0)
    lam, U = np.linalg.eigh(s[:, None] * lad.G * s[None, :])
    beta_in = U.T @ (s * lad.b)
    seg = np.searchsorted(breaks, grid, side="right") - 1
    Z = np.empty((lam.size, grid.size))
    z = np.zeros(lam.size)
    for j, (t0, V) in enumerate(zip(breaks, levels, strict=True)):
        z_ss = beta_in * V / lam
        idx = np.flatnonzero(seg == j)
        Z[:, idx] = z_ss[:, None] + np.exp(-np.outer(lam, grid[idx] - t0)) * (z - z_ss)[:, None]
        if j + 1 < breaks.size:
            z = z_ss + np.exp(-lam * (breaks[j + 1] - t0)) * (z - z_ss)
    return s[:, None] * (U @ Z)


def charges_ode(lad: Ladder, grid: np.ndarray, breaks: np.ndarray, levels: np.ndarray,
                rtol: float = ODE_RTOL) -> np.ndarray:
    """Capacitor voltages [V] at ``grid`` for a non-linear / drifting ladder from rest.

    States are the charges; DOP853 (the ladder is not stiff: every rate is below
    1 / (R_EHM C) and 1 / tau_d), restarted at each breakpoint; atol = rtol x C0 x 1 V.
    """
    G = sparse.csr_matrix(lad.G)
    seg = np.searchsorted(breaks, grid, side="right") - 1
    Xq = np.zeros((lad.C0.size, grid.size))
    q = np.zeros(lad.C0.size)
    for j, V in enumerate(levels):
        t1 = breaks[j + 1] if j + 1 < breaks.size else grid[-1]
        idx = np.flatnonzero(seg == j)
        t_eval = np.append(grid[idx], t1) if t1 > grid[idx[-1]] else grid[idx]

        def rhs(t, qq, V=V):
            return -(G @ capacitor_voltage(lad, qq, t)) + lad.b * V

        sol = solve_ivp(rhs, (breaks[j], t1), q, method="DOP853", t_eval=t_eval,
                        rtol=rtol, atol=rtol * lad.C0)
        if not sol.success:
            raise RuntimeError(f"ladder integration failed: {sol.message}")
        Xq[:, idx] = sol.y[:, : idx.size]
        q = sol.y[:, -1]
    return capacitor_voltage(lad, Xq, grid)


def electrical_response(lad: Ladder, grid: np.ndarray, breaks: np.ndarray, levels: np.ndarray) -> dict:
    """Cell charges [C], their left / right time derivatives [A] and the clamp current [A].

    Derivatives are one-sided so that the drive steps (which are grid instants) are exact:
    ``dq_left`` uses the level before the instant, ``dq_right`` the level after it.
    """
    x = (charges_exact if lad.is_linear else charges_ode)(lad, grid, breaks, levels)
    q = lad.C0[:, None] * (1.0 + lad.drift[:, None] * grid / RECORD_S) * (x + lad.beta[:, None] * x**3 / 3.0)
    v_left, v_right = drive_at(grid, breaks, levels, "left"), drive_at(grid, breaks, levels, "right")
    i_cap = -(lad.G @ x)
    return {
        "q": lad.cell_charge(q),
        "dq_left": lad.cell_charge(i_cap + np.outer(lad.b, v_left)),
        "dq_right": lad.cell_charge(i_cap + np.outer(lad.b, v_right)),
        "current": lad.c @ x + lad.d * v_right,
    }


# ----------------------------------------------------------------------------- beam

def hermite_beam(truth: dict, elements: int) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness [N/m, N, N m] and consistent mass [kg ...] of the clamped Hermite FE beam.

    DOFs (w_i [m], theta_i [rad]) of nodes i = 1 .. elements (node 0 is clamped).
    """
    EI = truth["young_modulus_Pa"] * truth["width_m"] * truth["thickness_m"] ** 3 / 12.0
    rhoA = truth["density_kg_m3"] * truth["width_m"] * truth["thickness_m"]
    le = truth["length_m"] / elements
    ke = EI / le**3 * np.array([[12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                                [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
    me = rhoA * le / 420.0 * np.array([[156, 22 * le, 54, -13 * le], [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                                       [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
    ndof = 2 * (elements + 1)
    K, M = np.zeros((ndof, ndof)), np.zeros((ndof, ndof))
    for e in range(elements):
        sl = slice(2 * e, 2 * e + 4)
        K[sl, sl] += ke
        M[sl, sl] += me
    return K[2:, 2:], M[2:, 2:]


def curvature_load(truth: dict, elements: int) -> np.ndarray:
    """Work-equivalent nodal load [N or N m per C] of each cell's charge, (2 elements, cells).

    Cell k's free curvature is kappa = 2 alpha q_k / (w h^2 dx); the load of a free curvature
    is f = int E I kappa(x) N''(x) dx, integrated exactly over every cell / element overlap
    (N'' is linear in x: the midpoint rule is exact).
    """
    L, w, h = truth["length_m"], truth["width_m"], truth["thickness_m"]
    n = truth["cells"]
    EI = truth["young_modulus_Pa"] * w * h**3 / 12.0
    le = L / elements
    edges = np.union1d(np.linspace(0.0, L, n + 1), np.linspace(0.0, L, elements + 1))
    a, b = edges[:-1], edges[1:]
    mid = 0.5 * (a + b)
    cell = np.minimum((mid / (L / n)).astype(int), n - 1)
    elem = np.minimum((mid / le).astype(int), elements - 1)
    xi = mid / le - elem
    Npp = np.stack([(-6 + 12 * xi) / le**2, (-4 + 6 * xi) / le, (6 - 12 * xi) / le**2, (-2 + 6 * xi) / le])
    F = np.zeros((2 * (elements + 1), n))
    for r in range(4):
        np.add.at(F, (2 * elem + r, cell), (b - a) * Npp[r])
    return EI * 2.0 * truth["strain_to_charge_m3_C"] / (w * h**2 * (L / n)) * F[2:]


# ----------------------------------------------------------------------------- readout chain

@dataclass(frozen=True)
class TipChain:
    """Measured tip displacement as a sum of first-order filters of the cell charges q.

    x_f' = p_f x_f + W_f . q(t),  tip(t) = Re sum_f x_f(t)  [m]; poles p [1/s], W [m/(C s)].
    """

    poles: np.ndarray
    weights: np.ndarray


def beam_modes(truth: dict, elements: int) -> tuple[np.ndarray, np.ndarray]:
    """Natural angular frequencies [rad/s] (ascending) and mass-normalised mode shapes.

    Solved as M phi = mu K phi (mu = 1 / omega^2), which resolves the low modes (they carry
    the quasi-static response) to eps relative to the largest mu: the modal static tip is
    then within 7e-11 of kappa L^2 / 2, against 1.2e-9 for K phi = omega^2 M phi.
    """
    K, M = hermite_beam(truth, elements)
    mu, phi = linalg.eigh(M, K)
    mu, phi = mu[::-1], phi[:, ::-1]
    return 1.0 / np.sqrt(mu), phi / np.sqrt(mu)


def tip_chain(truth: dict, sensor_time_s: float) -> TipChain:
    """Partial fractions, per beam mode, of charge -> [strain lag] -> beam -> tip ->
    [back-relaxation y - f LP(y)] -> [sensor lag]; the shared real poles are merged."""
    elements = truth["elements"]
    omega, phi = beam_modes(truth, elements)
    G = phi.T @ curvature_load(truth, elements)              # modal force per cell charge
    tip = phi[2 * elements - 2]                              # w at x = L
    c = truth["damping_N_s_m2"] / (truth["density_kg_m3"] * truth["width_m"] * truth["thickness_m"])
    root = np.sqrt((omega**2 - c**2 / 4.0).astype(complex))
    mode_poles = np.column_stack([-c / 2 + 1j * root, -c / 2 - 1j * root])
    extra, zeros, gain = [], [], np.ones(1)
    fx = truth["effects"]
    if "strain_lag" in fx:
        extra.append(-1.0 / fx["strain_lag"]["strain_lag_time_s"])
        gain = gain / fx["strain_lag"]["strain_lag_time_s"]
    if "back_relaxation" in fx:
        f, tau = fx["back_relaxation"]["fraction"], fx["back_relaxation"]["time_s"]
        extra.append(-1.0 / tau)
        zeros.append(-(1.0 - f) / tau)
    if sensor_time_s > 0:
        extra.append(-1.0 / sensor_time_s)
        gain = gain / sensor_time_s
    poles = np.column_stack([mode_poles, np.tile(np.array(extra, dtype=complex), (omega.size, 1))])
    res = np.empty_like(poles)
    for k in range(poles.shape[1]):
        others = np.delete(poles, k, axis=1) - poles[:, k:k + 1]
        if np.min(np.abs(others)) < 1e-6 * np.abs(poles[:, k]).min():
            raise ValueError("readout chain has (nearly) repeated poles; change a time constant")
        num = np.prod([poles[:, k] - z for z in zeros], axis=0) if zeros else 1.0
        res[:, k] = tip * gain * num / np.prod(-others, axis=1)
    weights = [res[:, 0, None] * G, res[:, 1, None] * G] + [res[:, k] @ G for k in range(2, poles.shape[1])]
    return TipChain(np.concatenate([poles[:, 0], poles[:, 1], np.array(extra)]),
                    np.vstack([weights[0], weights[1]] + [w[None, :] for w in weights[2:]]))


def phi_functions(z: np.ndarray, kmax: int = 4) -> list[np.ndarray]:
    """phi_0 .. phi_kmax of z (phi_0 = e^z, phi_k = (phi_{k-1} - 1/(k-1)!) / z).

    Taylor series (30 terms) for |z| < 1, the recursion elsewhere.
    """
    z = np.asarray(z, dtype=complex)
    out = [np.exp(z)]
    for k in range(1, kmax + 1):
        out.append((out[-1] - 1.0 / math.factorial(k - 1)) / np.where(z == 0, 1.0, z))
    small = np.abs(z) < 1.0
    zs = z[small]
    for k in range(kmax + 1):
        series = np.zeros_like(zs)
        for i in range(29, -1, -1):
            series = series * zs + 1.0 / math.factorial(i + k)
        out[k][small] = series
    return out


def chain_response(chain: TipChain, grid: np.ndarray, q: np.ndarray, dq_left: np.ndarray,
                   dq_right: np.ndarray) -> np.ndarray:
    """Tip [m] at ``grid``, from rest, exact for cell charges that are cubic Hermite between
    grid instants (values q, one-sided derivatives dq_right at the start and dq_left at
    the end of each interval)."""
    u = chain.weights @ q
    d0 = (chain.weights @ dq_right)[:, :-1]
    d1 = (chain.weights @ dq_left)[:, 1:]
    h = np.diff(grid)[None, :]
    delta = u[:, 1:] - u[:, :-1]
    p0, p1, p2, p3, p4 = phi_functions(chain.poles[:, None] * h)
    g = h * (u[:, :-1] * p1 + d0 * h * p2 + 2.0 * (3.0 * delta - (2.0 * d0 + d1) * h) * p3
             + 6.0 * ((d0 + d1) * h - 2.0 * delta) * p4)
    x = np.zeros(chain.poles.size, dtype=complex)
    tip = np.zeros(grid.size)
    for n in range(grid.size - 1):
        x = p0[:, n] * x + g[:, n]
        tip[n + 1] = x.sum().real
    return tip


# ----------------------------------------------------------------------------- records

def simulate(truth: dict, instrument: dict) -> dict[str, np.ndarray]:
    """Noise-free, offset-free columns at the 100 Hz sample instants.

    ``instrument`` supplies ``drive_delay_s`` and ``sensor_time_s``; the voltage column is
    the applied voltage at each sample instant.
    """
    if threadpool_limits is not None:
        with threadpool_limits(limits=1):
            return _simulate(truth, instrument)
    return _simulate(truth, instrument)


def _simulate(truth: dict, instrument: dict) -> dict[str, np.ndarray]:
    """simulate() with the current BLAS thread setting."""
    t = np.arange(N_SAMPLES) / SAMPLE_RATE_HZ
    breaks, levels = square_drive(instrument["drive_delay_s"])
    grid = np.union1d(t, breaks)
    at = np.searchsorted(grid, t)
    elec = electrical_response(build_ladder(truth), grid, breaks, levels)
    tip = chain_response(tip_chain(truth, instrument["sensor_time_s"]), grid,
                         elec["q"], elec["dq_left"], elec["dq_right"])
    return {"time_s": t, "voltage_V": drive_at(t, breaks, levels),
            "current_A": elec["current"][at], "tip_displacement_m": tip[at]}


def ar1(rng: np.random.Generator, n: int, phi: float, sigma: float) -> np.ndarray:
    """Stationary AR(1) noise: x_k = phi x_{k-1} + e_k, marginal std ``sigma`` from k = 0."""
    e = rng.standard_normal(n) * sigma * math.sqrt(1.0 - phi**2)
    e[0] /= math.sqrt(1.0 - phi**2)
    return lfilter([1.0], [1.0, -phi], e)


def generate_record(case: str, seed: int, noise_free: bool = False, scatter: bool = True) -> tuple[dict, dict]:
    """One record of ``case`` with ``seed``: (columns, {"truth": ..., "instrument": ...}).

    ``noise_free`` keeps every draw (truth, drive delay, sensor lag) but zeroes the offsets
    and adds no noise; ``scatter=False`` keeps the nominal R_t, C, alpha and E.
    """
    rng = record_rng(case, seed)
    truth = draw_truth(case, rng, scatter)
    instrument = draw_instrument(rng)
    cols = simulate(truth, instrument)
    if noise_free:
        instrument.update(current_offset_A=0.0, displacement_offset_m=0.0)
        instrument["noise"] = {"model": "none"}
        return cols, {"truth": truth, "instrument": instrument}
    nz = instrument["noise"]
    n = cols["time_s"].size
    cols["voltage_V"] = cols["voltage_V"] + rng.standard_normal(n) * nz["sigma_voltage_V"]
    cols["current_A"] = (cols["current_A"] + instrument["current_offset_A"]
                         + ar1(rng, n, nz["phi_current"], nz["sigma_current_A"]))
    cols["tip_displacement_m"] = (cols["tip_displacement_m"] + instrument["displacement_offset_m"]
                                  + ar1(rng, n, nz["phi_tip"], nz["sigma_tip_m"]))
    return cols, {"truth": truth, "instrument": instrument}


def csv_text(cols: dict) -> str:
    """The record as CSV text: ``# key = value`` metadata, header, rows with ``%.9g``."""
    names = ("time_s", "voltage_V", "current_A", "tip_displacement_m")
    lines = [f"# {k} = {v}" for k, v in CSV_METADATA] + [",".join(names)]
    data = np.column_stack([cols[k] for k in names])
    lines += [",".join(f"{v:.9g}" for v in row) for row in data]
    return "\n".join(lines) + "\n"


def write_corpus(out_dir: str | Path, cases=CASES, seeds=range(3)) -> Path:
    """Write ``<case>/seed<k>.csv`` and ``<case>/params.toml`` for every case and seed, and
    merge their truth into ``out_dir/manifest.json``; returns the manifest path."""
    out = Path(out_dir)
    manifest_path = out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    for case in cases:
        effects = case_effects(case)
        folder = out / case
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "params.toml").write_text(NOMINAL_TOML)
        records = {}
        for seed in seeds:
            cols, meta = generate_record(case, seed)
            (folder / f"seed{seed}.csv").write_text(csv_text(cols))
            records[f"seed{seed}.csv"] = meta
        manifest[case] = {"effects": list(effects),
                          "outside_list": any(e in OUTSIDE_LIST for e in effects),
                          "nominal_params": "params.toml", "records": records}
    manifest_path.write_text(json.dumps(manifest, indent=1, sort_keys=False) + "\n")
    return manifest_path


def main(argv: list[str] | None = None) -> int:
    """Command line: ``generator.py --out DIR [--seeds K] [--cases CASE ...]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output folder (created)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 .. K-1 per case (default 3)")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES, metavar="CASE",
                    help="cases to write (default: all): " + ", ".join(CASES))
    args = ap.parse_args(argv)
    print(write_corpus(args.out, args.cases, range(args.seeds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
