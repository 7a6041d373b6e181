"""Fully coupled native solver: ladder + coupling + beam as one exact modal system (no ngspice).

The electrochemical network ``C_s dv/dt = -G_eff v + b V`` (:class:`pyactuator.model.circuit.MNA`)
is diagonalised by the symmetric generalised eigenproblem ``G_eff phi = mu C_s phi``; the
beam ``M a + (xi/rho A) M v' + K v = F_a kappa_a`` by ``K phi = omega^2 M phi`` (its damping
is mass-proportional, so modal), each mode split into two first-order modes
``-gamma +/- sqrt(gamma^2 - omega^2)``.  The one-way coupling (charge -> curvature ->
force) makes the whole system block triangular; :func:`pyactuator.solvers.modal.diagonalise_cascade`
makes it diagonal, and :class:`pyactuator.solvers.modal.ModalSystem` steps it exactly for
piecewise-linear drives (first-order hold on a grid that contains every breakpoint of
the waveform).

Build one :class:`NativeSolver` per discretisation (eigendecompositions happen once) and
call :meth:`NativeSolver.solve` for as many drives and time grids as needed.  The drive on
its grid (:func:`drive_on_grid`) is kept for the next solvers: a fit builds a new solver
per evaluation, always with the same drive and output times.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.actuator import (
    Discretisation,
    beam_displacement_operator,
    beam_slope_operator,
)
from pyactuator.model.waveforms import Waveform
from pyactuator.solvers.modal import Block, ModalSystem, diagonalise_cascade, linear_knots
from pyactuator.solvers.solution import Solution
from pyactuator.solvers.threads import single_blas_thread

__all__ = ["NativeSolver", "merged_grid", "time_grid", "mechanical_blocks",
           "deflection_readout_plan", "DEFLECTION_OUTPUTS"]

#: Field arrays are computed by default when cells x time samples is at most this.
AUTO_FIELDS_LIMIT = 4_000_000


def solution_outputs(disc: Discretisation, t_s: np.ndarray, fields: bool | str) -> list[str]:
    """Output names a solver computes for a Solution: signals, plus the fields when asked.

    ``fields="auto"`` computes fields when cells x samples <= AUTO_FIELDS_LIMIT.
    """
    if fields == "auto":
        fields = disc.cells * np.size(t_s) <= AUTO_FIELDS_LIMIT
    names = ["current_A", "tip_displacement_m"]
    if fields:
        names += ["u_V", "i_A", "q_C", "v_m", "kappa_1_m", "vdot_m_s", "state_V"]
    return names


def time_grid(duration_s: float, step_s: float) -> np.ndarray:
    """Uniform output grid 0, step, ..., duration [s] (duration rounded to whole steps)."""
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ParameterError(f"duration_s = {duration_s!r}: must be a finite number > 0")
    if not (np.isfinite(step_s) and 0 < step_s <= duration_s):
        raise ParameterError(f"step_s = {step_s!r}: must be > 0 and no longer than the duration {duration_s!r}")
    n = int(round(duration_s / step_s))
    return np.linspace(0.0, n * step_s, n + 1)


def merged_grid(t_out: np.ndarray, breakpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Union of output times and waveform breakpoints; returns (grid, index of each output)."""
    t_out = np.asarray(t_out, dtype=float)
    if t_out.ndim != 1 or t_out.size < 2:
        raise ParameterError("time grid must be a 1-D array of at least 2 times")
    if np.any(np.diff(t_out) <= 0):
        raise ParameterError("time grid must be strictly increasing")
    if t_out[0] < 0:
        raise ParameterError(f"time grid starts at {t_out[0]!r} s; it must start at >= 0 (the rest state is at t = 0)")
    bp = np.asarray(breakpoints, dtype=float)
    bp = bp[(bp > 0) & (bp < t_out[-1])]
    if bp.size > 1 and not np.all(np.diff(bp) > 0):
        bp = np.unique(bp)
    # drop breakpoints closer than 1e-9 of the span to an output time (or to each other)
    tol = 1e-9 * t_out[-1]
    pos = np.searchsorted(t_out, bp)                 # outputs before each breakpoint
    j = np.clip(pos, 1, t_out.size - 1)
    far = np.minimum(np.abs(bp - t_out[j - 1]), np.abs(t_out[j] - bp)) > tol
    bp, pos = bp[far], pos[far]
    if bp.size:
        apart = np.r_[True, np.diff(bp) > tol]
        bp, pos = bp[apart], pos[apart]
    start = [] if t_out[0] == 0.0 else [0.0]
    if not bp.size:
        grid = np.r_[start, t_out] if start else t_out
        return grid, np.arange(len(start), grid.size)
    # insert the breakpoints (none equals an output time) before the outputs that follow them
    grid = np.insert(t_out, pos, bp)
    if start:
        grid = np.r_[0.0, grid]
    before = np.cumsum(np.bincount(pos, minlength=t_out.size)[:t_out.size])   # breakpoints before output k
    return grid, np.arange(t_out.size) + before + len(start)


