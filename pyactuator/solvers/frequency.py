"""Frequency domain: clamp impedance Z(f) and tip displacement per volt of the linear model.

The small-signal response to ``V(t) = Re(V e^{j omega t})`` of the same state equations the
native solver steps (:meth:`pyactuator.model.actuator.Discretisation.state_space`), solved
exactly, ``(j omega I - A) x = B``, through the block-triangular structure of the model:

1. circuit: ``(j omega C_s + G_eff) v = b_eff`` (:class:`pyactuator.model.circuit.MNA`), by the
   symmetric generalised eigendecomposition ``G_eff phi = mu C_s phi`` (done once, as the native
   solver does), so ``v(omega) = phi diag(1 / (j omega + mu)) phi^T b_eff``;
2. clamp current ``I = r v + d`` (:meth:`Discretisation.electrical_readouts`), ``Z = 1 / I``
   (V / I with the current into the actuator at the clamp; ``Im Z < 0`` for a capacitive
   response, ``e^{j omega t}`` convention);
3. cell charges ``q = S v`` -> active curvature ``kappa_a = c q / (1 + j omega tau)``
   (eqs. 2.13-2.14; tau the ``strain_lag`` time, none without it) -> beam, per mode
   ``(omega_m^2 - omega^2 + 2 j gamma omega) y_m = phi_m^T F_a kappa_a`` (eqs. 2.5, 2.9-2.12;
   mass-proportional damping, the same decay rate gamma for every mode) -> tip displacement.

Every linear effect enters through the discretisation: contact and sheet resistance, leakage
and ion diffusion (circuit elements), strain lag (the lag factor), Timoshenko beam (its modes).
Non-linear effects (``nonlinear_capacitance``, ``large_deflection``) have no small-signal
transfer function here and are refused.  An optional first-order displacement sensor
(``sensor_time_s``, as the fits' instrument) multiplies the tip by ``1 / (1 + j omega tau_s)``.

Cost: one eigendecomposition of the circuit (O(N^3), shared with the beam's banded one), then
O(N^2) per frequency; N = 1000 cells and 200 frequencies take about a second.

``port="tf"`` solves the energy-consistent transformer coupling instead
(:func:`pyactuator.solvers.transformer.tf_state_space`; the back-coupling is not block
triangular, so one dense LU solve per frequency, for N up to about 100).

``solver="ngspice"`` takes the circuit part from ngspice's ``.ac`` analysis of the same netlist
(:mod:`pyactuator.spice.ac`) and carries ngspice's complex cell charges through the same beam
map (step 3), as the co-simulation does in the time domain.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.actuator import ActuatorModel, Discretisation, beam_displacement_operator
from pyactuator.model.circuit import GROUND
from pyactuator.model.parameters import ActuatorParameters

__all__ = ["FrequencyResponse", "frequency_response", "log_frequencies", "charge_to_tip",
           "FREQUENCY_SOLVERS"]

#: Solvers of :func:`frequency_response`: ``native`` (exact linear algebra) or ``ngspice`` (``.ac``).
FREQUENCY_SOLVERS = ("native", "ngspice")


@dataclass(frozen=True)
class FrequencyResponse:
    """Small-signal response of one actuator at the frequencies ``frequency_Hz``.

    ``impedance_ohm``: complex V / I at the clamp [ohm] (I into the actuator);
    ``tip_per_volt_m_V``: complex tip displacement per applied volt [m/V]
    (``e^{j omega t}`` convention: a response lagging the drive has a negative phase).
    ``cells``, ``solver`` and ``info`` (model name, effects, layout, timings) describe the run.
    """

    frequency_Hz: np.ndarray
    impedance_ohm: np.ndarray
    tip_per_volt_m_V: np.ndarray
    cells: int = 0
    solver: str = "native"
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        f = np.asarray(self.frequency_Hz, dtype=float)
        z = np.asarray(self.impedance_ohm, dtype=complex)
        tip = np.asarray(self.tip_per_volt_m_V, dtype=complex)
        if f.ndim != 1 or z.shape != f.shape or tip.shape != f.shape:
            raise ParameterError(f"FrequencyResponse: frequency_Hz {f.shape}, impedance_ohm {z.shape} and "
                                 f"tip_per_volt_m_V {tip.shape} must be 1-D arrays of one length")
        for name, a in (("frequency_Hz", f), ("impedance_ohm", z), ("tip_per_volt_m_V", tip)):
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    @property
    def meta(self) -> dict:
        """What made the response, as the ``# key = value`` metadata of the CSV files
        (``parameters``, ``cells``, ``layout``, ``coupling``, ``effects``, ``solver``; ``port`` when
        ``tf``, ``sensor_time_s`` when > 0)."""
        i = self.info
        meta = {"parameters": i.get("model", ""), "cells": self.cells, "layout": i.get("layout", ""),
                "coupling": i.get("coupling", ""), "effects": ",".join(i.get("effects", ())) or "none",
                "solver": self.solver}
        if i.get("port", "mse") != "mse":
            meta["port"] = i["port"]
        if i.get("sensor_time_s"):
            meta["sensor_time_s"] = repr(float(i["sensor_time_s"]))
        return meta

    @property
    def omega_rad_s(self) -> np.ndarray:
        """Angular frequency 2 pi f [rad/s]."""
        return 2.0 * np.pi * self.frequency_Hz

    @property
    def admittance_S(self) -> np.ndarray:
        """Clamp current per volt 1 / Z [S] (complex)."""
        return 1.0 / self.impedance_ohm

    @property
    def impedance_magnitude_ohm(self) -> np.ndarray:
        """|Z| [ohm]."""
        return np.abs(self.impedance_ohm)

    @property
    def impedance_phase_deg(self) -> np.ndarray:
        """Phase of Z [degrees] (-90 for a capacitor, 0 for a resistor)."""
        return np.degrees(np.angle(self.impedance_ohm))

    @property
    def tip_magnitude_m_V(self) -> np.ndarray:
        """|tip / V| [m/V]."""
        return np.abs(self.tip_per_volt_m_V)

    @property
    def tip_phase_deg(self) -> np.ndarray:
        """Phase of tip / V [degrees], unwrapped along the frequency axis."""
        return np.degrees(np.unwrap(np.angle(self.tip_per_volt_m_V)))


def log_frequencies(fmin_Hz: float, fmax_Hz: float, points: int) -> np.ndarray:
    """``points`` frequencies spaced evenly in log from ``fmin_Hz`` to ``fmax_Hz`` (both included) [Hz]."""
    if not (isinstance(points, (int, np.integer)) and not isinstance(points, bool) and points >= 1):
        raise ParameterError(f"points = {points!r}: must be an integer >= 1")
    for name, v in (("fmin_Hz", fmin_Hz), ("fmax_Hz", fmax_Hz)):
        if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
            raise ParameterError(f"{name} = {v!r}: must be a finite frequency > 0 Hz")
    if points == 1:
        if fmax_Hz != fmin_Hz:
            raise ParameterError(f"points = 1 needs fmax_Hz = fmin_Hz (got {fmin_Hz!r} and {fmax_Hz!r}); "
                                 "give points >= 2 for a sweep")
        return np.array([float(fmin_Hz)])
    if not fmax_Hz > fmin_Hz:
        raise ParameterError(f"fmax_Hz = {fmax_Hz!r} must be above fmin_Hz = {fmin_Hz!r}")
    f = np.logspace(math.log10(fmin_Hz), math.log10(fmax_Hz), int(points))
    f[0], f[-1] = fmin_Hz, fmax_Hz
    return f


def _checked_frequencies(frequency_Hz) -> np.ndarray:
    f = np.atleast_1d(np.asarray(frequency_Hz, dtype=float))
    if f.ndim != 1 or f.size == 0:
        raise ParameterError("frequency_Hz: must be a non-empty 1-D array of frequencies [Hz]")
    if not np.all(np.isfinite(f)) or np.any(f < 0):
        bad = f[~(np.isfinite(f) & (f >= 0))][0]
        raise ParameterError(f"frequency_Hz: {bad!r} is not a finite frequency >= 0 Hz")
    return f


def _as_model(model) -> ActuatorModel:
    if isinstance(model, ActuatorModel):
        return model
    if isinstance(model, ActuatorParameters):
        return ActuatorModel.from_parameters(model)
    raise ParameterError(f"model: expected an ActuatorModel or ActuatorParameters, not {type(model).__name__}")


def check_linear(disc: Discretisation) -> None:
    """Raise ParameterError naming the active effects that have no small-signal transfer function."""
    bad = [e.name for e in disc.model.effects if not e.linear]
    if bad or not disc.circuit.is_linear:
        raise ParameterError(
            "the frequency response needs a linear model; non-linear effect(s) "
            + (", ".join(bad) or "in the circuit") + " active (drop them, e.g. --drop "
            + (bad[0] if bad else "NAME") + "; their small-signal response is the linear model's)")


def charge_to_tip(disc: Discretisation, frequency_Hz: np.ndarray) -> np.ndarray:
    """(F, N) complex: tip displacement [m] per cell charge q_k [C] at each frequency (step 3 of
    the module doc: coupling, strain lag, beam modes)."""
    W, a, lag = _charge_map(disc)
    return _mechanical(disc, np.asarray(frequency_Hz, dtype=float), W, a, lag)


def _charge_map(disc: Discretisation):
    """(W, a, tau): modal force per cell charge (modes x N), tip per modal coordinate, lag time."""
    beam = disc.beam
    omega, phi_m = beam.modes
    W = phi_m.T @ disc.active_force_map * disc.curvature_per_charge
    a = beam_displacement_operator(beam)[-1] @ phi_m
    return W, a, disc.strain_lag_s


def _mode_factor(disc: Discretisation, w: np.ndarray, lag: float | None) -> np.ndarray:
    """(F, modes): 1 / (omega_m^2 - omega^2 + 2 j gamma omega) / (1 + j omega tau)."""
    omega_m = disc.beam.modes[0]
    gamma = disc.beam.decay_rate_1_s
    H = 1.0 / (omega_m[None, :] ** 2 - w[:, None] ** 2 + 2j * gamma * w[:, None])
    if lag is not None:
        H = H / (1.0 + 1j * w * lag)[:, None]
    return H


def _mechanical(disc: Discretisation, f: np.ndarray, W: np.ndarray, a: np.ndarray, lag) -> np.ndarray:
    w = 2.0 * np.pi * f
    return (_mode_factor(disc, w, lag) * a[None, :]) @ W


def _native(disc: Discretisation, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Z [ohm], tip / V [m/V]) of the discretisation by the modal solution (module doc)."""
    from scipy.linalg import eigh

    mna = disc.mna
    mu, phi = eigh(mna.G_eff, np.diag(mna.C_s))
    g = phi.T @ mna.b_eff
    w = 2.0 * np.pi * f
    X = g[None, :] / (1j * w[:, None] + mu[None, :])            # (F, ns) modal electrical coordinates
    R, D = disc.electrical_readouts()["current_A"]
    r = R[0] @ phi
    # I = D + r X = I_dc - j omega r diag(1 / mu) X: the DC part apart, so that the capacitive
    # current at low frequency is not the round-off of D + r X (which cancel at DC)
    dc = D[0] + r @ (g / mu) if has_dc_path(disc.circuit) else 0.0
    current = dc - 1j * w * (X @ (r / mu))
    W, a, lag = _charge_map(disc)
    T = W @ (disc.charge_map @ phi)                                # (modes, ns)
    tip = np.einsum("fm,fm->f", _mode_factor(disc, w, lag) * a[None, :], X @ T.T)
    return _inverse(current), tip


