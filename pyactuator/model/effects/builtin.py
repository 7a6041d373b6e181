"""Built-in physical effects (stable names of docs/formats.md).

=========================  ======  ==========================================================
name                       linear  where it acts
=========================  ======  ==========================================================
``leakage``                yes     base key ``leakage_resistance_ohm`` (R_cc, paper 2.1)
``surface_resistance``     yes     base key ``sheet_resistance_ohm_sq`` (paper 2.1, 4.1)
``contact_resistance``     yes     base key ``contact_resistance_ohm`` (clamp)
``ion_diffusion``          yes     circuit: a slow R_d + C_d branch per cell (strains)
``nonlinear_capacitance``  no      circuit: C(v) = C0 (1 + beta v^2) on each C_eq
``strain_lag``             yes     first-order lag between charge and strain
``timoshenko``             yes     beam: shear + rotary inertia (eqs. 2.6-2.7)
``large_deflection``       no*     readout: inextensible arc v(s) = int sin(psi) ds
=========================  ======  ==========================================================

(*) linear dynamics, non-linear readout: the exact modal solver still applies.

Base-key effects take their value from ``params.effects[name][key]``, else from the base key
when it is set, else from their default (see :mod:`pyactuator.model.effects`), and write it into
the base key, so a fit can free ``"leakage.leakage_resistance_ohm"`` and so on.
"""

from __future__ import annotations

import math

import numpy as np

from pyactuator.model.effects.base import Effect, EffectParameter, register

__all__ = ["Leakage", "SurfaceResistance", "ContactResistance", "IonDiffusion",
           "NonlinearCapacitance", "StrainLag", "Timoshenko", "LargeDeflection"]


# ---------------------------------------------------------------- residual signatures
# Each effect's ``residual_features`` reads the effect-neutral statistics of
# :class:`pyactuator.inference.diagnose.features.ResidualEvidence` (plain numbers and small
# records; nothing here imports the inference package) and words the features that point at it.
def _where(evidence, fold) -> str:
    """" (file name)" when the evidence comes from several files."""
    return f" ({fold.source})" if evidence.files > 1 else ""


def _lag_feature(evidence):
    """The displacement-vs-charge delay when it is significant and above two samples, else None."""
    lag = evidence.displacement_lag
    if lag is None or not (abs(lag.z) >= evidence.feature_z and abs(lag.lag_s) > 2 * lag.sample_step_s):
        return None
    return lag


def _amplitude_feature(change, evidence) -> bool:
    """True when a change with the amplitude differs significantly from the fitted linear model's."""
    return change is not None and abs(change.z) >= evidence.feature_z and bool(change.low)


