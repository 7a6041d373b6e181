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

From TRUNCATE_MIN_CELLS cells on (``truncate="auto"``) only the modes that matter are
stepped (issue 12): the ladder's slowest modes plus interpolation nodes for the cluster of
the others (:func:`reduced_ladder`), the beam's slowest modes plus the others' residual
static response (:func:`reduced_beam`); both docstrings state the error bound.

Build one :class:`NativeSolver` per discretisation (eigendecompositions happen once) and
call :meth:`NativeSolver.solve` for as many drives and time grids as needed.  The drive on
its grid (:func:`drive_on_grid`) is kept for the next solvers: a fit builds a new solver
per evaluation, always with the same drive and output times.
"""

from __future__ import annotations

import contextlib
import functools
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
from pyactuator.solvers.modal import (
    Block,
    ModalSystem,
    cluster_error_factor,
    cluster_nodes,
    diagonalise_cascade,
    linear_knots,
    segment_tiles,
    uses_segments,
)
from pyactuator.solvers.solution import Solution
from pyactuator.solvers.threads import single_blas_thread

__all__ = ["NativeSolver", "merged_grid", "time_grid", "mechanical_blocks",
           "deflection_readout_plan", "DEFLECTION_OUTPUTS", "LadderModes", "full_ladder",
           "reduced_ladder", "BeamReduction", "reduced_beam", "TRUNCATE_MIN_CELLS"]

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

    @cached_property
    def tiles(self):
        """The tiles of the segment evaluation on this grid (:func:`segment_tiles`), or None
        when ``simulate`` steps it recursively; made on first use."""
        return segment_tiles(self.grid, self.knots) if uses_segments(self.grid.size, self.knots) else None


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
    extra: tuple = ()     # further (block, rows) terms of the same outputs (static corrections)


class NativeSolver:
    """Exact modal solver of one :class:`Discretisation` with linear state equations.

    Output non-linearities (``large_deflection``) are applied to its beam readout
    (:func:`deflection_readout_plan`); non-linear circuit elements need
    :class:`pyactuator.solvers.nonlinear.NonlinearSolver`.
    """

    def __init__(self, disc: Discretisation, truncate: bool | str = "auto"):
        if not (disc.model.has_linear_dynamics and disc.circuit.is_linear):
            raise SimulationError(
                "the modal native solver needs linear state equations; effects "
                + ", ".join(e.name for e in disc.model.effects if not e.has_linear_dynamics)
                + " need pyactuator.solvers.nonlinear.NonlinearSolver (Simulation picks it automatically)")
        self.disc = disc
        if truncate not in ("auto", True, False):
            raise ParameterError(f"truncate = {truncate!r}: use 'auto', True or False")
        self.truncate = disc.cells >= TRUNCATE_MIN_CELLS if truncate == "auto" else truncate
        t0 = time.perf_counter()
        with _blas_limit(disc):
            self._build()
        self.setup_time_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ assembly
    def _build(self) -> None:
        d = self.disc
        ladder = reduced_ladder(d) if self.truncate else None
        self.ladder = ladder if ladder is not None else full_ladder(d)
        self.electrical_rates_1_s = self.ladder.rates
        blocks = [Block(-self.ladder.rates.astype(complex), self.ladder.b[:, None].astype(complex), {})]
        charge_from_block0 = self.ladder.charge_map @ self.ladder.phi        # q (N) from block-0 coords
        self.beam_reduction = reduced_beam(d, self.ladder) if self.truncate else None
        mech_blocks, mech_readouts = mechanical_blocks(d, source=(0, charge_from_block0), first=1,
                                                       beam_modes=self.beam_reduction)
        self.blocks = blocks + mech_blocks
        self.readouts = _ElectricalReadouts(d, self.ladder, mech_readouts)
        self.system: ModalSystem = diagonalise_cascade(self.blocks)
        self.mechanical_omega_rad_s = (d.beam.modes[0] if self.beam_reduction is None
                                       else self.beam_reduction.omega)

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
                row = self.system.readout(r.block, r.R)
                for blk, R in r.extra:
                    row = row + self.system.readout(blk, R)
                rows.append(row)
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
        Y = self.system.simulate(drive.grid, drive.V[None, :], C, knots=drive.knots,
                                 tiles=drive.tiles).take(drive.idx, axis=1)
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
        info = {"setup_time_s": self.setup_time_s, "solve_time_s": time.perf_counter() - t0}
        info.update(self.truncation_info(wave, t_s))
        return Solution.from_arrays(self.disc, t_s, out, wave=wave, solver="native", info=info)

    def truncation_info(self, wave: Waveform, t_s: np.ndarray) -> dict:
        """Modes stepped and the stated bounds for this drive (empty when every mode is kept):
        ``tip_truncation_bound_m`` (:func:`reduced_beam`, with the drive's total variation on its
        grid) and ``current_cluster_bound_A`` (:meth:`LadderModes.bound_per_volt`)."""
        lad, beam = self.ladder, self.beam_reduction
        if beam is None and lad.nodes == 0:
            return {}
        V = drive_on_grid(wave, t_s).V
        info = {"electrical_modes": int(lad.kept + lad.nodes)}
        if lad.current is not None:
            info["current_cluster_bound_A"] = float(lad.bound_per_volt(lad.current[0])[0] * np.max(np.abs(V)))
        if beam is not None:
            tv = abs(float(V[0])) + float(np.sum(np.abs(np.diff(V))))
            info.update(beam_modes=int(beam.omega.size), tip_truncation_bound_m=float(beam.tip_bound_per_volt * tv))
        return info


def mechanical_blocks(disc: Discretisation, source: tuple[int, np.ndarray] | None, first: int,
                      beam_modes: "BeamReduction | None" = None) -> tuple[list[Block], dict[str, "_Readout"]]:
    """Blocks of the charge -> curvature -> beam chain, numbered from ``first``.

    ``source = (block, Q)`` feeds the cell charges q = Q z_block from an earlier block (the
    native solver); ``source = None`` makes q the system input (co-simulation, where ngspice
    supplies q(t)).  Returns the blocks and the readouts ``kappa_1_m`` (active curvature of
    each cell), ``v_m`` (v_0 .. v_N), ``vdot_m_s``, ``tip_displacement_m``, ``slope_rad`` and
    ``slope_rate_rad_s`` (centreline slope dv/dx at the nodes and its rate, for output
    non-linearities).  The beam may be any discretisation with the :class:`Beam` interface
    (its DOFs are read through ``displacement_operator`` / ``slope_operator``).
    ``beam_modes`` (:func:`reduced_beam`, native solver only) keeps its slow modes and adds
    the others as the residual static response to the curvature.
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
    lag_index = None
    if tau is not None:
        B, cpl = fed(np.eye(n) * (c / tau))
        blocks.append(Block(np.full(n, -1.0 / tau, dtype=complex), B, cpl))
        lag_index = first
        readouts["kappa_1_m"] = _Readout(lag_index, np.eye(n), np.zeros(n))
    beam = disc.beam
    if beam_modes is None:
        omega, phi_m = beam.modes
        force_per_kappa = phi_m.T @ beam.active_force_operator @ disc.beam_map       # (nb, N)
        P = beam_displacement_operator(beam)              # (N+1, DOFs) v_0 .. v_N
        Sl = beam_slope_operator(beam)                    # (N+1, DOFs) dv/dx at the nodes
    else:
        omega, phi_m, force_per_kappa = beam_modes.omega, beam_modes.phi, beam_modes.force
        P, Sl = beam_modes.displacement, None             # (slope readouts built on first use)
    gamma = beam.decay_rate_1_s
    root = np.sqrt(gamma**2 - omega.astype(complex) ** 2)
    crit = np.abs(root) < 1e-9 * np.maximum(omega, 1.0)
    root = np.where(crit, 1e-6 * omega, root)  # critically damped: split the double root slightly
    lp, lm = -gamma + root, -gamma - root
    gap = (lp - lm)[:, None]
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
    Pphi = P @ phi_m
    disp = np.hstack([Pphi, Pphi]).astype(complex)
    vel = np.hstack([Pphi * lp, Pphi * lm])
    nv = Pphi.shape[0]
    readouts["v_m"] = _Readout(mech, disp, np.zeros(nv))
    readouts["vdot_m_s"] = _Readout(mech, vel, np.zeros(nv))
    readouts["tip_displacement_m"] = _Readout(mech, disp[-1:], np.zeros(1))

    def slope_readout(rate: bool) -> _Readout:
        Sphi = (beam_modes.slope if Sl is None else Sl) @ phi_m
        R = np.hstack([Sphi * lp, Sphi * lm]) if rate else np.hstack([Sphi, Sphi]).astype(complex)
        return _Readout(mech, R, np.zeros(nv))

    for name, rate in (("slope_rad", False), ("slope_rate_rad_s", True)):
        readouts[name] = slope_readout(rate) if Sl is not None else functools.partial(slope_readout, rate)
    if beam_modes is not None:
        _add_static_corrections(readouts, beam_modes, source, c, tau, lag_index)
    return blocks, readouts


