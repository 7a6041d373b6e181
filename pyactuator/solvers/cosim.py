"""Co-simulation: ngspice solves the ladder, the cell charges then drive the beam.

1. The circuit of the discretisation is written as a transient deck
   (:func:`pyactuator.spice.netlist.transient_deck`) and run by an ngspice backend
   (:mod:`pyactuator.spice`), which returns the capacitor node voltages on ngspice's own,
   adaptive time points (dense right after every switch).
2. Cell charges q_k = sum C v(c_k) on those points are carried onto the beam **without
   resampling**: the beam's modal equations are integrated exactly for a charge that is
   linear between ngspice's points (first-order hold on the union of ngspice's points and
   the requested output times), so the sharp transients after a switch are kept.
3. Electrical outputs (clamp current, u, i, q) are interpolated linearly from ngspice's
   points onto the output times.
"""

from __future__ import annotations

import inspect
import time

import numpy as np

from pyactuator.model.actuator import Discretisation
from pyactuator.model.waveforms import Waveform
from pyactuator.solvers.modal import Block, diagonalise_cascade
from pyactuator.solvers.native import (
    AUTO_FIELDS_LIMIT,
    TRUNCATE_MIN_CELLS,
    deflection_readout_plan,
    full_ladder,
    mechanical_blocks,
    reduced_beam,
    reduced_ladder,
)
from pyactuator.solvers.solution import Solution
from pyactuator.solvers.threads import single_blas_thread
from pyactuator.spice.netlist import DEFAULT_OPTIONS, transient_deck

__all__ = ["CoSimulation"]


def _cell_charges(disc: Discretisation, Vs: np.ndarray) -> np.ndarray:
    """``disc.cell_charges(Vs)`` with the (one capacitor per cell) charge map applied sparse:
    the dense product costs cells^2 x points (2e10 at 1000 cells)."""
    import scipy.sparse as sp

    q = sp.csr_matrix(disc.charge_map) @ Vs
    for c, i in disc.nonlinear_capacitors:
        if c.strain and c.cell is not None:
            q[c.cell] += c.charge_C_at(Vs[i]) - c.C_F * Vs[i]
    return q


