"""Finite-difference Euler-Bernoulli cantilever (paper eqs. 2.5, 2.9-2.12).

Grid: M segments (``cells`` of the beam; M = N, the electrochemical cell count, up to
:data:`BEAM_SEGMENTS`, see :func:`default_beam_segments`), nodes x_j = j dx, j = 0 .. M
(dx = L / M); the clamp is node 0 (v = 0, slope 0), the free tip node M.  Unknowns are
v_1 .. v_M.

Curvature at node j is the central second difference, with the clamp's ghost node
v_{-1} = v_1 (zero slope); the free end carries no moment (M_M = 0) and no shear.
Written as an energy, with trapezoid weights w = (1/2, 1, ..., 1) on nodes 0 .. M-1,

    U = (E I dx / 2) sum_j w_j (kappa_j - kappa_a,j)^2,   kappa = D v,

which gives the symmetric stiffness ``K = E I dx D^T W D`` and the force of an active
(free) curvature ``f = E I dx D^T W kappa_a``.  This is exactly the ghost-point finite
difference of eqs. 2.10-2.12; the mass is lumped, rho A dx per node (half at the tip),
and the viscous damping xi dx per node (eq. 2.5) is proportional to the mass, so the
damping is modal with the same decay rate ``gamma = xi / (2 rho A)`` for every mode.
The frequencies converge as 1/M^2 (:data:`FREQUENCY_ERROR_CONSTANTS`).

The active curvature is given per beam segment (segment k spans nodes k .. k+1); node j
takes the mean of its two neighbouring segments (node 0 takes segment 0's).  A uniform
curvature is reproduced exactly: v_j = kappa x_j^2 / 2.

Statically K v = f means D v = kappa_a at the nodes, and the ghost-point recursion then gives
v_i = dx sum_{j<i} w_j (x_i - x_j) kappa_a,j, the trapezoid rule of int_0^x_i kappa (x_i - s) ds.
So a curvature kappa(x) that is piecewise constant on *other* cells (the circuit's N cells,
N != M) is reproduced exactly at every beam node when each node takes its hat-weighted mean

    kappa_a,j = (1/dx^2) int hat_j(s) kappa(s) ds   (half hat, doubled, at the clamp),

which is (D v_exact)_j for the exact v of that curvature (:func:`hat_curvature_map`); for
M = N it is the two-cell mean above.  The beam's discretisation error is then only its own
O(1/M^2) in the dynamics: the static shape, and the static tip int kappa(x) (L - x) dx, are
exact to rounding for any M.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.parameters import Geometry, Mechanical

__all__ = ["Beam", "BeamConstants", "BeamModel", "fd_slope_matrix", "hat_curvature_map", "default_beam_segments",
           "beam_segments_for", "BEAM_SEGMENTS", "FREQUENCY_ERROR_CONSTANTS"]


@runtime_checkable
class BeamModel(Protocol):
    """What every beam discretisation offers the solvers (Euler-Bernoulli, Timoshenko).

    Matrices act on the beam's DOF vector (``dofs`` entries named ``dof_names``); the
    mass is diagonal (``mass_diagonal`` [kg or kg m^2]), the damping is ``2 gamma M``.
    ``cells`` is the beam's own segment count M.  Optional: ``curvature_force_operator`` (force
    from the active curvature at the curvature nodes), used when M differs from the circuit's N
    (else ``active_force_operator @ Discretisation.beam_map``).
    """

    geometry: Geometry
    mechanical: Mechanical
    cells: int

    @property
    def dx_m(self) -> float: ...
    @property
    def x_nodes_m(self) -> np.ndarray: ...
    @property
    def decay_rate_1_s(self) -> float: ...
    @property
    def bending_stiffness_N_m2(self) -> float: ...
    @property
    def dof_names(self) -> list[str]: ...
    @property
    def mass_diagonal(self) -> np.ndarray: ...
    @property
    def stiffness(self) -> np.ndarray: ...
    @property
    def active_force_operator(self) -> np.ndarray: ...
    @property
    def displacement_operator(self) -> np.ndarray: ...
    @property
    def slope_operator(self) -> np.ndarray: ...
    @property
    def curvature_operator(self) -> np.ndarray: ...
    @property
    def modes(self) -> tuple[np.ndarray, np.ndarray]: ...
    def natural_frequencies_Hz(self, count: int = 3) -> np.ndarray:
        """The lowest ``count`` undamped natural frequencies [Hz]."""

    def static_displacement(self, active_curvature_cells=None, nodal_force_N=None) -> np.ndarray:
        """Static v_0 .. v_N [m] under an active cell curvature [1/m] and/or nodal forces [N]."""


def fd_slope_matrix(cells: int, dx_m: float) -> np.ndarray:
    """(N+1, N+1): slope at nodes 0 .. N from v_0 .. v_N (0 at the clamp, central inside,
    second-order one-sided at the tip), the same rule as ``Solution.psi_rad``."""
    n = int(cells)
    S = np.zeros((n + 1, n + 1))
    for j in range(1, n):
        S[j, j - 1], S[j, j + 1] = -0.5 / dx_m, 0.5 / dx_m
    if n >= 2:
        S[n, n], S[n, n - 1], S[n, n - 2] = 1.5 / dx_m, -2.0 / dx_m, 0.5 / dx_m
    else:
        S[n, n], S[n, n - 1] = 1.0 / dx_m, -1.0 / dx_m
    return S


#: C_n of the beam's n-th natural frequency error f_n(M) / f_n - 1 = -C_n / M^2 (n = 1, 2, 3),
#: against the continuous Euler-Bernoulli cantilever (the values of M = 640; observed order
#: 1.998 .. 2.000 from M = 40 to 160, C_n M^2 within 4e-4 of these from M = 160 on;
#: tests/model/test_beam_mesh.py).
FREQUENCY_ERROR_CONSTANTS = (0.8461, 4.295, 9.058)


def beam_segments_for(rel_tol: float, modes: int = 3) -> int:
    """Segments M that put the lowest ``modes`` (1 .. 3) natural frequencies within ``rel_tol``
    (relative) of the converged ones: ceil(sqrt(C_n / rel_tol)), C_n of :data:`FREQUENCY_ERROR_CONSTANTS`."""
    if not 1 <= int(modes) <= len(FREQUENCY_ERROR_CONSTANTS):
        raise ParameterError(f"modes = {modes!r}: must be 1 .. {len(FREQUENCY_ERROR_CONSTANTS)}")
    if not rel_tol > 0:
        raise ParameterError(f"rel_tol = {rel_tol!r}: must be > 0")
    return max(2, int(np.ceil(np.sqrt(max(FREQUENCY_ERROR_CONSTANTS[:int(modes)]) / rel_tol))))


#: The default beam mesh cap: the first two natural frequencies within 1e-4 of the converged
#: ones (M = 208: errors 2.0e-5, 9.9e-5; the third 2.1e-4).  A model of N <= BEAM_SEGMENTS
#: cells keeps M = N.  With the static shape exact, the paper case's tip response at N = 1000
#: then differs from the M = N beam's by ~1e-7 of its peak (benchmarks/bench_beam_mesh.py).
BEAM_SEGMENTS = beam_segments_for(1e-4, 2)


def default_beam_segments(cells: int) -> int:
    """Beam segments M for an N-cell circuit: N up to :data:`BEAM_SEGMENTS` (so results there are
    those of the cell-aligned beam, bit for bit), then BEAM_SEGMENTS; at least 2."""
    return max(2, min(int(cells), BEAM_SEGMENTS))


def _hat_cdf(u: np.ndarray) -> np.ndarray:
    """int_{-inf}^u max(0, 1 - |s|) ds (0 below -1, 1 above 1)."""
    u = np.clip(u, -1.0, 1.0)
    return np.where(u <= 0.0, 0.5 * (1.0 + u) ** 2, 1.0 - 0.5 * (1.0 - u) ** 2)


def hat_curvature_map(cells: int, segments: int) -> np.ndarray:
    """(M, N): active curvature at the beam's curvature nodes 0 .. M-1 [1/m per 1/m] from a
    curvature piecewise constant on N equal cells of the same length.

    Node j takes the hat-weighted mean (1/dx^2) int hat_j kappa ds, dx = L / M (node 0: the
    half hat on [0, dx], weight doubled); this is D v for the exact deflection v of that
    curvature, so the beam's static shape is exact at every node (module doc).  Rows sum to 1;
    for M = N it is :attr:`BeamConstants.cell_to_node` (exactly).
    """
    n, m = int(cells), int(segments)
    j = np.arange(m, dtype=np.int64)[:, None]
    k = np.maximum((j - 1) * n // m, 0) + np.arange(2 * n // m + 3)[None, :]   # the cells under hat j
    valid = k < n
    k = np.minimum(k, n - 1)
    lo, hi = (k * m - j * n) / n, ((k + 1) * m - j * n) / n     # cell ends in node units, from node j
    w = np.where(valid, _hat_cdf(hi) - _hat_cdf(lo), 0.0)
    w[0] *= 2.0
    P = np.zeros((m, n))
    P[np.broadcast_to(j, k.shape)[valid], k[valid]] = w[valid]
    return P


#: From this many cells on, :attr:`Beam.modes` come from the SVD of the factor of K (accurate
#: slowest modes); below, from the banded eigensolver of K (error ~ eps 1.3 N^4 <= 2e-9 there).
SVD_MIN_CELLS = 64


class BeamConstants:
    """Constants shared by the beam models (needs ``geometry``, ``mechanical``, ``cells``)."""

    @property
    def dx_m(self) -> float:
        """Node spacing L / N [m]."""
        return self.geometry.length_m / self.cells

    @property
    def bending_stiffness_N_m2(self) -> float:
        """E I [N m^2]."""
        return self.mechanical.young_modulus_Pa * self.geometry.second_moment_m4

    @property
    def mass_per_length_kg_m(self) -> float:
        """rho A [kg/m]."""
        return self.mechanical.density_kg_m3 * self.geometry.cross_section_m2

    @property
    def decay_rate_1_s(self) -> float:
        """gamma = xi / (2 rho A) [1/s], the decay rate of every mode."""
        return self.mechanical.damping_N_s_m2 / (2.0 * self.mass_per_length_kg_m)

    @property
    def x_nodes_m(self) -> np.ndarray:
        """Node positions x_0 .. x_N [m]."""
        return np.arange(self.cells + 1) * self.dx_m

    @cached_property
    def weights(self) -> np.ndarray:
        """Trapezoid weights of the curvature nodes 0 .. N-1."""
        w = np.ones(self.cells)
        w[0] = 0.5
        return w

    @cached_property
    def cell_to_node(self) -> np.ndarray:
        """P (N x N): active curvature at nodes 0 .. N-1 from the N cell values."""
        n = self.cells
        P = np.zeros((n, n))
        P[0, 0] = 1.0
        for j in range(1, n):
            P[j, j - 1] = P[j, j] = 0.5
        return P


@dataclass(frozen=True)
class Beam(BeamConstants):
    """Discrete cantilever of ``cells`` segments; matrices act on v_1 .. v_N [m]."""

    geometry: Geometry
    mechanical: Mechanical
    cells: int

    def __post_init__(self) -> None:
        if int(self.cells) < 2:
            raise ParameterError(f"beam cells = {self.cells!r}: must be >= 2 (a cantilever needs a curvature node)")

    # ------------------------------------------------------------------ operators
    @property
    def dof_names(self) -> list[str]:
        """Names of the DOFs: v1 .. vN (transverse displacement of nodes 1 .. N)."""
        return [f"v{j}" for j in range(1, self.cells + 1)]

    @cached_property
    def displacement_operator(self) -> np.ndarray:
        """(N+1, N): v_0 .. v_N from the DOF vector (v_0 = 0 at the clamp)."""
        return np.vstack([np.zeros((1, self.cells)), np.eye(self.cells)])

    @cached_property
    def slope_operator(self) -> np.ndarray:
        """(N+1, N): centreline slope dv/dx at the nodes from the DOF vector."""
        return fd_slope_matrix(self.cells, self.dx_m) @ self.displacement_operator

    @cached_property
    def curvature_operator(self) -> np.ndarray:
        """D (N x N): curvature at nodes 0 .. N-1 [1/m] from v_1 .. v_N."""
        n, h2 = self.cells, self.dx_m**2
        D = np.zeros((n, n))
        D[0, 0] = 2.0 / h2                      # ghost v_-1 = v_1, v_0 = 0
        for j in range(1, n):
            if j - 2 >= 0:
                D[j, j - 2] = 1.0 / h2
            D[j, j - 1] = -2.0 / h2
            D[j, j] = 1.0 / h2
        return D

    @cached_property
    def mass_diagonal(self) -> np.ndarray:
        """Lumped mass of nodes 1 .. N [kg] (half a cell at the tip)."""
        m = np.full(self.cells, self.mass_per_length_kg_m * self.dx_m)
        m[-1] *= 0.5
        return m

    @cached_property
    def stiffness(self) -> np.ndarray:
        """K = E I dx D^T W D [N/m] (symmetric positive definite)."""
        D = self.curvature_operator
        K = self.bending_stiffness_N_m2 * self.dx_m * D.T @ (self.weights[:, None] * D)
        return 0.5 * (K + K.T)

    @cached_property
    def active_force_operator(self) -> np.ndarray:
        """F_a (N x N): nodal force [N] from active cell curvature [1/m]."""
        D = self.curvature_operator
        return self.bending_stiffness_N_m2 * self.dx_m * D.T @ (self.weights[:, None] * self.cell_to_node)

    @cached_property
    def curvature_force_operator(self) -> np.ndarray:
        """(M x M): nodal force [N] from the active curvature at the curvature nodes 0 .. M-1 [1/m]."""
        D = self.curvature_operator
        return self.bending_stiffness_N_m2 * self.dx_m * D.T * self.weights[None, :]

    # ------------------------------------------------------------------ analyses
    def flexibility_modes(self) -> tuple[np.ndarray, np.ndarray]:
        """(omega [rad/s], mass-normalised shapes) from the dense flexibility eigenproblem
        M^1/2 K^-1 M^1/2 (K^-1 by triangular solves of the curvature operator): O(cells^3),
        the accurate reference for :attr:`modes` (the eigenproblem of K itself loses
        ~cond(K) eps in the lowest modes)."""
        from scipy.linalg import eigh, solve_triangular

        Dinv = solve_triangular(np.asarray(self.curvature_operator), np.eye(self.cells), lower=True)
        sm = np.sqrt(self.mass_diagonal)
        flex = (sm[:, None] * Dinv / self.weights[None, :]) @ (Dinv.T * sm[None, :])
        flex /= self.bending_stiffness_N_m2 * self.dx_m
        sigma, psi = eigh(0.5 * (flex + flex.T))
        order = np.argsort(sigma)[::-1]
        return 1.0 / np.sqrt(sigma[order]), psi[:, order] / sm[:, None]

    @cached_property
    def modes(self) -> tuple[np.ndarray, np.ndarray]:
        """(omega [rad/s], Phi) with K Phi = M Phi omega^2 and Phi^T M Phi = I, slowest first.

        M is diagonal, so K~ = M^-1/2 K M^-1/2.  K~ = a B^T B with B = W^1/2 D M^-1/2 (a = E I dx,
        D the curvature operator, W the trapezoid weights), and omega_j = sqrt(a) sigma_j(B).
        From :data:`SVD_MIN_CELLS` cells on, the singular values of B are computed instead of
        the eigenvalues of K~: a backward-stable eigensolver on K~ loses eps cond(K~) ~ eps 1.3 N^4
        relative accuracy on the slowest modes (3.6e-5 on the static tip at N = 1000), the SVD
        of B only eps sqrt(cond) ~ eps N^2 (5e-11 at N = 1000).  Below, the banded eigensolver
        (faster, and accurate to ~1e-9 there) is used.
        """
        s = 1.0 / np.sqrt(self.mass_diagonal)
        n = self.cells
        if n >= SVD_MIN_CELLS:
            from scipy.linalg import svd

            B = np.sqrt(self.weights)[:, None] * self.curvature_operator * s[None, :]
            _, sigma, vt = svd(B, full_matrices=False, lapack_driver="gesdd", check_finite=False)
            order = np.argsort(sigma)
            omega = np.sqrt(self.bending_stiffness_N_m2 * self.dx_m) * sigma[order]
            return omega, vt[order].T * s[:, None]
        from scipy.linalg import eig_banded

        Kt = self.stiffness * s[:, None] * s[None, :]          # symmetric pentadiagonal -> banded solver
        band = np.zeros((3, n))
        for d in range(3):
            band[d, : n - d] = np.diagonal(Kt, -d)
        w2, psi = eig_banded(band, lower=True)
        return np.sqrt(np.maximum(w2, 0.0)), psi * s[:, None]

    def natural_frequencies_Hz(self, count: int = 3) -> np.ndarray:
        """The lowest ``count`` undamped natural frequencies [Hz]."""
        return self.modes[0][:count] / (2 * np.pi)

    def static_displacement(self, active_curvature_cells: np.ndarray | None = None,
                            nodal_force_N: np.ndarray | None = None) -> np.ndarray:
        """Static v_0 .. v_N [m] under an active cell curvature [1/m] and/or nodal forces [N]."""
        f = np.zeros(self.cells)
        if active_curvature_cells is not None:
            f = f + self.active_force_operator @ np.broadcast_to(active_curvature_cells, (self.cells,))
        if nodal_force_N is not None:
            f = f + np.asarray(nodal_force_N, dtype=float)
        return np.r_[0.0, np.linalg.solve(self.stiffness, f)]

    # ------------------------------------------------------------------ fields
    def curvature(self, v_nodes: np.ndarray) -> np.ndarray:
        """Curvature at nodes 0 .. N [1/m] from v_0 .. v_N (rows = nodes, any trailing axes)."""
        k = np.tensordot(self.curvature_operator, v_nodes[1:], axes=1)
        return np.concatenate([k, k[-1:] * 0.0], axis=0)

    def slope(self, v_nodes: np.ndarray) -> np.ndarray:
        """Slope psi at nodes 0 .. N [rad]: central differences, 0 at the clamp, one-sided at the tip."""
        h = self.dx_m
        psi = np.empty_like(v_nodes)
        psi[0] = 0.0
        psi[1:-1] = (v_nodes[2:] - v_nodes[:-2]) / (2 * h)
        psi[-1] = (3 * v_nodes[-1] - 4 * v_nodes[-2] + v_nodes[-3]) / (2 * h)
        return psi

    def moment(self, v_nodes: np.ndarray, active_curvature_cells: np.ndarray) -> np.ndarray:
        """Bending moment M = E I (kappa - kappa_a) at nodes 0 .. N [N m]; M_N = 0."""
        ka = np.tensordot(self.cell_to_node, active_curvature_cells, axes=1)
        k = np.tensordot(self.curvature_operator, v_nodes[1:], axes=1)
        M = self.bending_stiffness_N_m2 * (k - ka)
        return np.concatenate([M, M[-1:] * 0.0], axis=0)

    def shear(self, moment_nodes: np.ndarray) -> np.ndarray:
        """Shear force F = -dM/dx at cell centres [N] (eq. 2.9)."""
        return -(moment_nodes[1:] - moment_nodes[:-1]) / self.dx_m