def _add_static_corrections(readouts: dict, beam_modes: "BeamReduction", source, c: float,
                            tau: float | None, lag_index: int | None) -> None:
    """Add the dropped beam modes' residual static response (:class:`BeamReduction`) to the
    displacement and slope readouts, and its time derivative to their rates.

    The static part is ``S kappa(t)`` (S: rows x cells, per unit cell curvature).  Without
    strain lag ``kappa = c Q z_0`` (electrical block 0, ``dz_0/dt = -mu z_0 + b V``), so its
    rate is ``c S Q (-mu z_0 + b V)``; with strain lag kappa is the lag block's state and
    ``dkappa/dt = (c Q z_0 - kappa) / tau``.
    """
    blk, Q = source
    ops = {"v_m": lambda: beam_modes.displacement, "vdot_m_s": lambda: beam_modes.displacement,
           "tip_displacement_m": lambda: beam_modes.displacement[-1:], "slope_rad": lambda: beam_modes.slope,
           "slope_rate_rad_s": lambda: beam_modes.slope}

    def corrected(name: str, base) -> _Readout:
        base = base() if callable(base) else base
        S = beam_modes.static(ops[name]())                             # (rows, cells)
        if name in ("vdot_m_s", "slope_rate_rad_s"):
            if tau is not None:
                return _Readout(base.block, base.R, base.D, ((blk, (c / tau) * (S @ Q)), (lag_index, -S / tau)))
            SQ = c * (S @ Q)
            return _Readout(base.block, base.R, base.D + SQ @ beam_modes.input_b,
                            ((blk, SQ * -beam_modes.rates[None, :]),))
        return _Readout(base.block, base.R, base.D, ((lag_index, S),) if tau is not None else ((blk, c * (S @ Q)),))

    for name in ops:
        readouts[name] = functools.partial(corrected, name, readouts[name])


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


