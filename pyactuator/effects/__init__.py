"""Physical effects: small registered objects that both solver backends understand.

An effect has a stable ``name``, a docstring with its physics, its extra parameters
(:class:`EffectParameter`: SI unit in the name, default, bounds) and hooks that change the
model where the effect lives:

* ``modify_circuit(circuit, params)``: add or change elements of the ladder (seen by the
  ngspice netlist and by the native solver alike, since both are built from the circuit);
* ``strain_lag_time_s(params)``: a first-order lag between cell charge and strain.

Register a new effect with the :func:`register` decorator (duplicates are refused), or
through the ``pyactuator.effects`` entry-point group of an installed package.  Parameters
are read from ``params.effects[name]`` and fall back to the effect's defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Iterable

from ..errors import ParameterError

__all__ = ["Effect", "EffectParameter", "register", "registry", "get_effect", "resolve_effects"]


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect: name (with SI unit), starting value, bounds, meaning."""

    name: str
    default: float
    lower: float
    upper: float
    doc: str = ""
    log_scale: bool = True


class Effect:
    """Base class of physical effects; subclasses set ``name`` and ``parameters``."""

    name: ClassVar[str] = ""
    parameters: ClassVar[tuple[EffectParameter, ...]] = ()
    linear: ClassVar[bool] = True
    #: Base-parameter keys (flat TOML keys) that this effect turns on, when it is expressed
    #: by a base parameter instead of extra ones (leakage, surface resistance, contact).
    base_keys: ClassVar[tuple[str, ...]] = ()
    #: Words that describe what the effect looks like in a residual (for diagnose).
    signature: ClassVar[str] = ""

    def values(self, params) -> dict[str, float]:
        """This effect's parameter values in ``params`` (defaults where absent)."""
        given = dict(params.effects.get(self.name, {}))
        unknown = set(given) - {p.name for p in self.parameters}
        if unknown:
            raise ParameterError(
                f"[effects.{self.name}] unknown key(s) {sorted(unknown)}; allowed: "
                + ", ".join(p.name for p in self.parameters))
        out = {}
        for p in self.parameters:
            v = float(given.get(p.name, p.default))
            if not (p.lower <= v <= p.upper) or math.isnan(v):
                raise ParameterError(f"[effects.{self.name}] {p.name} = {v!r}: must be in [{p.lower}, {p.upper}]")
            out[p.name] = v
        return out

    def modify_circuit(self, circuit, params) -> None:  # noqa: D401 - hook
        """Hook: change the ladder (default: nothing)."""

    def strain_lag_time_s(self, params) -> float | None:
        """Hook: time constant of a charge-to-strain lag [s] (default: None)."""
        return None

    def __repr__(self) -> str:
        return f"<effect {self.name}>"


_REGISTRY: dict[str, type[Effect]] = {}
_ENTRY_POINTS_LOADED = False


def register(cls: type[Effect]) -> type[Effect]:
    """Class decorator: add an effect to the registry under ``cls.name``."""
    if not cls.name or not cls.name.isidentifier():
        raise ParameterError(f"effect class {cls.__name__}: name {cls.name!r} must be an identifier")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ParameterError(f"effect {cls.name!r} is already registered by {_REGISTRY[cls.name].__module__}")
    _REGISTRY[cls.name] = cls
    return cls


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group="pyactuator.effects"):
        cls = ep.load()
        if cls.name not in _REGISTRY:
            register(cls)


def registry() -> dict[str, type[Effect]]:
    """All registered effects, ``{name: class}`` (built-ins, entry points, user registrations)."""
    from . import builtin  # noqa: F401  (registers the built-in effects)

    _load_entry_points()
    return dict(_REGISTRY)


def get_effect(name: str) -> Effect:
    """An instance of the effect registered as ``name``; unknown names list what exists."""
    reg = registry()
    if name not in reg:
        raise ParameterError(f"effect {name!r}: unknown; allowed: {', '.join(sorted(reg))}")
    return reg[name]()


def resolve_effects(effects: Iterable) -> list[Effect]:
    """Turn names or Effect objects into a list of Effect instances (no duplicates)."""
    out: list[Effect] = []
    for e in effects:
        eff = get_effect(e) if isinstance(e, str) else e
        if not isinstance(eff, Effect):
            raise ParameterError(f"effect {e!r}: not an effect name or Effect instance")
        if any(o.name == eff.name for o in out):
            raise ParameterError(f"effect {eff.name!r} given twice")
        out.append(eff)
    return out
