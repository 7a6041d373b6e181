"""Validation cases: each solver against closed forms, against the other solver, and for
convergence in N and time step (rows of ``pyactuator validate``).

Each case function returns a list of :class:`Check` rows (case, expected, obtained,
tolerance, passed); :func:`run_validation` runs them all.  The same functions back the test
suite (tests/analysis/test_validation.py), so what ``validate`` prints is what CI asserts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.beam import Beam
from pyactuator.model.parameters import preset
from pyactuator.model.waveforms import PiecewiseLinear, SquareWave
from pyactuator.solvers.modal import diagonalise_cascade
from pyactuator.solvers.native import NativeSolver, mechanical_blocks, time_grid

__all__ = ["Check", "CASES", "TOLERANCES", "run_validation", "observed_order", "format_table"]

EB_ROOTS = (1.8751040687, 4.6940911330, 7.8547574382)

#: Bounds of the rows, about 10x what is reached (in brackets) so that a regression shows.  For
#: the rows at round-off level the bracket is the worst over OpenBLAS's Haswell, Zen, Sandybridge,
#: Nehalem and Prescott kernels, one or two threads and numpy with or without its AVX2 loops
#: (README.md, "Where the test suite is known to pass").
TOLERANCES = {
    "rc_native": 1e-10,              # max |i - exact| / peak [6.9e-12]
    "rc_ngspice": 5e-6,              # [3.6e-7: ngspice's own integration]
    "rc_peak": 1e-10,                # simulated peak current vs eq. 3.1, relative [< 7e-12]
    "line_order": {"centred": 2e-3, "forward": 0.15},   # |order - 2| [1.3e-4], |order - 1| [1.5e-2]
    "static_curvature": 2e-12,       # [2.0e-13 with the Prescott kernels, 9e-14 with Haswell]
    "static_tip_error": 1e-4,        # discretisation error at N = 80 [7.8e-5]
    "static_tip_order": 1e-4,        # [5.9e-6]
    "mode_error": (5e-4, 2e-3, 2e-3),        # at N = 160 [3.3e-5, 1.7e-4, 3.5e-4]
    "mode_order": (0.02, 0.06, 0.15),        # [1.5e-3, 5.7e-3, 1.1e-2]
    "free_decay": 3e-4,              # [2.9e-5]
    "cross_check": {"square": 1e-5, "measured PWL": 2e-4},   # [8.1e-7], [1.5e-5]
    "convergence_order": 0.25,       # [3.2e-2]
    "coupling_ratio": 1e-6,          # tip(N=40) / tip(N=10) [2.7e-7]
    "coupling_readings": 1e-14,      # paper / curvature = 6 dx / h [6.3e-16: rounding]
    "native_step": 3e-12,            # [1.7e-15 here, 2.3e-13 when written: rounding]
    "cosim_step": 1e-6,              # [7.6e-8]
}


@dataclass
class Check:
    """One validation row; ``passed`` is obtained within tolerance of expected."""

    case: str
    expected: float
    obtained: float
    tolerance: float
    passed: bool
    note: str = ""
    informational: bool = False

    @classmethod
    def close(cls, case: str, expected: float, obtained: float, tolerance: float, note: str = "",
              relative: bool = True) -> "Check":
        """Row that passes when |obtained - expected| <= tolerance (relative to |expected| by default)."""
        scale = abs(expected) if relative and expected != 0 else 1.0
        return cls(case, float(expected), float(obtained), tolerance,
                   bool(abs(obtained - expected) <= tolerance * scale), note)

    @classmethod
    def below(cls, case: str, obtained: float, limit: float, note: str = "") -> "Check":
        """Row that passes when obtained <= limit (expected shown as 0)."""
        return cls(case, 0.0, float(obtained), limit, bool(obtained <= limit), note)


def observed_order(ns, errors) -> float:
    """Slope of -log(error) vs log(N): the observed order of convergence."""
    return float(-np.polyfit(np.log(np.asarray(ns, float)), np.log(np.asarray(errors, float)), 1)[0])


def _paper(sheet: float = 0.0):
    return preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=sheet)


def _rc_exact(t, R, C, wave):
    tb, vb = wave.pwl(float(t[-1]))
    dslope = np.diff(np.r_[0.0, np.diff(vb) / np.diff(tb)])
    i = np.zeros_like(t)
    for t0, ds in zip(tb[:-1], dslope):
        i += ds * C * (1 - np.exp(-np.clip(t - t0, 0, None) / (R * C)))
    return i


# ---------------------------------------------------------------------------- cases
def case_rc(with_ngspice: bool = True) -> list[Check]:
    """Zero sheet resistance: the clamp current is eq. 3.1's RC charging (645 ohm, 2.09 mF).

    Rows: the largest deviation from the closed form relative to its peak, per solver, and the
    simulated peak current [mA] against the closed form's (about 3 V / 645 ohm after a switch).
    """
    p = _paper()
    wave = SquareWave(1.5, 0.1)
    t = time_grid(20.0, 1e-3)
    exact = _rc_exact(t, 645.0, 2.09e-3, wave)
    rows = []
    solvers = [("native", lambda d: NativeSolver(d))]
    if with_ngspice:
        from pyactuator.solvers.cosim import CoSimulation

        solvers.append(("ngspice", lambda d: CoSimulation(d)))
    peaks = {}
    for name, make in solvers:
        sol = make(ActuatorModel(p).discretise(10)).solve(wave, t, fields=False)
        err = np.max(np.abs(sol.current_A - exact)) / np.max(np.abs(exact))
        rows.append(Check.below(f"RC eq. 3.1, {name}: max |i - exact| / peak", err, TOLERANCES[f"rc_{name}"]))
        peaks[name] = np.max(np.abs(sol.current_A))
    rows.append(Check.close("RC peak current, native, vs eq. 3.1 [mA]", 1e3 * np.max(np.abs(exact)),
                            1e3 * peaks["native"], TOLERANCES["rc_peak"]))
    return rows


def case_line_order() -> list[Check]:
    """Clamp impedance of the native ladder converges to the finite RC line (O(1/N^2) centred)."""
    p = _paper(50.0)
    g, e = p.geometry, p.electrochemical
    f = np.logspace(-3, 1, 9)
    w = 2 * np.pi * f
    z = 2 * e.sheet_resistance_ohm_sq / g.width_m
    y = 1.0 / (e.through_resistance_ohm * g.length_m + 1.0 / (1j * w * e.capacitance_F / g.length_m))
    exact = np.sqrt(z / y) / np.tanh(g.length_m * np.sqrt(z * y))
    rows = []
    for layout, order in (("centred", 2.0), ("forward", 1.0)):
        ns, errs = [10, 20, 40, 80], []
        for n in ns:
            d = ActuatorModel(p).discretise(n, layout)
            mna = d.mna
            R, D = d.electrical_readouts()["current_A"]
            A = -mna.G_eff / mna.C_s[:, None]
            B = mna.b_eff / mna.C_s
            zin = np.array([1.0 / (R[0] @ np.linalg.solve(1j * wk * np.eye(len(B)) - A, B) + D[0]) for wk in w])
            errs.append(np.max(np.abs(zin - exact) / np.abs(exact)))
        rows.append(Check.close(f"RC line impedance order, {layout}", order, observed_order(ns, errs),
                                TOLERANCES["line_order"][layout],
                                f"errors {', '.join(f'{x:.2e}' for x in errs)} at N = {ns}", relative=False))
    return rows


def case_static_beam() -> list[Check]:
    """Uniform free curvature -> v_tip = kappa L^2 / 2; tip force -> F L^3 / (3 E I), O(1/N^2)."""
    p = _paper()
    L = p.geometry.length_m
    rows = []
    kappa = 2.0
    b = Beam(p.geometry, p.mechanical, 10)
    rows.append(Check.close("static uniform curvature v_tip / (kappa L^2 / 2)", 1.0,
                            b.static_displacement(np.full(10, kappa))[-1] / (kappa * L**2 / 2),
                            TOLERANCES["static_curvature"]))
    ns, errs = [10, 20, 40, 80], []
    F = 1e-4
    for n in ns:
        b = Beam(p.geometry, p.mechanical, n)
        f = np.zeros(n); f[-1] = F
        v = b.static_displacement(nodal_force_N=f)[-1]
        errs.append(abs(v / (F * L**3 / (3 * b.bending_stiffness_N_m2)) - 1))
    rows.append(Check.below("static tip force error at N = 80", errs[-1], TOLERANCES["static_tip_error"]))
    rows.append(Check.close("static tip force convergence order", 2.0, observed_order(ns, errs),
                            TOLERANCES["static_tip_order"], relative=False))
    return rows


def case_frequencies() -> list[Check]:
    """First three natural frequencies converge to Euler-Bernoulli's with order 2."""
    p = _paper()
    g, m = p.geometry, p.mechanical
    EI = m.young_modulus_Pa * g.second_moment_m4
    rhoA = m.density_kg_m3 * g.cross_section_m2
    exact = np.array(EB_ROOTS) ** 2 * math.sqrt(EI / (rhoA * g.length_m**4)) / (2 * math.pi)
    ns = [20, 40, 80, 160]
    errs = np.array([np.abs(Beam(g, m, n).natural_frequencies_Hz(3) / exact - 1) for n in ns])
    rows = []
    for k in range(3):
        rows.append(Check.below(f"mode {k + 1} frequency error at N = 160 (exact {exact[k]:.2f} Hz)",
                                errs[-1, k], TOLERANCES["mode_error"][k]))
        rows.append(Check.close(f"mode {k + 1} frequency convergence order", 2.0,
                                observed_order(ns, errs[:, k]), TOLERANCES["mode_order"][k], relative=False))
    return rows


