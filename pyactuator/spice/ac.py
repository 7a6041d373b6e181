"""ngspice ``.ac`` analysis of the ladder: clamp current and capacitor node voltages per volt.

The deck is the one :mod:`pyactuator.spice.netlist` writes for the circuit (its
``element_lines``), driven by ``Vdrive clamp 0 DC 0 AC 1``, so every vector is a transfer
function per applied volt (complex, ``e^{j omega t}`` convention).  The clamp current is
``-i(vdrive)`` [A/V] (into the actuator).  Like the rest of :mod:`pyactuator.spice`, it knows
nothing about the beam: :func:`pyactuator.solvers.frequency.frequency_response` carries the
cell charges through the coupling and the beam.

Frequencies: one ``.ac dec ND F0 F1`` run when they are a logarithmic grid with a whole number
ND of points per decade (checked against the frequencies ngspice returns), otherwise one
``.ac lin 1 f f`` run per frequency (about 8 ms each with the ``subprocess`` backend, 0.6 ms
with ``pyspice``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from pyactuator.errors import ParameterError, SimulationError
from pyactuator.model.circuit import CLAMP, GROUND, Circuit
from pyactuator.spice.netlist import CLAMP_CURRENT, DEFAULT_OPTIONS, element_lines

__all__ = ["AcResult", "ac_analysis", "ac_sweep_deck", "decade_points"]

#: Relative agreement required between the requested frequencies and ngspice's decade sweep.
FREQUENCY_RTOL = 1e-9


@dataclass(frozen=True)
class AcResult:
    """Result of :func:`ac_analysis`: ``frequency_Hz`` (as requested), ``clamp_current_A``
    (complex current into the actuator per volt [A/V]), ``node_voltages_V`` (complex voltage
    per volt of each requested node), the number of ngspice ``runs`` and their wall ``time_s``."""

    frequency_Hz: np.ndarray
    clamp_current_A: np.ndarray
    node_voltages_V: dict
    runs: int
    time_s: float

    @property
    def impedance_ohm(self) -> np.ndarray:
        """V / I at the clamp [ohm]."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return 1.0 / self.clamp_current_A

    def state_voltages_V(self, nodes) -> np.ndarray:
        """(len(nodes), F) complex voltages per volt of ``nodes`` (e.g. ``mna.state_nodes``)."""
        return np.vstack([self.node_voltages_V[n] for n in nodes])


def ac_sweep_deck(ckt: Circuit, sweep: str, options: str = DEFAULT_OPTIONS) -> str:
    """The AC deck of ``ckt`` with a 1 V AC source at the clamp and the analysis line ``sweep``
    (e.g. ``".ac lin 1 10.0 10.0"``)."""
    lines = [f"* pyactuator ladder: {ckt.title}, AC",
             f"Vdrive {CLAMP} {GROUND} DC 0 AC 1"]
    lines += element_lines(ckt)
    lines += [f".options {options}", sweep, ".end"]
    return "\n".join(lines) + "\n"


def decade_points(frequency_Hz: np.ndarray) -> int | None:
    """ND when ``frequency_Hz`` is ``F0 10^(k / ND)``, k = 0, 1, ... (ND whole), else None."""
    f = np.asarray(frequency_Hz, dtype=float)
    if f.size < 2 or not np.all(f > 0) or not np.all(np.diff(f) > 0):
        return None
    nd = (f.size - 1) / math.log10(f[-1] / f[0])
    if abs(nd - round(nd)) > 1e-6 or round(nd) < 1:
        return None
    nd = int(round(nd))
    grid = f[0] * 10.0 ** (np.arange(f.size) / nd)
    return nd if np.allclose(grid, f, rtol=1e-10, atol=0) else None


def _check(f: np.ndarray) -> np.ndarray:
    f = np.atleast_1d(np.asarray(f, dtype=float))
    if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)) or not np.all(f > 0):
        raise ParameterError("frequency_Hz: ngspice's .ac needs a non-empty 1-D array of finite frequencies "
                             "> 0 Hz (the DC limit is the native solver's)")
    return f


def ac_analysis(ckt: Circuit, frequency_Hz, nodes=None, backend="subprocess",
                options: str = DEFAULT_OPTIONS) -> AcResult:
    """Run ngspice's ``.ac`` analysis of ``ckt`` at ``frequency_Hz`` [Hz] (> 0).

    ``nodes``: node names whose voltage to return (default: every capacitor node, which is what the
    cell charges need); ``backend``: ``subprocess`` / ``pyspice`` or a backend object
    (:func:`pyactuator.spice.get_backend`).  Raises SimulationError when ngspice fails or returns
    other frequencies than requested.
    """
    from pyactuator.spice import get_backend

    f = _check(frequency_Hz)
    if nodes is None:
        nodes = list(dict.fromkeys(c.node for c in ckt.capacitors))
    nodes = list(nodes)
    runner = get_backend(backend) if isinstance(backend, str) else backend
    vectors = ["i(vdrive)"] + [f"v({n})" for n in nodes]
    t0 = time.perf_counter()
    nd = decade_points(f)
    results = []
    if nd is not None:
        res = runner.run(ac_sweep_deck(ckt, f".ac dec {nd} {float(f[0])!r} {float(f[-1])!r}", options), vectors)
        if res.scale.shape == f.shape and np.allclose(res.scale, f, rtol=FREQUENCY_RTOL, atol=0):
            results = [res]
    if not results:     # one single-frequency run per frequency
        results = [runner.run(ac_sweep_deck(ckt, f".ac lin 1 {float(fk)!r} {float(fk)!r}", options), vectors)
                   for fk in f]
        got = np.concatenate([r.scale for r in results])
        if got.shape != f.shape or not np.allclose(got, f, rtol=FREQUENCY_RTOL, atol=0):
            raise SimulationError(f"ngspice .ac returned {got.size} frequencies, not the {f.size} requested")
    elapsed = time.perf_counter() - t0

    def joined(name: str) -> np.ndarray:
        return np.concatenate([np.asarray(r[name], dtype=complex) for r in results])

    sign = -1.0 if CLAMP_CURRENT.startswith("-") else 1.0
    return AcResult(f, sign * joined("i(vdrive)"), {n: joined(f"v({n})") for n in nodes}, len(results), elapsed)
