"""The ladder against closed forms: single RC (eq. 3.1), finite RC transmission line,
charge conservation; netlists in netlists/ are fresh and run in `ngspice -b`."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.circuit import build_circuit
from pyactuator.model.waveforms import SquareWave
from pyactuator.solvers.cosim import CoSimulation
from pyactuator.solvers.native import NativeSolver, time_grid
from pyactuator.spice import get_backend
from pyactuator.spice.netlist import ac_deck, transient_deck

ROOT = Path(__file__).resolve().parents[2]


def rc_square_response(t, R, C, wave):
    """Exact clamp current of a single RC driven by a PWL wave: superposition of ramp responses."""
    tb, vb = wave.pwl(t[-1])
    slopes = np.diff(vb) / np.diff(tb)
    dslope = np.diff(np.r_[0.0, slopes])
    tau = R * C
    i = np.zeros_like(t)
    for t0, ds in zip(tb[:-1], dslope):
        s = np.clip(t - t0, 0, None)
        i += ds * C * (1 - np.exp(-s / tau))
    return i


@pytest.mark.parametrize("cells", [1, 10])
@pytest.mark.parametrize("solver", ["native", pytest.param("ngspice", marks=needs_ngspice)])
def test_zero_sheet_resistance_is_single_rc_eq_3_1(paper, cells, solver):
    """Peak 3 V / 645 ohm = 4.65 mA on the -1.5 -> +1.5 V switch, tau = 645 ohm x 2.09 mF."""
    wave = SquareWave(1.5, 0.1, rise_time_s=1e-4)
    disc = ActuatorModel(paper).discretise(cells)
    solver_obj = NativeSolver(disc) if solver == "native" else CoSimulation(disc, "pyspice")
    t = time_grid(20.0, 1e-3)
    sol = solver_obj.solve(wave, t, fields=False)
    exact = rc_square_response(t, 645.0, 2.09e-3, wave)
    err = np.max(np.abs(sol.current_A - exact)) / np.max(np.abs(exact))
    assert err < 1e-3, err
    # the switch at 5 s: the ideal-step peak is 3 V / 645 ohm x (1 - residual charge share)
    tau = 645 * 2.09e-3
    k = np.searchsorted(t, 5.001)
    ideal = -(1.5 + 1.5 * (1 - np.exp(-5 / tau))) / 645 * np.exp(-(t[k] - 5.00005) / tau)
    assert sol.current_A[k] == pytest.approx(ideal, rel=1e-3)
    assert 3 / 645 == pytest.approx(4.65e-3, rel=1e-3)


def line_impedance(params, f_Hz):
    """Closed-form input impedance of the finite RC line, open at the far end (docs/formats.md 3)."""
    g, e = params.geometry, params.electrochemical
    L = g.length_m
    z = 2 * e.sheet_resistance_ohm_sq / g.width_m                 # series ohm / m, both electrodes
    w = 2 * np.pi * f_Hz
    # shunt admittance per length of eq. 2.1: 2 R_e,t + (R_cc || (R_EHM + C)), all per length
    r_a = e.electrode_through_resistance_ohm * L                   # ohm m
    r_ehm = e.ionic_resistance_ohm * L
    c = e.capacitance_F / L                                        # F / m
    inner = 1.0 / (r_ehm + 1.0 / (1j * w * c)) + 1.0 / (e.leakage_resistance_ohm * L)
    y = 1.0 / (r_a + 1.0 / inner)
    gam = np.sqrt(z * y)
    return np.sqrt(z / y) / np.tanh(gam * L) + e.contact_resistance_ohm


def native_impedance(disc, f_Hz):
    """Z_in of the discretised network from the native solver's matrices: V / i(omega)."""
    mna = disc.mna
    R, D = disc.electrical_readouts()["current_A"]
    A = -mna.G_eff / mna.C_s[:, None]
    B = mna.b_eff / mna.C_s
    out = []
    for f in f_Hz:
        x = np.linalg.solve(2j * np.pi * f * np.eye(A.shape[0]) - A, B)
        out.append(1.0 / (R[0] @ x + D[0]))
    return np.array(out)


def observed_order(ns, errs):
    return -np.polyfit(np.log(ns), np.log(errs), 1)[0]


@pytest.mark.parametrize("layout,order", [("centred", 2.0), ("forward", 1.0)])
def test_transmission_line_convergence_native(paper, layout, order):
    p = paper.replace(sheet_resistance_ohm_sq=50.0)
    f = np.logspace(-3, 1, 9)
    exact = line_impedance(p, f)
    ns = [10, 20, 40, 80]
    errs = []
    for n in ns:
        z = native_impedance(ActuatorModel(p).discretise(n, layout), f)
        errs.append(np.max(np.abs(z - exact) / np.abs(exact)))
    got = observed_order(ns, errs)
    print(f"{layout}: errors {errs}, observed order {got:.3f}")
    assert abs(got - order) < 0.15
    assert errs[-1] < (1e-4 if order == 2 else 1e-2)