def case_free_decay() -> list[Check]:
    """After a sudden charge step the tip rings down at gamma = xi / (2 rho A)."""
    p = _paper()
    d = ActuatorModel(p).discretise(20)
    blocks, ro = mechanical_blocks(d, source=None, first=0)
    sysm = diagonalise_cascade(blocks)
    # a charge step shaped so that its force excites the first mode only: a pure damped cosine
    beam = d.beam
    phi1 = beam.modes[1][:, 0]
    q_shape = np.linalg.solve(beam.active_force_operator * d.curvature_per_charge, beam.mass_diagonal * phi1)
    q_shape *= 1e-5 / np.max(np.abs(q_shape))
    t = np.linspace(0, 0.03, 30001)
    q = np.repeat(q_shape[:, None], t.size, axis=1)
    q[:, 0] = 0.0
    C = sysm.readout(ro["tip_displacement_m"].block, ro["tip_displacement_m"].R)
    v = sysm.simulate(t, q, C)[0]
    x = v - beam.static_displacement(q_shape * d.curvature_per_charge)[-1]
    pk = np.flatnonzero((np.abs(x[1:-1]) > np.abs(x[:-2])) & (np.abs(x[1:-1]) >= np.abs(x[2:]))) + 1
    pk = pk[np.abs(x[pk]) > 1e-6 * np.abs(x).max()]
    slope = np.polyfit(t[pk], np.log(np.abs(x[pk])), 1)[0]
    gamma = d.beam.decay_rate_1_s
    return [Check.close("free decay rate / (xi / 2 rho A)", 1.0, -slope / gamma, TOLERANCES["free_decay"],
                        f"gamma = {gamma:.2f} 1/s from {pk.size} peaks")]


