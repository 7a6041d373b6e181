"""Shared pieces of the SPICE backends: the result type, deck and vector checks, error scanning.

Nothing here talks to ngspice; :mod:`pyactuator.spice.pyspice_backend` and
:mod:`pyactuator.spice.subprocess_backend` do.
"""

from __future__ import annotations

import re
from typing import Iterable, Mapping, Sequence

import numpy as np

from pyactuator.errors import ParameterError, SimulationError

__all__ = [
    "SpiceBackend",
    "SpiceResult",
    "prepare_deck",
    "normalize_vectors",
    "find_error_lines",
    "simulation_error",
]

#: Analyses a deck may contain, and the name of the scale vector ngspice gives each.
SCALE_NAMES = {"tran": "time", "ac": "frequency"}

#: ``v(node)`` or ``i(vsource)``: the vector names both backends understand.
_VECTOR_RE = re.compile(r"^[vi]\([^\s(),]+\)$")
_ANALYSIS_RE = re.compile(r"^\s*\.(tran|ac)\b", re.IGNORECASE)
_OTHER_ANALYSIS_RE = re.compile(r"^\s*\.(op|dc|noise|disto|pz|sens|tf|sp|pss)\b", re.IGNORECASE)
_CONTROL_RE = re.compile(r"^\s*\.(control|endc)\b", re.IGNORECASE)
_END_RE = re.compile(r"^\s*\.end\s*$", re.IGNORECASE)

# ngspice output lines that mean the simulation failed.  Everything else (``Note: ...``,
# ``Warning: ...``, "Using SPARSE 1.3 as Direct Linear Solver", "dc value used for op instead of
# transient time=0 value", gmin/source stepping chatter, and a recovered "singular matrix"
# warning) is informational: ngspice 39 recovers from those and produces valid data.
_FATAL_PATTERNS = (
    # "Error on line 4 or its substitute:", "Error: circuit not parsed.", ...
    re.compile(r"^\s*error\b", re.IGNORECASE),
    re.compile(r"simulation\(s\) aborted", re.IGNORECASE),
    re.compile(r"timestep too small", re.IGNORECASE),
    re.compile(r"simulation interrupted due to error", re.IGNORECASE),
    re.compile(r"could not find a valid modelname", re.IGNORECASE),
    re.compile(r"\bfatal\b", re.IGNORECASE),
    re.compile(r"checkvalid", re.IGNORECASE),  # "vector v(x) is not available or has zero length"
    re.compile(r"no such vector", re.IGNORECASE),
)


class SpiceResult:
    """Vectors of one ngspice analysis.

    Attributes:
        scale: float array, the time points in s (transient) or the frequencies in Hz (AC),
            exactly as ngspice produced them (no interpolation).
        scale_name: ``"time"`` or ``"frequency"``.
        vectors: dict from each requested name (as given) to its array: float for a transient,
            complex for an AC analysis; voltages in V, currents in A.  ``i(vsrc)`` is ngspice's
            branch current, flowing into the source's positive terminal.
        log: ngspice's output lines of this run (notes and warnings), for diagnostics.

    ``result[name]`` looks a vector up, exactly or else case-insensitively; a missing name raises
    ``KeyError``.
    """

    __slots__ = ("scale", "scale_name", "vectors", "log")

    def __init__(
        self,
        scale: np.ndarray,
        scale_name: str,
        vectors: Mapping[str, np.ndarray],
        log: Sequence[str] = (),
    ) -> None:
        self.scale = np.asarray(scale, dtype=float)
        self.scale_name = scale_name
        self.vectors = dict(vectors)
        self.log = tuple(log)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.vectors[name]
        except KeyError:
            wanted = name.strip().lower()
            for key, value in self.vectors.items():
                if key.lower() == wanted:
                    return value
            raise KeyError(f"no vector {name!r}; have {sorted(self.vectors)}") from None

    def __contains__(self, name: object) -> bool:
        if not isinstance(name, str):
            return False
        return name in self.vectors or name.strip().lower() in {k.lower() for k in self.vectors}

    def keys(self):
        """The vector names, as requested."""
        return self.vectors.keys()

    def __len__(self) -> int:
        return len(self.scale)

    def __repr__(self) -> str:
        return (
            f"SpiceResult({self.scale_name}: {len(self.scale)} points, "
            f"vectors={list(self.vectors)})"
        )


