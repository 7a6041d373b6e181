"""The result of a simulation, shared by both solver paths (co-simulation and native).

A :class:`Solution` holds the time grid, the drive, the clamp current and the tip
displacement, and, when computed, the fields along the actuator:

============================  =======  ================================================
attribute                     shape    meaning
============================  =======  ================================================
``t_s``                       (T,)     time [s]
``voltage_V``                 (T,)     drive at the clamp [V]
``current_A``                 (T,)     current into the actuator at the clamp [A]
``tip_displacement_m``        (T,)     v(L, t) [m]
``x_cells_m``                 (N,)     cell (rail node) positions [m]
``x_nodes_m``                 (M+1,)   beam node positions [m]
``u_V``                       (N, T)   electrode voltage at each cell u(x, t) [V]
``i_A``                       (N, T)   current along the electrode into cell k i(x, t) [A]
``q_C``                       (N, T)   cell charge q(x, t) [C]
``v_m``                       (M+1, T) transverse displacement v(x, t) at the beam nodes [m]
``kappa_1_m``                 (N, T)   active (free) curvature of each cell [1/m]
``vdot_m_s``                  (M+1, T) transverse velocity dv/dt at the beam nodes [m/s]
``state_V``                   (S, T)   voltage of every capacitor node (``disc.mna.state_nodes``) [V]
``psi_rad``, ``M_N_m``        (M+1, T) slope and bending moment at the beam nodes (derived from v and kappa)
``F_N``                       (M, T)   shear force at the beam segment centres (derived)
============================  =======  ================================================

N is the number of electrochemical cells, M that of beam segments (M = N up to 208 cells by
default, :func:`pyactuator.model.beam.default_beam_segments`; a one-cell run keeps only the
clamp and tip, M = 1 here).  The beam fields live on the beam's own nodes, the electrical ones
on the cells.

It writes the result CSV of docs/formats.md (:meth:`to_csv`) and a lossless ``.npz``
with every field (:meth:`save` / :meth:`load`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from pyactuator.atomic import atomic_path
from pyactuator.errors import ParameterError
from pyactuator.io.csvout import write_signal_csv
from pyactuator.io.jsonout import jsonable

__all__ = ["Solution", "write_signal_csv"]

_FIELDS = ("u_V", "i_A", "q_C", "v_m", "kappa_1_m", "vdot_m_s", "state_V")


@dataclass
class Solution:
    """Simulated signals and fields of one run; see the module docstring for the names."""

    t_s: np.ndarray
    voltage_V: np.ndarray
    current_A: np.ndarray
    tip_displacement_m: np.ndarray
    x_cells_m: np.ndarray
    x_nodes_m: np.ndarray
    u_V: np.ndarray | None = None
    i_A: np.ndarray | None = None
    q_C: np.ndarray | None = None
    v_m: np.ndarray | None = None
    kappa_1_m: np.ndarray | None = None
    vdot_m_s: np.ndarray | None = None
    state_V: np.ndarray | None = None
    bending_stiffness_N_m2: float = float("nan")
    solver: str = ""
    meta: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    #: The discretisation that produced this solution (not saved to files).
    disc: Any = field(default=None, repr=False, compare=False)

    @classmethod
    def from_arrays(cls, disc, t_s: np.ndarray, out: dict, wave=None, solver: str = "",
                    info: dict | None = None) -> "Solution":
        """Build from a solver's named outputs (rows as in the table above)."""
        m = disc.model
        meta = {
            "parameters": m.params.name,
            "cells": disc.cells,
            "layout": disc.circuit.layout,
            "coupling": m.coupling,
            "effects": ",".join(m.effect_names) or "none",
            "solver": solver,
        }
        if wave is not None:
            meta["drive"] = wave.describe()
        v_m, vdot = out.get("v_m"), out.get("vdot_m_s")
        x_nodes = disc.beam.x_nodes_m
        if disc.beam.cells == disc.cells or disc.cells == 1:
            x_nodes = np.arange(disc.cells + 1) * disc.circuit.dx_m
        if v_m is not None and disc.cells == 1:  # 1-cell circuit on a 2-segment beam
            v_m = v_m[[0, -1]]
            vdot = None if vdot is None else vdot[[0, -1]]
        return cls(
            t_s=np.asarray(t_s, dtype=float),
            voltage_V=np.asarray(out["voltage_V"], dtype=float),
            current_A=np.asarray(out["current_A"]).reshape(-1),
            tip_displacement_m=np.asarray(out["tip_displacement_m"]).reshape(-1),
            x_cells_m=disc.circuit.x_cells_m,
            x_nodes_m=x_nodes,
            u_V=out.get("u_V"), i_A=out.get("i_A"), q_C=out.get("q_C"), v_m=v_m,
            kappa_1_m=out.get("kappa_1_m"), vdot_m_s=vdot, state_V=out.get("state_V"),
            bending_stiffness_N_m2=disc.beam.bending_stiffness_N_m2,
            solver=solver, meta=meta, info=dict(info or {}), disc=disc,
        )

    # ------------------------------------------------------------------ derived fields
    @property
    def has_fields(self) -> bool:
        """True when the fields along the actuator were computed."""
        return self.v_m is not None

    def _need(self, name: str) -> np.ndarray:
        arr = getattr(self, name)
        if arr is None:
            raise ParameterError(f"field {name} was not computed; solve with fields=True")
        return arr

    @property
    def dx_m(self) -> float:
        """Beam node spacing [m] (the cell length when M = N)."""
        return float(self.x_nodes_m[1] - self.x_nodes_m[0])

    @property
    def psi_rad(self) -> np.ndarray:
        """Slope psi(x, t) at the beam nodes [rad] (central differences; 0 at the clamp)."""
        v, h = self._need("v_m"), self.dx_m
        psi = np.empty_like(v)
        psi[0] = 0.0
        psi[1:-1] = (v[2:] - v[:-2]) / (2 * h)
        psi[-1] = (3 * v[-1] - 4 * v[-2] + v[-3]) / (2 * h) if v.shape[0] > 2 else (v[-1] - v[-2]) / h
        return psi

    @property
    def curvature_1_m(self) -> np.ndarray:
        """Curvature at the beam nodes 0 .. M [1/m] (ghost node at the clamp; 0 at the tip)."""
        v, h = self._need("v_m"), self.dx_m
        k = np.zeros_like(v)
        k[0] = 2 * v[1] / h**2
        k[1:-1] = (v[2:] - 2 * v[1:-1] + v[:-2]) / h**2
        return k

    @property
    def M_N_m(self) -> np.ndarray:
        """Bending moment M = E I (kappa - kappa_a) at the beam nodes [N m]; 0 at the tip.

        kappa_a at a node is the mean of its two cells (M = N), else the hat-weighted mean of the
        cells' curvature (:func:`pyactuator.model.beam.hat_curvature_map`), as the beam takes it."""
        ka = self._need("kappa_1_m")
        ka_nodes = np.zeros_like(self._need("v_m"))
        n_seg = ka_nodes.shape[0] - 1
        if n_seg == ka.shape[0]:
            ka_nodes[0] = ka[0]
            ka_nodes[1:-1] = 0.5 * (ka[:-1] + ka[1:]) if ka.shape[0] > 1 else ka[0]
        else:
            from pyactuator.model.beam import hat_curvature_map

            ka_nodes[:-1] = np.tensordot(hat_curvature_map(ka.shape[0], n_seg), ka, axes=1)
        M = self.bending_stiffness_N_m2 * (self.curvature_1_m - ka_nodes)
        M[-1] = 0.0
        return M

    @property
    def F_N(self) -> np.ndarray:
        """Shear force F = -dM/dx at the beam segment centres [N] (eq. 2.9)."""
        M = self.M_N_m
        return -(M[1:] - M[:-1]) / self.dx_m

    def displacement_at(self, x_m: float) -> np.ndarray:
        """v(x, t) [m] at ``x_m`` metres from the clamp (linear between beam nodes)."""
        v = self._need("v_m")
        L = self.x_nodes_m[-1]
        if not (0 <= x_m <= L * (1 + 1e-12)):
            raise ParameterError(f"x = {float(x_m):.6g} m is outside the beam [0, {float(L):.6g}] m "
                                 "(the sample length)")
        j = min(int(np.searchsorted(self.x_nodes_m, x_m, side="right")) - 1, v.shape[0] - 2)
        w = (x_m - self.x_nodes_m[j]) / (self.x_nodes_m[j + 1] - self.x_nodes_m[j])
        return (1 - w) * v[j] + w * v[j + 1]

    def charge_C(self) -> np.ndarray:
        """Charge delivered at the clamp, the running integral of the clamp current [C]."""
        from scipy.integrate import cumulative_trapezoid

        return cumulative_trapezoid(self.current_A, self.t_s, initial=0.0)

    # ------------------------------------------------------------------ I/O
    def to_csv(self, path: str | Path, displacement_at_m: Sequence[float] = ()) -> Path:
        """Write the result CSV of docs/formats.md (with ``displacement_m@X`` columns)."""
        cols = {
            "time_s": self.t_s,
            "voltage_V": self.voltage_V,
            "current_A": self.current_A,
            "tip_displacement_m": self.tip_displacement_m,
        }
        for x in displacement_at_m:
            cols[f"displacement_m@{float(x):.6g}"] = self.displacement_at(float(x))
        return write_signal_csv(path, cols, self.meta)

    def save(self, path: str | Path) -> Path:
        """Lossless ``.npz`` with every array and the metadata, written atomically."""
        p = Path(path)
        arrays = {k: getattr(self, k) for k in ("t_s", "voltage_V", "current_A", "tip_displacement_m",
                                                  "x_cells_m", "x_nodes_m")}
        arrays.update({k: getattr(self, k) for k in _FIELDS if getattr(self, k) is not None})
        header = {"solver": self.solver, "meta": self.meta, "info": _scalar_info(self.info),
                  "bending_stiffness_N_m2": self.bending_stiffness_N_m2}
        with atomic_path(p) as tmp:
            np.savez_compressed(tmp, __header__=np.array(json.dumps(header)), **arrays)
        return p

    @classmethod
    def load(cls, path: str | Path) -> "Solution":
        """Read a file written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as z:
            header = json.loads(str(z["__header__"]))
            arrays = {k: z[k] for k in z.files if k != "__header__"}
        return cls(**arrays, solver=header["solver"], meta=header["meta"], info=header["info"],
                   bending_stiffness_N_m2=header["bending_stiffness_N_m2"])


def _scalar_info(info: dict) -> dict:
    """The entries of ``info`` that are single numbers, strings or None, JSON-ready (inf, NaN -> None)."""
    return jsonable({k: v for k, v in info.items()
                     if v is None or isinstance(v, (str, bool, int, float, np.bool_, np.integer, np.floating))})