def measured_style_drive(duration: float = 20.0, seed: int = 1) -> PiecewiseLinear:
    """A bench-like drive: +/-1.5 V square at 0.1 Hz sampled at 100 Hz with 5 ms edges and noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration + 1e-9, 0.01)
    v = SquareWave(1.5, 0.1, rise_time_s=5e-3)(t) + rng.normal(0, 2e-3, t.size)
    v[0] = 0.0
    return PiecewiseLinear(t, v)


def case_cross_check(with_ngspice: bool = True) -> list[Check]:
    """Co-simulation (ngspice + beam) and native agree (N = 10, 100): 1e-5 of the peak for the square,
    2e-4 for the measured-style PWL drive (:data:`TOLERANCES`)."""
    if not with_ngspice:
        return []
    from pyactuator.solvers.cosim import CoSimulation

    p = _paper(20.0)
    rows = []
    t = time_grid(20.0, 1e-3)
    for label, wave in (("square", SquareWave(1.5, 0.1)), ("measured PWL", measured_style_drive())):
        for n in (10, 100):
            d = ActuatorModel(p).discretise(n)
            a = NativeSolver(d).solve(wave, t, fields=False)
            b = CoSimulation(d).solve(wave, t, fields=False)
            for sig in ("current_A", "tip_displacement_m"):
                x, y = getattr(a, sig), getattr(b, sig)
                err = np.max(np.abs(x - y)) / np.max(np.abs(x))
                rows.append(Check.below(f"cosim vs native, {label}, N = {n}, {sig}", err,
                                        TOLERANCES["cross_check"][label]))
    return rows


def case_convergence_N() -> list[Check]:
    """Tip displacement and clamp current converge in N (sheet resistance 50 ohm/sq), order ~2."""
    p = _paper(50.0)
    wave = SquareWave(1.5, 0.1)
    t = time_grid(10.0, 1e-3)
    ref_n, ns = 320, [10, 20, 40, 80]
    out = {}
    for n in ns + [ref_n]:
        out[n] = NativeSolver(ActuatorModel(p).discretise(n)).response(wave, t, ["current_A", "tip_displacement_m"])
    rows = []
    # compare away from the switch's first millisecond, where the N-cell ladder's fastest
    # modes (time constants ~ 1/N^2) are not resolved by any finite N at this output step
    mask = (t % 5.0) > 0.02
    for sig in ("current_A", "tip_displacement_m"):
        ref = out[ref_n][sig][0]
        errs = [np.max(np.abs(out[n][sig][0] - ref)[mask]) / np.max(np.abs(ref)) for n in ns]
        rows.append(Check.close(f"convergence in N of {sig}: observed order", 2.0, observed_order(ns, errs),
                                TOLERANCES["convergence_order"],
                                f"errors {', '.join(f'{e:.2e}' for e in errs)} at N = {ns} vs N = {ref_n}",
                                relative=False))
    return rows


def case_coupling_readings() -> list[Check]:
    """The default coupling is mesh independent; the literal eq. 2.13 scales as 1/N."""
    p = _paper()
    wave = SquareWave(1.5, 0.1)
    t = time_grid(5.0, 1e-2)
    tips = {}
    for coupling in ("curvature", "paper"):
        for n in (10, 20, 40):
            disc = ActuatorModel(p, coupling=coupling).discretise(n)
            r = NativeSolver(disc).response(wave, t, ["tip_displacement_m"])
            tips[coupling, n] = r["tip_displacement_m"][0, -1]
    rows = [Check.close("curvature coupling: tip(N=40) / tip(N=10)", 1.0,
                        tips["curvature", 40] / tips["curvature", 10], TOLERANCES["coupling_ratio"]),
            Check.close("paper coupling: tip(N=40) / tip(N=10)", 0.25,
                        tips["paper", 40] / tips["paper", 10], TOLERANCES["coupling_ratio"]),
            Check.close("paper / curvature tip at N = 10 (= 6 dx / h)",
                        6 * p.geometry.length_m / 10 / p.geometry.thickness_m,
                        tips["paper", 10] / tips["curvature", 10], TOLERANCES["coupling_readings"])]
    return rows


def case_time_step(with_ngspice: bool = True) -> list[Check]:
    """Native stepping is exact (no step dependence); co-simulation converges with ngspice's step."""
    p = _paper(20.0)
    wave = SquareWave(1.5, 0.1)
    d = ActuatorModel(p).discretise(10)
    s = NativeSolver(d)
    coarse = s.response(wave, time_grid(10.0, 1e-2), ["tip_displacement_m", "current_A"])
    fine = s.response(wave, time_grid(10.0, 1e-4), ["tip_displacement_m", "current_A"])
    rows = []
    for sig in ("current_A", "tip_displacement_m"):
        err = np.max(np.abs(fine[sig][0, ::100] - coarse[sig][0])) / np.max(np.abs(fine[sig]))
        rows.append(Check.below(f"native step 1e-2 vs 1e-4 s, {sig}", err, TOLERANCES["native_step"]))
    if with_ngspice:
        from pyactuator.solvers.cosim import CoSimulation

        t = time_grid(10.0, 1e-3)
        ref = s.solve(wave, t, fields=False)
        steps, errs = [4e-3, 2e-3, 1e-3, 5e-4], []
        cs = CoSimulation(d, options="reltol=1e-9 abstol=1e-15 vntol=1e-12 chgtol=1e-18 method=trap")
        for h in steps:
            b = cs.solve(wave, t, fields=False, max_step_s=h)
            ref_peak = np.max(np.abs(ref.tip_displacement_m))
            errs.append(np.max(np.abs(b.tip_displacement_m - ref.tip_displacement_m)) / ref_peak)
        rows.append(Check.below("cosim tip error at ngspice max step 5e-4 s", errs[-1], TOLERANCES["cosim_step"],
                                f"errors {', '.join(f'{e:.2e}' for e in errs)} at max step {steps}"))
    return rows