@needs_ngspice
def test_transmission_line_convergence_ngspice_ac(paper):
    """ngspice AC analysis of the generated netlist converges to the closed form as O(1/N^2)."""
    p = paper.replace(sheet_resistance_ohm_sq=50.0, leakage_resistance_ohm=5000.0,
                      electrode_through_resistance_ohm=100.0)
    backend = get_backend("pyspice")
    ns = [5, 10, 20, 40]
    errs = []
    for n in ns:
        ckt = build_circuit(p, n)
        res = backend.run(ac_deck(ckt, 1e-3, 10.0, 5), ["i(vdrive)"])
        z = 1.0 / (-res["i(vdrive)"])
        exact = line_impedance(p, res.scale)
        errs.append(np.max(np.abs(z - exact) / np.abs(exact)))
    got = observed_order(ns, errs)
    print(f"ngspice AC: errors {errs}, observed order {got:.3f}")
    assert abs(got - 2.0) < 0.15


def test_dc_series_error_is_R_over_6N2(paper):
    """Low-frequency limit R/3 + R_t + 1/(j w C): the centred ladder's resistive error is R/(6 N^2)."""
    p = paper.replace(sheet_resistance_ohm_sq=50.0)
    R = 2 * 50.0 * p.geometry.length_m / p.geometry.width_m
    f = np.array([1e-4])  # low enough for the limit, high enough for a well-conditioned solve
    for n, layout, expected in [(10, "centred", R / (6 * 100)), (10, "forward", R / 20 + R / 600)]:
        z = native_impedance(ActuatorModel(p).discretise(n, layout), f)[0]
        zc = line_impedance(p, f)[0]
        assert (z - zc).real == pytest.approx(expected, rel=1e-4)


@needs_ngspice
def test_cell_charges_sum_to_integrated_clamp_current(paper_sheet):
    """Charge conservation on ngspice's own time points (trapezoidal rule) to 1e-6 relative."""
    ckt = build_circuit(paper_sheet, 10)
    deck = transient_deck(ckt, SquareWave(1.5, 0.1), 10.0, 1e-3)
    names = ["i(vdrive)"] + [f"v(c{k})" for k in range(10)]
    res = get_backend("pyspice").run(deck, names)
    t = np.r_[0.0, res.scale]
    i = np.r_[0.0, -res["i(vdrive)"]]
    q = sum(c.C_F * np.r_[0.0, res[f"v({c.node})"]] for c in ckt.capacitors)
    from scipy.integrate import cumulative_trapezoid

    Q = cumulative_trapezoid(i, t, initial=0.0)
    err = np.max(np.abs(Q - q)) / np.max(np.abs(q))
    print("charge conservation error (ngspice)", err)
    assert err < 1e-6


def test_native_cell_charges_sum_to_integrated_clamp_current(paper_sheet):
    """The same invariant for the native solver, with Simpson's rule on a fine grid."""
    disc = ActuatorModel(paper_sheet).discretise(10)
    t = time_grid(2.0, 1e-5)
    out = NativeSolver(disc).response(SquareWave(1.5, 0.5), t, ["current_A", "q_C"])
    from scipy.integrate import cumulative_simpson

    Q = cumulative_simpson(out["current_A"][0], x=t, initial=0.0)
    q = out["q_C"].sum(axis=0)
    err = np.max(np.abs(Q - q)) / np.max(np.abs(q))
    print("charge conservation error (native)", err)
    assert err < 1e-6


def test_node_names_are_documented_and_probeable(paper_sheet):
    ckt = build_circuit(paper_sheet.replace(electrode_through_resistance_ohm=50.0, leakage_resistance_ohm=1e4), 3)
    names = {r.name for r in ckt.resistors} | {c.name for c in ckt.capacitors}
    assert {"Rs0", "Rs1", "Rs2", "Ra0", "Re2", "Rcc1", "C0", "C2"} <= names
    assert set(ckt.nodes()) == {"n0", "n1", "n2", "m0", "m1", "m2", "c0", "c1", "c2"}
    # zero sheet resistance: every rail node is the clamp
    assert build_circuit(paper_sheet.replace(sheet_resistance_ohm_sq=0.0), 3).rail == ["clamp"] * 3


def test_netlists_folder_is_fresh():
    from pyactuator.cli.simulate import PAPER_NETLISTS, paper_netlist

    for name in PAPER_NETLISTS:
        stored = (ROOT / "netlists" / name).read_text()
        assert stored == paper_netlist(name), f"netlists/{name} is stale: run `make netlists`"


@needs_ngspice
@pytest.mark.parametrize("name", ["paper-9375x2000x200_N10.cir", "paper-10000x3000x200_N10.cir"])
def test_netlists_run_in_ngspice_batch(tmp_path, name):
    src = ROOT / "netlists" / name
    (tmp_path / name).write_text(src.read_text())
    proc = subprocess.run(["ngspice", "-b", name], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = tmp_path / (Path(name).stem + ".out.txt")
    data = np.loadtxt(out, skiprows=1)
    assert data.shape[1] == 12  # time, i_clamp, q0..q9
    t, i, q = data[:, 0], data[:, 1], data[:, 2:].sum(axis=1)
    R, C = (645.0, 2.09e-3) if "9375" in name else (400.0, 5.53e-3)
    k = np.searchsorted(t, 1.0)
    # after 1 s of the +1.5 V step: i = V/R exp(-t/RC), q = C V (1 - exp(-t/RC))
    assert i[k] == pytest.approx(1.5 / R * np.exp(-(t[k] - 5e-5) / (R * C)), rel=2e-3)
    assert q[k] == pytest.approx(C * 1.5 * (1 - np.exp(-(t[k] - 5e-5) / (R * C))), rel=2e-3)