# ---------------------------------------------------------------------- modes that matter
#: From this many cells on ``NativeSolver(truncate="auto")`` keeps only the modes that matter
#: (:func:`reduced_ladder`, :func:`reduced_beam`); below it every mode is stepped.
TRUNCATE_MIN_CELLS = 64
#: Target of the ladder's stated error bound, relative to the cluster's own DC gain.
CLUSTER_TOL = 1e-13
#: Target of the beam's stated truncation bound per unit of the drive's TV(V) / max|V|
#: (total variation over peak: 9 for the paper's 20 s square wave), relative to the tip's
#: DC gain: an error below 1e-9 of the peak for drives up to 10 full swings.
TRUNCATION_TOL = 5e-11
#: At most this many interpolation nodes stand for the ladder's cluster of fast-settling modes.
CLUSTER_MAX_NODES = 8
#: Lanczos starts with this many kept modes (doubled until the bound is met).
FIRST_KEPT_MODES = 16


@dataclass
class LadderModes:
    """Electrical modal coordinates of a discretisation: ``v_s = phi z``, ``dz/dt = -rates z + b V``.

    ``phi`` (states x modes) [V per unit z], ``rates`` [1/s], ``b`` (modes) [unit z per V s],
    ``charge_map`` (cells x states, dense or sparse) [F], ``current`` the clamp current readout (row over the
    states, coefficient of V) or None (then ``Discretisation.electrical_readouts`` is used).
    ``kept`` true modes come first; the rest (``nodes``) are interpolation nodes of the
    cluster of fast modes (:func:`reduced_ladder`); ``bound_per_volt(R)`` bounds the error of
    the readout ``R`` (rows over the states) per volt of max |V| (0 for the full ladder).
    """

    rates: np.ndarray
    phi: np.ndarray
    b: np.ndarray
    charge_map: np.ndarray
    current: tuple | None = None
    kept: int = 0
    nodes: int = 0
    factor_s: float = 0.0
    _perp: object = None

    def bound_per_volt(self, R: np.ndarray) -> np.ndarray:
        """Per row of ``R``: |error of R v_s| <= this * max |V| (see :func:`reduced_ladder`)."""
        if self._perp is None:
            return np.zeros(np.atleast_2d(R).shape[0])
        project, scale, beta_norm = self._perp
        X = project(scale[:, None] * np.atleast_2d(R).T)
        return np.linalg.norm(X, axis=0) * beta_norm * self.factor_s