@register
class Leakage(Effect):
    """Electronic leakage R_cc through the membrane (paper section 2.1, eq. 2.1, fig. 3).

    Local short circuits between the two PEDOT electrodes: per cell a resistor R_cc N from
    the shunt node (after 2 R_e,t) to the other electrode, in parallel with R_EHM + C_eq.
    After the RC decay a constant current remains, V / (R_contact + 2 R_e,t + R_cc) for a
    sample without sheet resistance, and the capacitor charges only to the divider
    voltage V R_cc / (2 R_e,t + R_cc).  The paper's samples showed none (fig. 7a).

    Base key ``leakage_resistance_ohm`` (whole sample; inf = none).  Default when neither the
    effect parameter nor the base key is set: 10 x the through resistance.
    """

    name = "leakage"
    base_keys = ("leakage_resistance_ohm",)
    parameters = (
        EffectParameter("leakage_resistance_ohm", 6450.0, 1.0, 1e9,
                        "R_cc of the whole sample [ohm] (cells carry R_cc N); default 10 x "
                        "through_resistance_ohm (6450 ohm for the paper's sample)"),
    )
    signature = ("the current does not decay to zero but to a plateau that follows the drive level, "
                 "V/(R_a + R_cc); charge and displacement drop only where series resistance divides the voltage")

    def defaults(self, params) -> dict[str, float]:
        return {"leakage_resistance_ohm": 10.0 * params.electrochemical.through_resistance_ohm}

    def example_values(self, params) -> dict[str, float]:
        # leakage current V / (R + R_cc) ~ 110 uA at 1.5 V, against 5 uA of noise
        return {"leakage_resistance_ohm": 20.0 * params.electrochemical.through_resistance_ohm}

    def residual_features(self, evidence) -> list[dict]:
        out = []
        fold = evidence.plateau
        if fold is not None and fold.one[0] > 0:
            plateau = fold.one[0] * fold.step_V   # per volt of step; in the direction of the level
            end_uA = fold.end_per_V * fold.step_V * 1e6
            out.append({
                "name": "end_current", "value": float(plateau), "unit": "A", "z": float(fold.z_plateau),
                "text": f"the current does not return to zero at the end of half periods{_where(evidence, fold)}: "
                        f"it decays to a plateau of {plateau * 1e6:.3g} uA at the +/-{fold.level_V:.3g} V level "
                        f"(V / I = {fold.level_V / plateau:.3g} ohm; mean {end_uA:.3g} uA over the last 10 % of the "
                        f"half periods, RC tail included; {fold.z_plateau:.0f} sigma): a steady current through the "
                        "membrane (leakage)"})
        lag = _lag_feature(evidence)
        if lag is not None and lag.lag_s < 0:
            out.append({
                "name": "displacement_lag", "value": lag.lag_s, "unit": "s", "z": float(lag.z),
                "text": f"displacement leads the delivered charge by ~{-lag.lag_s:.3g} s beyond the model "
                        f"({-lag.z:.0f} sigma): part of the charge keeps flowing without straining (leakage)"})
        return out


@register
class SurfaceResistance(Effect):
    """Sheet resistance of the PEDOT electrodes along the length (paper 2.1, eq. 2.2, 4.1).

    Each cell gets a series resistor 2 R_sq dx / w along the rail (both electrodes), so the
    actuator is an RC transmission line: the current enters mostly near the clamp and the
    far end charges later (paper figs. 11a, 13a).  The initial (resistive) input resistance
    rises from R_t to sqrt(R_s R_t) coth(sqrt(R_s / R_t)) with R_s = 2 R_sq L / w, so the
    current peak falls; the decay is faster than one exponential at first, slower later.

    Base key ``sheet_resistance_ohm_sq``.  The paper gives no value (its gold clamps removed
    the effect from the measurement); the default 20 ohm/sq is an assumption.
    """

    name = "surface_resistance"
    base_keys = ("sheet_resistance_ohm_sq",)
    parameters = (
        EffectParameter("sheet_resistance_ohm_sq", 20.0, 1e-3, 1e5,
                        "sheet resistance of each electrode [ohm/sq] (assumed default: the paper gives none)"),
    )
    signature = ("a lower, sharper current peak followed by a non-exponential (sqrt-t like) early "
                 "decay and a slower tail; the tip displacement lags the charge slightly")

    def example_values(self, params) -> dict[str, float]:
        # R_s = 2 R_sq L / w = 188 ohm along the paper sample's electrodes
        return {"sheet_resistance_ohm_sq": 20.0}

    def residual_features(self, evidence) -> list[dict]:
        e = evidence.early_decay
        if e is None or not (e.z_first <= -evidence.feature_z and e.z_later >= evidence.feature_z):
            return []
        return [{
            "name": "early_decay", "value": e.first_A, "unit": "A", "z": float(min(abs(e.z_first), e.z_later)),
            "effects": ["surface_resistance", "contact_resistance"],
            "text": f"the early decay is not one exponential: the measured current falls faster than the model's "
                    f"right after the switch ({e.first_A * 1e6:.3g} uA over the first {e.first_end_s:.2g} s, "
                    f"{e.z_first:.0f} sigma) and more slowly afterwards ({e.later_A * 1e6:+.3g} uA from "
                    f"{e.first_end_s:.2g} to {e.later_end_s:.2g} s, {e.z_later:.0f} sigma): resistance distributed "
                    "along or in series with the electrodes (surface or contact resistance), unless the baseline "
                    "bends this way to fit another missing effect"}]


