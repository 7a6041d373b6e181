"""Energy-consistent transformer (TF) coupling of charge and curvature (beyond the paper).

The paper couples the two domains through a modulated effort source (fig. 6, eq. 2.13):
the cell charge sets an active moment on the beam, but the electrical side never feels the
beam, so the mechanical power is not drawn from the electrical port.  This module adds the
energy-consistent alternative: a transformer between the charge flow into each cell's
strain capacitor and the beam's *active* (free) curvature rate.

Kinematics (per curvature node j of the beam, trapezoid weight w_j, node spacing dx)::

    relative rotation rate   dpsi_j/dt = dx w_j kappa_dot_j                       (beam)
                             = dpsi_e,j/dt + dpsi_a,j/dt                          (0-junction)
    active part              dpsi_a,j/dt = sum_k n_jk dq_k/dt,   n_jk = c dx w_j P'_jk   [rad/C]
    elastic part             M_j = E I (kappa_j - kappa_a,j) = E I dpsi_e,j / (dx w_j)

with c = :attr:`Discretisation.curvature_per_charge` (kappa_a = c q, either coupling reading)
and P' the cell-to-node averaging of :class:`pyactuator.model.beam.Beam`.  The transformer's
effort relation is the back-coupling: the voltage across cell k's capacitor branch is

    v_node,k = q_k / C_k - sum_j n_jk M_j                                  (TF effort)

so the electrical port delivers exactly the power the beam receives,
``P_TF = sum_k (-sum_j n_jk M_j) dq_k/dt = -sum_j M_j dpsi_a,j/dt``.

**Modulus choice.**  n = c dx w P' makes the forward action (charge -> moment on the beam)
identical to the default modulated-source coupling: the nodal forces are
``F_a kappa_a = E I dx D^T W P' c q`` in both readings; only the back-coupling term is new.
For the mesh-independent reading the per-cell modulus ``sum_j n_jk = c dx = 2 alpha / (w h^2)``
(11.4 rad/C for the paper's sample) does not depend on N.

**State equations.**  States are the capacitor voltages w = q / C (not the node voltages,
which now include the TF effort), the beam displacements and velocities.  The back-coupling
adds ``-C^-1 G_eff E x`` to the electrical rows of :meth:`Discretisation.state_space`, with
``e = E x`` the TF effort on every capacitor node.  The system is no longer block
triangular, so :class:`TFCoupling` solves it as one linear system: general
eigendecomposition (``scipy.linalg.eig``) and the exact first-order-hold stepping of
:class:`pyactuator.solvers.modal.ModalSystem` (``method="eig"``, default), or a matrix-exponential
stepping (``method="expm"``, a slower reference).  Sizes up to N of about 100 are intended.

The energy bookkeeping of both readings is in :mod:`pyactuator.analysis.energy` (``port="tf"``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from dataclasses import fields as dc_fields

import numpy as np

from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.waveforms import Waveform
from pyactuator.solvers.solution import Solution

__all__ = ["check_tf_supported", "tf_modulus_rad_C", "coupling_voltage_map", "tf_state_space",
           "TFSolution", "TFCoupling", "METHODS"]

METHODS = ("eig", "expm")


def check_tf_supported(disc) -> None:
    """Raise ParameterError / SimulationError when the TF coupling cannot describe ``disc``.

    Needs: linear state equations, the Euler-Bernoulli :class:`pyactuator.model.beam.Beam`, no
    strain lag (a lag is a signal, it has no energy port), and capacitor nodes that are either
    entirely strain capacitors of one cell or carry no strain capacitor.
    """

    m = disc.model
    if not (m.has_linear_dynamics and disc.circuit.is_linear) or disc.deflection_effect is not None:
        raise SimulationError("the TF coupling needs a linear model; active effects: "
                              + (", ".join(m.effect_names) or "none"))
    if disc.beam_effect is not None:
        raise ParameterError(f"the TF coupling needs the Euler-Bernoulli beam; effect {disc.beam_effect.name} "
                             "replaces it")
    if disc.strain_lag_s is not None:
        raise ParameterError("the TF coupling has no strain lag: a first-order lag between charge and "
                             "strain is a signal, not an energy port (remove effect strain_lag, or use port='mse')")
    S = disc.charge_map
    C_s = disc.mna.C_s
    for s, node in enumerate(disc.mna.state_nodes):
        col = S[:, s]
        nz = np.flatnonzero(col)
        if nz.size == 0:
            continue
        if nz.size > 1 or not np.isclose(col[nz[0]], C_s[s], rtol=1e-12, atol=0.0):
            raise ParameterError(
                f"capacitor node {node!r} mixes strain and non-strain capacitance (or cells); the TF "
                "coupling puts the transformer in series with a node's whole capacitance")


def _beam_ops(disc):
    beam = disc.beam
    D = beam.curvature_operator
    w = beam.weights
    Pp = disc.node_curvature_map                             # (nb, N) node active curvature from cells
    return beam, D, w, Pp


def tf_modulus_rad_C(disc) -> np.ndarray:
    """Transformer moduli n_jk = c dx w_j P'_jk [rad/C] (beam curvature nodes x cells).

    The active relative rotation rate at curvature node j is ``sum_k n_jk dq_k/dt``; each
    column sums to ``c dx`` (cell k's share of the free rotation per coulomb).
    """
    beam, D, w, Pp = _beam_ops(disc)
    return disc.curvature_per_charge * beam.dx_m * w[:, None] * Pp


def coupling_voltage_map(disc) -> np.ndarray:
    """E (ns x n_states): TF effort on each capacitor node, e = E x [V] (states of :func:`tf_state_space`).

    ``e_s = -sum_j n_jk M_j`` for a strain node s of cell k, with the bending moment
    ``M = E I (D v - P' c S w)``; zero for nodes without strain capacitance.
    """
    check_tf_supported(disc)
    beam, D, w, Pp = _beam_ops(disc)
    ns, nb = len(disc.mna.state_nodes), beam.cells
    EI, c = beam.bending_stiffness_N_m2, disc.curvature_per_charge
    S = disc.charge_map                                     # (N, ns) charge from capacitor voltage
    E_map = (S / disc.mna.C_s[None, :]).T                   # (ns, N): node s belongs to cell k
    n = tf_modulus_rad_C(disc)                              # (nb, N)
    # M (nb) over states: [EI * (-Pp c S) | EI D | 0]
    M_w = -EI * Pp @ (c * S)
    M_v = EI * D
    E = np.zeros((ns, ns + 2 * nb))
    E[:, :ns] = -E_map @ n.T @ M_w
    E[:, ns:ns + nb] = -E_map @ n.T @ M_v
    return E


def tf_state_space(disc) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Physical state equations dx/dt = A x + B V with the TF back-coupling.

    States: capacitor voltages w = q / C of ``mna.state_nodes`` [V] (named ``w(node)``), beam
    displacements v_1 .. v_N [m], velocities [m/s].  A is :meth:`Discretisation.state_space`'s
    plus ``-C^-1 G_eff E`` on the electrical rows (``E`` from :func:`coupling_voltage_map`).
    """
    check_tf_supported(disc)
    A, B, names = disc.state_space()
    A = A.copy()
    mna = disc.mna
    ns = len(mna.state_nodes)
    E = coupling_voltage_map(disc)
    A[:ns, :] += -(mna.G_eff @ E) / mna.C_s[:, None]
    names = [f"w({s})" for s in mna.state_nodes] + names[ns:]
    return A, B.copy(), names


@dataclass
class TFSolution(Solution):
    """A :class:`Solution` of the TF-coupled model with two more fields.

    ``state_V`` holds the capacitor *node* voltages (what a probe on node c{k} would read,
    TF effort included); ``capacitor_V`` (S, T) the capacitor voltages w = q / C [V];
    ``coupling_V`` (S, T) the TF effort e = state_V - capacitor_V [V].
    """

    capacitor_V: np.ndarray | None = None
    coupling_V: np.ndarray | None = None


class TFCoupling:
    """Solver of the TF-coupled model of one discretisation (one linear system).

    ``TFCoupling(disc).solve(wave, t_s)`` returns a :class:`TFSolution` from rest.  The
    eigendecomposition happens once in the constructor.
    """

    def __init__(self, disc):
        check_tf_supported(disc)
        from pyactuator.solvers.threads import single_blas_thread

        self.disc = disc
        t0 = time.perf_counter()
        with single_blas_thread():
            self._setup()
        self.setup_time_s = time.perf_counter() - t0

    def _setup(self) -> None:
        from scipy.linalg import eig, solve

        from pyactuator.solvers.modal import ModalSystem

        disc = self.disc
        self.A, self.B, self.state_names = tf_state_space(disc)
        lam, vec = eig(self.A)
        cond = np.linalg.cond(vec)
        self.eigenvector_condition = float(cond)
        #: "eig" unless the eigenvectors are too ill-conditioned for it, then "expm"
        self.default_method = "eig" if (np.isfinite(cond) and cond < 1e10) else "expm"
        Bm = solve(vec, self.B.astype(complex))
        self._vec = vec
        self.system = ModalSystem(lam, Bm[:, None], [np.zeros((lam.size, 0), dtype=complex)], [0])
        self.readouts = self._readouts()

    def _readouts(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Output maps (rows over the states, coefficient of V) of every Solution field."""
        d = self.disc
        mna, beam = d.mna, d.beam
        ns, nb, nx = len(mna.state_nodes), beam.cells, self.A.shape[0]
        E = coupling_voltage_map(d)
        Vs = np.zeros((ns, nx))
        Vs[:, :ns] = np.eye(ns)
        Vs += E                                             # node voltages over the states
        out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name, (R, D) in d.electrical_readouts().items():
            if name != "q_C":
                out[name] = (R @ Vs, D)
        W = np.zeros((ns, nx))
        W[:, :ns] = np.eye(ns)
        q = d.charge_map @ W
        out["q_C"] = (q, np.zeros(d.cells))
        out["kappa_1_m"] = (d.curvature_per_charge * q, np.zeros(d.cells))
        disp = np.zeros((nb + 1, nx))
        disp[1:, ns:ns + nb] = np.eye(nb)
        vel = np.zeros((nb + 1, nx))
        vel[1:, ns + nb:] = np.eye(nb)
        out["v_m"] = (disp, np.zeros(nb + 1))
        out["vdot_m_s"] = (vel, np.zeros(nb + 1))
        out["tip_displacement_m"] = (disp[-1:], np.zeros(1))
        out["state_V"] = (Vs, np.zeros(ns))
        out["capacitor_V"] = (W, np.zeros(ns))
        out["coupling_V"] = (E, np.zeros(ns))
        return out

    def response(self, wave: Waveform, t_s: np.ndarray, outputs: list[str], method: str | None = None) -> dict:
        """Named outputs on ``t_s`` from rest (each (rows, T)), plus ``voltage_V``.

        ``method``: "eig" (modal, exact first-order hold), "expm" (matrix-exponential steps, a
        reference), None for :attr:`default_method`.
        """
        from pyactuator.solvers.native import merged_grid

        method = method or self.default_method
        if method not in METHODS:
            raise ParameterError(f"method = {method!r}: unknown; allowed: {', '.join(METHODS)}")
        t_s = np.asarray(t_s, dtype=float)
        grid, idx = merged_grid(t_s, wave.breakpoints(float(np.max(t_s))))
        V = wave(grid)
        R = np.vstack([self.readouts[n][0] for n in outputs])
        D = np.concatenate([self.readouts[n][1] for n in outputs])
        if method == "eig":
            from pyactuator.solvers.modal import cmatmul

            Y = self.system.simulate(grid, V[None, :], cmatmul(R, self._vec))   # modes -> outputs
        else:
            Y = R @ _expm_states(self.A, self.B, grid, V)
        Y = Y[:, idx] + D[:, None] * V[idx][None, :]
        rows = np.cumsum([0] + [self.readouts[n][0].shape[0] for n in outputs])
        out = {n: Y[a:b] for n, a, b in zip(outputs, rows[:-1], rows[1:])}
        out["voltage_V"] = V[idx]
        return out

    def solve(self, wave: Waveform, t_s: np.ndarray, fields: bool = True, method: str | None = None) -> TFSolution:
        """Simulate from rest on the times ``t_s`` [s]; returns a :class:`TFSolution`."""
        names = ["current_A", "tip_displacement_m"]
        if fields:
            names += ["u_V", "i_A", "q_C", "v_m", "kappa_1_m", "vdot_m_s", "state_V", "capacitor_V", "coupling_V"]
        from pyactuator.solvers.threads import single_blas_thread

        t0 = time.perf_counter()
        with single_blas_thread():
            out = self.response(wave, t_s, names, method)
        base = Solution.from_arrays(self.disc, t_s, out, wave=wave, solver=f"native-tf-{method or self.default_method}",
                                    info={"setup_time_s": self.setup_time_s,
                                          "solve_time_s": time.perf_counter() - t0,
                                          "eigenvector_condition": self.eigenvector_condition})
        base.meta["coupling_port"] = "tf"
        kw = {f.name: getattr(base, f.name) for f in dc_fields(Solution)}
        return TFSolution(**kw, capacitor_V=out.get("capacitor_V"), coupling_V=out.get("coupling_V"))


def _expm_states(A: np.ndarray, B: np.ndarray, grid: np.ndarray, V: np.ndarray) -> np.ndarray:
    """States on ``grid`` from rest by exact first-order-hold matrix-exponential steps."""
    from scipy.linalg import expm

    n = A.shape[0]
    h = np.diff(grid)
    key = np.round(h / h.max() * 1e9).astype(np.int64)
    cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    X = np.zeros((n, grid.size))
    x = np.zeros(n)
    for k in range(h.size):
        if key[k] not in cache:
            hk = h[k]
            M = np.zeros((n + 2, n + 2))
            M[:n, :n] = A * hk
            M[:n, n] = B * hk
            M[n, n + 1] = 1.0
            F = expm(M)
            Phi, G1, G2 = F[:n, :n], F[:n, n], F[:n, n + 1]
            cache[key[k]] = (Phi, G1 - G2, G2)
        Phi, g0, g1 = cache[key[k]]
        x = Phi @ x + g0 * V[k] + g1 * V[k + 1]
        X[:, k + 1] = x
    return X
