"""SPICE netlists of the ladder (:mod:`pyactuator.model.circuit`) for ngspice.

:func:`transient_deck` and :func:`ac_deck` return the plain deck (elements, options, one
analysis, ``.end``) that the backends run; :func:`standalone_netlist` makes a deck that
``ngspice -b FILE.cir`` runs alone, in one of two dialects (:data:`DIALECTS`):

* ``"ngspice"`` (default): a ``.control`` block writes the clamp current and every cell's
  charge to ``FILE.out.txt`` (ngspice's ``wrdata``: a header of names, then time and values);
* ``"spice3"``: plain ``.tran`` and ``.print tran i(vdrive) v(c0) ...`` (no ``.control``, no
  ngspice extension), for any SPICE3-compatible simulator; the charges are ``C_k v(c_k)``
  (written as comments in the deck) and the clamp current is ``-i(vdrive)``.
  :func:`read_print_table` reads what ``ngspice -b`` prints for such a deck.

The library element (``.subckt NAME clamp ret tip``) is in :mod:`pyactuator.spice.library`.
"""

from __future__ import annotations

import re

import numpy as np

from pyactuator.errors import ParameterError
from pyactuator.model.circuit import CLAMP, GROUND, Circuit
from pyactuator.model.waveforms import Waveform

__all__ = [
    "DEFAULT_OPTIONS",
    "DIALECTS",
    "element_lines",
    "transient_deck",
    "ac_deck",
    "standalone_netlist",
    "charge_expressions",
    "read_print_table",
    "write_netlist",
    "CLAMP_CURRENT",
]

#: Dialects of :func:`standalone_netlist`: ngspice (``.control`` + ``wrdata``) or plain SPICE3.
DIALECTS = ("ngspice", "spice3")

#: Tolerances tight enough for the 0.1 % cross-checks against the native solver.
DEFAULT_OPTIONS = "reltol=1e-6 abstol=1e-15 vntol=1e-9 chgtol=1e-18"
#: ngspice expression of the current into the actuator at the clamp [A].
CLAMP_CURRENT = "-i(vdrive)"


def _num(x: float) -> str:
    return repr(float(x))


def element_lines(ckt: Circuit, ground: str = GROUND) -> list[str]:
    """The circuit's passive elements, one SPICE line each (no source, no analysis).

    ``ground``: the node written for the circuit's ground (the other electrode); a library
    element passes its ``ret`` pin.  Non-linear capacitors (behavioural ``C='...'``, an
    ngspice extension) need the default ground.
    """
    def node(n: str) -> str:
        return ground if n == GROUND else n

    lines = [f"{r.name} {node(r.n1)} {node(r.n2)} {_num(r.R_ohm)}" for r in ckt.resistors]
    for c in ckt.capacitors:
        if c.is_linear:
            lines.append(f"{c.name} {node(c.node)} {ground} {_num(c.C_F)} ic=0")
        elif ground == GROUND:
            lines.append(c.spice_line())
        else:
            raise ParameterError(f"capacitor {c.name}: a non-linear capacitor is written only against node 0")
    return lines


def check_dialect(dialect: str) -> str:
    """Return ``dialect`` if it is one of :data:`DIALECTS`, else raise ParameterError."""
    if dialect not in DIALECTS:
        raise ParameterError(f"dialect = {dialect!r}: unknown; allowed: {', '.join(DIALECTS)}")
    return dialect


