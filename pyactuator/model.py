"""The actuator model: parameters + physical effects + coupling reading -> discretisation.

:class:`ActuatorModel` is what a user builds; :meth:`ActuatorModel.discretise` turns it into
a :class:`Discretisation` with N cells: the electrochemical circuit (:mod:`pyactuator.ladder`),
the beam (:mod:`pyactuator.beam`) and the charge-to-curvature map of the coupling
(eqs. 2.13-2.14).  Both solver backends consume a Discretisation.

Coupling readings (DESIGN.md section 2):

``"curvature"`` (default)
    free curvature kappa_a = 2 alpha rho_c / h, mesh independent; rho_c = q_k / (w h dx).
``"paper"``
    the literal eq. 2.13, active moment E A dx eps with eps = alpha rho_c, i.e.
    kappa_a = A dx alpha rho_c / I = 12 dx alpha rho_c / h^2: it shrinks with dx, so the
    tip displacement depends on N (6 dx / h times the default: 28 at N = 10 for the paper's
    9375 um sample).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import numpy as np

from .beam import Beam
from .errors import ParameterError
from .ladder import LAYOUTS, Circuit, MNA, build_circuit
from .parameters import ActuatorParameters

__all__ = ["ActuatorModel", "Discretisation", "COUPLINGS"]

COUPLINGS = ("curvature", "paper")


@dataclass(frozen=True)
class ActuatorModel:
    """Parameters, the set of active effects and the coupling reading of one actuator.

    ``effects`` are names or :class:`pyactuator.effects.Effect` objects; their parameters
    come from ``params.effects[name]`` (or the effect's defaults).
    """

    params: ActuatorParameters
    effects: tuple = ()
    coupling: str = "curvature"

    def __post_init__(self) -> None:
        if self.coupling not in COUPLINGS:
            raise ParameterError(f"coupling = {self.coupling!r}: unknown; allowed: {', '.join(COUPLINGS)}")
        from .effects import resolve_effects

        object.__setattr__(self, "effects", tuple(resolve_effects(self.effects)))

    def with_params(self, params: ActuatorParameters) -> "ActuatorModel":
        """Same model with another parameter set."""
        return ActuatorModel(params, self.effects, self.coupling)

    def with_effects(self, *effects) -> "ActuatorModel":
        """Same model with more effects added."""
        return ActuatorModel(self.params, self.effects + tuple(effects), self.coupling)

    @property
    def effect_names(self) -> list[str]:
        """Names of the active effects."""
        return [e.name for e in self.effects]

    @property
    def is_linear(self) -> bool:
        """True when every active effect keeps the model linear."""
        return all(e.linear for e in self.effects)

    def discretise(self, cells: int, layout: str = "centred") -> "Discretisation":
        """Discretise into ``cells`` cells with ``layout`` ('centred' or 'forward')."""
        if layout not in LAYOUTS:
            raise ParameterError(f"layout = {layout!r}: unknown; allowed: {', '.join(LAYOUTS)}")
        ckt = build_circuit(self.params, cells, layout)
        for eff in self.effects:
            eff.modify_circuit(ckt, self.params)
        return Discretisation(self, ckt, Beam(self.params.geometry, self.params.mechanical, max(int(cells), 2)))


@dataclass
class Discretisation:
    """An N-cell actuator: circuit + beam + coupling map, ready for a solver.

    The beam has the same N cells as the circuit (cell k of the circuit drives beam
    segment k); a single-cell circuit drives a two-segment beam with the same curvature.
    """

    model: ActuatorModel
    circuit: Circuit
    beam: Beam
    extra: dict = field(default_factory=dict)

    @property
    def cells(self) -> int:
        """Number of electrochemical cells N."""
        return self.circuit.cells

    @property
    def params(self) -> ActuatorParameters:
        """The parameter set."""
        return self.model.params

    @cached_property
    def mna(self) -> MNA:
        """Nodal matrices of the circuit."""
        return self.circuit.mna()

    @cached_property
    def charge_map(self) -> np.ndarray:
        """S (N x n_states): cell strain charge q_k [C] from the state node voltages [V]."""
        mna = self.mna
        S = np.zeros((self.cells, len(mna.state_nodes)))
        col = {n: i for i, n in enumerate(mna.state_nodes)}
        for c in self.circuit.capacitors:
            if c.strain and c.cell is not None:
                S[c.cell, col[c.node]] += c.C_F
        return S

    @cached_property
    def curvature_per_charge(self) -> float:
        """kappa_a / q for one cell [1/(m C)] (same for all cells), per the coupling reading."""
        g = self.params.geometry
        alpha = self.params.coupling.strain_to_charge_m3_C
        dx = g.length_m / self.cells
        rho_per_q = 1.0 / (g.width_m * g.thickness_m * dx)           # rho_c = q / (w h dx)
        if self.model.coupling == "curvature":
            return 2.0 * alpha * rho_per_q / g.thickness_m
        return g.cross_section_m2 * dx * alpha * rho_per_q / g.second_moment_m4

    @cached_property
    def beam_map(self) -> np.ndarray:
        """B (beam cells x N): active curvature of beam segments from circuit cells."""
        nb = self.beam.cells
        if nb == self.cells:
            return np.eye(self.cells)
        return np.ones((nb, self.cells))  # one circuit cell spread over the 2-segment beam

    @cached_property
    def strain_lag_s(self) -> float | None:
        """Time constant of the strain_lag effect [s], or None."""
        taus = [e.strain_lag_time_s(self.params) for e in self.model.effects]
        taus = [t for t in taus if t is not None]
        return taus[0] if taus else None

    def state_space(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Physical-coordinate state equations dx/dt = A x + B V of the linear model.

        States, in order: the capacitor node voltages (``mna.state_nodes``) [V], the
        strain-lag curvatures kappa_k [1/m] when ``strain_lag`` is active, the beam
        displacements v_1 .. v_N [m] and velocities [m/s].  Returns (A, B, state names).
        This is the system the native solver diagonalises (and the bond graph describes).
        """
        mna, beam = self.mna, self.beam
        ns, nb, n = len(mna.state_nodes), beam.cells, self.cells
        lag = self.strain_lag_s
        nl = n if lag is not None else 0
        size = ns + nl + 2 * nb
        A = np.zeros((size, size))
        B = np.zeros(size)
        A[:ns, :ns] = -mna.G_eff / mna.C_s[:, None]
        B[:ns] = mna.b_eff / mna.C_s
        kappa_from_v = self.curvature_per_charge * self.charge_map          # (N, ns)
        if lag is not None:
            A[ns:ns + n, :ns] = kappa_from_v / lag
            A[ns:ns + n, ns:ns + n] = -np.eye(n) / lag
        iv, iw = ns + nl, ns + nl + nb
        m = beam.mass_diagonal
        force = beam.active_force_operator @ self.beam_map                 # (nb, N) per curvature
        A[iv:iw, iw:] = np.eye(nb)
        A[iw:, iv:iw] = -beam.stiffness / m[:, None]
        A[iw:, iw:] = -2.0 * beam.decay_rate_1_s * np.eye(nb)
        if lag is not None:
            A[iw:, ns:ns + n] = force / m[:, None]
        else:
            A[iw:, :ns] = (force @ kappa_from_v) / m[:, None]
        names = ([f"v({s})" for s in mna.state_nodes] + [f"kappa{k}" for k in range(nl)]
                 + [f"v{j}" for j in range(1, nb + 1)] + [f"vdot{j}" for j in range(1, nb + 1)])
        return A, B, names

    def electrical_readouts(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Linear maps (rows over state voltages, column over V) of the electrical outputs.

        ``current_A`` (clamp current, 1 row), ``u_V`` (rail voltage of each cell), ``i_A``
        (current along the electrode into each cell), ``q_C`` (cell charges).
        """
        mna, ckt = self.mna, self.circuit
        ns = len(mna.state_nodes)
        clamp = np.zeros(ns); clamp_v = 0.0
        entry = np.zeros((self.cells, ns)); entry_v = np.zeros(self.cells)
        for r in ckt.resistors:
            row, rv = mna.resistor_current_map(r)
            if r.n1 == "clamp":
                clamp += row; clamp_v += rv
            elif r.n2 == "clamp":
                clamp -= row; clamp_v -= rv
            if r.entry and r.cell is not None:
                sign = 1.0 if r.n1 == ckt.rail[r.cell] else -1.0
                entry[r.cell] += sign * row; entry_v[r.cell] += sign * rv
        along = np.cumsum(entry[::-1], axis=0)[::-1]
        along_v = np.cumsum(entry_v[::-1])[::-1]
        u = np.zeros((self.cells, ns)); u_v = np.zeros(self.cells)
        for k, node in enumerate(ckt.rail):
            u[k], u_v[k] = mna.node_voltage_map(node)
        return {
            "current_A": (clamp[None, :], np.array([clamp_v])),
            "u_V": (u, u_v),
            "i_A": (along, along_v),
            "q_C": (self.charge_map, np.zeros(self.cells)),
        }


def resolve_cells(cells: int | Sequence[int]) -> int:
    """Validate a cell count given on the command line or in code."""
    if isinstance(cells, bool) or not isinstance(cells, (int, np.integer)) or cells < 1:
        raise ParameterError(f"cells = {cells!r}: must be an integer >= 1")
    return int(cells)
