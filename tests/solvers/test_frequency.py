"""Frequency response (solvers.frequency): against closed forms, the dense state equations and time domain.

Measured when written (N = cells, relative errors, max over 1 mHz .. 1 kHz):

* clamp Z vs the finite RC transmission line, centred layout: 1.1e-3, 2.8e-4, 6.9e-5, 1.7e-5, 4.3e-6
  at N = 10, 20, 40, 80, 160, observed order 2.000 (sheet only, with contact resistance, with
  leakage and R_e,t alike); forward layout 3.1e-2 .. 1.8e-3, order 1.01;
* a sample without sheet resistance (every cell in parallel) matches its lumped closed form to 3e-14 at any N,
  ion diffusion's extra branch and strain lag's factor to 5e-16;
* modal solution vs a dense (row- and column-equilibrated) solve of (j omega I - A) x = B on the state
  equations: 9e-13 (Z), 2.5e-9 (tip);
  Z vs a sparse nodal solve of the circuit's elements written in the test (N = 100): 4e-11;
* tip / V at 0 Hz vs the static cantilever alpha C L / (w h^2): 2e-14 (with leakage: its divider, 2e-14);
  every linear effect at once vs the end of a 600 s native step: 1e-15;
* a 100 Hz sine in the time-domain solvers (native mse, transformer tf), after the transients: Z and tip / V
  to 6e-13 and 8e-14 (tf: 2e-11) once the sampled drive's sinc^2 factor is applied;
* |tip / V| peak (damping / 100) vs the discrete first mode: 1.7e-5; Richardson-extrapolated in N
  (N = 40, 80) vs the Euler-Bernoulli closed form: 3e-5.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from pyactuator import SineWave, StepWave
from pyactuator.errors import ParameterError
from pyactuator.model.actuator import ActuatorModel, beam_displacement_operator
from pyactuator.solvers.frequency import FrequencyResponse, frequency_response, log_frequencies
from pyactuator.solvers.native import NativeSolver
from pyactuator.solvers.transformer import TFCoupling, coupling_voltage_map, tf_state_space

F = np.logspace(-3, 3, 25)
LINEAR_EFFECTS = ("leakage", "surface_resistance", "contact_resistance", "ion_diffusion", "strain_lag")


def shunt_impedance(p, w):
    """Impedance of the whole sample's shunt, 2 R_e,t + (R_cc || (R_EHM + 1 / (j w C))) [ohm] (eq. 2.1)."""
    e = p.electrochemical
    r_ehm = e.through_resistance_ohm - e.electrode_through_resistance_ohm
    branch = r_ehm + 1.0 / (1j * w * e.capacitance_F)
    return e.electrode_through_resistance_ohm + 1.0 / (1.0 / branch + 1.0 / e.leakage_resistance_ohm)


def transmission_line(p, f_Hz):
    """Clamp impedance of the continuous line, derived here from the telegrapher equations.

    dV/dx = -z I, dI/dx = -y V on 0 < x < L with I(L) = 0 (open far end) give
    V = A cosh(g (L - x)), I = (A / Z0) sinh(g (L - x)), Z0 = sqrt(z / y), g = sqrt(z y), so
    V(0) / I(0) = Z0 coth(g L); z = 2 R_sq / w (both electrodes) and y = 1 / (L Z_shunt)
    (the shunt of the whole sample spread over the length); the contact resistance is in series.
    """
    g = p.geometry
    w = 2 * np.pi * np.asarray(f_Hz)
    z = 2 * p.electrochemical.sheet_resistance_ohm_sq / g.width_m
    y = 1.0 / (g.length_m * shunt_impedance(p, w))
    return np.sqrt(z / y) / np.tanh(g.length_m * np.sqrt(z * y)) + p.electrochemical.contact_resistance_ohm


def observed_order(ns, errs):
    return -np.polyfit(np.log(ns), np.log(errs), 1)[0]


