"""The actuator as a SPICE library element: ``.subckt NAME clamp ret tip``.

:func:`library_text` writes one subcircuit that a SPICE user places in their own circuit
(a driver, an H-bridge, a sensing amplifier) with ``.include FILE.lib`` and
``X1 a b t NAME``:

``clamp``  the driven electrode at the gold clamp (x = 0)
``ret``    the other electrode (the ladder's ground); it may float
``tip``    output: V(tip, 0) is the tip displacement in micrometres (1 V = 1 um), referred
           to the global ground node 0, from an ideal voltage source (any load is allowed)

Inside, the N-cell ladder is exactly the circuit of :mod:`pyactuator.model.circuit` with every
linear effect (:func:`pyactuator.spice.netlist.element_lines`, ground replaced by ``ret``),
and the mechanics are an analogue of the beam in its modes.  With the beam's mass-normalised
modes phi_j (K phi = M phi omega_j^2; the damping is mass-proportional, one decay rate gamma for
every mode, so it is modal), the tip displacement is ``sum_j a_j eta_j`` (a_j = phi_j at the
tip) with

    eta_j'' + 2 gamma eta_j' + omega_j^2 eta_j = phi_j^T F_a kappa_a,   kappa_a,k = c q_k

(``F_a`` the active-force operator, c the curvature per charge, q_k the cell charges, paper
eqs. 2.9-2.14).  The charge of a linear capacitor is C v, so each mode's static tip
contribution per volt on every strain capacitor is a constant weight; the kept modes are, each:

* ``Gq<j>_<i>``: VCCS from each strain capacitor's voltage (against ``ret``) into node
  ``mq<j>``, loaded by 1 ohm (``Rq<j>``): V(mq<j>) = the mode's static tip contribution [um]
  (with ``strain_lag``, ``Cq<j>`` = tau farad across it: the first-order lag of the strain);
* ``Ea<j>`` (unit VCVS from mq<j>) driving the series ``Rm<j>`` (2 gamma ohm; absent without
  damping), ``Lm<j>`` (1 H) and ``Cm<j>`` (1 / omega_j^2 farad): the capacitor voltage
  V(mx<j>) obeys x'' + 2 gamma x' + omega_j^2 x = omega_j^2 V(mq<j>), the mode's tip
  contribution [um] (over-damped modes included);

the modes not kept enter with their static (DC) contribution through ``Gs_<i>`` into ``ms``
(1 ohm, with the lag capacitor ``Cs`` when present), so that the static tip is exact; the sum
node ``ts`` (1 ohm, ``Gt<j>``, ``Gts``) feeds ``Etip``.  Only R, C, L, E and G elements, no
``.control``, no behavioural source: the file loads in any SPICE3-compatible simulator.

Which modes are kept: the lowest ``modes`` ones, or those below ``cutoff_Hz``, by default those
below :data:`DEFAULT_CUTOFF_FACTOR` times the first natural frequency.  A truncated mode j
responds to a drive at angular frequency omega as its static value times
omega_j^2 / (omega_j^2 - omega^2 + 2 i gamma omega); the analogue keeps only the static
value, an error of about (omega^2 + 2 gamma omega) / omega_j^2 of that mode's share of the tip.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.actuator import Discretisation
from pyactuator.model.circuit import CLAMP, GROUND
from pyactuator.spice.netlist import _num, check_dialect, element_lines

__all__ = ["DEFAULT_CUTOFF_FACTOR", "check_subckt_name", "PINS", "UM_PER_M", "ModalAnalogue", "modal_analogue",
           "library_text",
           "PulseSource", "library_deck", "ELEMENT_LETTERS", "LIBRARY_DECK_OPTIONS"]

#: Modes below this multiple of the first natural frequency are kept by default.
DEFAULT_CUTOFF_FACTOR = 10.0
#: The library element's pins, in order.
PINS = ("clamp", "ret", "tip")
#: Scale of the output: V(tip) [V] per tip displacement [m] (1 V = 1 um).
UM_PER_M = 1e6
#: Options of :func:`library_deck`: tight tolerances for the 0.1 % cross-check against the native
#: solver; abstol (current) 1e-12 A, not the ladder decks' 1e-15 A, so that a return electrode
#: floating at some volts (rounding ~1e-15 V times C / dt) still converges after a breakpoint.
LIBRARY_DECK_OPTIONS = "reltol=1e-6 abstol=1e-12 vntol=1e-9 chgtol=1e-18"
#: The element letters the library uses (SPICE3 standard: R, C, L, VCVS E, VCCS G; X in decks).
ELEMENT_LETTERS = ("R", "C", "L", "E", "G")
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class ModalAnalogue:
    """The mechanics of the library element: the kept beam modes and the static remainder.

    Attributes:
        frequencies_Hz: undamped natural frequency of every beam mode [Hz], lowest first.
        kept: number of modes kept as second-order sections (the lowest ones).
        decay_rate_1_s: gamma [1/s], the decay rate of every mode (0: undamped).
        lag_s: strain-lag time constant [s] or None.
        capacitors: (name, node) of each strain capacitor, whose charge C v drives the beam.
        mode_weights_um_V: (kept, capacitors) static tip contribution of each kept mode per
            volt on each strain capacitor [um/V].
        direct_weights_um_V: (capacitors,) static tip contribution of the modes not kept [um/V].
    """

    frequencies_Hz: np.ndarray
    kept: int
    decay_rate_1_s: float
    lag_s: float | None
    capacitors: tuple[tuple[str, str], ...]
    mode_weights_um_V: np.ndarray
    direct_weights_um_V: np.ndarray

    @property
    def static_weights_um_V(self) -> np.ndarray:
        """Static tip [um] per volt on each strain capacitor: every mode, kept or not."""
        return self.mode_weights_um_V.sum(axis=0) + self.direct_weights_um_V

    @property
    def kept_static_share(self) -> float:
        """Share of the static tip under equal capacitor voltages that the kept modes carry [-]."""
        total = float(self.static_weights_um_V.sum())
        return float(self.mode_weights_um_V.sum()) / total if total else 1.0


def check_library_model(disc: Discretisation) -> None:
    """Refuse what the library element cannot represent with linear R, C, L, E, G elements.

    Raises:
        ParameterError: a non-linear effect (non-linear capacitors, large deflection), or a
            capacitor that is not between a node and the ladder's ground.
    """
    nonlinear = [e.name for e in disc.model.effects if not e.linear]
    if nonlinear or not disc.circuit.is_linear:
        raise ParameterError("library element: effects " + ", ".join(nonlinear or ["(non-linear capacitors)"])
                             + " are non-linear; the library holds linear elements only (drop them, or use "
                             "`pyactuator simulate`)")
    for c in disc.circuit.capacitors:
        if c.node in (GROUND, CLAMP):
            raise ParameterError(f"library element: capacitor {c.name} sits on node {c.node}")


def _keep_count(frequencies_Hz: np.ndarray, modes: int | None, cutoff_Hz: float | None) -> int:
    """How many of the lowest modes to keep (see :func:`modal_analogue`)."""
    n = frequencies_Hz.size
    if modes is not None and cutoff_Hz is not None:
        raise ParameterError("library element: give modes or cutoff_Hz, not both")
    if modes is not None:
        if isinstance(modes, bool) or not isinstance(modes, (int, np.integer)) or not 0 <= modes <= n:
            raise ParameterError(f"modes = {modes!r}: must be an integer in 0 .. {n} (the beam's modes)")
        return int(modes)
    if cutoff_Hz is None:
        cutoff_Hz = DEFAULT_CUTOFF_FACTOR * float(frequencies_Hz[0])
    if not (isinstance(cutoff_Hz, (int, float)) and math.isfinite(cutoff_Hz) and cutoff_Hz > 0):
        raise ParameterError(f"cutoff_Hz = {cutoff_Hz!r}: must be a finite frequency > 0 Hz")
    return int(np.count_nonzero(frequencies_Hz < cutoff_Hz))


def modal_analogue(disc: Discretisation, modes: int | None = None, cutoff_Hz: float | None = None) -> ModalAnalogue:
    """The modal data of the library element for the discretisation ``disc``.

    Args:
        disc: the N-cell actuator (its beam, coupling and strain capacitors).
        modes: keep the lowest ``modes`` beam modes (0 .. beam DOFs), or
        cutoff_Hz: keep the modes below this frequency [Hz]; default (both None): below
            :data:`DEFAULT_CUTOFF_FACTOR` times the first natural frequency.

    The weights come from the beam's mass-normalised modes (``beam.modes``) and the exact
    static solution K^-1 F_a kappa_a (``direct_weights_um_V`` is the full static tip minus the
    kept modes' part), so the element's static tip equals the model's to rounding.
    """
    check_library_model(disc)
    beam = disc.beam
    omega, phi = beam.modes
    f_Hz = np.asarray(omega) / (2 * np.pi)
    kept = _keep_count(f_Hz, modes, cutoff_Hz)
    tip = np.asarray(beam.displacement_operator)[-1]                           # (DOFs,)
    force = disc.active_force_map * disc.curvature_per_charge  # (DOFs, N)
    per_mode = (tip @ phi)[:, None] * (phi.T @ force) / (omega**2)[:, None]   # (modes, N) [m/C]
    full = tip @ np.linalg.solve(beam.stiffness, force)                        # (N,) [m/C]
    caps = [c for c in disc.circuit.capacitors if c.strain and c.cell is not None]
    cells = np.array([c.cell for c in caps])
    C_F = np.array([c.C_F for c in caps])
    mode_w = UM_PER_M * per_mode[:kept][:, cells] * C_F[None, :]
    direct_w = UM_PER_M * (full - per_mode[:kept].sum(axis=0))[cells] * C_F
    if kept == f_Hz.size:
        direct_w = np.zeros_like(direct_w)        # rounding only: every mode is a section
    return ModalAnalogue(f_Hz, kept, float(beam.decay_rate_1_s), disc.strain_lag_s,
                         tuple((c.name, c.node) for c in caps), mode_w, direct_w)


def _as_discretisation(obj, cells: int, layout: str) -> Discretisation:
    """``obj`` if a Discretisation, else the ActuatorModel / ActuatorParameters discretised."""
    from pyactuator.model.actuator import ActuatorModel
    from pyactuator.model.parameters import ActuatorParameters

    if isinstance(obj, Discretisation):
        return obj
    if isinstance(obj, ActuatorParameters):
        obj = ActuatorModel(obj)
    if not isinstance(obj, ActuatorModel):
        raise ParameterError(f"library element: need a Discretisation, ActuatorModel or ActuatorParameters, "
                             f"not {type(obj).__name__}")
    return obj.discretise(cells, layout)


def check_subckt_name(name: str, where: str = "subckt name ") -> str:
    """Return ``name`` if it is a SPICE identifier (letters, digits, _; not starting with a digit,
    not empty), else raise ParameterError starting with ``where`` (e.g. the CLI option)."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ParameterError(f"{where}{name!r}: must be a SPICE identifier (letters, digits, _; "
                             "not empty, not starting with a digit)")
    return name


def _check_name(name: str) -> str:
    return check_subckt_name(name)


def _weighted_sum(prefix: str, node: str, analogue: ModalAnalogue, weights: np.ndarray) -> list[str]:
    """VCCS lines injecting sum_i weights_i v(cap_i, ret) into ``node`` (zero weights skipped)."""
    return [f"{prefix}_{i} 0 {node} {cnode} ret {_num(w)}"
            for i, ((_, cnode), w) in enumerate(zip(analogue.capacitors, weights)) if w != 0.0]


def _load(suffix: str, node: str, lag_s: float | None) -> list[str]:
    """1 ohm load of a weighted-sum node, with the strain-lag capacitor (tau farad) across it."""
    lines = [f"R{suffix} {node} 0 1"]
    if lag_s is not None:
        lines.append(f"C{suffix} {node} 0 {_num(lag_s)} ic=0")
    return lines


def _mode_lines(j: int, analogue: ModalAnalogue) -> list[str]:
    """Elements of kept mode ``j`` (see the module docstring)."""
    f = analogue.frequencies_Hz[j]
    omega = 2 * np.pi * f
    gamma = analogue.decay_rate_1_s
    lines = [f"* mode {j + 1}: {f:.6g} Hz, damping ratio {gamma / omega:.4g}; V(mx{j + 1}) = its tip share [um]"]
    lines += _weighted_sum(f"Gq{j + 1}", f"mq{j + 1}", analogue, analogue.mode_weights_um_V[j])
    lines += _load(f"q{j + 1}", f"mq{j + 1}", analogue.lag_s)
    lines.append(f"Ea{j + 1} ma{j + 1} 0 mq{j + 1} 0 1")
    into = f"ma{j + 1}"
    if gamma > 0:
        lines.append(f"Rm{j + 1} ma{j + 1} mb{j + 1} {_num(2 * gamma)}")
        into = f"mb{j + 1}"
    lines.append(f"Lm{j + 1} {into} mx{j + 1} 1 ic=0")
    lines.append(f"Cm{j + 1} mx{j + 1} 0 {_num(1.0 / omega**2)} ic=0")
    lines.append(f"Gt{j + 1} 0 ts mx{j + 1} 0 1")
    return lines


def library_text(disc, name: str = "ACTUATOR", modes: int | None = None, cutoff_Hz: float | None = None,
                 cells: int = 10, layout: str = "centred") -> str:
    """Text of the library file: one ``.subckt NAME clamp ret tip`` (see the module docstring).

    Args:
        disc: the N-cell actuator, a :class:`~pyactuator.model.actuator.Discretisation` (every
            linear effect is represented), or an ``ActuatorModel`` / ``ActuatorParameters``
            discretised here with ``cells`` and ``layout``.
        name: subcircuit name, a SPICE identifier.
        modes, cutoff_Hz: which beam modes are kept dynamically (:func:`modal_analogue`).

    >>> text = library_text(ActuatorModel(preset("paper-9375x2000x200")), "IPA", cells=10)

    Raises:
        ParameterError: bad name, bad mode selection, or a non-linear effect.
    """
    _check_name(name)
    disc = _as_discretisation(disc, cells, layout)
    an = modal_analogue(disc, modes, cutoff_Hz)
    ckt = disc.circuit
    lag = f", strain lag {an.lag_s:.6g} s" if an.lag_s is not None else ""
    head = [
        f"* pyactuator library element {name}: {ckt.title}{lag}",
        "* Pins: clamp = driven electrode (x = 0); ret = other electrode; tip: V(tip, 0) = tip displacement,",
        "*       1 V = 1 um (ideal source referred to the global ground 0).",
        "* Ladder nodes: n<k> electrode rail of cell k, m<k> after the through-thickness resistance,",
        "*       c<k> top of the double-layer capacitor C<k> (its charge C<k> v(c<k>, ret) is the cell charge).",
        f"* Beam: {an.frequencies_Hz.size} modes, {an.kept} kept "
        f"({', '.join(f'{f:.6g}' for f in an.frequencies_Hz[:an.kept]) or 'none'} Hz), decay rate "
        f"{an.decay_rate_1_s:.6g} 1/s; " + (f"the others statically ({1 - an.kept_static_share:.3%} of the static tip)."
                                             if an.kept < an.frequencies_Hz.size else "all modes kept."),
        "* Standard SPICE3 elements only (R, C, L, E, G); no .control. Generated by pyactuator.",
        f".subckt {name} clamp ret tip",
    ]
    body = element_lines(ckt, ground="ret")
    for j in range(an.kept):
        body += _mode_lines(j, an)
    if an.kept < an.frequencies_Hz.size:
        body.append("* modes not kept: static contribution [um] at node ms")
        body += _weighted_sum("Gs", "ms", an, an.direct_weights_um_V)
        body += _load("s", "ms", an.lag_s)
        body.append("Gts 0 ts ms 0 1")
    body += ["Rts ts 0 1", "Etip tip 0 ts 0 1"]
    _check_unique(body, len(element_lines(ckt)))
    return "\n".join(head + body + [f".ends {name}"]) + "\n"


def _check_unique(body: list[str], ladder: int) -> None:
    """Refuse element or node names of the mechanics that clash with the ladder's (case-insensitive)."""
    lines = [ln.split() for ln in body if not ln.startswith("*")]
    ladder_lines, mech_lines = lines[:ladder], lines[ladder:]
    names = [ln[0].lower() for ln in lines]
    ladder_nodes = {n.lower() for ln in ladder_lines for n in ln[1:3]}
    mech_nodes = {n.lower() for ln in mech_lines for n in ln[1:3]} - {"0", "ret", "tip"}
    clash = sorted({n for n in names if names.count(n) > 1} | (ladder_nodes & mech_nodes))
    if clash:
        raise ParameterError(f"library element: the circuit's names {', '.join(clash)} clash with the mechanical "
                             "analogue's (see pyactuator.spice.library)")


@dataclass(frozen=True)
class PulseSource:
    """One SPICE ``PULSE(v1 v2 delay rise fall width period)`` with a period longer than the run.

    ``corners()`` gives the same drive as (times [s], volts [V]) for
    :class:`pyactuator.model.waveforms.PiecewiseLinear`.
    """

    v1_V: float = 0.0
    v2_V: float = 1.0
    delay_s: float = 1e-3
    rise_s: float = 1e-3
    fall_s: float = 1e-3
    width_s: float = 20e-3

    def __post_init__(self) -> None:
        for key in ("v1_V", "v2_V", "delay_s", "rise_s", "fall_s", "width_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ParameterError(f"pulse {key} = {v!r}: must be a finite number")
        if self.delay_s < 0 or self.width_s < 0 or not (self.rise_s > 0 and self.fall_s > 0):
            raise ParameterError(f"pulse: delay {self.delay_s!r} s and width {self.width_s!r} s must be >= 0, "
                                 f"rise {self.rise_s!r} s and fall {self.fall_s!r} s > 0")

    @property
    def end_s(self) -> float:
        """Time when the pulse is back at v1 [s]."""
        return self.delay_s + self.rise_s + self.width_s + self.fall_s

    def spice(self, duration_s: float) -> str:
        """The source value ``PULSE(...)``, with a period beyond ``duration_s``."""
        period = max(2 * self.end_s, 2 * float(duration_s))
        vals = (self.v1_V, self.v2_V, self.delay_s, self.rise_s, self.fall_s, self.width_s, period)
        return "PULSE(" + " ".join(_num(v) for v in vals) + ")"

    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        """(times [s], volts [V]) of the pulse's corners, starting at t = 0."""
        t1 = self.delay_s + self.rise_s
        t2 = t1 + self.width_s
        t = np.array([0.0, self.delay_s, t1, t2, t2 + self.fall_s])
        v = np.array([self.v1_V, self.v1_V, self.v2_V, self.v2_V, self.v1_V])
        keep = np.r_[True, np.diff(t) > 0]
        return t[keep], v[keep]


def library_deck(library_path: str, name: str, pulse: PulseSource, series_resistance_ohm: float,
                 duration_s: float, max_step_s: float, dialect: str = "ngspice",
                 output_name: str = "library_deck.out.txt", options: str = LIBRARY_DECK_OPTIONS) -> str:
    """A deck that includes the library and drives it from ``pulse`` through a series resistor.

    Nodes: ``in`` (the source ``Vin in 0``), ``clamp`` (after ``Rser``), ``tip``; the element is
    ``Xact clamp 0 tip NAME``.  ``dialect="ngspice"``: a ``.control`` block writes ``i_clamp``
    (current into the clamp, -i(vin) [A]) and ``tip_um`` (V(tip) [um]) with ``wrdata`` to
    ``output_name`` (one header line, then time and the two columns); ``"spice3"``:
    ``.print tran i(vin) v(tip)`` (read it with :func:`pyactuator.spice.netlist.read_print_table`).

    Raises:
        ParameterError: bad name, dialect, resistance or times.
    """
    _check_name(name)
    check_dialect(dialect)
    for key, v in (("series_resistance_ohm", series_resistance_ohm), ("duration_s", duration_s),
                   ("max_step_s", max_step_s)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ParameterError(f"library deck: {key} = {v!r} must be a finite number > 0")
    lines = [
        f"* pyactuator: library element {name} driven from a pulse through a series resistor",
        f".include {library_path}",
        f"Vin in 0 {pulse.spice(duration_s)}",
        f"Rser in clamp {_num(series_resistance_ohm)}",
        f"Xact clamp 0 tip {name}",
        f".options {options}",
        f".tran {_num(max_step_s)} {_num(duration_s)} 0 {_num(max_step_s)} uic",
    ]
    if dialect == "spice3":
        lines.append(".print tran i(vin) v(tip)")
    else:
        lines += [".control", "set wr_singlescale", "set wr_vecnames", "option numdgt=15", "run",
                  "let i_clamp = -i(vin)", "let tip_um = v(tip)", f"wrdata {output_name} i_clamp tip_um",
                  "quit", ".endc"]
    return "\n".join(lines + [".end", ""])
