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

import time

import numpy as np

from pyactuator.model.actuator import Discretisation
from pyactuator.model.waveforms import Waveform
from pyactuator.solvers.modal import diagonalise_cascade
from pyactuator.solvers.native import (
    AUTO_FIELDS_LIMIT,
    deflection_readout_plan,
    mechanical_blocks,
)
from pyactuator.solvers.solution import Solution
from pyactuator.solvers.threads import single_blas_thread
from pyactuator.spice.netlist import DEFAULT_OPTIONS, transient_deck

__all__ = ["CoSimulation"]


class CoSimulation:
    """ngspice electrochemistry + exact modal beam for one discretisation."""

    def __init__(self, disc: Discretisation, backend: str = "pyspice", options: str = DEFAULT_OPTIONS):
        from pyactuator.spice import get_backend

        self.disc = disc
        self.backend = get_backend(backend) if isinstance(backend, str) else backend
        self.options = options
        with single_blas_thread():
            blocks, self._mech_readouts = mechanical_blocks(disc, source=None, first=0)
            self._mech = diagonalise_cascade(blocks)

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
        # 10 significant digits: a step like 9.999999999998899e-05 (np.diff of a grid, or of a
        # breakpoint row next to a grid row) makes ngspice 39 step over the PWL breakpoints,
        # 1e-4 does not
        step = float(f"{float(np.min(np.diff(t_s))):.10g}")
        deck = transient_deck(d.circuit, wave, duration, step, self.options, max_step_s)
        mna = d.mna
        vectors = ["i(vdrive)"] + [f"v({n})" for n in mna.state_nodes]
        t0 = time.perf_counter()
        res = self.backend.run(deck, vectors)
        t_spice = time.perf_counter() - t0
        t_sp = np.asarray(res.scale, dtype=float)
        keep = np.r_[True, np.diff(t_sp) > 0]
        t_sp = t_sp[keep]
        Vs = np.vstack([np.asarray(res[f"v({n})"], dtype=float)[keep] for n in mna.state_nodes])
        current_sp = -np.asarray(res["i(vdrive)"], dtype=float)[keep]
        if t_sp[0] > 0:  # the rest state at t = 0 (all capacitors at 0 V, uic)
            R, D = d.electrical_readouts()["current_A"]
            t_sp = np.r_[0.0, t_sp]
            Vs = np.hstack([np.zeros((Vs.shape[0], 1)), Vs])
            current_sp = np.r_[float(D[0] * wave(0.0)), current_sp]
        V_sp = wave(t_sp)

        def on_output(y: np.ndarray) -> np.ndarray:
            return np.vstack([np.interp(t_s, t_sp, row) for row in np.atleast_2d(y)])

        out = {"voltage_V": wave(t_s), "current_A": on_output(current_sp)[0]}
        q_sp = d.cell_charges(Vs)   # Q(v) of each strain capacitor (non-linear ones included)
        # beam: exact modal response to q linear between ngspice's points
        grid = np.unique(np.r_[t_sp, t_s])
        q_grid = np.vstack([np.interp(grid, t_sp, row) for row in q_sp])
        names, finish = deflection_readout_plan(d, ["tip_displacement_m"] + (["v_m", "vdot_m_s"] if fields else []))
        lagged = fields and d.strain_lag_s is not None   # kappa_a is a state of the lag block
        Cs = [self._mech.readout(self._mech_readouts[n].block, self._mech_readouts[n].R)
              for n in names + (["kappa_1_m"] if lagged else [])]
        Y = self._mech.simulate(grid, q_grid, np.vstack(Cs))[:, np.searchsorted(grid, t_s)]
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