CASES = {
    "sheet": dict(sheet_resistance_ohm_sq=50.0),
    "sheet+contact": dict(sheet_resistance_ohm_sq=50.0, contact_resistance_ohm=100.0),
    "sheet+leakage+R_et": dict(sheet_resistance_ohm_sq=50.0, leakage_resistance_ohm=3000.0,
                               electrode_through_resistance_ohm=100.0),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("layout,order,last", [("centred", 2.0, 2e-4), ("forward", 1.0, 4e-2)])
def test_impedance_converges_to_the_transmission_line(paper, case, layout, order, last):
    p = paper.replace(**CASES[case])
    exact = transmission_line(p, F)
    ns = [10, 20, 40, 80]
    errs = [np.max(np.abs(frequency_response(p, F, n, layout).impedance_ohm / exact - 1)) for n in ns]
    got = observed_order(ns, errs)
    print(f"{case} {layout}: errors {['%.3e' % e for e in errs]} at N = {ns}, observed order {got:.4f}")
    assert abs(got - order) < 0.05
    assert errs[-1] < last


def test_sample_without_sheet_resistance_is_its_lumped_circuit_at_any_n(paper):
    """No series resistance along the electrodes: the N cells are in parallel, Z is exact at every N."""
    p = paper.replace(leakage_resistance_ohm=3000.0, electrode_through_resistance_ohm=100.0,
                      contact_resistance_ohm=30.0)
    exact = p.electrochemical.contact_resistance_ohm + shunt_impedance(p, 2 * np.pi * F)
    for n in (1, 3, 10):
        err = np.max(np.abs(frequency_response(p, F, n).impedance_ohm / exact - 1))
        assert err < 3e-13, (n, err)


def test_ion_diffusion_and_strain_lag_closed_forms(paper):
    """Lumped sample with ion diffusion: a second R_d + C_d branch in parallel; strain lag: the tip
    times 1 / (1 + j omega tau), the current unchanged."""
    w = 2 * np.pi * F
    base = frequency_response(paper, F, 4)
    diff = ActuatorModel(paper, ["ion_diffusion"])
    C_d = 0.5 * paper.electrochemical.capacitance_F
    R_d = 10.0 / C_d                                        # the effect's defaults: C / 2, tau_d = 10 s
    Z = 1.0 / (1.0 / base.impedance_ohm + 1.0 / (R_d + 1.0 / (1j * w * C_d)))
    assert np.max(np.abs(frequency_response(diff, F, 4).impedance_ohm / Z - 1)) < 1e-14
    lag = frequency_response(ActuatorModel(paper, ["strain_lag"]), F, 4)
    assert np.max(np.abs(lag.impedance_ohm / base.impedance_ohm - 1)) < 1e-14
    expected = base.tip_per_volt_m_V / (1 + 1j * w * 0.5)              # the effect's default tau = 0.5 s
    assert np.max(np.abs(lag.tip_per_volt_m_V - expected)) < 1e-14 * np.max(np.abs(expected))


def nodal_impedance(ckt, f_Hz):
    """Z of the ladder's elements by a sparse nodal solve per frequency, written here independently of
    the package's MNA (no elimination of algebraic nodes, no eigendecomposition).

    With every node voltage written v = V (1 + u), the nodal equations (G + j w C) v = b V become
    (G + j w C) u = -(j w C 1 + g_0) (g_0: conductance to ground), because G 1 - b = g_0; the clamp
    current V sum g (1 - v_n / V) = -V sum g u_n then has no cancellation at low frequency.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    nodes = {n: i for i, n in enumerate(ckt.nodes())}
    G = sp.lil_matrix((len(nodes), len(nodes)))
    g0, cap, at_clamp = np.zeros(len(nodes)), np.zeros(len(nodes)), []
    for r in ckt.resistors:
        g = 1.0 / r.R_ohm
        for a, b in ((r.n1, r.n2), (r.n2, r.n1)):
            if a in nodes:
                G[nodes[a], nodes[a]] += g
                if b in nodes:
                    G[nodes[a], nodes[b]] -= g
                elif b == "0":
                    g0[nodes[a]] += g
            elif a == "clamp":
                at_clamp.append((nodes.get(b), g))
    for c in ckt.capacitors:
        cap[nodes[c.node]] += c.C_F
    G = G.tocsc()
    z = []
    for w in 2 * np.pi * np.asarray(f_Hz):
        u = spla.spsolve((G + sp.diags(1j * w * cap)).tocsc(), -(1j * w * cap + g0))
        z.append(1.0 / sum(g if i is None else -g * u[i] for i, g in at_clamp))
    return np.array(z)


def test_impedance_equals_an_independent_nodal_solve(paper):
    """Every circuit effect, N = 100: the modal solution on the eliminated MNA equals a sparse nodal
    solve of the circuit's elements (measured 4e-11, at 1 mHz with leakage; 1e-12 without)."""
    p = paper.replace(electrode_through_resistance_ohm=100.0)
    disc = ActuatorModel(p, ["leakage", "surface_resistance", "contact_resistance", "ion_diffusion"]).discretise(100)
    f = F[::2]
    err = np.max(np.abs(frequency_response(disc, f).impedance_ohm / nodal_impedance(disc.circuit, f) - 1))
    assert err < 4e-10, err


#: modal vs equilibrated dense solve, about 10x the worst over the BLAS probes (README.md):
#: Z 8.9e-13, tip 2.5e-9 of its peak
ZTOL, TIPTOL = 1e-11, 2e-8


@pytest.mark.parametrize("effects", [LINEAR_EFFECTS, ("timoshenko", "contact_resistance")])
def test_modal_solution_equals_a_dense_solve_of_the_state_equations(paper, effects):
    disc = ActuatorModel(paper, effects).discretise(6)
    resp = frequency_response(disc, F)
    A, B, _ = disc.state_space()
    R, D = disc.electrical_readouts()["current_A"]
    lay = disc.state_layout
    tip_row = beam_displacement_operator(disc.beam)[-1]
    z, tip = [], []
    for f in F:
        x = equilibrated_solve(2j * np.pi * f * np.eye(B.size) - A, B)
        z.append(1.0 / (R[0] @ x[lay.electrical] + D[0]))
        tip.append(tip_row @ x[lay.displacements])
    z, tip = np.array(z), np.array(tip)
    assert np.max(np.abs(resp.impedance_ohm / z - 1)) < ZTOL
    assert np.max(np.abs(resp.tip_per_volt_m_V - tip)) < TIPTOL * np.max(np.abs(tip))


def equilibrated_solve(M, b):
    """x = M^-1 b by LU on M with its rows, then its columns, scaled to a largest entry of 1.

    The states mix V, m and m/s: unscaled, (j omega I - A) of the Timoshenko beam has a
    condition number of 5e16 at 1 mHz, and the unscaled dense reference was itself off by
    3.8e-11 (OpenBLAS Haswell kernels) to 3.1e-10 (Sandybridge); scaled, 3e5."""
    r = 1.0 / np.abs(M).max(axis=1)
    Ms = M * r[:, None]
    c = 1.0 / np.abs(Ms).max(axis=0)
    return c * np.linalg.solve(Ms * c[None, :], b * r)


def test_low_frequency_limit_is_the_static_cantilever(paper):
    """tip / V -> alpha C L / (w h^2): every capacitor at V, uniform free curvature 2 alpha C V / (w h^2 L)
    (coupling eqs. 2.13-2.14, curvature reading), tip kappa L^2 / 2 of the static cantilever."""
    g = paper.geometry
    static = paper.coupling.strain_to_charge_m3_C * paper.electrochemical.capacitance_F * g.length_m \
        / (g.width_m * g.thickness_m**2)
    resp = frequency_response(paper.replace(sheet_resistance_ohm_sq=20.0), [0.0, 1e-6], 10)
    assert resp.tip_per_volt_m_V[0] == pytest.approx(static, rel=2e-13)
    assert abs(resp.tip_per_volt_m_V[1] / static - 1) < 1e-4
    assert np.isinf(resp.impedance_ohm[0])                      # no DC path without leakage
    # leakage: the capacitor charges to the divider R_cc / (2 R_e,t + R_cc + R_contact)
    p = paper.replace(leakage_resistance_ohm=3000.0, electrode_through_resistance_ohm=100.0,
                      contact_resistance_ohm=50.0)
    r = frequency_response(p, [0.0], 10)
    assert r.tip_per_volt_m_V[0].real == pytest.approx(static * 3000.0 / 3150.0, rel=3e-13)
    assert r.impedance_ohm[0].real == pytest.approx(3150.0, rel=3e-13)


def test_low_frequency_limit_equals_a_long_time_domain_step(paper):
    """Every linear effect at once: tip / V at 0 Hz equals the end of a 600 s native step of 1 V."""
    model = ActuatorModel(paper, LINEAR_EFFECTS)
    resp = frequency_response(model, [0.0], 12)
    t = np.linspace(0.0, 600.0, 601)                            # 60 tau_d of ion diffusion (10 s)
    out = NativeSolver(model.discretise(12)).response(StepWave(1.0), t, ["tip_displacement_m", "current_A"])
    tip_end = out["tip_displacement_m"][0, -1]
    assert abs(resp.tip_per_volt_m_V[0].imag) == 0.0
    assert resp.tip_per_volt_m_V[0].real == pytest.approx(tip_end, rel=1e-13)
    assert 1.0 / resp.impedance_ohm[0].real == pytest.approx(out["current_A"][0, -1], rel=1e-13)


def steady_state_phasors(solver, f_Hz, periods, per_period):
    """Complex amplitudes (sin -> real part, cos -> imaginary part) of the clamp current and the tip
    over the last 4 periods of a 1 V sine drive started at rest, from the time-domain solver."""
    t = np.arange(periods * per_period + 1) / (f_Hz * per_period)
    out = solver.response(SineWave(1.0, f_Hz, points_per_period=per_period), t, ["current_A", "tip_displacement_m"])
    last = t >= t[-1] - 4 / f_Hz - 1e-12
    basis = np.column_stack([np.sin(2 * np.pi * f_Hz * t[last]), np.cos(2 * np.pi * f_Hz * t[last])])
    phasor = {}
    for name in ("current_A", "tip_displacement_m"):
        a, b = np.linalg.lstsq(basis, out[name][0][last], rcond=None)[0]
        phasor[name] = a + 1j * b
    return phasor


@pytest.mark.parametrize("port", ["mse", "tf"])
def test_sine_steady_state_of_the_time_domain_solvers_equals_the_response(paper, port):
    """The native (mse) and transformer (tf) time-domain solvers, driven by a 100 Hz sine until the
    transients have died out, give Z and tip / V.  Their drive is the sine sampled 2000 times a period
    and linear in between, whose fundamental is sinc^2(1 / 2000) of the sine's (the linear
    interpolation's transfer), so the dynamic responses carry that factor; the resistive feedthrough
    of the current (the clamp current's direct term) sees the samples only.  What remains, O(1/2000^4),
    is the harmonics of the interpolation aliased onto the samples.  Fast time constants (C / 1000,
    quick diffusion and lag) keep the run to 40 periods."""
    p = paper.replace(capacitance_F=paper.electrochemical.capacitance_F / 1000, sheet_resistance_ohm_sq=20.0)
    effects = ["leakage", "contact_resistance"]
    if port == "mse":
        p = p.with_effect_parameters("ion_diffusion", diffusion_capacitance_F=1e-6, diffusion_time_s=0.01)
        p = p.with_effect_parameters("strain_lag", strain_lag_time_s=2e-3)
        effects += ["ion_diffusion", "strain_lag"]
    disc = ActuatorModel(p, effects).discretise(8)
    f, per_period = 100.0, 2000
    resp = frequency_response(disc, [f], port=port)
    solver = NativeSolver(disc) if port == "mse" else TFCoupling(disc)
    got = steady_state_phasors(solver, f, 40, per_period)
    foh = np.sinc(1.0 / per_period) ** 2
    direct = disc.electrical_readouts()["current_A"][1][0]
    current = direct + (1.0 / resp.impedance_ohm[0] - direct) * foh
    err_i = abs(got["current_A"] / current - 1)
    err_tip = abs(got["tip_displacement_m"] / (resp.tip_per_volt_m_V[0] * foh) - 1)
    print(f"{port}: current {err_i:.2e}, tip {err_tip:.2e}")
    assert err_i < 1e-11
    assert err_tip < 3e-10


def test_transformer_back_coupling_is_small_and_vanishes_at_dc(paper):
    """The TF port feeds the beam's moment back as a voltage: Z changes by parts in 1e9 around the
    resonance and not at all at 0 Hz (a free beam under active curvature carries no moment)."""
    p = paper.replace(sheet_resistance_ohm_sq=20.0, leakage_resistance_ohm=5000.0)
    f = np.array([0.0, 1.0, 130.0])
    mse, tf = frequency_response(p, f, 6), frequency_response(p, f, 6, port="tf")
    change = np.abs(tf.impedance_ohm / mse.impedance_ohm - 1)
    assert 0 < change[2] < 6e-8
    # At 0 Hz both changes are zero in exact arithmetic; what is left is the round-off of the TF
    # path's DC solve x = -A^-1 B (LU), whose relative error is about eps kappa, kappa the
    # condition number of A with its rows and columns equilibrated (the states mix V, m and m/s).
    # The DC current D + r . x then cancels (leakage current against the readout of the
    # capacitor states), which multiplies that error by (|D| + sum |r_i x_i|) / |D + r . x|.
    # Bounds: eps kappa cancellation for Z, eps kappa for the tip (a state, no cancellation).
    # Achieved (worst over the OpenBLAS kernel / thread / numpy-feature probes, README.md):
    # 3.0e-13 (Nehalem kernels; 2.8e-13 Haswell) against a bound of 5.0e-12 for Z, 2.2e-14 against
    # 3.3e-13 for the tip.
    disc = ActuatorModel(p).discretise(6)
    A, B, _ = tf_state_space(disc)
    ns = len(disc.mna.state_nodes)
    x = -np.linalg.solve(A, B)
    R, D = disc.electrical_readouts()["current_A"]
    r = R[0] @ (np.hstack([np.eye(ns), np.zeros((ns, A.shape[0] - ns))]) + coupling_voltage_map(disc))
    cancellation = (abs(D[0]) + np.abs(r * x).sum()) / abs(D[0] + r @ x)
    scaled = A / np.abs(A).max(axis=1)[:, None]
    scaled = scaled / np.abs(scaled).max(axis=0)[None, :]
    eps_kappa = np.finfo(float).eps * np.linalg.cond(scaled)
    assert change[0] <= eps_kappa * cancellation, (change[0], eps_kappa, cancellation)
    assert abs(tf.tip_per_volt_m_V[0] / mse.tip_per_volt_m_V[0] - 1) <= eps_kappa
    with pytest.raises(ParameterError, match="natively"):
        frequency_response(p, f, 6, solver="ngspice", port="tf")


def euler_bernoulli_first_mode_Hz(g, m):
    """1.8751^2 / (2 pi L^2) sqrt(E I / (rho A)), with beta_1 L the first root of 1 + cos cosh = 0."""
    beta_l = brentq(lambda b: 1 + math.cos(b) * math.cosh(b), 1.5, 2.5, xtol=1e-14)
    EI = m.young_modulus_Pa * g.width_m * g.thickness_m**3 / 12
    rho_a = m.density_kg_m3 * g.width_m * g.thickness_m
    return beta_l**2 / (2 * math.pi * g.length_m**2) * math.sqrt(EI / rho_a)


def tip_peak_Hz(p, cells):
    """Frequency of the largest |tip / V| between 10 and 500 Hz (grid, then a 1-D maximisation)."""
    disc = ActuatorModel(p).discretise(cells)
    f = np.logspace(1, 2.7, 120)
    k = int(np.argmax(frequency_response(disc, f).tip_magnitude_m_V))
    res = minimize_scalar(lambda lf: -frequency_response(disc, [10**lf]).tip_magnitude_m_V[0],
                          bracket=(math.log10(f[k - 1]), math.log10(f[k]), math.log10(f[k + 1])), tol=1e-10)
    return 10**res.x


def test_tip_resonance_is_the_first_beam_mode(paper):
    """With the damping cut 100-fold (Q ~ 140), |tip / V| peaks at the first mode: the discrete
    beam's at each N, the Euler-Bernoulli closed form once the O(dx^2) error is extrapolated out."""
    p = paper.replace(damping_N_s_m2=paper.mechanical.damping_N_s_m2 / 100)
    peaks = {}
    for n in (40, 80):
        peaks[n] = tip_peak_Hz(p, n)
        f_beam = frequency_response(p, [1.0], n).info["mode_frequencies_Hz"][0]
        assert abs(peaks[n] / f_beam - 1) < 2e-4, (n, peaks[n], f_beam)
    richardson = (4 * peaks[80] - peaks[40]) / 3
    f1 = euler_bernoulli_first_mode_Hz(p.geometry, p.mechanical)
    print(f"peaks {peaks}, extrapolated {richardson:.6f} Hz, closed form {f1:.6f} Hz")
    assert abs(richardson / f1 - 1) < 3e-4
    assert 129 < f1 < 131                                    # "near 130 Hz for the paper's sample"


def test_nonlinear_effects_are_refused_by_name(paper):
    for name in ("nonlinear_capacitance", "large_deflection"):
        with pytest.raises(ParameterError, match=name):
            frequency_response(ActuatorModel(paper, [name]), F)


def test_inputs_are_checked(paper):
    with pytest.raises(ParameterError, match="solver"):
        frequency_response(paper, F, solver="spectre")
    with pytest.raises(ParameterError, match="frequency"):
        frequency_response(paper, [1.0, -2.0])
    with pytest.raises(ParameterError, match="frequency"):
        frequency_response(paper, [np.nan])
    with pytest.raises(ParameterError, match="fmax"):
        log_frequencies(10.0, 1.0, 5)
    with pytest.raises(ParameterError, match="points"):
        log_frequencies(1.0, 10.0, 0)
    f = log_frequencies(1e-3, 1e3, 61)
    assert f[0] == 1e-3 and f[-1] == 1e3 and np.allclose(np.diff(np.log10(f)), 0.1)
    with pytest.raises(ParameterError, match="one length"):
        FrequencyResponse(np.ones(3), np.ones(2), np.ones(3))


def test_response_object(paper):
    r = frequency_response(ActuatorModel(paper, ["leakage"]), F, 5, sensor_time_s=1e-3)
    assert r.cells == 5 and r.solver == "native"
    assert r.meta["effects"] == "leakage" and r.meta["sensor_time_s"] == "0.001"
    assert np.allclose(r.admittance_S * r.impedance_ohm, 1.0)
    assert np.all(r.impedance_phase_deg <= 0) and np.all(r.impedance_phase_deg > -90)
    no_sensor = frequency_response(ActuatorModel(paper, ["leakage"]), F, 5)
    assert np.allclose(r.tip_per_volt_m_V * (1 + 2j * np.pi * F * 1e-3), no_sensor.tip_per_volt_m_V, rtol=1e-13)
    with pytest.raises(ValueError):
        r.frequency_Hz[0] = 2.0                              # read-only arrays