def case_energy() -> list[Check]:
    """Energy balance and the paper's section 4.2 numbers (:func:`pyactuator.analysis.paper.paper_comparison`).

    The paper's power and efficiency values depend on a sheet resistance it never gives: they
    are shown as informational rows (no pass / fail); the balance and the qualitative
    statements that hold for any sheet resistance pass or fail.
    """
    from pyactuator.analysis.paper import paper_comparison

    rows = []
    for case, expected, obtained, tol, passed in paper_comparison():
        if passed is None:
            rows.append(Check(case, float(expected), float(obtained), float("nan"), True,
                              "paper value vs model; informational", informational=True))
        else:
            rows.append(Check(case, float(expected), float(obtained), float(tol), bool(passed)))
    return rows


CASES: dict[str, Callable[..., list[Check]]] = {
    "rc": case_rc,
    "line": case_line_order,
    "static": case_static_beam,
    "frequencies": case_frequencies,
    "decay": case_free_decay,
    "cross-check": case_cross_check,
    "convergence": case_convergence_N,
    "coupling": case_coupling_readings,
    "time-step": case_time_step,
    "energy": case_energy,
}
_NEEDS_NGSPICE = {"rc", "cross-check", "time-step"}


def run_validation(names=None, with_ngspice: bool = True, progress=None) -> list[Check]:
    """Run the named cases (all by default) and return every row."""
    rows: list[Check] = []
    for name in names or CASES:
        if progress:
            progress(name)
        fn = CASES[name]
        rows += fn(with_ngspice) if name in _NEEDS_NGSPICE else fn()
    return rows


def format_table(rows: list[Check]) -> str:
    """Plain-text table: case, expected, obtained, tolerance, pass."""
    w = max(len(r.case) for r in rows)
    lines = [f"{'case':{w}s}  {'expected':>12s}  {'obtained':>12s}  {'tolerance':>9s}  pass"]
    for r in rows:
        verdict = "info" if r.informational else ("yes" if r.passed else "NO")
        tol = "-" if r.informational else f"{r.tolerance:.2g}"
        lines.append(f"{r.case:{w}s}  {r.expected:12.6g}  {r.obtained:12.6g}  {tol:>9s}  {verdict}"
                     + (f"   ({r.note})" if r.note else ""))
    checked = [r for r in rows if not r.informational]
    n_fail = sum(not r.passed for r in checked)
    lines.append(f"{len(checked) - n_fail} passed, {n_fail} failed"
                 + (f" ({len(rows) - len(checked)} informational rows)" if len(rows) > len(checked) else ""))
    return "\n".join(lines)