def full_ladder(disc: Discretisation) -> LadderModes:
    """Every electrical mode: ``G_eff phi = mu C_s phi`` (dense symmetric eigenproblem)."""
    from scipy.linalg import eigh

    mna = disc.mna
    mu, phi = eigh(mna.G_eff, np.diag(mna.C_s))
    return LadderModes(mu, phi, phi.T @ mna.b_eff, disc.charge_map, kept=mu.size)


def _nodal_blocks(circuit):
    """Sparse nodal conductances of ``circuit`` split as MNA does (state nodes first, in
    :meth:`pyactuator.model.circuit.MNA.from_circuit` order): returns (states, index, C_s,
    G_ss, G_sa, G_aa, b_s, b_a), or None when a capacitor sits on ground or the clamp."""
    import scipy.sparse as sp

    caps: dict[str, float] = {}
    for cap in circuit.capacitors:
        if cap.node in ("0", "clamp"):
            return None
        caps[cap.node] = caps.get(cap.node, 0.0) + cap.C_F
    nodes = circuit.nodes()
    state = [n for n in nodes if n in caps]
    order = state + [n for n in nodes if n not in caps]
    idx = {n: i for i, n in enumerate(order)}
    res = circuit.resistors
    g = 1.0 / np.array([r.R_ohm for r in res])
    e1 = np.array([idx.get(r.n1, -1) for r in res], dtype=np.int64)
    e2 = np.array([idx.get(r.n2, -1) for r in res], dtype=np.int64)
    to_clamp = np.array([[r.n2 == "clamp", r.n1 == "clamp"] for r in res], dtype=bool).reshape(-1, 2)
    # entries per resistor in the order (e1, e1), (e1, e2), (e2, e2), (e2, e1): the order in which
    # duplicates are summed, as MNA.from_circuit does (the slow ladder rates rho - nu cancel:
    # an ulp in G moves them by ~1e-11)
    rows = np.stack([e1, e1, e2, e2], axis=1)
    cols = np.stack([e1, e2, e2, e1], axis=1)
    vals = np.stack([g, -g, g, -g], axis=1)
    keep = (rows >= 0) & (cols >= 0)
    rows, cols, vals = rows[keep], cols[keep], vals[keep]
    clamp = np.r_[(e1 >= 0) & to_clamp[:, 0], (e2 >= 0) & to_clamp[:, 1]]
    b = np.bincount(np.r_[e1, e2][clamp], weights=np.r_[g, g][clamp], minlength=len(order))
    G = sp.csr_matrix((vals, (rows, cols)), shape=(len(order),) * 2)
    ns = len(state)
    return (state, idx, np.array([caps[n] for n in state]), G[:ns, :ns], G[:ns, ns:].tocsr(),
            G[ns:, ns:].tocsc(), b[:ns], b[ns:])


def _clamp_current(circuit, idx: dict, ns: int, solve_aa, G_sa, b_a) -> tuple[np.ndarray, np.ndarray]:
    """Clamp current readout (1 x states, coefficient of V): sum of (V - v_other) / R over the
    resistors at the clamp, algebraic node voltages eliminated."""
    w = np.zeros(len(idx))
    D = 0.0
    for r in circuit.resistors:
        if "clamp" not in (r.n1, r.n2):
            continue
        other = r.n2 if r.n1 == "clamp" else r.n1
        D += 1.0 / r.R_ohm
        if other in idx:
            w[idx[other]] -= 1.0 / r.R_ohm
    R = w[:ns].copy()
    if w[ns:].any():
        y = solve_aa(w[ns:])
        R -= G_sa @ y
        D += float(w[ns:] @ solve_aa(b_a))
    return R[None, :], np.array([D])