class SpiceBackend:
    """Interface of a SPICE backend: ``run(deck, vectors) -> SpiceResult``.

    Subclasses set :attr:`name` and implement :meth:`run`.
    """

    #: Name under which :func:`pyactuator.spice.get_backend` knows the backend.
    name = "abstract"

    def run(self, deck: str, vectors: Iterable[str]) -> SpiceResult:
        """Simulate ``deck`` and return the requested vectors.

        Args:
            deck: complete netlist: title line, elements, ``.options``, one ``.tran ... uic`` or
                ``.ac ...`` line and ``.end``; no ``.control`` block.
            vectors: names such as ``"v(c0)"`` or ``"i(vdrive)"`` (case-insensitive).

        Raises:
            ParameterError: the deck or a vector name is malformed.
            SimulationError: ngspice reported an error (its message is included).
            NgspiceNotFoundError: ngspice is not installed.
        """
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def prepare_deck(deck: str) -> tuple[list[str], str]:
    """Check a deck and split it for the backends.

    Returns:
        ``(lines, analysis)``: the deck's lines without the final ``.end`` (and without trailing
        blank lines), and ``"tran"`` or ``"ac"``.

    Raises:
        ParameterError: empty deck, a ``.control`` block, no or several analysis lines, or an
            analysis other than ``.tran`` / ``.ac``.
    """
    if not isinstance(deck, str) or not deck.strip():
        raise ParameterError("deck: must be a non-empty netlist string")
    lines = deck.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    end_index = None
    for index, line in enumerate(lines):
        if _END_RE.match(line):
            end_index = index
            break
    if end_index is not None:
        lines = lines[:end_index]  # ngspice ignores everything after .end
    body = lines[1:]  # line 0 is the title, whatever it says
    if any(_CONTROL_RE.match(line) for line in body):
        raise ParameterError("deck: must not contain a .control block; the backend adds its own")
    analyses = [m.group(1).lower() for m in map(_ANALYSIS_RE.match, body) if m]
    others = [line.strip() for line in body if _OTHER_ANALYSIS_RE.match(line)]
    if others:
        raise ParameterError(f"deck: unsupported analysis {others[0]!r}; allowed: .tran, .ac")
    if len(analyses) != 1:
        raise ParameterError(
            f"deck: needs exactly one analysis line (.tran or .ac), found {len(analyses)}"
        )
    return lines, analyses[0]


def save_lines(names: list[str], per_line: int = 100) -> list[str]:
    """``.save`` lines for the requested vectors, so that ngspice stores only those.

    Without them ngspice keeps every node voltage and branch current of the run in memory
    (for a 1000-cell ladder, three times the requested data).
    """
    return [".save " + " ".join(names[k:k + per_line]) for k in range(0, len(names), per_line)]


def normalize_vectors(vectors: Iterable[str]) -> list[str]:
    """Check the requested vector names; returns them stripped, in order, without duplicates.

    Raises:
        ParameterError: no names, or a name that is not ``v(node)`` / ``i(vsource)``.
    """
    if isinstance(vectors, str):
        vectors = [vectors]
    names: list[str] = []
    seen: set[str] = set()
    for name in vectors:
        if not isinstance(name, str) or not _VECTOR_RE.match(name.strip().lower()):
            raise ParameterError(
                f"vectors: invalid name {name!r}; allowed: 'v(node)' or 'i(vsource)'"
            )
        name = name.strip()
        if name.lower() not in seen:
            seen.add(name.lower())
            names.append(name)
    if not names:
        raise ParameterError("vectors: need at least one name such as 'v(c0)'")
    return names


def find_error_lines(lines: Iterable[str]) -> list[str]:
    """Return the lines of ngspice output that report a failure (see ``_FATAL_PATTERNS``)."""
    return [line.strip() for line in lines if any(p.search(line) for p in _FATAL_PATTERNS)]


def clean_output(lines: Iterable[str]) -> list[str]:
    """Drop blank lines and progress chatter ("Reference value : ...") from ngspice output."""
    kept = []
    for line in lines:
        line = line.rstrip()
        if not line.strip() or line.lstrip().startswith("Reference value"):
            continue
        kept.append(line)
    return kept


def simulation_error(
    summary: str, output: Sequence[str], error_lines: Sequence[str] = (), tail: int = 20
) -> SimulationError:
    """Build a :class:`SimulationError` quoting ngspice: its error lines and last output lines."""
    parts = [summary]
    if error_lines:
        parts.append("ngspice reported:\n  " + "\n  ".join(dict.fromkeys(error_lines)))
    last = list(output)[-tail:]
    if last:
        parts.append(f"last {len(last)} lines of ngspice output:\n  " + "\n  ".join(last))
    return SimulationError("\n".join(parts))