@dataclass(frozen=True)
class _Drive:
    """A drive on the solver's grid: output times ``t_s`` [s] and waveform breakpoints
    (:func:`merged_grid`), the index of each output in ``grid``, the voltage ``V`` [V] there
    and the knots where it stops being linear (:func:`pyactuator.solvers.modal.linear_knots`)."""

    wave: Waveform
    t_s: np.ndarray
    grid: np.ndarray
    idx: np.ndarray
    V: np.ndarray
    knots: np.ndarray


#: The last few drives sampled: a fit or a diagnosis calls ``response`` hundreds of times
#: with one drive and one output grid, each time with a new solver.
_RECENT_DRIVES: list[_Drive] = []
_RECENT_DRIVES_KEPT = 4


def drive_on_grid(wave: Waveform, t_s: np.ndarray) -> _Drive:
    """The drive ``wave`` on the grid of the outputs ``t_s`` [s], reused when the same
    waveform object (waveforms are immutable) and equal output times were seen recently."""
    t_s = np.asarray(t_s, dtype=float)
    for d in _RECENT_DRIVES:
        if d.wave is wave and d.t_s.shape == t_s.shape and np.array_equal(d.t_s, t_s):
            return d
    t_s = t_s.copy()                    # (the grid may be this array itself)
    grid, idx = merged_grid(t_s, wave.breakpoints(float(np.max(t_s))))
    V = np.array(wave(grid), dtype=float)
    drive = _Drive(wave, t_s, grid, idx, V, linear_knots(grid, V))
    for a in (t_s, grid, idx, V, drive.knots):
        a.flags.writeable = False
    _RECENT_DRIVES.insert(0, drive)
    del _RECENT_DRIVES[_RECENT_DRIVES_KEPT:]
    return drive


#: Below this many cells the dense matrices are small enough that BLAS runs them on one
#: thread anyway, and entering threadpoolctl's limit (~80 us) would cost more than the build.
BLAS_LIMIT_MIN_CELLS = 32


def _blas_limit(disc: Discretisation):
    """:func:`single_blas_thread` for discretisations of at least BLAS_LIMIT_MIN_CELLS cells."""
    return single_blas_thread() if disc.cells >= BLAS_LIMIT_MIN_CELLS else contextlib.nullcontext()


@dataclass
class _Readout:
    block: int
    R: np.ndarray         # rows over the block's coordinates
    D: np.ndarray         # coefficient of V per row