@register
class ContactResistance(Effect):
    """Series resistance at the clamp (gold contacts, wiring), in front of the whole ladder.

    For a sample without sheet resistance the response stays a single RC decay with
    R = R_t + R_contact: peak current V / (R_t + R_contact), time constant (R_t + R_contact) C.
    On its own it is indistinguishable from a larger through resistance; with sheet
    resistance it is not (it does not scale with the electrode geometry).

    Base key ``contact_resistance_ohm``.
    """

    name = "contact_resistance"
    base_keys = ("contact_resistance_ohm",)
    parameters = (
        EffectParameter("contact_resistance_ohm", 20.0, 1e-3, 1e5,
                        "series resistance between the source and the electrodes at x = 0 [ohm]"),
    )
    signature = ("a lower current peak V/(R + R_contact) with a proportionally longer single "
                 "time constant; no change of the plateau charge")

    def example_values(self, params) -> dict[str, float]:
        # clamp and wiring: a third of the through resistance
        return {"contact_resistance_ohm": float(round(params.electrochemical.through_resistance_ohm / 3.0))}

    def residual_features(self, evidence) -> list[dict]:
        p = evidence.peak
        if p is None or not (abs(p.z) >= evidence.feature_z and abs(p.relative) > 0.005 and p.relative < 0):
            return []
        return [{"name": "peak_current", "value": p.relative, "unit": "", "z": p.z,
                 "effects": ["contact_resistance", "surface_resistance"],
                 "text": p.description + ": a resistance in series with the double layer that the fit cannot "
                                         "place (contact or surface resistance)"}]


@register
class IonDiffusion(Effect):
    """Slow ion diffusion into the polymer bulk: a second, slower charging path.

    The double layer C_eq charges through R_EHM in about R C; ions then diffuse further into
    the PEDOT / PEO-NBR network, which a finite-length Warburg element describes.  Here it
    is approximated by its dominant pole, one branch R_d + C_d per cell from the shunt node
    m{k} (in parallel with R_EHM + C_eq; cell values R_d N and C_d / N), with
    tau_d = R_d C_d.  The diffused charge also strains (``strain=True``: it is part of the
    cell charge that drives the beam), so both the current and the displacement get a slow
    tail after the RC decay.  For a sample without sheet resistance a step V gives exactly
    i(t) = (V / R) e^{-t / RC} + (V / R_d) e^{-t / tau_d}.  (Single-RC Warburg
    approximation: e.g. Bisquert, Electrochim. Acta 47 (2002) 2435 for the ladder form.)

    Nodes and elements: ``d{k}``, ``Rd{k}`` (m{k} - d{k}), ``Cd{k}`` (d{k} - ground).
    """

    name = "ion_diffusion"
    parameters = (
        EffectParameter("diffusion_capacitance_F", 1.045e-3, 1e-7, 1.0,
                        "C_d of the whole sample [F]; default half the double-layer capacitance"),
        EffectParameter("diffusion_time_s", 10.0, 1e-2, 1e4,
                        "tau_d = R_d C_d [s], the time constant of the slow tail"),
    )
    size_parameter = "diffusion_capacitance_F"
    signature = ("a slow tail in the current after the RC decay (a second, longer time constant) "
                 "and a displacement that keeps creeping within each half period")

    def defaults(self, params) -> dict[str, float]:
        return {"diffusion_capacitance_F": 0.5 * params.electrochemical.capacitance_F,
                "diffusion_time_s": 10.0}

    def example_values(self, params) -> dict[str, float]:
        # a slow charging path of a quarter of the double layer, tau_d = 4 s
        return {"diffusion_capacitance_F": 0.25 * params.electrochemical.capacitance_F, "diffusion_time_s": 4.0}

    def residual_features(self, evidence) -> list[dict]:
        fold = evidence.slow_tail
        if fold is None:
            return []
        t1, t2, st2 = fold.two[2], fold.two[4], fold.two_err[4]
        known = math.isfinite(st2) and st2 < 0.5 * t2
        second = (f"second, longer time constant of ~{t2:.3g} s (+/- {st2:.2g} s)" if known else
                  f"second, longer time constant (> {1.5 * t1:.2g} s; not resolved within a half period)")
        return [{
            "name": "slow_tail", "value": float(t2), "unit": "s", "z": float(fold.z_second),
            "text": f"slow tail: after the RC decay (time constant {t1:.3g} s) the measured current"
                    f"{_where(evidence, fold)} decays with a {second}; one exponential to a plateau leaves chi^2 "
                    f"larger by {fold.chi_one - fold.chi_two:.0f} ({fold.z_second:.0f} sigma): a second, slower "
                    "charging path (ion_diffusion)"}]

    def modify_circuit(self, circuit, params) -> None:
        vals = self.values(params)
        n = circuit.cells
        C_d = vals["diffusion_capacitance_F"]
        R_d = vals["diffusion_time_s"] / C_d
        for k in range(n):
            node = circuit.shunt_node(k)
            circuit.add_resistor(f"Rd{k}", node, f"d{k}", R_d * n, cell=k, entry=(node == circuit.rail[k]))
            circuit.add_capacitor(f"Cd{k}", f"d{k}", C_d / n, cell=k, strain=True)