def reduced_ladder(disc: Discretisation) -> LadderModes | None:
    """The slow electrical modes plus a few nodes for the cluster of the others, or None.

    Applies when every capacitor node connects only to algebraic nodes and all of them have
    the same ``rho = G_ss / C`` (identical cells, e.g. the paper's ladder with any sheet,
    contact or leakage resistance).  Then, with ``W = C^-1/2 G_sa``,
    ``C^-1/2 G_eff C^-1/2 = rho I - W G_aa^-1 W^T``: the rates are ``mu_j = rho - nu_j`` with
    ``nu_j >= 0`` the eigenvalues of the compact, positive semi-definite ``W G_aa^-1 W^T``,
    applied by one sparse solve.  Its largest ``J`` (Lanczos, ``eigsh``) give the slow modes
    kept; every other rate lies in ``[rho - nu_{J+1}, rho]`` (half width h = nu_{J+1} / 2),
    and their part of the response is represented exactly in the first K moments by K
    modes at the Chebyshev nodes of that interval (:func:`pyactuator.solvers.modal.cluster_nodes`),
    their vectors ``C^-1/2 l_i(A) P beta`` (``P`` the projection off the kept modes,
    ``beta = C^-1/2 b_eff``) from K - 1 further solves.

    Error bound (interpolation of ``e^{-mu t}`` in mu, integrated over the response): for a
    readout row R over the capacitor voltages,
    ``|R v_s(t) - R v~_s(t)| <= max|V| ||P C^-1/2 R^T|| ||P beta|| 2 (h/2)^K / a^(K+1)``,
    ``a = rho - nu_{J+1}`` (:meth:`LadderModes.bound_per_volt`); J and K are chosen so that
    ``2 (h / 2a)^K <= CLUSTER_TOL``, i.e. this error is below TRUNCATION_TOL of the
    cluster's own DC gain ``||P C^-1/2 R^T|| ||P beta|| / a``.  None: the structure does not
    apply or the cluster would need more than half the modes (use :func:`full_ladder`).
    """
    import scipy.sparse as sp
    from scipy.sparse.linalg import ArpackError, eigsh, splu

    parts = _nodal_blocks(disc.circuit)
    if parts is None:
        return None
    state, idx, C, G_ss, G_sa, G_aa, b_s, b_a = parts
    ns, na = len(state), G_aa.shape[0]
    diag = G_ss.diagonal()
    if G_ss.nnz != np.count_nonzero(diag) or not np.all(diag > 0):
        return None
    rho_k = diag / C
    rho = float(rho_k.max())
    if np.ptp(rho_k) > 1e-12 * rho:
        return None
    lu = splu(G_aa) if na else None
    solve_aa = lu.solve if na else (lambda x: x)
    G_as = G_sa.T.tocsr()
    b_eff = b_s - (G_sa @ solve_aa(b_a) if na else 0.0)
    sc = 1.0 / np.sqrt(C)
    beta = sc * b_eff
    strain = [cap for cap in disc.circuit.capacitors if cap.strain and cap.cell is not None]
    charge_map = sp.csr_matrix(([cap.C_F for cap in strain], ([cap.cell for cap in strain],
                                [idx[cap.node] for cap in strain])), shape=(disc.cells, ns))
    current = _clamp_current(disc.circuit, idx, ns, solve_aa, G_sa, b_a)

    def compact(x):          # (vectors or columns)
        X = sc[:, None] * x.reshape(ns, -1)
        return (sc[:, None] * (G_sa @ solve_aa(G_as @ X))).reshape(x.shape)

    nu, psi = np.zeros(1), np.zeros((ns, 0))
    J = 0 if na == 0 else min(FIRST_KEPT_MODES, ns)
    while na:
        if 2 * (J + 1) > ns:
            return None
        op = _operator(compact, ns)
        try:
            vals, vecs = eigsh(op, k=J + 1, which="LA", v0=beta / np.linalg.norm(beta), tol=0)
        except ArpackError:             # (no convergence: every mode instead)
            return None
        order = np.argsort(vals)[::-1]
        nu, psi = np.maximum(vals[order], 0.0), vecs[:, order[:J]]
        count = _cluster_count(rho, nu[J])
        if count <= CLUSTER_MAX_NODES:
            break
        J *= 2
    lower, h = rho - nu[J] if na else rho, 0.5 * nu[J] if na else 0.0
    count = _cluster_count(rho, nu[J]) if na else 1

    def project(X):
        return X - psi @ (psi.T @ X)

    y = [project(beta)]
    for _ in range(count - 1):
        y.append(project(y[-1] - compact(y[-1]) / h))
    nodes, A = cluster_nodes(lower, rho, count)
    cluster = np.column_stack(y) @ A
    rates = np.r_[rho - nu[:J], nodes]
    phi = sc[:, None] * np.hstack([psi, cluster])
    b = np.r_[psi.T @ beta, np.ones(count)]
    factor = cluster_error_factor(lower, rho, count) if h > 0 else 0.0
    return LadderModes(rates, phi, b, charge_map, current, kept=J, nodes=count, factor_s=factor,
                       _perp=(project, sc, float(np.linalg.norm(y[0]))))


