"""SPICE netlists of the ladder (:mod:`pyactuator.model.circuit`) for ngspice.

:func:`transient_deck` and :func:`ac_deck` return the plain deck (elements, options, one
analysis, ``.end``) that the backends run; :func:`standalone_netlist` adds a ``.control``
block so that ``ngspice -b FILE.cir`` runs it alone and writes the clamp current and every
cell's charge to ``FILE.out.txt`` (columns: time, value pairs as ngspice's ``wrdata`` writes).
"""

from __future__ import annotations

from pyactuator.model.circuit import CLAMP, GROUND, Circuit
from pyactuator.model.waveforms import Waveform

__all__ = [
    "DEFAULT_OPTIONS",
    "element_lines",
    "transient_deck",
    "ac_deck",
    "standalone_netlist",
    "charge_expressions",
    "CLAMP_CURRENT",
]

#: Tolerances tight enough for the 0.1 % cross-checks against the native solver.
DEFAULT_OPTIONS = "reltol=1e-6 abstol=1e-15 vntol=1e-9 chgtol=1e-18"
#: ngspice expression of the current into the actuator at the clamp [A].
CLAMP_CURRENT = "-i(vdrive)"


def _num(x: float) -> str:
    return repr(float(x))


def element_lines(ckt: Circuit) -> list[str]:
    """The circuit's passive elements, one SPICE line each (no source, no analysis)."""
    lines = [f"{r.name} {r.n1} {r.n2} {_num(r.R_ohm)}" for r in ckt.resistors]
    lines += [c.spice_line() for c in ckt.capacitors]
    return lines


def charge_expressions(ckt: Circuit) -> list[str]:
    """ngspice vector expression of each cell's charge q_k [C] (strain capacitors only)."""
    out = []
    for k in range(ckt.cells):
        terms = [_charge_expression(c) for c in ckt.capacitors if c.cell == k and c.strain]
        out.append(" + ".join(terms) if terms else "0")
    return out


def _charge_expression(c) -> str:
    """ngspice expression of a capacitor's charge Q(v) (see ``Capacitor.charge_C_at``)."""
    v = f"v({c.node})"
    if c.is_linear:
        return f"{_num(c.C_F)}*{v}"
    poly = ""
    for k in range(len(c.voltage_coefficients), 0, -1):
        a = c.voltage_coefficients[k - 1] / (k + 1)
        poly = f"({_num(a)}{(' + ' + poly) if poly else ''})*{v}"
    return f"{_num(c.C_F)}*(1 + {poly})*{v}"


def _header(ckt: Circuit, extra: str) -> list[str]:
    return [f"* pyactuator ladder: {ckt.title}{extra}"]


def transient_deck(ckt: Circuit, wave: Waveform, duration_s: float, step_s: float,
                   options: str = DEFAULT_OPTIONS, max_step_s: float | None = None) -> str:
    """Transient deck from rest (``uic``, all capacitors at 0 V) over [0, duration_s].

    ``step_s`` is the print step; the internal step is capped at ``max_step_s``
    (default ``step_s``) so that no output interval is skipped.
    """
    tmax = step_s if max_step_s is None else max_step_s
    lines = _header(ckt, f", {wave.describe()}")
    lines.append(f"Vdrive {CLAMP} {GROUND} {wave.spice_source(duration_s)}")
    lines += element_lines(ckt)
    lines.append(f".options {options}")
    lines.append(f".tran {_num(step_s)} {_num(duration_s)} 0 {_num(tmax)} uic")
    lines.append(".end")
    return "\n".join(lines) + "\n"


def ac_deck(ckt: Circuit, f_start_Hz: float, f_stop_Hz: float, points_per_decade: int = 10,
            options: str = DEFAULT_OPTIONS) -> str:
    """Small-signal AC deck with a 1 V source at the clamp; Z_in = 1 / i(clamp)."""
    lines = _header(ckt, ", AC")
    lines.append(f"Vdrive {CLAMP} {GROUND} DC 0 AC 1")
    lines += element_lines(ckt)
    lines.append(f".options {options}")
    lines.append(f".ac dec {int(points_per_decade)} {_num(f_start_Hz)} {_num(f_stop_Hz)}")
    lines.append(".end")
    return "\n".join(lines) + "\n"


def standalone_netlist(ckt: Circuit, wave: Waveform, duration_s: float, step_s: float,
                       output_name: str = "pyactuator.out.txt", options: str = DEFAULT_OPTIONS) -> str:
    """Self-contained netlist for ``ngspice -b``: transient + ``.control`` block.

    The control block runs the analysis, defines ``i_clamp`` (current into the actuator
    [A]) and ``q0 .. q{N-1}`` (cell charges [C]), and writes them with ``wrdata`` to
    ``output_name`` (in ngspice's working directory).
    """
    deck = transient_deck(ckt, wave, duration_s, step_s, options).rstrip("\n").split("\n")
    assert deck[-1] == ".end"
    charges = charge_expressions(ckt)
    node_doc = [
        "* Nodes: clamp = driven terminal (x = 0); n<k> = electrode rail of cell k;",
        "*        m<k> = after the electrode's through-thickness resistance; c<k> = C<k> top.",
        f"* Cells: {ckt.cells} of {ckt.dx_m:.6g} m, layout {ckt.layout}.",
    ]
    ctrl = [".control", "set wr_singlescale", "set wr_vecnames", "option numdgt=15", "run",
            f"let i_clamp = {CLAMP_CURRENT}"]
    ctrl += [f"let q{k} = {expr}" for k, expr in enumerate(charges)]
    names = " ".join(["i_clamp"] + [f"q{k}" for k in range(ckt.cells)])
    ctrl += [f"wrdata {output_name} {names}", "quit", ".endc"]
    return "\n".join(deck[:1] + node_doc + deck[1:-1] + ctrl + [".end", ""]) + "\n"