@register
class NonlinearCapacitance(Effect):
    """Voltage-dependent double-layer capacitance C(v) = C0 (1 + beta v^2) on each cell's C_eq.

    The pseudo-capacitance of a conducting polymer grows with the oxidation level away from
    the neutral state; the lowest-order symmetric (sign-independent) law is quadratic.
    v is the voltage across the cell's capacitor, C0 = C / N its value at 0 V, and the
    charge is Q(v) = C0 (v + beta v^3 / 3), so the plateau charge C0 (V + beta V^3 / 3)
    grows faster than linearly with the drive amplitude (visible across amplitudes, e.g.
    the paper's fig. 12 set), and the charging slows at high voltage.  beta < 0 (allowed
    down to -0.1 1/V^2) is a saturating capacitance; C(v) must stay > 0 for the voltages
    reached (|v| < 1 / sqrt(-beta)), the non-linear solver checks it.  Applies to the
    double-layer capacitors ``C{k}`` only (not to ``ion_diffusion``'s ``Cd{k}``).

    Non-linear: ngspice gets behavioural capacitors ``C{k} c{k} 0 C='C0*(1 + beta*v(c{k})^2)'``
    (ngspice manual, "Capacitors, dependent on expressions"), the native side uses
    :class:`pyactuator.solvers.nonlinear.NonlinearSolver`.  beta = 0 is the linear model.
    """

    name = "nonlinear_capacitance"
    linear = False
    scales_with_alpha = True        # the circuit alone is non-linear; the beam follows q linearly
    parameters = (
        EffectParameter("beta_1_V2", 0.1, -0.1, 10.0,
                        "beta in C(v) = C0 (1 + beta v^2) [1/V^2]", log_scale=False),
    )
    signature = ("charge and displacement plateaus grow faster than linearly with the drive "
                 "amplitude, and the current decays more slowly at high voltage")

    def example_values(self, params) -> dict[str, float]:
        # C grows by 11 % at 1.5 V
        return {"beta_1_V2": 0.05}

    def residual_features(self, evidence) -> list[dict]:
        charge = evidence.charge_amplitude
        if not _amplitude_feature(charge, evidence):
            return []
        out = [{"name": "amplitude_dependence", "value": float(charge.change / charge.low), "unit": "",
                "z": float(charge.z),
                "text": charge.description + ": a voltage-dependent capacitance (nonlinear_capacitance)"}]
        disp = evidence.displacement_amplitude
        if _amplitude_feature(disp, evidence):
            # with the charge changing too, the displacement follows the charge (large_deflection does not)
            out.append({"name": "amplitude_dependence_displacement", "value": float(disp.change / disp.low),
                        "unit": "", "z": float(disp.z), "text": disp.description})
        return out

    def modify_circuit(self, circuit, params) -> None:
        beta = self.values(params)["beta_1_V2"]
        for k in range(circuit.cells):
            circuit.replace_capacitor(f"C{k}", voltage_coefficients=(0.0, beta))


