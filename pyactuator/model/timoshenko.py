"""Finite-difference Timoshenko cantilever (paper eqs. 2.5-2.8, shear and rotary inertia kept).

The paper writes the full Timoshenko equations before simplifying them to Euler-Bernoulli:

    dF/dx = rho A d2v/dt2 + xi dv/dt                   (2.5)
    F + dM/dx = rho I d2psi/dt2                         (2.6)
    F = k G A (dv/dx - psi)                             (2.7)
    M = E I dpsi/dx  (- E I kappa_a with the coupling)  (2.8, 2.13)

with the shear coefficient k = 5/6 of a rectangular section and G = E / (2 (1 + nu)).

Discretisation: a staggered grid that contains the Euler-Bernoulli finite difference of
:class:`pyactuator.model.beam.Beam` as its limit.  Displacements v_j live on the nodes x_j = j dx
(j = 0 .. N, clamp v_0 = 0), bending rotations psi_e at the segment centres x_e + dx / 2
(e = 0 .. N-1); the unknowns are ``[v_1 .. v_N, psi_0 .. psi_{N-1}]``.  N here is the beam's
own segment count ``cells`` (M of :mod:`pyactuator.model.beam`, = the electrochemical cells up
to :data:`pyactuator.model.beam.BEAM_SEGMENTS`).

    shear strain of segment e     gamma_e = (v_{e+1} - v_e) / dx - psi_e        (eq. 2.7)
    bending curvature at node j   kappa_j = (psi_j - psi_{j-1}) / dx,  j = 1 .. N-1,
                                  kappa_0 = 2 psi_0 / dx (clamp: psi_{-1} = -psi_0, psi(0) = 0)
    energy  U = (dx / 2) [E I sum_j w_j (kappa_j - kappa_a,j)^2 + k G A sum_e gamma_e^2]

with the trapezoid weights w = (1/2, 1, .., 1) and the node values of the active curvature
of :class:`pyactuator.model.beam.Beam`; the free end carries no moment and no shear.  When
k G A -> infinity, gamma -> 0 forces psi_e = (v_{e+1} - v_e) / dx and kappa_j becomes the
Beam's central second difference: this beam *is* the Euler-Bernoulli one plus shear
flexibility and rotary inertia, so switching the effect on changes the result by the
physics, not by a different discretisation error.  Second order in dx (checked against the
closed-form frequency equation below).  Mass is lumped: rho A dx per node (half at the
tip) and rho I dx per segment rotation.  Damping: the viscous xi of eq. 2.5 acts on v; to
keep it modal (one decay rate gamma = xi / (2 rho A) for every mode, as the solvers
assume) the same rate is applied to the rotations, i.e. a rotary damping xi I / A per
length, a term of relative size (h / L)^2 / 12 that the paper does not have (documented
approximation).

Under an active curvature alone (no external load) the static shear force is zero, so the
static deflection is exactly the Euler-Bernoulli beam's (v_j = kappa x_j^2 / 2 for a
uniform one): shear and rotary inertia only change the dynamics (natural frequencies drop).

:func:`timoshenko_cantilever_frequencies_Hz` solves the closed-form frequency equation of
the continuous clamped-free Timoshenko beam, used to validate the discretisation (the FD
frequencies converge to it as dx^2).  For the paper's 9375 x 2000 x 200 um sample
(L / h = 47, nu = 0.4) the continuous first three frequencies are 0.038 %, 0.27 % and
0.63 % below Euler-Bernoulli's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.beam import BeamConstants, fd_slope_matrix
from pyactuator.model.parameters import Geometry, Mechanical

__all__ = ["TimoshenkoBeam", "SHEAR_COEFFICIENT_RECTANGLE", "timoshenko_cantilever_frequencies_Hz",
           "euler_bernoulli_cantilever_frequencies_Hz"]

#: Shear coefficient k of a rectangular cross-section (paper's "numerical factor").
SHEAR_COEFFICIENT_RECTANGLE = 5.0 / 6.0
_EB_ROOTS = np.array([1.8751040687, 4.6940911330, 7.8547574382, 10.9955407349, 14.1371683910])


@dataclass(frozen=True)
class TimoshenkoBeam(BeamConstants):
    """Discrete Timoshenko cantilever of ``cells`` segments; DOFs ``[v_1..v_N, psi_0..psi_{N-1}]``.

    Offers the interface the solvers use on :class:`pyactuator.model.beam.Beam` (``modes``,
    ``mass_diagonal``, ``stiffness``, ``active_force_operator``, ``decay_rate_1_s``,
    ``displacement_operator``, ``slope_operator``, ``dof_names``, ...).
    """

    geometry: Geometry
    mechanical: Mechanical
    cells: int
    poisson_ratio: float = 0.4
    shear_coefficient: float = SHEAR_COEFFICIENT_RECTANGLE

    def __post_init__(self) -> None:
        if int(self.cells) < 2:
            raise ParameterError(f"beam cells = {self.cells!r}: must be >= 2")
        if not (-1.0 < self.poisson_ratio <= 0.5):
            raise ParameterError(f"poisson_ratio = {self.poisson_ratio!r}: must be in (-1, 0.5]")
        if not self.shear_coefficient > 0:
            raise ParameterError(f"shear_coefficient = {self.shear_coefficient!r}: must be > 0")

    # ------------------------------------------------------------------ constants
    @property
    def shear_modulus_Pa(self) -> float:
        """G = E / (2 (1 + nu)) [Pa]."""
        return self.mechanical.young_modulus_Pa / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def shear_stiffness_N(self) -> float:
        """k G A [N]."""
        return self.shear_coefficient * self.shear_modulus_Pa * self.geometry.cross_section_m2

    @property
    def rotary_inertia_per_length_kg_m(self) -> float:
        """rho I [kg m]."""
        return self.mechanical.density_kg_m3 * self.geometry.second_moment_m4

    @property
    def dof_names(self) -> list[str]:
        """Names of the DOFs: v1 .. vN [m] (nodes), psi0 .. psi{N-1} [rad] (segment centres)."""
        n = self.cells
        return [f"v{j}" for j in range(1, n + 1)] + [f"psi{e}" for e in range(n)]

    # ------------------------------------------------------------------ operators
    @cached_property
    def _node_v(self) -> np.ndarray:
        """(N+1, 2N): v at nodes 0 .. N from the DOFs."""
        n = self.cells
        P = np.zeros((n + 1, 2 * n))
        P[1:, :n] = np.eye(n)
        return P

    @cached_property
    def curvature_operator(self) -> np.ndarray:
        """(N, 2N): bending curvature dpsi/dx at nodes 0 .. N-1 [1/m] (ghost psi_{-1} = -psi_0)."""
        n, dx = self.cells, self.dx_m
        D = np.zeros((n, 2 * n))
        D[0, n] = 2.0 / dx
        for j in range(1, n):
            D[j, n + j] = 1.0 / dx
            D[j, n + j - 1] = -1.0 / dx
        return D

    @cached_property
    def shear_strain_operator(self) -> np.ndarray:
        """(N, 2N): shear strain dv/dx - psi of each segment [rad]."""
        n = self.cells
        G = (self._node_v[1:] - self._node_v[:-1]) / self.dx_m
        G[:, n:] -= np.eye(n)
        return G

    @cached_property
    def stiffness(self) -> np.ndarray:
        """K = dx (E I Dk^T W Dk + k G A Dg^T Dg) (symmetric positive definite)."""
        Dk, Dg, W = self.curvature_operator, self.shear_strain_operator, self.weights
        K = self.dx_m * (self.bending_stiffness_N_m2 * Dk.T @ (W[:, None] * Dk) + self.shear_stiffness_N * Dg.T @ Dg)
        return 0.5 * (K + K.T)

    @cached_property
    def mass_diagonal(self) -> np.ndarray:
        """Lumped mass [kg] of v_1..v_N (half at the tip) and rotary inertia [kg m^2] of psi_0..psi_{N-1}."""
        n, dx = self.cells, self.dx_m
        m = np.r_[np.full(n, self.mass_per_length_kg_m * dx), np.full(n, self.rotary_inertia_per_length_kg_m * dx)]
        m[n - 1] *= 0.5
        return m

    @cached_property
    def active_force_operator(self) -> np.ndarray:
        """(2N, N): generalised forces [N] / moments [N m] from the active cell curvature [1/m]."""
        return (self.bending_stiffness_N_m2 * self.dx_m
                * self.curvature_operator.T @ (self.weights[:, None] * self.cell_to_node))

    @cached_property
    def curvature_force_operator(self) -> np.ndarray:
        """(2N, N): generalised forces [N] / moments [N m] from the active curvature at the curvature nodes [1/m]."""
        return self.bending_stiffness_N_m2 * self.dx_m * self.curvature_operator.T * self.weights[None, :]

    @cached_property
    def displacement_operator(self) -> np.ndarray:
        """(N+1, 2N): transverse displacement v_0 .. v_N from the DOFs."""
        return self._node_v

    @cached_property
    def slope_operator(self) -> np.ndarray:
        """(N+1, 2N): centreline slope dv/dx at the nodes (central differences; one-sided at the tip).

        This is the tangent of the deformed axis (bending rotation psi plus shear angle),
        the slope a large-deflection readout integrates.
        """

        return fd_slope_matrix(self.cells, self.dx_m) @ self._node_v

    # ------------------------------------------------------------------ analyses
    @cached_property
    def modes(self) -> tuple[np.ndarray, np.ndarray]:
        """(omega [rad/s], Phi) with K Phi = M Phi omega^2 and Phi^T M Phi = I."""
        from scipy.linalg import eigh

        w2, phi = eigh(self.stiffness, np.diag(self.mass_diagonal))
        return np.sqrt(np.maximum(w2, 0.0)), phi

    def natural_frequencies_Hz(self, count: int = 3) -> np.ndarray:
        """The lowest ``count`` undamped natural frequencies [Hz]."""
        return self.modes[0][:count] / (2 * np.pi)

    def static_displacement(self, active_curvature_cells: np.ndarray | None = None,
                            nodal_force_N: np.ndarray | None = None) -> np.ndarray:
        """Static v_0 .. v_N [m] under an active cell curvature [1/m] and/or forces on v_1..v_N [N]."""
        n = self.cells
        f = np.zeros(2 * n)
        if active_curvature_cells is not None:
            f = f + self.active_force_operator @ np.broadcast_to(active_curvature_cells, (n,))
        if nodal_force_N is not None:
            f[:n] += np.asarray(nodal_force_N, dtype=float)
        return self.displacement_operator @ np.linalg.solve(self.stiffness, f)


def euler_bernoulli_cantilever_frequencies_Hz(geometry: Geometry, mechanical: Mechanical,
                                              count: int = 3) -> np.ndarray:
    """Continuous Euler-Bernoulli cantilever: (beta_n L)^2 sqrt(E I / (rho A L^4)) / 2 pi [Hz]."""
    EI = mechanical.young_modulus_Pa * geometry.second_moment_m4
    rhoA = mechanical.density_kg_m3 * geometry.cross_section_m2
    return _EB_ROOTS[:count] ** 2 * np.sqrt(EI / (rhoA * geometry.length_m**4)) / (2 * np.pi)


def timoshenko_cantilever_frequencies_Hz(geometry: Geometry, mechanical: Mechanical,
                                         poisson_ratio: float = 0.4, count: int = 3,
                                         shear_coefficient: float = SHEAR_COEFFICIENT_RECTANGLE
                                         ) -> np.ndarray:
    """Natural frequencies [Hz] of the continuous clamped-free Timoshenko beam.

    Roots of the frequency equation (Huang 1961; Han, Benaroya and Wei, J. Sound Vib. 225
    (1999) 935, eq. for the clamped-free case), valid below the second spectrum
    (b^2 r^2 s^2 < 1):

        2 + [b^2 (r^2 - s^2)^2 + 2] cosh(b alpha) cos(b beta)
          - b (r^2 + s^2) / sqrt(1 - b^2 r^2 s^2) sinh(b alpha) sin(b beta) = 0,

    with b^2 = rho A L^4 omega^2 / (E I), r^2 = I / (A L^2), s^2 = E I / (k G A L^2) and
    alpha, beta = sqrt(-/+ (r^2 + s^2) + sqrt((r^2 - s^2)^2 + 4 / b^2)) / sqrt(2).  For
    r = s = 0 it is the Euler-Bernoulli equation 1 + cosh(lambda) cos(lambda) = 0.
    """
    from scipy.optimize import brentq

    g, m = geometry, mechanical
    E, rho, L = m.young_modulus_Pa, m.density_kg_m3, g.length_m
    A, I = g.cross_section_m2, g.second_moment_m4
    G = E / (2 * (1 + poisson_ratio))
    r2 = I / (A * L**2)
    s2 = E * I / (shear_coefficient * G * A * L**2)

    def f(b: float) -> float:
        root = np.sqrt((r2 - s2) ** 2 + 4.0 / b**2)
        alpha = np.sqrt(-(r2 + s2) + root) / np.sqrt(2.0)
        beta = np.sqrt((r2 + s2) + root) / np.sqrt(2.0)
        # divide by cosh(b alpha) to keep the equation finite for higher modes
        ch = np.cosh(b * alpha)
        return (2.0 / ch + (b**2 * (r2 - s2) ** 2 + 2.0) * np.cos(b * beta)
                - b * (r2 + s2) / np.sqrt(1.0 - b**2 * r2 * s2) * np.tanh(b * alpha) * np.sin(b * beta))

    scale = np.sqrt(E * I / (rho * A * L**4))
    out = []
    for lam in _EB_ROOTS[:count]:
        b_eb = lam**2
        lo, hi = 0.5 * b_eb, b_eb * 1.0000001
        if b_eb**2 * r2 * s2 >= 1:
            raise ParameterError("beam too thick for the first-spectrum frequency equation")
        out.append(brentq(f, lo, hi, xtol=1e-14, rtol=1e-14, maxiter=200))
    return np.array(out) * scale / (2 * np.pi)