#: Up to this size the Lanczos operators (:func:`reduced_ladder`, :func:`reduced_beam`) are
#: formed as dense matrices (one solve with n right-hand sides, then a product per step
#: instead of sparse solves and products with their per-call overhead).
DENSE_OPERATOR_MAX = 400


def _operator(apply, n: int):
    """The symmetric operator ``apply`` (vectors of ``n``) for ``eigsh``: a dense matrix (its
    columns ``apply(e_j)``, all at once) when n <= DENSE_OPERATOR_MAX, else a LinearOperator."""
    from scipy.sparse.linalg import LinearOperator

    if n <= DENSE_OPERATOR_MAX:
        return apply(np.eye(n))
    return LinearOperator((n, n), matvec=apply, dtype=float)


def _cluster_count(rho: float, nu_next: float) -> int:
    """Chebyshev nodes K for ``2 (h / 2a)^K <= CLUSTER_TOL`` on [rho - nu_next, rho]."""
    ratio = 0.25 * nu_next / (rho - nu_next)
    if ratio <= 0:
        return 1
    if ratio >= 1:
        return CLUSTER_MAX_NODES + 1
    return max(1, int(np.ceil(np.log(0.5 * CLUSTER_TOL) / np.log(ratio))))


class _ElectricalReadouts(dict):
    """The mechanical readouts, plus electrical ones built on first use over ``ladder.phi``."""

    def __init__(self, disc: Discretisation, ladder: LadderModes, mechanical: dict):
        super().__init__(mechanical)
        self.disc, self.ladder = disc, ladder

    def __getitem__(self, name: str) -> "_Readout":
        r = super().__getitem__(name)
        if callable(r):        # a readout built on first use (beam static corrections)
            r = r()
            self[name] = r
        return r

    def __missing__(self, name: str) -> "_Readout":
        lad = self.ladder
        if name == "state_V":
            r = _Readout(0, lad.phi, np.zeros(lad.phi.shape[0]))
        elif name == "q_C":
            r = _Readout(0, lad.charge_map @ lad.phi, np.zeros(lad.charge_map.shape[0]))
        elif name == "current_A" and lad.current is not None:
            r = _Readout(0, lad.current[0] @ lad.phi, lad.current[1])
        else:
            ro = self.disc.electrical_readouts()
            if name not in ro:
                raise KeyError(name)
            R, D = ro[name]
            r = _Readout(0, R @ lad.phi, D)
        self[name] = r
        return r