@register
class StrainLag(Effect):
    """Strain follows the charge with first-order kinetics: tau d(kappa_a)/dt = c q - kappa_a.

    Ion insertion changes the electrode volume only as the polymer chains reorganise (a
    viscoelastic / conformational relaxation), so the free curvature of eqs. 2.13-2.14
    lags the transferred charge by ``strain_lag_time_s``.  The displacement lags the charge:
    at quasi-static drive, tau d(tip)/dt + tip = tip without lag.  Handled exactly by the
    modal solvers (a lag block between the electrical and mechanical modes).
    """

    name = "strain_lag"
    parameters = (
        EffectParameter("strain_lag_time_s", 0.5, 1e-4, 1e3,
                        "time constant of the charge-to-strain lag [s]"),
    )
    signature = ("the displacement lags the charge (a delayed, rounded rise after each switch) "
                 "while the current is unchanged")

    def strain_lag_time_s(self, params) -> float:
        return self.values(params)["strain_lag_time_s"]

    def example_values(self, params) -> dict[str, float]:
        return {"strain_lag_time_s": 0.3}

    def residual_features(self, evidence) -> list[dict]:
        lag = _lag_feature(evidence)
        if lag is None or not lag.lag_s > 0:
            return []
        return [{
            "name": "displacement_lag", "value": lag.lag_s, "unit": "s", "z": float(lag.z),
            "text": f"displacement lags charge by ~{lag.lag_s:.3g} s beyond the model (half-rise of the displacement "
                    f"after the half-rise of the delivered charge; model lag {lag.model_lag_s:.3g} s, {lag.z:.0f} "
                    "sigma): the strain follows the charge with a delay (strain_lag)"}]


@register
class Timoshenko(Effect):
    """Shear deformation and rotary inertia of the beam (paper eqs. 2.5-2.8, before 2.9).

    Replaces the Euler-Bernoulli finite-difference beam by
    :class:`pyactuator.model.timoshenko.TimoshenkoBeam` (DOFs v and psi, shear coefficient
    k = 5/6 of a rectangle, G = E / (2 (1 + nu))).  The natural frequencies drop by a
    relative amount of order (h / L)^2 (E / (k G) + 1); for the paper's L / h = 47 it is
    0.038 % for the first mode (129.96 -> 129.91 Hz), 0.27 % and 0.63 % for the next two.  Under active
    curvature alone the static deflection is unchanged (no shear force), so only the dynamics after a switch change.

    ``poisson_ratio``: 0.4 by default, an assumption for the PEO-NBR / PEDOT composite
    (elastomer-like network swollen by ionic liquid; rubbers approach 0.5).
    """

    name = "timoshenko"
    replaces_beam = True
    parameters = (
        EffectParameter("poisson_ratio", 0.4, 0.0, 0.5,
                        "Poisson's ratio nu, giving G = E / (2 (1 + nu)) [-]", log_scale=False),
    )
    signature = ("slightly lower mechanical resonance: the ringing after each switch is a little "
                 "slower; quasi-static displacement unchanged")

    def modify_beam(self, beam, params):
        from pyactuator.model.timoshenko import TimoshenkoBeam

        return TimoshenkoBeam(beam.geometry, beam.mechanical, beam.cells, self.values(params)["poisson_ratio"])