def _transformer(disc: Discretisation, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Z, tip / V) of the TF-coupled state equations (:func:`pyactuator.solvers.transformer.tf_state_space`).

    With x_dc = -A^-1 B the DC state, x(omega) = x_dc - j omega (j omega I - A)^-1 x_dc: one LU
    solve per frequency, and the current's DC part apart as in :func:`_native`.
    """
    from scipy.linalg import lu_factor, lu_solve, solve

    from pyactuator.solvers.transformer import coupling_voltage_map, tf_state_space

    A, B, _ = tf_state_space(disc)
    ns, nb, nx = len(disc.mna.state_nodes), beam_dofs_of(disc), A.shape[0]
    node_v = np.hstack([np.eye(ns), np.zeros((ns, nx - ns))]) + coupling_voltage_map(disc)   # node voltages
    R, D = disc.electrical_readouts()["current_A"]
    r = R[0] @ node_v
    x_dc = -solve(A, B)
    dc = D[0] + r @ x_dc if has_dc_path(disc.circuit) else 0.0
    current = np.empty(f.size, dtype=complex)
    tip = np.empty(f.size, dtype=complex)
    eye = np.eye(nx)
    for k, w in enumerate(2.0 * np.pi * f):
        y = lu_solve(lu_factor(1j * w * eye - A), x_dc.astype(complex))
        current[k] = dc - 1j * w * (r @ y)
        tip[k] = x_dc[ns + nb - 1] - 1j * w * y[ns + nb - 1]          # v_N, the last beam displacement
    return _inverse(current), tip


def beam_dofs_of(disc: Discretisation) -> int:
    """Number of beam DOFs (displacements) in the state vector."""
    return int(np.asarray(disc.beam.mass_diagonal).size)


def has_dc_path(ckt) -> bool:
    """True when a resistor joins a node to ground (leakage): the circuit conducts at DC."""
    return any(GROUND in (r.n1, r.n2) for r in ckt.resistors)


def _inverse(current: np.ndarray) -> np.ndarray:
    """1 / I, with Z = inf (real) where the current is exactly 0 (no DC path)."""
    z = np.full(current.shape, complex(np.inf, 0.0))
    nz = current != 0
    z[nz] = 1.0 / current[nz]
    return z


def frequency_response(model, frequency_Hz, cells: int = 10, layout: str = "centred", solver: str = "native",
                       backend: str = "subprocess", sensor_time_s: float = 0.0, port: str = "mse"
                       ) -> FrequencyResponse:
    """Clamp impedance and tip displacement per volt of ``model`` at ``frequency_Hz`` [Hz].

    ``model``: an :class:`~pyactuator.model.actuator.ActuatorModel` (its effects and coupling
    reading), an :class:`~pyactuator.model.parameters.ActuatorParameters` (no effects), or a
    :class:`~pyactuator.model.actuator.Discretisation` (then ``cells`` and ``layout`` are its own).
    ``solver``: ``native`` (exact, module doc) or ``ngspice`` (``.ac`` analysis of the netlist,
    backend ``subprocess`` or ``pyspice``).  ``sensor_time_s``: first-order displacement sensor
    lag [s] applied to the tip (0 = none).  ``port``: ``mse`` (the paper's one-way coupling) or
    ``tf`` (the energy-consistent transformer of :mod:`pyactuator.solvers.transformer`, whose
    back-coupling puts the beam's motion into Z; one dense solve per frequency, for N up to about
    100, native only).  Frequencies must be >= 0 Hz (0 is the DC limit except for an open
    circuit: then Z = inf).  Raises ParameterError for non-linear effects.
    """
    if solver not in FREQUENCY_SOLVERS:
        raise ParameterError(f"solver = {solver!r}: unknown; allowed: {', '.join(FREQUENCY_SOLVERS)}")
    if port not in ("mse", "tf"):
        raise ParameterError(f"port = {port!r}: unknown; allowed: mse, tf")
    if port == "tf" and solver != "native":
        raise ParameterError("port 'tf' is one linear system solved natively; use solver 'native'")
    if not (math.isfinite(sensor_time_s) and sensor_time_s >= 0):
        raise ParameterError(f"sensor_time_s = {sensor_time_s!r}: must be a finite number >= 0 [s]")
    f = _checked_frequencies(frequency_Hz)
    disc = model if isinstance(model, Discretisation) else _as_model(model).discretise(cells, layout)
    check_linear(disc)
    t0 = time.perf_counter()
    with np.errstate(divide="ignore", invalid="ignore"), _blas_limit(disc):
        if solver == "native":
            z, tip = _native(disc, f) if port == "mse" else _transformer(disc, f)
            info = {"port": port}
        else:
            z, tip, info = _ngspice(disc, f, backend)
    if sensor_time_s > 0:
        tip = tip / (1.0 + 2j * np.pi * f * sensor_time_s)
    info = {"model": disc.params.name, "effects": list(disc.model.effect_names), "layout": disc.circuit.layout,
            "coupling": disc.model.coupling, "sensor_time_s": float(sensor_time_s),
            "solve_time_s": time.perf_counter() - t0,
            "mode_frequencies_Hz": [float(x) for x in disc.beam.natural_frequencies_Hz(3)], **info}
    return FrequencyResponse(f, z, tip, disc.cells, solver if solver == "native" else f"ngspice-{backend}", info)


#: From this many cells on, the dense linear algebra runs on one BLAS thread: on 2-core machines
#: multi-threaded OpenBLAS is 5-15x slower for these sizes (measured: N = 100, 315 -> 20 ms).
BLAS_LIMIT_MIN_CELLS = 32


def _blas_limit(disc: Discretisation):
    """:func:`pyactuator.solvers.threads.single_blas_thread` from BLAS_LIMIT_MIN_CELLS cells on."""
    import contextlib

    from pyactuator.solvers.threads import single_blas_thread

    return single_blas_thread() if disc.cells >= BLAS_LIMIT_MIN_CELLS else contextlib.nullcontext()


def _ngspice(disc: Discretisation, f: np.ndarray, backend: str) -> tuple[np.ndarray, np.ndarray, dict]:
    """(Z, tip / V, info) with the circuit from ngspice's .ac analysis, the beam as in :func:`charge_to_tip`."""
    from pyactuator.spice.ac import ac_analysis

    ac = ac_analysis(disc.circuit, f, backend=backend)
    q = np.vstack([disc.charge_map @ ac.state_voltages_V(disc.mna.state_nodes)])   # (N, F) per volt
    tip = np.einsum("fk,kf->f", charge_to_tip(disc, f), q)
    return 1.0 / ac.clamp_current_A, tip, {"spice_runs": ac.runs, "spice_time_s": ac.time_s}
