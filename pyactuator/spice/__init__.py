"""SPICE backends: run a complete ngspice deck and get vectors back as numpy arrays.

>>> backend = get_backend("pyspice")          # or "subprocess"
>>> res = backend.run(deck, vectors=["i(vdrive)", "v(c0)"])
>>> res.scale, res.scale_name, res["v(c0)"]

Both backends run the same ngspice and return the same numbers for the same deck:

* ``"pyspice"`` (:class:`PySpiceBackend`): the ngspice shared library in this process, through
  PySpice; about a millisecond of overhead per run, meant for fits with many runs.
* ``"subprocess"`` (:class:`SubprocessBackend`): ``ngspice -b`` in a fresh process per run;
  slower (process start-up, tens of ms), fully isolated.

Importing this package does not import PySpice or load ngspice; creating a backend does.

Decks are written by :mod:`pyactuator.spice.netlist` (closed decks, ``ngspice`` and ``spice3``
dialects) and :mod:`pyactuator.spice.library` (the actuator as ``.subckt NAME clamp ret tip``,
V(tip) = tip displacement, 1 V = 1 um); see docs/netlist.md.
"""

from __future__ import annotations

import inspect

from pyactuator.errors import ParameterError
from pyactuator.spice.common import SpiceBackend, SpiceResult
from pyactuator.spice.pyspice_backend import PySpiceBackend
from pyactuator.spice.subprocess_backend import SubprocessBackend

__all__ = [
    "BACKENDS",
    "PySpiceBackend",
    "SpiceBackend",
    "SpiceResult",
    "SubprocessBackend",
    "get_backend",
]

#: Backend classes by name.
BACKENDS = {
    PySpiceBackend.name: PySpiceBackend,
    SubprocessBackend.name: SubprocessBackend,
}


def get_backend(name: str, **options) -> SpiceBackend:
    """Create the backend called ``name`` (``"pyspice"`` or ``"subprocess"``, case-insensitive).

    Args:
        name: backend name.
        **options: passed to the backend's constructor (``library_path=`` for ``"pyspice"``;
            ``executable=``, ``timeout=`` for ``"subprocess"``).

    Raises:
        ParameterError: unknown name (the message lists the allowed ones) or bad option.
        NgspiceNotFoundError: ngspice (library or program) is not installed.
    """
    key = name.strip().lower() if isinstance(name, str) else name
    cls = BACKENDS.get(key)
    if cls is None:
        raise ParameterError(
            f"backend: unknown SPICE backend {name!r}; allowed: {', '.join(sorted(BACKENDS))}"
        )
    try:
        inspect.signature(cls).bind(**options)
    except TypeError as exc:
        raise ParameterError(f"backend {key!r}: bad option ({exc})") from None
    return cls(**options)