@register
class LargeDeflection(Effect):
    """Geometric non-linearity of large deflection (paper 4.1; inextensible beam).

    Pragmatic model: the linear beam gives the rotation angle psi(s, t) along the arc
    length s (its slope dv/dx; under the active moments alone the curvature, hence psi,
    does not depend on the deformed geometry), and the inextensible beam's transverse
    position is v(s) = int_0^s sin(psi) ds.  It is applied as a correction to the linear
    displacement, v(s) = v_lin(s) + int_0^s (sin psi - psi) ds, with psi linear between the
    nodes so that each segment integrates exactly (dx [sin(psi_m) sinc(dpsi / 2) - psi_m],
    psi_m the segment mean, dpsi its change): small deflections stay exactly the linear
    ones, and a uniform curvature kappa gives the exact arc, tip (1 - cos kappa L) / kappa,
    instead of kappa L^2 / 2 (docs/model.md section 3).  vdot is the exact time derivative.

    Validity: an output non-linearity, exact quasi-statically (drive far below the first
    resonance, about 130 Hz for the paper's sample) and for tip angles where the linear
    curvature field still holds; inertia forces of the large motion and the axial
    shortening's dynamics are neglected.  ``v_m`` is given at the nodes' arc lengths
    ``x_nodes_m`` (material points), whose horizontal position is int cos(psi) ds.
    """

    name = "large_deflection"
    linear = False
    linear_dynamics = True
    transforms_deflection = True
    parameters = ()
    signature = ("the tip displacement saturates at large amplitude (1 - cos kappa L)/kappa "
                 "instead of kappa L^2/2: sub-linear in the drive, current unchanged")

    def residual_features(self, evidence) -> list[dict]:
        disp = evidence.displacement_amplitude
        if not _amplitude_feature(disp, evidence) or _amplitude_feature(evidence.charge_amplitude, evidence):
            return []           # with the charge changing too: nonlinear_capacitance's feature
        sub = ": sub-linear displacement at large amplitude (large_deflection)" if disp.change < 0 else ""
        return [{"name": "amplitude_dependence_displacement", "value": float(disp.change / disp.low), "unit": "",
                 "z": float(disp.z), "effects": ["large_deflection", "nonlinear_capacitance"],
                 "text": disp.description + sub}]

    def transform_deflection(self, beam, v_m, slope_rad, vdot_m_s=None, slope_rate_rad_s=None):
        psi = np.asarray(slope_rad, dtype=float)
        dx = beam.dx_m
        m = 0.5 * (psi[1:] + psi[:-1])
        d = 0.5 * (psi[1:] - psi[:-1])
        sinc = np.sinc(d / np.pi)                        # sin(d) / d
        # exact arc of each segment minus its small-angle value dx * m: only the O(psi^3)
        # correction is added to the linear v, so small deflections stay exactly linear
        corr = dx * (np.sin(m) * sinc - m)
        zero = np.zeros((1,) + psi.shape[1:])
        v = np.asarray(v_m, dtype=float) + np.concatenate([zero, np.cumsum(corr, axis=0)], axis=0)
        if vdot_m_s is None or slope_rate_rad_s is None:
            return v, None
        rate = np.asarray(slope_rate_rad_s, dtype=float)
        mdot = 0.5 * (rate[1:] + rate[:-1])
        ddot = 0.5 * (rate[1:] - rate[:-1])
        small = np.abs(d) < 1e-3
        dd = np.where(small, 1.0, d)
        dsinc = np.where(small, -d / 3.0 + d**3 / 30.0, (dd * np.cos(dd) - np.sin(dd)) / dd**2)
        corr_rate = dx * ((np.cos(m) * sinc - 1.0) * mdot + np.sin(m) * dsinc * ddot)
        vdot = np.asarray(vdot_m_s, dtype=float) + np.concatenate([zero, np.cumsum(corr_rate, axis=0)], axis=0)
        return v, vdot