class NativeSolver:
    """Exact modal solver of one :class:`Discretisation` with linear state equations.

    Output non-linearities (``large_deflection``) are applied to its beam readout
    (:func:`deflection_readout_plan`); non-linear circuit elements need
    :class:`pyactuator.solvers.nonlinear.NonlinearSolver`.
    """

    def __init__(self, disc: Discretisation):
        if not (disc.model.has_linear_dynamics and disc.circuit.is_linear):
            raise SimulationError(
                "the modal native solver needs linear state equations; effects "
                + ", ".join(e.name for e in disc.model.effects if not e.has_linear_dynamics)
                + " need pyactuator.solvers.nonlinear.NonlinearSolver (Simulation picks it automatically)")
        self.disc = disc
        t0 = time.perf_counter()
        with _blas_limit(disc):
            self._build()
        self.setup_time_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ assembly
    def _build(self) -> None:
        from scipy.linalg import eigh

        d = self.disc
        mna = d.mna
        mu, phi_e = eigh(mna.G_eff, np.diag(mna.C_s))
        self.electrical_rates_1_s = mu
        blocks = [Block(-mu.astype(complex), (phi_e.T @ mna.b_eff)[:, None].astype(complex), {})]
        readouts = {name: _Readout(0, R @ phi_e, D) for name, (R, D) in d.electrical_readouts().items()}
        readouts["state_V"] = _Readout(0, phi_e, np.zeros(len(mna.state_nodes)))
        charge_from_block0 = d.charge_map @ phi_e                       # q (N) from block-0 coords
        mech_blocks, mech_readouts = mechanical_blocks(d, source=(0, charge_from_block0), first=1)
        self.blocks = blocks + mech_blocks
        self.readouts = {**readouts, **mech_readouts}
        self.system: ModalSystem = diagonalise_cascade(self.blocks)
        self.mechanical_omega_rad_s = d.beam.modes[0]

    @cached_property
    def _output_cache(self) -> dict:
        return {}

    def output_matrix(self, names: list[str]) -> tuple[np.ndarray, np.ndarray, list[slice]]:
        """Stacked output matrix over the modes, feedthrough, and the row slice of each name."""
        key = tuple(names)
        if key not in self._output_cache:
            rows, ds, slices, at = [], [], [], 0
            for n in names:
                r = self.readouts[n]
                rows.append(self.system.readout(r.block, r.R))
                ds.append(r.D)
                slices.append(slice(at, at + r.R.shape[0]))
                at += r.R.shape[0]
            self._output_cache[key] = (np.vstack(rows), np.concatenate(ds), slices)
        return self._output_cache[key]

    # ------------------------------------------------------------------ solving
    def response(self, wave: Waveform, t_s: np.ndarray, outputs: list[str]) -> dict[str, np.ndarray]:
        """Named outputs on the times ``t_s`` (from rest at t = 0), without building a Solution.

        This is the fast path used by fits: only the requested outputs are computed.
        """
        drive = drive_on_grid(wave, t_s)
        inner, finish = deflection_readout_plan(self.disc, outputs)
        C, D, slices = self.output_matrix(inner)
        V_out = drive.V.take(drive.idx)
        Y = self.system.simulate(drive.grid, drive.V[None, :], C, knots=drive.knots).take(drive.idx, axis=1)
        Y += D[:, None] * V_out
        out = finish({n: Y[s] for n, s in zip(inner, slices)})
        out["voltage_V"] = V_out
        return out

    def solve(self, wave: Waveform, t_s: np.ndarray, fields: bool | str = "auto") -> Solution:
        """Simulate from rest and return a :class:`Solution` on the times ``t_s`` [s].

        ``fields``: True also computes the fields u, i, q (cells) and v (beam nodes) at
        every time; False only the clamp current and tip displacement; "auto" computes
        fields when cells x samples <= 4e6.
        """
        t_s = np.asarray(t_s, dtype=float)
        names = solution_outputs(self.disc, t_s, fields)
        t0 = time.perf_counter()
        out = self.response(wave, t_s, names)
        return Solution.from_arrays(
            self.disc, t_s, out, wave=wave, solver="native",
            info={"setup_time_s": self.setup_time_s, "solve_time_s": time.perf_counter() - t0})