class _ProjectedBeam:
    """The beam's slow modes and the static response of the others
    (:func:`pyactuator.solvers.native.reduced_beam`, with its stated bound), driven by the
    charges projected at once onto J modal forces and one static tip row: the N x points
    charges are never interpolated onto the output grid (memory and time at 1000 cells).

    Inputs ``u = c [force; s_tip] q`` (J + 1 rows); with strain lag every row goes through
    the same first-order lag (all cells share tau, so the lag commutes with the projection).
    """

    def __init__(self, disc: Discretisation, beam):
        self.disc, self.beam = disc, beam
        c = disc.curvature_per_charge
        s_tip = beam.static(beam.displacement[-1:])                        # (1, cells)
        self.P = c * np.vstack([beam.force, s_tip])                         # (J + 1, cells)
        gamma = disc.beam.decay_rate_1_s
        root = np.sqrt(gamma**2 - beam.omega.astype(complex) ** 2)
        lp, lm = -gamma + root, -gamma - root
        J = beam.omega.size
        G = np.hstack([np.eye(J), np.zeros((J, 1))]) / (lp - lm)[:, None]
        tau = disc.strain_lag_s
        if tau is None:
            blocks = [Block(np.r_[lp, lm], np.vstack([G, -G]).astype(complex), {})]
        else:
            blocks = [Block(np.full(J + 1, -1.0 / tau, dtype=complex), np.eye(J + 1, dtype=complex) / tau, {}),
                      Block(np.r_[lp, lm], np.zeros((2 * J, J + 1), complex), {0: np.vstack([G, -G]).astype(complex)})]
        self.system = diagonalise_cascade(blocks)
        tip = beam.phi[-1]
        modal = np.r_[tip, tip].astype(complex)[None, :]
        mech = len(blocks) - 1
        self.C = self.system.readout(mech, modal)
        if tau is not None:
            self.C = self.C + self.system.readout(0, np.eye(J + 1)[-1:])
        self.lagged = tau is not None

    @classmethod
    def of(cls, disc: Discretisation) -> "_ProjectedBeam | None":
        """The projected beam of ``disc``, or None when its beam is not reduced (or an output
        non-linearity needs the whole deflection field)."""
        if disc.deflection_effect is not None:
            return None
        ladder = reduced_ladder(disc)
        beam = reduced_beam(disc, ladder if ladder is not None else full_ladder(disc))
        return None if beam is None else cls(disc, beam)

    def tip(self, t_sp: np.ndarray, q_sp: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """Tip displacement [m] on ``t_s`` for the cell charges ``q_sp`` linear between ``t_sp``."""
        return self.tip_from_inputs(t_sp, self.P @ q_sp, t_s)

    def tip_from_inputs(self, t_sp: np.ndarray, u_sp: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """Tip displacement [m] on ``t_s`` for the projected inputs ``u_sp = P q`` on ``t_sp``."""
        grid = np.unique(np.r_[t_sp, t_s])
        u = np.vstack([np.interp(grid, t_sp, row) for row in u_sp])
        at = np.searchsorted(grid, t_s)
        y = self.system.simulate(grid, u, self.C, method="recursive")[0, at]
        return y if self.lagged else y + u[-1, at]


class _StreamedCharges:
    """Keeps only ``u = W v_s`` (W = P S: projected beam inputs from the capacitor voltages,
    linear capacitors), the clamp current and the time points of ngspice's run.

    Two ways in: ``points(names, t, block)`` during the run, block by block of time points (the
    PySpice backend: ngspice itself then stores nothing, see
    :meth:`pyactuator.spice.pyspice_backend.PySpiceBackend.run`), or ``self(name, values, t)``
    once per vector after the run (other backends), accumulated over BLOCK node vectors.
    Repeated time points (ngspice's breakpoints) are dropped, as in the full path."""

    BLOCK = 64

    def __init__(self, disc: Discretisation, W: np.ndarray):
        self.col = {f"v({n})": i for i, n in enumerate(disc.mna.state_nodes)}
        self.W = W
        self.u = None
        self.current = None
        self._rows: list[np.ndarray] = []
        self._cols: list[int] = []
        self._blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._plan = None

    # -- during the run (block of consecutive points) ------------------------------------
    def points(self, names: list[str], t: np.ndarray, block: np.ndarray) -> None:
        """Reduce ``block`` (k points x len(names) vectors, at the times ``t`` [s])."""
        if self._plan is None:
            at = [k for k, n in enumerate(names) if n in self.col]
            lo, hi = (at[0], at[-1] + 1) if at == list(range(at[0], at[-1] + 1)) else (None, None)
            self._plan = (at, lo, hi, self.W[:, [self.col[names[k]] for k in at]], names.index("i(vdrive)"))
        at, lo, hi, Wp, i_col = self._plan
        previous = self._blocks[-1][0][-1] if self._blocks else -np.inf
        keep = np.diff(np.r_[previous, t]) > 0
        V = block[:, lo:hi] if lo is not None else block[:, at]
        self._blocks.append((t[keep], (Wp @ V.T)[:, keep], block[keep, i_col]))

    # -- after the run (one vector at a time) --------------------------------------------
    def __call__(self, name: str, values: np.ndarray, scale: np.ndarray) -> bool:
        if name == "i(vdrive)":
            self.current = np.asarray(values, dtype=float)
            return True
        if name not in self.col:
            return False
        if self.u is None:
            self.keep = np.r_[True, np.diff(scale) > 0]
            self.t = scale[self.keep]
            self.u = np.zeros((self.W.shape[0], self.t.size))
        self._rows.append(np.asarray(values, dtype=float)[self.keep])
        self._cols.append(self.col[name])
        if len(self._rows) >= self.BLOCK:
            self._flush()
        return True

    def _flush(self) -> None:
        if self._rows:
            self.u += self.W[:, self._cols] @ np.vstack(self._rows)
            self._rows, self._cols = [], []

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """(times [s], projected inputs, clamp-source current i(vdrive) [A], rest) once every
        point has been received; ``rest`` = 1 when ngspice's first point is after 0 (then a
        zero column for the rest state at t = 0 leads the inputs and the times)."""
        if self._blocks:
            t = np.concatenate([b[0] for b in self._blocks])
            u = np.hstack([b[1] for b in self._blocks])
            current = np.concatenate([b[2] for b in self._blocks])
        else:
            self._flush()
            t, u, current = self.t, self.u, self.current[self.keep]
        rest = int(t[0] > 0)
        if rest:
            t, u = np.r_[0.0, t], np.hstack([np.zeros((u.shape[0], 1)), u])
        return t, u, np.asarray(current, dtype=float), rest


class CoSimulation:
    """ngspice electrochemistry + exact modal beam for one discretisation."""

    def __init__(self, disc: Discretisation, backend: str = "pyspice", options: str = DEFAULT_OPTIONS,
                 truncate: bool | str = "auto"):
        from pyactuator.spice import get_backend

        self.disc = disc
        self.backend = get_backend(backend) if isinstance(backend, str) else backend
        self.options = options
        self.truncate = disc.cells >= TRUNCATE_MIN_CELLS if truncate == "auto" else bool(truncate)
        with single_blas_thread():
            self._projected = _ProjectedBeam.of(disc) if self.truncate else None
            if self._projected is None:
                self._build_full()

    def _build_full(self) -> None:
        """Every beam mode, driven by the N cell charges (fields, small discretisations)."""
        if getattr(self, "_mech", None) is None:
            with single_blas_thread():
                blocks, self._mech_readouts = mechanical_blocks(self.disc, source=None, first=0)
                self._mech = diagonalise_cascade(blocks)

    def _streamed(self, wave: Waveform, t_s: np.ndarray, deck: str, vectors: list[str], t0: float) -> Solution:
        """Outputs only, with the node voltages reduced to the projected beam's inputs as
        ngspice hands them over (:class:`_StreamedCharges`): no cells x points array."""
        d = self.disc
        sink = _StreamedCharges(d, self._projected.P @ d.charge_map)
        with single_blas_thread():   # idle OpenBLAS threads would spin beside ngspice
            self.backend.run(deck, vectors, consume=sink)
        t_spice = time.perf_counter() - t0
        t_sp, u_sp, current_sp, rest = sink.result()
        current_sp = -current_sp
        if rest:
            R, D = d.electrical_readouts()["current_A"]
            current_sp = np.r_[float(D[0] * wave(0.0)), current_sp]
        out = {"voltage_V": wave(t_s), "current_A": np.interp(t_s, t_sp, current_sp),
               "tip_displacement_m": self._projected.tip_from_inputs(t_sp, u_sp, t_s)}
        info = {"spice_time_s": t_spice, "spice_points": int(t_sp.size), "backend": self.backend.name,
                "beam_modes": int(self._projected.beam.omega.size), "streamed": True}
        return Solution.from_arrays(d, t_s, out, wave=wave, solver=f"ngspice-{self.backend.name}", info=info)

    def response(self, wave: Waveform, t_s: np.ndarray, outputs: list[str]) -> dict[str, np.ndarray]:
        """Named outputs (attributes of :class:`Solution`) on the times ``t_s`` [s], from rest."""
        need_fields = any(name not in ("voltage_V", "current_A", "tip_displacement_m") for name in outputs)
        sol = self.solve(wave, t_s, fields=need_fields)
        out = {name: np.asarray(getattr(sol, name)) for name in outputs}
        out["voltage_V"] = np.asarray(sol.voltage_V)
        return out

    def solve(self, wave: Waveform, t_s: np.ndarray, fields: bool | str = "auto",
              max_step_s: float | None = None) -> Solution:
        """Run ngspice then the beam; outputs on ``t_s`` (uniform grid from 0 expected)."""
        d = self.disc
        t_s = np.asarray(t_s, dtype=float)
        if fields == "auto":
            fields = d.cells * t_s.size <= AUTO_FIELDS_LIMIT
        duration = float(t_s[-1])
        # the output grid's own step (median: breakpoint rows added to a uniform grid, e.g.
        # 0.1 ms switching ramps, must not cap ngspice's step everywhere: at 1000 cells that
        # stored 10x the points, 13 GB); ngspice lands on the PWL breakpoints by itself.
        # 10 significant digits: a step like 9.999999999998899e-05 (np.diff of a grid) makes
        # ngspice 39 step over the PWL breakpoints, 1e-4 does not
        step = float(f"{float(np.median(np.diff(t_s))):.10g}")
        deck = transient_deck(d.circuit, wave, duration, step, self.options, max_step_s)
        mna = d.mna
        vectors = ["i(vdrive)"] + [f"v({n})" for n in mna.state_nodes]
        t0 = time.perf_counter()
        if not fields and self._projected is not None and not d.nonlinear_capacitors \
                and "consume" in inspect.signature(self.backend.run).parameters:
            return self._streamed(wave, t_s, deck, vectors, t0)
        res = self.backend.run(deck, vectors)
        t_spice = time.perf_counter() - t0
        t_sp = np.asarray(res.scale, dtype=float)
        keep = np.r_[True, np.diff(t_sp) > 0]
        t_sp = t_sp[keep]
        rest = int(t_sp[0] > 0)       # add the rest state at t = 0 (all capacitors at 0 V, uic)
        # one array for the state voltages, each ngspice vector freed once copied (memory)
        Vs = np.zeros((len(mna.state_nodes), t_sp.size + rest))
        for i, n in enumerate(mna.state_nodes):
            Vs[i, rest:] = np.asarray(res[f"v({n})"], dtype=float)[keep]
            res.vectors.pop(f"v({n})", None)
        current_sp = -np.asarray(res["i(vdrive)"], dtype=float)[keep]
        del res
        if rest:
            R, D = d.electrical_readouts()["current_A"]
            t_sp = np.r_[0.0, t_sp]
            current_sp = np.r_[float(D[0] * wave(0.0)), current_sp]
        V_sp = wave(t_sp)

        def on_output(y: np.ndarray) -> np.ndarray:
            return np.vstack([np.interp(t_s, t_sp, row) for row in np.atleast_2d(y)])

        out = {"voltage_V": wave(t_s), "current_A": on_output(current_sp)[0]}
        q_sp = _cell_charges(d, Vs)   # Q(v) of each strain capacitor (non-linear ones included)
        if not fields:
            del Vs
            if self._projected is not None:
                out["tip_displacement_m"] = self._projected.tip(t_sp, q_sp, t_s)
                info = {"spice_time_s": t_spice, "spice_points": int(t_sp.size), "backend": self.backend.name,
                        "beam_modes": int(self._projected.beam.omega.size)}
                return Solution.from_arrays(d, t_s, out, wave=wave, solver=f"ngspice-{self.backend.name}", info=info)
        self._build_full()
        # beam: exact modal response to q linear between ngspice's points
        grid = np.unique(np.r_[t_sp, t_s])
        q_grid = np.empty((q_sp.shape[0], grid.size))
        for k in range(q_sp.shape[0]):
            q_grid[k] = np.interp(grid, t_sp, q_sp[k])
        if not fields:
            del q_sp
        names, finish = deflection_readout_plan(d, ["tip_displacement_m"] + (["v_m", "vdot_m_s"] if fields else []))
        lagged = fields and d.strain_lag_s is not None   # kappa_a is a state of the lag block
        Cs = [self._mech.readout(self._mech_readouts[n].block, self._mech_readouts[n].R)
              for n in names + (["kappa_1_m"] if lagged else [])]
        # ngspice's charges are never linear over many points: the per-step recursion
        Y = self._mech.simulate(grid, q_grid, np.vstack(Cs), method="recursive")[:, np.searchsorted(grid, t_s)]
        del q_grid
        rows = np.cumsum([0] + [c.shape[0] for c in Cs])
        if lagged:
            kappa_lagged, Y = Y[rows[-2]:], Y[:rows[-2]]
        mech = finish({n: Y[a:b] for n, a, b in zip(names, rows[:-1], rows[1:])})
        out["tip_displacement_m"] = mech["tip_displacement_m"][0]
        if fields:
            out["v_m"], out["vdot_m_s"] = mech["v_m"], mech["vdot_m_s"]
            out["state_V"] = on_output(Vs)
            ro = d.electrical_readouts()
            for name in ("u_V", "i_A"):
                R, D = ro[name]
                out[name] = on_output(R @ Vs + D[:, None] * V_sp[None, :])
            out["q_C"] = on_output(q_sp)
            out["kappa_1_m"] = kappa_lagged if lagged else d.curvature_per_charge * out["q_C"]
        info = {"spice_time_s": t_spice, "spice_points": int(t_sp.size), "backend": self.backend.name}
        return Solution.from_arrays(d, t_s, out, wave=wave, solver=f"ngspice-{self.backend.name}", info=info)