@dataclass
class BeamReduction:
    """The slow modes of an Euler-Bernoulli beam and the static response of the others.

    ``omega`` (J) [rad/s], ``phi`` (DOFs x J, mass-normalised), ``force`` (J x cells) the
    modal force per unit cell curvature [N/m... per 1/m], ``displacement`` / ``slope`` the sparse
    node readouts, ``rates`` / ``input_b`` the electrical modes' (for the rate of the static
    part), ``next_omega`` the first dropped mode [rad/s], ``tip_bound_per_volt`` the bound of
    :func:`reduced_beam` [m per volt of drive total variation].
    """

    omega: np.ndarray
    phi: np.ndarray
    force: np.ndarray
    displacement: object
    dx_m: float
    rates: np.ndarray
    input_b: np.ndarray
    next_omega: float
    tip_bound_per_volt: float
    _solve_T: object
    _static_cells: object
    _modal_static: np.ndarray

    @cached_property
    def slope(self):
        """Sparse slope readout dv/dx at the nodes 0 .. N (``fd_slope_matrix``), made on first use."""
        import scipy.sparse as sp

        from pyactuator.model.beam import fd_slope_matrix

        n = self.displacement.shape[1]
        return (sp.csr_matrix(fd_slope_matrix(n, self.dx_m)) @ self.displacement).tocsr()

    def static(self, op) -> np.ndarray:
        """Residual static response (rows x cells) of the node readout ``op`` (sparse, rows x
        DOFs) per unit cell curvature: ``op (K^-1 - Phi Omega^-2 Phi^T) F B``."""
        R = np.asarray(op.toarray() if hasattr(op, "toarray") else op)
        Y = self._solve_T(R.T)                                   # D^-T R^T
        return (self._static_cells.T @ Y).T - (R @ self.phi) @ self._modal_static


