"""Physical effects: registry, parameter resolution, closed-form checks, cross-backend agreement."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import needs_ngspice

from pyactuator import SquareWave, StepWave
from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.beam import Beam
from pyactuator.model.effects import (
    Effect,
    EffectParameter,
    get_effect,
    register,
    registry,
    unregister,
)
from pyactuator.model.timoshenko import (
    TimoshenkoBeam,
    euler_bernoulli_cantilever_frequencies_Hz,
    timoshenko_cantilever_frequencies_Hz,
)
from pyactuator.solvers.native import NativeSolver, time_grid

DESIGN_NAMES = ("leakage", "surface_resistance", "contact_resistance", "ion_diffusion",
                "nonlinear_capacitance", "strain_lag", "timoshenko", "large_deflection")
LINEAR = ("leakage", "surface_resistance", "contact_resistance", "ion_diffusion", "strain_lag", "timoshenko")
EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
V0, T_RISE = 1.5, 1e-4


def ramp_step_current(C, tau, t):
    """Current of one R-C branch (R = tau / C) driven by a 0 -> V0 ramp of T_RISE, for t >= T_RISE."""
    return C * V0 / T_RISE * (1 - math.exp(-T_RISE / tau)) * np.exp(-(t - T_RISE) / tau)


def native(params, effects, wave, t, cells=10, names=("current_A", "tip_displacement_m")):
    disc = ActuatorModel(params, effects=effects).discretise(cells)
    return NativeSolver(disc).response(wave, t, list(names))


# ---------------------------------------------------------------------------- registry
#: Unit suffixes of effect parameter names (SI, ``_`` for ``/``: ``1_V2`` is 1/V^2, ``m3_C`` m^3/C).
UNIT_SUFFIXES = ("ohm", "ohm_sq", "F", "s", "V", "A", "C", "m", "N", "Pa", "Hz", "K", "J", "W", "H", "S", "rad",
                 "kg", "m2", "m3", "1_s", "1_V", "1_V2", "m3_C", "N_m2", "kg_m3")
#: Names of dimensionless parameters end in one of these (their doc gives the unit as [-]).
DIMENSIONLESS = ("ratio", "factor", "fraction")


def _has_unit(name: str) -> bool:
    return any(name.endswith("_" + u) for u in UNIT_SUFFIXES + DIMENSIONLESS)


def _no_evidence():
    """Residual evidence of a fit without anything to read (no current, no displacement, one file)."""
    from pyactuator.inference.diagnose.features import ResidualEvidence

    return ResidualEvidence(feature_z=5.0, files=1, through_resistance_ohm=645.0, tau_s=1.35, long_run_sigma=[{}],
                            folds=[], slow_tail=None, plateau=None, peak=None, early_decay=None,
                            displacement_lag=None, charge_amplitude=None, displacement_amplitude=None)


def test_the_documented_builtins_are_registered():
    reg = registry()
    assert set(DESIGN_NAMES) <= set(reg)
    assert {n for n in DESIGN_NAMES if not reg[n]().linear} == {"nonlinear_capacitance", "large_deflection"}
    assert reg["large_deflection"]().has_linear_dynamics and not reg["nonlinear_capacitance"]().has_linear_dynamics
    assert {n for n, c in reg.items() if c.replaces_beam} >= {"timoshenko"}
    assert {n for n in DESIGN_NAMES if reg[n].replaces_beam} == {"timoshenko"}
    assert {n for n in DESIGN_NAMES if reg[n].transforms_deflection} == {"large_deflection"}


def test_every_registered_effect_is_self_describing(paper):
    reg = registry()
    evidence = _no_evidence()
    for name, cls in reg.items():
        eff = cls()
        assert eff.name == name
        doc = (type(eff).__doc__ or "").strip()
        assert len(doc) > 100, f"{name}: docstring with the physics and a reference"
        assert eff.signature and eff.signature[0].islower(), name
        names = [p.name for p in eff.parameters]
        for p in eff.parameters:
            assert _has_unit(p.name), f"{name}.{p.name}: name without an SI unit suffix"
            assert p.doc and "[" in p.doc and "]" in p.doc, f"{name}.{p.name}: doc with its unit in brackets"
            assert p.lower <= p.default <= p.upper, f"{name}.{p.name}"
        assert all(k in names for k in eff.base_keys), name
        assert all(n != name and n.isidentifier() for n in eff.incompatible_with), name
        for what, vals in (("defaults", eff.defaults(paper)), ("example_values", eff.example_values(paper))):
            assert sorted(vals) == sorted(names), f"{name}.{what}: one value per parameter"
            for k, v in vals.items():
                spec = eff.parameter(k)
                assert spec.lower <= v <= spec.upper, f"{name}.{what}: {k} = {v!r} outside the bounds"
        example = eff.example_values(paper)
        if example:         # what synthetic records hide: accepted as the effect's parameters
            assert eff.values(paper.with_effect_parameters(name, **example)) == pytest.approx(example)
        features = eff.residual_features(evidence)
        assert isinstance(features, list) and features == [], f"{name}: nothing to read, no feature"


def test_example_values_are_what_synthetic_records_hide(paper):
    from pyactuator.inference.synthetic import example_effect_values, sample_parameters

    examples = example_effect_values(paper)
    assert set(examples) == set(registry())
    for name in ("leakage", "ion_diffusion", "strain_lag"):
        _, values = sample_parameters(paper, name, scatter=0.0)
        assert values == examples[name]
    assert examples["leakage"] == {"leakage_resistance_ohm": 20 * 645.0}
    assert examples["contact_resistance"] == {"contact_resistance_ohm": 215.0}
    assert examples["surface_resistance"] == {"sheet_resistance_ohm_sq": 20.0}


def test_effects_that_cannot_act_together_are_refused(paper):
    class OtherBeam(Effect):
        """A test effect that would replace the beam too."""

        name = "test_other_beam"
        replaces_beam = True

    class Exclusive(Effect):
        """A test effect that cannot be combined with leakage."""

        name = "test_exclusive"
        incompatible_with = ("leakage",)

    with pytest.raises(ParameterError, match=r"\['timoshenko', 'test_other_beam'\] all replace the beam"):
        ActuatorModel(paper, effects=["timoshenko", OtherBeam()])
    with pytest.raises(ParameterError, match="'test_exclusive' cannot be combined with 'leakage'"):
        ActuatorModel(paper, effects=["leakage", Exclusive()])
    assert ActuatorModel(paper, effects=[Exclusive(), "strain_lag"]).effect_names == ["test_exclusive", "strain_lag"]
    assert ActuatorModel(paper, effects=["timoshenko", "large_deflection"]).effect_names


def test_duplicate_names_are_refused():
    class Other(Effect):
        name = "leakage"

    with pytest.raises(ParameterError, match="already registered"):
        register(Other)
    assert registry()["leakage"] is not Other

    class BadKeys(Effect):
        name = "bad_keys_effect"
        base_keys = ("contact_resistance_ohm",)

    with pytest.raises(ParameterError, match="base keys"):
        register(BadKeys)


def test_unknown_effect_lists_the_allowed_names(paper):
    with pytest.raises(ParameterError) as exc:
        ActuatorModel(paper, effects=["leakge"])
    for name in DESIGN_NAMES:
        assert name in str(exc.value)
    with pytest.raises(ParameterError, match="given twice"):
        ActuatorModel(paper, effects=["leakage", "leakage"])


def test_unknown_or_out_of_range_effect_parameter_is_named(paper):
    with pytest.raises(ParameterError, match=r"allowed: leakage_resistance_ohm"):
        ActuatorModel(paper.with_effect_parameters("leakage", R_ohm=1.0), effects=["leakage"]).discretise(4)
    with pytest.raises(ParameterError, match=r"beta_1_V2 = 20.0: must be in"):
        ActuatorModel(paper.with_effect_parameters("nonlinear_capacitance", beta_1_V2=20.0),
                      effects=["nonlinear_capacitance"]).discretise(4)


def test_base_key_values_resolve_in_the_documented_order(paper):
    leak = get_effect("leakage")
    key = "leakage_resistance_ohm"
    # without the effect the base value applies (inf: no resistor)
    disc = ActuatorModel(paper).discretise(4)
    assert not [r for r in disc.circuit.resistors if r.name.startswith("Rcc")]
    # effect on, nothing set: default 10 x through resistance
    disc = ActuatorModel(paper, effects=["leakage"]).discretise(4)
    assert disc.params.electrochemical.leakage_resistance_ohm == 10 * 645.0
    assert disc.circuit.resistor("Rcc0").R_ohm == 4 * 10 * 645.0
    # base key set: it is the effect's value
    based = paper.replace(leakage_resistance_ohm=5000.0)
    assert leak.values(based)[key] == 5000.0
    disc = ActuatorModel(based, effects=["leakage"]).discretise(4)
    assert disc.params.electrochemical.leakage_resistance_ohm == 5000.0
    # effect parameter given (what a fit frees): it overrides the base key
    fitted = based.with_effect_parameters("leakage", leakage_resistance_ohm=7000.0)
    disc = ActuatorModel(fitted, effects=["leakage"]).discretise(4)
    assert disc.params.electrochemical.leakage_resistance_ohm == 7000.0
    assert ActuatorModel(fitted).discretise(4).params.electrochemical.leakage_resistance_ohm == 5000.0


# ---------------------------------------------------------------------------- closed forms
def test_leakage_current_plateau_is_V_over_Ra_plus_Rcc(paper):
    p = paper.replace(electrode_through_resistance_ohm=100.0)
    p = p.with_effect_parameters("leakage", leakage_resistance_ohm=3000.0)
    t = time_grid(40.0, 1e-2)
    leak = native(p, ["leakage"], StepWave(V0), t, cells=4)["current_A"][0]
    base = native(p, [], StepWave(V0), t, cells=4)["current_A"][0]
    assert leak[-1] == pytest.approx(V0 / (100.0 + 3000.0), rel=1e-7)
    assert abs(base[-1]) < 1e-6 * leak[-1]                 # without leakage it returns to zero
    assert np.all(leak[t > 1] > base[t > 1])


def test_contact_resistance_peak_is_dV_over_R_plus_Rc(paper):
    p = paper.with_effect_parameters("contact_resistance", contact_resistance_ohm=55.0)
    t = np.r_[0.0, T_RISE, np.linspace(0.01, 4.0, 400)]
    i = native(p, ["contact_resistance"], StepWave(V0), t)["current_A"][0]
    R, C = 645.0 + 55.0, 2.09e-3
    ref = ramp_step_current(C, R * C, t[1:])
    assert i.max() == pytest.approx(V0 / R * (R * C / T_RISE) * (1 - math.exp(-T_RISE / (R * C))), rel=1e-9)
    assert np.max(np.abs(i[1:] - ref)) < 1e-9 * ref.max()     # still one exponential, tau = (R + Rc) C


def test_surface_resistance_lowers_the_peak_and_charges_non_uniformly(paper):
    Rsq, N = 20.0, 40
    p = paper.with_effect_parameters("surface_resistance", sheet_resistance_ohm_sq=Rsq)
    t = np.r_[0.0, T_RISE, np.linspace(0.01, 20.0, 2000)]
    out = native(p, ["surface_resistance"], StepWave(V0), t, cells=N, names=("current_A", "q_C", "i_A"))
    Rs = 2 * Rsq * paper.geometry.length_m / paper.geometry.width_m       # both electrodes, whole length
    Rt = 645.0
    R_in = math.sqrt(Rs * Rt) / math.tanh(math.sqrt(Rs / Rt))             # resistive RC line at t = 0+
    peak = out["current_A"][0].max()
    assert peak < V0 / Rt
    assert peak == pytest.approx(V0 / R_in, rel=5e-4)
    q, i_along = out["q_C"], out["i_A"]
    early, late = np.searchsorted(t, 0.05), t.size - 1
    assert q[0, early] / q[-1, early] > 1.1                              # clamp end charges first
    assert q[0, late] / q[-1, late] == pytest.approx(1.0, abs=1e-4)       # then it evens out
    assert np.all(np.diff(i_along[:, early]) < 0)                        # current decreases along x


def test_ion_diffusion_adds_the_slow_branch_exactly(paper):
    Cd, taud = 1.0e-3, 8.0
    p = paper.with_effect_parameters("ion_diffusion", diffusion_capacitance_F=Cd, diffusion_time_s=taud)
    t = np.r_[0.0, T_RISE, np.linspace(0.01, 40.0, 4000)]
    out = native(p, ["ion_diffusion"], StepWave(V0), t, names=("current_A", "q_C"))
    C, R = 2.09e-3, 645.0
    ref = ramp_step_current(C, R * C, t[1:]) + ramp_step_current(Cd, taud, t[1:])
    i = out["current_A"][0, 1:]
    assert np.max(np.abs(i - ref)) < 1e-9 * ref.max()
    base = native(p, [], StepWave(V0), t)["current_A"][0, 1:]
    tail = t[1:] > 8 * R * C
    assert np.all(i[tail] > 10 * np.abs(base[tail]))                      # slow tail after the RC decay
    t1, t2 = np.searchsorted(t[1:], 25.0), np.searchsorted(t[1:], 40.0)
    decay = np.log(i[t1] / i[t2]) / (t[1:][t2] - t[1:][t1])
    assert decay == pytest.approx(1 / taud, rel=1e-3)                     # with the diffusion time
    # the diffused charge strains too: total cell charge = integral of the current
    from scipy.integrate import trapezoid
    assert out["q_C"][:, -1].sum() == pytest.approx(trapezoid(out["current_A"][0], t), rel=1e-4)


def test_strain_lag_makes_the_displacement_a_first_order_lag_of_the_charge(paper):
    tau = 0.4
    p = paper.with_effect_parameters("strain_lag", strain_lag_time_s=tau)
    wave, t = SquareWave(V0, 0.1), time_grid(9.0, 1e-3)
    lag = native(p, ["strain_lag"], wave, t, names=("current_A", "tip_displacement_m", "kappa_1_m", "q_C"))
    base = native(p, [], wave, t, names=("current_A", "tip_displacement_m"))
    assert np.array_equal(lag["current_A"], base["current_A"])           # electrical side unchanged
    k = lag["kappa_1_m"][0]
    c = ActuatorModel(p).discretise(10).curvature_per_charge
    dk = np.gradient(k, t)
    quiet = (t > 0.2) & (np.abs(t - 5.0) > 0.2) & (t < 8.8)
    assert np.max(np.abs(tau * dk + k - c * lag["q_C"][0])[quiet]) < 1e-5 * np.max(np.abs(k))
    tip, tip0 = lag["tip_displacement_m"][0], base["tip_displacement_m"][0]
    resid = tau * np.gradient(tip, t) + tip - tip0
    assert np.max(np.abs(resid[quiet])) < 1e-4 * np.max(np.abs(tip0))
    assert tip[np.searchsorted(t, 0.3)] < 0.75 * tip0[np.searchsorted(t, 0.3)]   # lags


def test_timoshenko_beam_converges_to_the_closed_form_frequency(paper):
    g, m = paper.geometry, paper.mechanical
    exact = timoshenko_cantilever_frequencies_Hz(g, m, 0.4, count=2)
    errs = [TimoshenkoBeam(g, m, n, 0.4).natural_frequencies_Hz(2) / exact - 1 for n in (20, 40, 80)]
    orders = np.log2(np.abs(np.array(errs[:-1]) / np.array(errs[1:])))
    assert np.all(np.abs(orders - 2.0) < 0.05)                            # second order in dx
    assert np.all(np.abs(errs[-1]) < 1e-3)
    # thick beam (h / L = 0.2): shear matters (frequency ratio 0.968) and the FD still converges to it
    import dataclasses
    thick = dataclasses.replace(g, thickness_m=0.2 * g.length_m)
    f_t = timoshenko_cantilever_frequencies_Hz(thick, m, 0.4, count=1)[0]
    f_eb = euler_bernoulli_cantilever_frequencies_Hz(thick, m, count=1)[0]
    assert f_t / f_eb < 0.97
    assert TimoshenkoBeam(thick, m, 80, 0.4).natural_frequencies_Hz(1)[0] == pytest.approx(f_t, rel=2e-4)


def test_timoshenko_approaches_euler_bernoulli_as_the_beam_gets_thin(paper):
    import dataclasses
    g, m = paper.geometry, paper.mechanical
    drops = []
    for hL in (0.02, 0.01):
        gg = dataclasses.replace(g, thickness_m=hL * g.length_m)
        drops.append(1 - timoshenko_cantilever_frequencies_Hz(gg, m, 0.4, 1)[0]
                     / euler_bernoulli_cantilever_frequencies_Hz(gg, m, 1)[0])
    assert drops[0] / drops[1] == pytest.approx(4.0, rel=0.01)            # drop ~ (h / L)^2 -> 0
    # paper's L / h = 47: a 0.038 % drop; the N = 10 discretisation reproduces it
    f_timoshenko = timoshenko_cantilever_frequencies_Hz(g, m, 0.4, 1)[0]
    paper_drop = 1 - f_timoshenko / euler_bernoulli_cantilever_frequencies_Hz(g, m, 1)[0]
    assert 3.7e-4 < paper_drop < 3.9e-4
    disc = ActuatorModel(paper, effects=["timoshenko"]).discretise(10)
    assert isinstance(disc.beam, TimoshenkoBeam)
    fd_drop = 1 - disc.beam.natural_frequencies_Hz(1)[0] / Beam(g, m, 10).natural_frequencies_Hz(1)[0]
    assert fd_drop == pytest.approx(paper_drop, rel=0.05)
    # quasi-static response unchanged: no shear force under active curvature alone
    kappa = np.linspace(1.0, 2.0, 10)
    assert np.allclose(disc.beam.static_displacement(kappa), Beam(g, m, 10).static_displacement(kappa), rtol=1e-10)


def test_large_deflection_tip_is_the_exact_arc(paper):
    strong = paper.replace(strain_to_charge_m3_C=paper.coupling.strain_to_charge_m3_C * 30)
    t = time_grid(30.0, 1e-2)
    out = native(strong, ["large_deflection"], StepWave(V0), t,
                 names=("tip_displacement_m", "kappa_1_m", "v_m", "vdot_m_s"))
    lin = native(strong, [], StepWave(V0), t, names=("tip_displacement_m",))["tip_displacement_m"][0]
    kappa, L = out["kappa_1_m"][0, -1], strong.geometry.length_m
    assert np.ptp(out["kappa_1_m"][:, -1]) < 1e-12 * kappa                # uniform curvature
    assert kappa * L > 1.0                                                # truly large: > 57 degrees
    assert out["tip_displacement_m"][0, -1] == pytest.approx((1 - math.cos(kappa * L)) / kappa, rel=1e-9)
    assert lin[-1] == pytest.approx(kappa * L**2 / 2, rel=1e-9)
    # small deflections stay the linear ones (the correction is O(psi^3))
    weak = native(paper, ["large_deflection"], SquareWave(V0, 0.5), time_grid(2.0, 1e-3))["tip_displacement_m"][0]
    weak_lin = native(paper, [], SquareWave(V0, 0.5), time_grid(2.0, 1e-3))["tip_displacement_m"][0]
    k_max = native(paper, [], SquareWave(V0, 0.5), time_grid(2.0, 1e-3), names=("kappa_1_m",))["kappa_1_m"].max()
    assert np.max(np.abs(weak - weak_lin)) / np.max(np.abs(weak_lin)) == pytest.approx((k_max * L) ** 2 / 12, rel=0.01)
    # vdot is the time derivative of the transformed field
    v, vdot = out["v_m"], out["vdot_m_s"]
    mid = slice(50, -50)
    fd = np.gradient(v, t, axis=1)
    assert np.max(np.abs(fd[:, mid] - vdot[:, mid])) < 2e-3 * np.max(np.abs(vdot[:, mid]))


# ---------------------------------------------------------------------------- backends
def _agreement(params, effects, wave, t, cells=10, **cosim_options):
    from pyactuator.solvers.cosim import CoSimulation

    disc = ActuatorModel(params, effects=effects).discretise(cells)
    a = NativeSolver(disc).solve(wave, t, fields=False)
    b = CoSimulation(disc, **cosim_options).solve(wave, t, fields=False)
    return [np.max(np.abs(getattr(a, n) - getattr(b, n))) / np.max(np.abs(getattr(a, n)))
            for n in ("current_A", "tip_displacement_m")]


@needs_ngspice
@pytest.mark.parametrize("effects", [[e] for e in LINEAR] + [["large_deflection"], list(LINEAR),
                                                             ["surface_resistance", "leakage", "large_deflection"]],
                         ids=lambda e: "+".join(e))
def test_native_and_ngspice_agree_for_every_linear_effect(paper, effects):
    wave, t = SquareWave(V0, 0.5), time_grid(2.0, 1e-3)
    assert max(_agreement(paper, effects, wave, t)) < 1e-5


def test_effects_compose_and_each_changes_the_response(paper, paper_sheet):
    wave, t = SquareWave(V0, 0.5), time_grid(2.0, 1e-3)
    base = native(paper, [], wave, t)
    changed = {}
    for e in LINEAR + ("large_deflection",):
        out = native(paper, [e], wave, t)
        changed[e] = max(np.max(np.abs(out[n] - base[n])) / np.max(np.abs(base[n])) for n in base if n != "voltage_V")
    tiny = {"timoshenko", "large_deflection"}     # 0.04 % frequency drop; (kappa L)^2 / 12 = 3e-5 at 1.5 V
    assert min(v for e, v in changed.items() if e not in tiny) > 1e-2
    assert all(0 < changed[e] < 1e-4 for e in tiny)
    both = native(paper_sheet, ["leakage", "strain_lag"], wave, t)
    only_leak = native(paper_sheet, ["leakage"], wave, t)
    # the lag leaves the electrics alone (to round-off: 4e-16 of the peak with the modal stepping)
    assert np.max(np.abs(both["current_A"] - only_leak["current_A"])) <= 4e-15 * np.max(np.abs(only_leak["current_A"]))
    with pytest.raises(SimulationError, match="NonlinearSolver"):
        NativeSolver(ActuatorModel(paper_sheet, effects=["nonlinear_capacitance"]).discretise(4))


# ---------------------------------------------------------------------------- user effects
@pytest.fixture(scope="module")
def user_effect():
    unregister("clamp_parasitic")       # tests/test_examples.py may have run the script already
    spec = importlib.util.spec_from_file_location("pyactuator_user_effect_example", EXAMPLES / "user_effect.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    yield module
    unregister("clamp_parasitic")
    sys.modules.pop(spec.name, None)


def test_user_effect_file_is_short_and_registers(user_effect):
    text = (EXAMPLES / "user_effect.py").read_text()
    assert len(text.splitlines()) <= 50
    assert "clamp_parasitic" in registry()


@needs_ngspice
def test_user_effect_works_in_both_solvers_with_its_closed_form(paper, user_effect):
    # its 20 ms time constant needs a finer grid and tighter ngspice tolerances than the
    # default 1 ms (ngspice's trapezoid error is 9e-5 of the peak there; the native solver is exact)
    wave, t = SquareWave(V0, 0.5), time_grid(1.2, 1e-4)
    tight = "reltol=1e-7 abstol=1e-15 vntol=1e-10 chgtol=1e-18"
    assert max(_agreement(paper, ["clamp_parasitic"], wave, t, options=tight)) < 1e-5
    tt = np.r_[0.0, T_RISE, np.linspace(0.001, 0.2, 200)]
    extra = (native(paper, ["clamp_parasitic"], StepWave(V0), tt)["current_A"][0]
             - native(paper, [], StepWave(V0), tt)["current_A"][0])
    Rp, Cp = 1000.0, 2e-5
    assert np.allclose(extra[1:], ramp_step_current(Cp, Rp * Cp, tt[1:]), rtol=1e-8, atol=0)


class _FakeEntryPoint:
    def __init__(self, name, target):
        self.name, self.value, self._target = name, f"fake_pkg:{name}", target

    def load(self):
        if isinstance(self._target, Exception):
            raise self._target
        return self._target


def test_entry_point_effects_are_loaded(monkeypatch):
    import importlib.metadata

    import pyactuator.model.effects.base as effects_mod

    class PluginEffect(Effect):
        """A plug-in effect that changes nothing."""

        name = "plugin_effect_for_test"
        parameters = (EffectParameter("dummy_ohm", 1.0, 0.1, 10.0, "unused"),)

    def fake_entry_points(group=None, **kw):
        assert group == "pyactuator.effects"
        return [_FakeEntryPoint("plugin_effect_for_test", PluginEffect)]

    monkeypatch.setattr(importlib.metadata, "entry_points", fake_entry_points)
    monkeypatch.setattr(effects_mod, "_ENTRY_POINTS_LOADED", False)
    try:
        assert registry()["plugin_effect_for_test"] is PluginEffect
    finally:
        unregister("plugin_effect_for_test")

    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda group=None, **kw: [_FakeEntryPoint("broken", ImportError("no module fake_pkg"))])
    monkeypatch.setattr(effects_mod, "_ENTRY_POINTS_LOADED", False)
    with pytest.raises(ParameterError, match="entry point broken.*no module fake_pkg"):
        registry()
    monkeypatch.setattr(effects_mod, "_ENTRY_POINTS_LOADED", True)


@needs_ngspice
def test_user_effect_example_runs_as_a_script(tmp_path):
    import subprocess

    res = subprocess.run([sys.executable, str(EXAMPLES / "user_effect.py"), "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["user_effect_native.csv", "user_effect_ngspice.csv"]
    lines = [ln.split() for ln in res.stdout.splitlines()]
    assert [ln[0] for ln in lines] == ["native", "ngspice"]
    assert lines[0][3] == lines[1][3]                       # same peak current to 4 decimals [mA]