def charge_expressions(ckt: Circuit) -> list[str]:
    """ngspice vector expression of each cell's charge q_k [C] (strain capacitors only)."""
    terms: list[list[str]] = [[] for _ in range(ckt.cells)]
    for c in ckt.capacitors:                  # one pass (a scan per cell was quadratic in N)
        if c.strain and 0 <= c.cell < ckt.cells:
            terms[c.cell].append(_charge_expression(c))
    return [" + ".join(t) if t else "0" for t in terms]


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
                       output_name: str = "pyactuator.out.txt", options: str = DEFAULT_OPTIONS,
                       dialect: str = "ngspice") -> str:
    """Self-contained netlist for ``ngspice -b`` (or another SPICE): transient from rest.

    ``dialect="ngspice"``: a ``.control`` block runs the analysis, defines ``i_clamp``
    (current into the actuator [A]) and ``q0 .. q{N-1}`` (cell charges [C]), and writes them
    with ``wrdata`` to ``output_name`` (in ngspice's working directory).
    ``dialect="spice3"``: ``.print tran i(vdrive) v(...)`` of every strain capacitor's node
    instead (no ``.control``; ``output_name`` unused); the charge of each cell is given as a
    comment line ``* q<k> = C*v(c<k>)``.  Non-linear capacitors (ngspice's behavioural
    ``C='...'``) are refused in the spice3 dialect.

    Raises:
        ParameterError: unknown dialect, or a non-linear circuit in the spice3 dialect.
    """
    check_dialect(dialect)
    if dialect == "spice3" and not ckt.is_linear:
        raise ParameterError("dialect spice3: the circuit has non-linear capacitors (behavioural C='...' is an "
                             "ngspice extension); use dialect ngspice")
    deck = transient_deck(ckt, wave, duration_s, step_s, options).rstrip("\n").split("\n")
    assert deck[-1] == ".end"
    charges = charge_expressions(ckt)
    node_doc = [
        "* Nodes: clamp = driven terminal (x = 0); n<k> = electrode rail of cell k;",
        "*        m<k> = after the electrode's through-thickness resistance; c<k> = C<k> top.",
        f"* Cells: {ckt.cells} of {ckt.dx_m:.6g} m, layout {ckt.layout}.",
    ]
    if dialect == "spice3":
        node_doc += ["* Dialect spice3: current into the actuator = -i(vdrive); cell charges [C]:"]
        node_doc += [f"* q{k} = {expr}" for k, expr in enumerate(charges)]
        nodes = list(dict.fromkeys(c.node for c in ckt.capacitors if c.strain))
        tail = _print_lines("tran", ["i(vdrive)"] + [f"v({n})" for n in nodes])
        return "\n".join(deck[:1] + node_doc + deck[1:-1] + tail + [".end", ""]) + "\n"
    ctrl = [".control", "set wr_singlescale", "set wr_vecnames", "option numdgt=15", "run",
            f"let i_clamp = {CLAMP_CURRENT}"]
    ctrl += [f"let q{k} = {expr}" for k, expr in enumerate(charges)]
    names = " ".join(["i_clamp"] + [f"q{k}" for k in range(ckt.cells)])
    ctrl += [f"wrdata {output_name} {names}", "quit", ".endc"]
    return "\n".join(deck[:1] + node_doc + deck[1:-1] + ctrl + [".end", ""]) + "\n"


def _print_lines(analysis: str, names: list[str], per_line: int = 8) -> list[str]:
    """``.print`` lines (SPICE3) of ``names``, continued with ``+`` every ``per_line`` names."""
    lines = [f".print {analysis} " + " ".join(names[:per_line])]
    lines += ["+ " + " ".join(names[k:k + per_line]) for k in range(per_line, len(names), per_line)]
    return lines


_PRINT_HEADER_RE = re.compile(r"^Index\s+(\S.*)$")
_PRINT_ROW_RE = re.compile(r"^(\d+)\s+(\S.*)$")


def read_print_table(text: str) -> dict[str, np.ndarray]:
    """Columns of the tables that ``ngspice -b`` prints for ``.print`` lines.

    ngspice prints a few columns per page (``Index  time  v(a) ...`` headers repeated); the
    pages are joined by the row index.  Returns ``{name: array}`` with the names in lower case
    as printed (``time``, ``v(c0)``; ``i(vdrive)`` is printed as ``vdrive#branch``).  The values
    have the printed precision (about 7 significant digits).

    Raises:
        ParameterError: no table in ``text``, or rows missing in some column.
    """
    columns: dict[str, dict[int, float]] = {}
    header: list[str] | None = None
    for line in text.splitlines():
        m = _PRINT_HEADER_RE.match(line.strip())
        if m:
            header = m.group(1).lower().split()
            for name in header:
                columns.setdefault(name, {})
            continue
        m = _PRINT_ROW_RE.match(line.strip())
        if header is None or not m:
            continue
        values = m.group(2).split()
        if len(values) != len(header):
            continue
        try:
            numbers = [float(v) for v in values]
        except ValueError:
            continue
        for name, value in zip(header, numbers):
            columns[name][int(m.group(1))] = value
    if not columns:
        raise ParameterError("print table: no 'Index time ...' table in the ngspice output")
    rows = sorted(columns.get("time", next(iter(columns.values()))))
    out = {}
    for name, col in columns.items():
        if sorted(col) != rows:
            raise ParameterError(f"print table: column {name!r} has {len(col)} rows, expected {len(rows)}")
        out[name] = np.array([col[i] for i in rows])
    return out


def write_netlist(path, text: str):
    """Write a deck or library ``text`` to ``path`` atomically (temporary file + ``os.replace``,
    :func:`pyactuator.atomic.write_text_atomic`); returns the path."""
    from pyactuator.atomic import write_text_atomic

    return write_text_atomic(path, text)