def reduced_beam(disc: Discretisation, ladder: LadderModes) -> BeamReduction | None:
    """Keep the beam modes that matter; None for other beams or when all are needed.

    For the finite-difference Euler-Bernoulli :class:`pyactuator.model.beam.Beam`
    ``K = a D^T W D`` (``a = E I dx``, D the lower-banded curvature operator, W the trapezoid
    weights) and the active force is ``F = a D^T W P`` (P: cells to curvature nodes), so the
    flexibility ``K^-1 = D^-1 W^-1 D^-T / a`` and the static shape ``K^-1 F = D^-1 P`` are
    two banded triangular solves (well conditioned, unlike the eigenproblem of K whose lowest
    modes lose ~cond(K) eps).  The J slowest modes are the largest eigenpairs of
    ``M^1/2 K^-1 M^1/2`` (Lanczos); the others respond quasi-statically, added as the residual
    static response ``(K^-1 - Phi Omega^-2 Phi^T) F kappa(t)``.

    Error bound.  For a dropped mode, ``eta'' + 2 gamma eta' + omega^2 eta = f(t)``, from rest:
    ``|eta - f / omega^2| <= (1 + gamma / omega_d) / omega^3 (|f'(t)| + TV(f'))`` (the step
    response's deviation from 1/omega^2 integrates to at most that, by parts).  With
    the curvature ``kappa = sum_e u_e z_e(t)`` over the electrical modes (``u_e = c Q phi_e``;
    each ``z_e' =: y`` obeys ``y' = -mu_e y + b_e V'``, so ``sup|y| + TV(y) <= 3 |b_e| TV(V)``;
    a strain lag only smooths kappa), ``f_j = sum_e (g_j . u_e) z_e``, the tip
    ``sum r_j eta_j`` and Cauchy-Schwarz over the dropped modes:
    ``|tip error| <= (1 + gamma/omega_d) / omega_{J+1} sqrt(T_r) 3 TV(V) sum_e |b_e| sqrt(T_e)``,
    ``T_r = e_N^T K^-1 e_N - sum_kept r_j^2 / omega_j^2``, ``T_e = u_e^T F^T K^-1 F u_e -
    sum_kept (g_j . u_e)^2 / omega_j^2`` (``F^T K^-1 F = a P^T W P``).  J is doubled from
    FIRST_KEPT_MODES until that bound per volt of TV(V) is below TRUNCATION_TOL of the tip's
    DC gain per volt (``tip_bound_per_volt``).
    """
    import scipy.sparse as sp
    from scipy.linalg.lapack import dtbtrs
    from scipy.sparse.linalg import ArpackError, eigsh

    from pyactuator.model.beam import Beam

    beam = disc.beam
    if type(beam) is not Beam:
        return None
    n = beam.cells
    Dd = np.asarray(beam.curvature_operator)
    bands = [np.diagonal(Dd, -k) for k in range(3)]
    if np.count_nonzero(Dd) != sum(np.count_nonzero(b) for b in bands):     # lower-banded, 2 sub-diagonals
        return None
    abL = np.zeros((3, n), order="F")
    for k in range(3):
        abL[k, :n - k] = bands[k]
    D = sp.diags(bands, [0, -1, -2], format="csr")

    def solve_L(x):          # D^-1 x (LAPACK triangular band solve, no copies of D)
        y = dtbtrs(abL, x.reshape(n, -1), uplo="L")[0]
        return y.reshape(x.shape)

    def solve_T(x):          # D^-T x
        y = dtbtrs(abL, x.reshape(n, -1), uplo="L", trans="T")[0]
        return y.reshape(x.shape)

    a = beam.bending_stiffness_N_m2 * beam.dx_m
    w = beam.weights
    sm = np.sqrt(beam.mass_diagonal)
    Pbm = sp.csr_matrix(disc.node_curvature_map)                              # (nodes, cells)
    WPbm = sp.diags(w) @ Pbm

    def flex(x):             # (vectors or columns)
        X = x.reshape(n, -1)
        return (sm[:, None] * solve_L(solve_T(sm[:, None] * X) / w[:, None]) / a).reshape(x.shape)

    c = disc.curvature_per_charge
    U = c * (ladder.charge_map @ ladder.phi)                           # (cells, electrical modes)
    flex_modes = a * np.sum((WPbm @ U) * (Pbm @ U), axis=0)            # u_e^T F^T K^-1 F u_e
    e_tip = np.zeros(n)
    e_tip[-1] = 1.0
    y_tip = solve_T(e_tip)                                             # D^-T e_N
    static_tip = Pbm.T @ y_tip                                         # tip per unit cell curvature
    dc_tip = abs(float(c * static_tip @ (ladder.charge_map @ (ladder.phi @ (ladder.b / ladder.rates)))))
    flex_tip = float(np.sum(y_tip**2 / w) / a)
    gamma = beam.decay_rate_1_s
    v0 = sm * solve_L(Pbm @ np.ones(Pbm.shape[1]))
    J = min(FIRST_KEPT_MODES, n)
    while True:
        if 2 * (J + 1) > n:
            return None
        op = _operator(flex, n)
        try:
            vals, vecs = eigsh(op, k=J + 1, which="LA", v0=v0 / np.linalg.norm(v0), tol=0)
        except ArpackError:             # (no convergence: every mode instead)
            return None
        order = np.argsort(vals)[::-1]
        omega_all = 1.0 / np.sqrt(vals[order])
        omega, phi = omega_all[:J], vecs[:, order[:J]] / sm[:, None]
        force = a * (WPbm.T @ (D @ phi)).T                                 # (J, cells)
        T_r = max(flex_tip - float(np.sum(phi[-1] ** 2 / omega**2)), 0.0) + 1e-15 * flex_tip
        T_e = np.maximum(flex_modes - np.sum((force @ U) ** 2 / omega[:, None] ** 2, axis=0), 0.0) \
            + 1e-15 * flex_modes
        nxt = float(omega_all[J])
        wd = np.sqrt(max(nxt**2 - gamma**2, 0.0))
        per_tv = 3.0 * float(np.sum(np.abs(ladder.b) * np.sqrt(T_e)))
        bound = (1 + gamma / wd) / nxt * np.sqrt(T_r) * per_tv if wd > 0 else np.inf
        target = TRUNCATION_TOL * dc_tip
        if bound <= target:
            break
        J = max(2 * J, int(np.ceil(1.15 * J * (bound / target) ** (1 / 3.5)))) if np.isfinite(bound) else 2 * J
    disp = sp.vstack([sp.csr_matrix((1, n)), sp.identity(n, format="csr")]).tocsr()
    return BeamReduction(omega, phi, force, disp, beam.dx_m, ladder.rates, ladder.b, nxt, bound,
                         solve_T, Pbm, force / omega[:, None] ** 2)