def mechanical_blocks(disc: Discretisation, source: tuple[int, np.ndarray] | None, first: int
                      ) -> tuple[list[Block], dict[str, "_Readout"]]:
    """Blocks of the charge -> curvature -> beam chain, numbered from ``first``.

    ``source = (block, Q)`` feeds the cell charges q = Q z_block from an earlier block (the
    native solver); ``source = None`` makes q the system input (co-simulation, where ngspice
    supplies q(t)).  Returns the blocks and the readouts ``kappa_1_m`` (active curvature of
    each cell), ``v_m`` (v_0 .. v_N), ``vdot_m_s``, ``tip_displacement_m``, ``slope_rad`` and
    ``slope_rate_rad_s`` (centreline slope dv/dx at the nodes and its rate, for output
    non-linearities).  The beam may be any discretisation with the :class:`Beam` interface
    (its DOFs are read through ``displacement_operator`` / ``slope_operator``).
    """
    n = disc.cells
    c = disc.curvature_per_charge
    readouts: dict[str, _Readout] = {}
    blocks: list[Block] = []

    def fed(matrix: np.ndarray) -> tuple[np.ndarray, dict]:
        """(input matrix, couplings) of a block whose drive is ``matrix @ q``."""
        if source is None:
            return matrix.astype(complex), {}
        blk, Q = source
        return np.zeros((matrix.shape[0], 1), complex), {blk: (matrix @ Q).astype(complex)}

    tau = disc.strain_lag_s
    if tau is not None:
        B, cpl = fed(np.eye(n) * (c / tau))
        blocks.append(Block(np.full(n, -1.0 / tau, dtype=complex), B, cpl))
        lag_index = first
        readouts["kappa_1_m"] = _Readout(lag_index, np.eye(n), np.zeros(n))
    beam = disc.beam
    omega, phi_m = beam.modes
    gamma = beam.decay_rate_1_s
    root = np.sqrt(gamma**2 - omega.astype(complex) ** 2)
    crit = np.abs(root) < 1e-9 * np.maximum(omega, 1.0)
    root = np.where(crit, 1e-6 * omega, root)  # critically damped: split the double root slightly
    lp, lm = -gamma + root, -gamma - root
    gap = (lp - lm)[:, None]
    force_per_kappa = phi_m.T @ beam.active_force_operator @ disc.beam_map       # (nb, N)
    nb = omega.size
    if tau is not None:
        G = force_per_kappa.astype(complex)
        blocks.append(Block(np.r_[lp, lm], np.zeros((2 * nb, blocks[0].B.shape[1]), complex),
                            {lag_index: np.vstack([G / gap, -G / gap])}))
    else:
        B, cpl = fed(np.vstack([force_per_kappa / gap, -force_per_kappa / gap]) * c)
        blocks.append(Block(np.r_[lp, lm], B, cpl))
        if source is not None:  # (in co-simulation kappa_a = c q is computed from ngspice's q)
            readouts["kappa_1_m"] = _Readout(source[0], c * source[1], np.zeros(n))
    mech = first + len(blocks) - 1
    P = beam_displacement_operator(beam)                  # (N+1, DOFs) v_0 .. v_N
    Sl = beam_slope_operator(beam)                        # (N+1, DOFs) dv/dx at the nodes
    disp = np.hstack([P @ phi_m, P @ phi_m]).astype(complex)
    vel = np.hstack([P @ phi_m * lp, P @ phi_m * lm])
    nv = P.shape[0]
    readouts["v_m"] = _Readout(mech, disp, np.zeros(nv))
    readouts["vdot_m_s"] = _Readout(mech, vel, np.zeros(nv))
    readouts["tip_displacement_m"] = _Readout(mech, disp[-1:], np.zeros(1))
    readouts["slope_rad"] = _Readout(mech, np.hstack([Sl @ phi_m, Sl @ phi_m]).astype(complex), np.zeros(nv))
    readouts["slope_rate_rad_s"] = _Readout(mech, np.hstack([Sl @ phi_m * lp, Sl @ phi_m * lm]), np.zeros(nv))
    return blocks, readouts


#: Readouts of the beam that an output non-linearity (``transform_deflection``) replaces.
DEFLECTION_OUTPUTS = ("tip_displacement_m", "v_m", "vdot_m_s")


def deflection_readout_plan(disc: Discretisation, names: list[str]):
    """(inner names, finish) for outputs ``names`` under an active deflection transform.

    Without such an effect: ``(names, identity)``.  With one (large deflection), the beam
    outputs of ``names`` are replaced by the linear displacement and slope fields (and
    their rates when ``vdot_m_s`` is wanted), and ``finish(out)`` turns them into the transformed
    ``v_m`` / ``vdot_m_s`` / ``tip_displacement_m`` with the effect's hook.  Both solver
    backends and the non-linear solver use this, so they apply the same readout.
    """
    eff = disc.deflection_effect
    wanted = [n for n in names if n in DEFLECTION_OUTPUTS]
    if eff is None or not wanted:
        return list(names), (lambda out: out)
    rate = "vdot_m_s" in wanted
    inner = ([n for n in names if n not in DEFLECTION_OUTPUTS] + ["v_m", "slope_rad"]
             + (["vdot_m_s", "slope_rate_rad_s"] if rate else []))

    def finish(out: dict) -> dict:
        v_lin, slope = out.pop("v_m"), out.pop("slope_rad")
        vdot_lin = out.pop("vdot_m_s") if rate else None
        slope_rate = out.pop("slope_rate_rad_s") if rate else None
        v, vdot = eff.transform_deflection(disc.beam, v_lin, slope, vdot_lin, slope_rate)
        if "v_m" in wanted:
            out["v_m"] = v
        if rate:
            out["vdot_m_s"] = vdot
        if "tip_displacement_m" in wanted:
            out["tip_displacement_m"] = v[-1:]
        return out

    return inner, finish
