"""The actuator model: parameters + physical effects + coupling reading -> discretisation.

:class:`ActuatorModel` is what a user builds; :meth:`ActuatorModel.discretise` turns it into
a :class:`Discretisation` with N cells: the electrochemical circuit (:mod:`pyactuator.model.circuit`),
the beam (:mod:`pyactuator.model.beam`, M segments: M = N up to 208 cells, then its own mesh)
and the charge-to-curvature map of the coupling (eqs. 2.13-2.14).  Both solver backends consume a Discretisation.

Coupling readings (docs/model.md section 2):

``"curvature"`` (default)
    free curvature kappa_a = 2 alpha rho_c / h, mesh independent; rho_c = q_k / (w h dx).
``"paper"``
    the literal eq. 2.13, active moment E A dx eps with eps = alpha rho_c, i.e.
    kappa_a = A dx alpha rho_c / I = 12 dx alpha rho_c / h^2: it shrinks with dx, so the
    tip displacement depends on N (6 dx / h times the default: 28 at N = 10 for the paper's
    9375 um sample).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.beam import Beam, BeamModel, default_beam_segments, hat_curvature_map
from pyactuator.model.circuit import LAYOUTS, MNA, Circuit, build_circuit
from pyactuator.model.parameters import ActuatorParameters

__all__ = ["ActuatorModel", "Discretisation", "COUPLINGS"]

COUPLINGS = ("curvature", "paper")


@dataclass(frozen=True)
class ActuatorModel:
    """Parameters, the set of active effects and the coupling reading of one actuator.

    ``effects`` are names or :class:`pyactuator.model.effects.Effect` objects; their parameters
    come from ``params.effects[name]`` (or the effect's defaults).
    """

    params: ActuatorParameters
    effects: tuple = ()
    coupling: str = "curvature"

    def __post_init__(self) -> None:
        if self.coupling not in COUPLINGS:
            raise ParameterError(f"coupling = {self.coupling!r}: unknown; allowed: {', '.join(COUPLINGS)}")
        from pyactuator.model.effects import resolve_effects

        object.__setattr__(self, "effects", tuple(resolve_effects(self.effects)))

    @classmethod
    def from_parameters(cls, params: ActuatorParameters, coupling: str = "curvature") -> "ActuatorModel":
        """The model a parameter set describes: every ``[effects.NAME]`` table of ``params`` active
        (in file order), as the command line reads a ``--params`` file (docs/formats.md).

        ``ActuatorModel(params)`` instead takes its effects only from its ``effects`` argument.
        """
        return cls(params, tuple(params.effects), coupling)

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
        """True when every active effect keeps the response linear in the drive."""
        return all(e.linear for e in self.effects)

    @property
    def displacement_scales_with_alpha(self) -> bool:
        """True when every displacement output is proportional to the strain-to-charge
        coefficient alpha (eq. 2.13: the circuit does not feel the beam), as for linear models
        and circuit-only non-linearities (``nonlinear_capacitance``)."""
        return all(e.displacement_scales_with_alpha for e in self.effects)

    @property
    def has_linear_dynamics(self) -> bool:
        """True when the state equations stay linear (the exact modal solver applies).

        Differs from :attr:`is_linear` for output non-linearities (``large_deflection``).
        """
        return all(e.has_linear_dynamics for e in self.effects)

    @cached_property
    def effective_params(self) -> ActuatorParameters:
        """The base parameters after every effect's ``modify_params`` hook (base-key effects)."""
        p = self.params
        for eff in self.effects:
            p = eff.modify_params(p)
        for eff in self.effects:   # validate every effect's own parameters early
            eff.values(p)
        return p

    def discretise(self, cells: int, layout: str = "centred", beam_segments: int | None = None) -> "Discretisation":
        """Discretise into ``cells`` cells with ``layout`` ('centred' or 'forward').

        The beam gets ``beam_segments`` segments M (default :func:`pyactuator.model.beam.default_beam_segments`:
        M = N up to 208 cells, then 208, which keeps its first two natural frequencies within
        1e-4 of the converged ones); the cells' curvature reaches it through
        :attr:`Discretisation.node_curvature_map` (exact static shape for any M).
        Applies the effects' hooks in order: ``modify_params`` (see :attr:`effective_params`),
        ``modify_circuit`` on the ladder, ``modify_beam`` on the beam.
        """
        if layout not in LAYOUTS:
            raise ParameterError(f"layout = {layout!r}: unknown; allowed: {', '.join(LAYOUTS)}")
        if beam_segments is not None and not (isinstance(beam_segments, (int, np.integer))
                                              and not isinstance(beam_segments, bool)):
            raise ParameterError(f"beam_segments = {beam_segments!r}: must be an integer >= 2 (or None)")
        segments = default_beam_segments(cells) if beam_segments is None else int(beam_segments)
        if segments < 2:
            raise ParameterError(f"beam_segments = {beam_segments!r}: must be >= 2")
        params = self.effective_params
        ckt = build_circuit(params, cells, layout)
        for eff in self.effects:
            eff.modify_circuit(ckt, params)
        beam = Beam(params.geometry, params.mechanical, segments)
        for eff in self.effects:
            beam = eff.modify_beam(beam, params)
        return Discretisation(self, ckt, beam)


@dataclass(frozen=True)
class StateLayout:
    """Where each part of the state vector lives: ``[capacitor node voltages | strain-lag
    curvatures | beam DOFs | beam DOF velocities]`` (units V, 1/m, m or rad, m/s or rad/s)."""

    electrical: slice
    lag: slice
    displacements: slice
    velocities: slice

    @classmethod
    def of(cls, voltages: int, lag: int, beam_dofs: int) -> "StateLayout":
        """The layout for the given numbers of capacitor nodes, lag states and beam DOFs."""
        a, b, c = voltages, voltages + lag, voltages + lag + beam_dofs
        return cls(slice(0, a), slice(a, b), slice(b, c), slice(c, c + beam_dofs))

    @property
    def size(self) -> int:
        """Length of the state vector."""
        return self.velocities.stop

    @property
    def mechanical(self) -> slice:
        """Every state after the electrical ones (lag and beam)."""
        return slice(self.electrical.stop, self.size)


@dataclass
class Discretisation:
    """An N-cell actuator: circuit + beam of M segments + coupling map, ready for a solver.

    M = N (cell k of the circuit drives beam segment k) up to 208 cells by default; a single-cell
    circuit drives a two-segment beam with the same curvature; above, the beam keeps its own
    mesh and :attr:`node_curvature_map` spreads the cells' curvature onto its nodes.
    """

    model: ActuatorModel
    circuit: Circuit
    beam: BeamModel

    @property
    def cells(self) -> int:
        """Number of electrochemical cells N."""
        return self.circuit.cells

    @property
    def params(self) -> ActuatorParameters:
        """The parameter set the discretisation was built from (after the effects' ``modify_params``)."""
        return self.model.effective_params

    # ------------------------------------------------------------------ non-linear pieces
    @cached_property
    def deflection_effect(self):
        """The active effect that transforms the beam deflection (large deflection), or None."""
        for e in self.model.effects:
            if e.transforms_deflection:
                return e
        return None

    @cached_property
    def nonlinear_capacitors(self) -> list:
        """The circuit's voltage-dependent capacitors, as (capacitor, state index) pairs."""
        col = {n: i for i, n in enumerate(self.mna.state_nodes)}
        return [(c, col[c.node]) for c in self.circuit.capacitors if not c.is_linear]

    def cell_charges(self, state_V: np.ndarray) -> np.ndarray:
        """Cell strain charges q_k [C] (N, ...) from capacitor node voltages (ns, ...), non-linear capacitors
        included."""
        Vs = np.asarray(state_V, dtype=float)
        q = np.tensordot(self.charge_map, Vs, axes=1)
        for c, i in self.nonlinear_capacitors:
            if c.strain and c.cell is not None:
                q[c.cell] += c.charge_C_at(Vs[i]) - c.C_F * Vs[i]
        return q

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

    @property
    def beam_segments(self) -> int:
        """Number of beam segments M (``beam.cells``)."""
        return int(self.beam.cells)

    @cached_property
    def node_curvature_map(self) -> np.ndarray:
        """(M x N): active curvature at the beam's curvature nodes 0 .. M-1 from the cells' [1/m per 1/m].

        The hat-weighted mean of the cells' piecewise-constant curvature
        (:func:`pyactuator.model.beam.hat_curvature_map`), with which the beam's static shape is
        exact at every node for any M; for M = N it is the beam's own two-cell mean.
        """
        if self.beam_segments == self.cells:
            return np.array(self.beam.cell_to_node)         # (= P @ identity, without the N^3 product)
        if self.cells == 1:
            return self.beam.cell_to_node @ self.beam_map
        return hat_curvature_map(self.cells, self.beam_segments)

    @cached_property
    def beam_map(self) -> np.ndarray:
        """B (M x N): active curvature of beam segments from circuit cells.

        The identity for M = N, ones for one cell.  Otherwise the segment values whose node means
        (``beam.cell_to_node @ B``) are :attr:`node_curvature_map` (only node values enter the
        beam's energy; the segment values of one cell alternate in sign towards the tip, so
        prefer :attr:`node_curvature_map` / :attr:`active_force_map`, which are exact).
        """
        nb = self.beam_segments
        if nb == self.cells:
            return np.eye(self.cells)
        if self.cells == 1:
            return np.ones((nb, 1))          # one circuit cell spread over the whole beam
        B = hat_curvature_map(self.cells, nb)
        for j in range(1, nb):               # invert the node means: s_j = 2 n_j - s_{j-1}
            B[j] = 2.0 * B[j] - B[j - 1]
        return B

    @cached_property
    def active_force_map(self) -> np.ndarray:
        """(beam DOFs x N): beam force [N] (moments [N m] on rotations) per unit active cell curvature [1/m]."""
        beam = self.beam
        if self.beam_segments == self.cells:
            return np.array(beam.active_force_operator)      # (= F_a @ identity)
        if self.cells == 1 or not hasattr(beam, "curvature_force_operator"):
            return beam.active_force_operator @ self.beam_map
        return beam.curvature_force_operator @ self.node_curvature_map

    @cached_property
    def strain_lag_s(self) -> float | None:
        """Time constant of the strain_lag effect [s], or None."""
        taus = [e.strain_lag_time_s(self.params) for e in self.model.effects]
        taus = [t for t in taus if t is not None]
        return taus[0] if taus else None

    @property
    def beam_effect(self):
        """The active effect that replaces the Euler-Bernoulli beam (``replaces_beam``), or None."""
        return next((e for e in self.model.effects if getattr(e, "replaces_beam", False)), None)

    @property
    def state_layout(self) -> StateLayout:
        """The slices of the state vector of :meth:`state_space` (one object for every solver)."""
        lag = self.cells if self.strain_lag_s is not None else 0
        return StateLayout.of(len(self.mna.state_nodes), lag, beam_dofs(self.beam))

    def state_space(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Physical-coordinate state equations dx/dt = A x + B V of the linear model.

        States, in order: the capacitor node voltages (``mna.state_nodes``) [V], the
        strain-lag curvatures kappa_k [1/m] when ``strain_lag`` is active, the beam
        DOFs (v_1 .. v_M [m]; for a Timoshenko beam also psi_0 .. psi_{M-1} [rad]) and their
        velocities.  Returns (A, B, state names).  This is the system the native solver
        diagonalises (and the bond graph describes); non-linear capacitors enter with
        their capacitance at 0 V.
        """
        A, B, names, _ = self.state_space_charge_form()
        return A, B, names

    def state_space_charge_form(self) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
        """``(A, B, names, E)``: :meth:`state_space` plus the charge input matrix E.

        The states after the electrical ones depend on the capacitor voltages only through
        the cell charges: ``A[:, :ns] = E @ charge_map`` on those rows (E is zero on the
        electrical rows), so with non-linear capacitors ``dx/dt = A_x x + E q(v) + B V``
        where A_x is A without those columns.  Used by :mod:`pyactuator.solvers.nonlinear`.
        """
        mna, beam, n = self.mna, self.beam, self.cells
        layout = self.state_layout
        ns, nb, nl, size = layout.electrical.stop, layout.displacements.stop - layout.displacements.start, \
            layout.lag.stop - layout.lag.start, layout.size
        lag = self.strain_lag_s
        A = np.zeros((size, size))
        B = np.zeros(size)
        A[:ns, :ns] = -mna.G_eff / mna.C_s[:, None]
        B[:ns] = mna.b_eff / mna.C_s
        kappa_from_v = self.curvature_per_charge * self.charge_map          # (N, ns)
        E = np.zeros((size, n))
        if lag is not None:
            E[ns:ns + n] = self.curvature_per_charge * np.eye(n) / lag
            A[ns:ns + n, :ns] = kappa_from_v / lag
            A[ns:ns + n, ns:ns + n] = -np.eye(n) / lag
        iv, iw = layout.displacements.start, layout.velocities.start
        m = beam.mass_diagonal
        force = self.active_force_map                                      # (nb, N) per curvature
        A[iv:iw, iw:] = np.eye(nb)
        A[iw:, iv:iw] = -beam.stiffness / m[:, None]
        A[iw:, iw:] = -2.0 * beam.decay_rate_1_s * np.eye(nb)
        if lag is not None:
            A[iw:, ns:ns + n] = force / m[:, None]
        else:
            E[iw:] = force * self.curvature_per_charge / m[:, None]
            A[iw:, :ns] = (force @ kappa_from_v) / m[:, None]
        dofs = beam_dof_names(beam)
        names = ([f"v({s})" for s in mna.state_nodes] + [f"kappa{k}" for k in range(nl)]
                 + dofs + [re.sub(r"^([A-Za-z_]+)", r"\1dot", d) for d in dofs])
        return A, B, names, E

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


def beam_dofs(beam) -> int:
    """Number of DOFs of a beam discretisation (M for Euler-Bernoulli, 2M for Timoshenko)."""
    return int(np.asarray(beam.mass_diagonal).size)


def beam_dof_names(beam) -> list[str]:
    """Names of a beam's DOFs (``beam.dof_names``)."""
    return list(beam.dof_names)


def beam_displacement_operator(beam) -> np.ndarray:
    """(M+1, DOFs): transverse displacement v_0 .. v_M at the beam nodes from a beam's DOF vector."""
    return np.asarray(beam.displacement_operator)


def beam_slope_operator(beam) -> np.ndarray:
    """(M+1, DOFs): centreline slope dv/dx at the beam nodes from a beam's DOF vector."""
    return np.asarray(beam.slope_operator)
