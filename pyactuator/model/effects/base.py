"""The effect protocol and registry (see :mod:`pyactuator.model.effects` for the guide)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Iterable

from pyactuator.errors import ParameterError

__all__ = ["Effect", "EffectParameter", "register", "registry", "get_effect", "resolve_effects",
           "ENTRY_POINT_GROUP"]

#: Entry-point group read by :func:`registry`.
ENTRY_POINT_GROUP = "pyactuator.effects"


@dataclass(frozen=True)
class EffectParameter:
    """One parameter of an effect: name (with SI unit), starting value, bounds, meaning.

    ``default`` is the value for the paper's 9375 um sample; an effect whose default depends
    on the other parameters overrides :meth:`Effect.defaults`.  ``log_scale`` tells a fit to
    work on log(value) (positive quantities spanning decades).
    """

    name: str
    default: float
    lower: float
    upper: float
    doc: str = ""
    log_scale: bool = True

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ParameterError(f"effect parameter {self.name!r}: must be an identifier with its SI unit")
        if not (self.lower <= self.default <= self.upper):
            raise ParameterError(f"effect parameter {self.name}: default {self.default!r} outside "
                                 f"[{self.lower!r}, {self.upper!r}]")
        if self.log_scale and not self.lower > 0:
            raise ParameterError(f"effect parameter {self.name}: log_scale needs lower > 0")


class Effect:
    """Base class of physical effects; subclasses set ``name`` and ``parameters``.

    See the module docstring for the hooks, flags and how parameter values are resolved.
    Instances are stateless: every hook receives the parameters it needs.
    """

    name: ClassVar[str] = ""
    parameters: ClassVar[tuple[EffectParameter, ...]] = ()
    #: The response is linear in the drive (superposition holds).
    linear: ClassVar[bool] = True
    #: The state equations are linear (the exact modal solver applies); None = ``linear``.
    linear_dynamics: ClassVar[bool | None] = None
    #: The displacements stay proportional to the strain-to-charge coefficient alpha (the
    #: effect acts on the circuit, which the moment-source coupling does not feed back, or is
    #: linear); None = ``linear``.  Fits then take d(displacement)/d(ln alpha) = displacement.
    scales_with_alpha: ClassVar[bool | None] = None
    #: Base-parameter keys (flat TOML keys) that this effect sets, when it is expressed by a
    #: base parameter instead of extra ones (leakage, surface resistance, contact).  Each must
    #: also be the name of one of ``parameters``.
    base_keys: ClassVar[tuple[str, ...]] = ()
    #: One sentence: what the effect looks like in a residual (for diagnose).
    signature: ClassVar[str] = ""
    #: True for effects whose :meth:`modify_beam` returns another beam discretisation than the
    #: Euler-Bernoulli :class:`pyactuator.model.beam.Beam` (timoshenko).  At most one active
    #: effect may; what needs the Euler-Bernoulli beam (transformer coupling, energy, bond
    #: graph) asks this flag instead of the beam's class.
    replaces_beam: ClassVar[bool] = False
    #: True for effects that implement :meth:`transform_deflection` (at most one active).
    transforms_deflection: ClassVar[bool] = False
    #: The parameter that sets how much of the effect there is (the effect vanishes as it goes
    #: to its lower bound), for effects with more than one parameter; None when there is no
    #: such parameter.  The diagnosis may start a candidate with less of it
    #: (:mod:`pyactuator.inference.diagnose.candidate_start`).
    size_parameter: ClassVar[str | None] = None
    #: Names of effects that cannot be active together with this one (checked in both
    #: directions by :func:`resolve_effects`; names not registered are ignored).
    incompatible_with: ClassVar[tuple[str, ...]] = ()

    # ------------------------------------------------------------------ parameters
    @property
    def has_linear_dynamics(self) -> bool:
        """True when the state equations stay linear with this effect."""
        return self.linear if self.linear_dynamics is None else bool(self.linear_dynamics)

    @property
    def displacement_scales_with_alpha(self) -> bool:
        """True when the displacements stay proportional to alpha with this effect."""
        return self.linear if self.scales_with_alpha is None else bool(self.scales_with_alpha)

    def parameter(self, name: str) -> EffectParameter:
        """The :class:`EffectParameter` called ``name``."""
        for p in self.parameters:
            if p.name == name:
                return p
        raise ParameterError(f"effect {self.name!r} has no parameter {name!r}; allowed: "
                             + ", ".join(p.name for p in self.parameters))

    def defaults(self, params) -> dict[str, float]:
        """Default value of each parameter for ``params`` (override for parameter-dependent defaults)."""
        return {p.name: p.default for p in self.parameters}

    def values(self, params) -> dict[str, float]:
        """This effect's parameter values in ``params`` (resolution order in the module doc)."""
        given = dict(params.effects.get(self.name, {}))
        unknown = set(given) - {p.name for p in self.parameters}
        if unknown:
            raise ParameterError(
                f"[effects.{self.name}] unknown key(s) {sorted(unknown)}; allowed: "
                + ", ".join(p.name for p in self.parameters))
        defaults = None
        out = {}
        for p in self.parameters:
            if p.name in given:
                v, src = float(given[p.name]), f"[effects.{self.name}] {p.name}"
            elif p.name in self.base_keys and _base_is_set(params, p.name):
                v, src = float(params.flat()[p.name]), f"{p.name} (base value, effect {self.name} active)"
            else:
                defaults = self.defaults(params) if defaults is None else defaults
                v, src = float(defaults[p.name]), f"[effects.{self.name}] {p.name} (default)"
            if math.isnan(v) or not (p.lower <= v <= p.upper):
                raise ParameterError(f"{src} = {v!r}: must be in [{p.lower!r}, {p.upper!r}]")
            out[p.name] = v
        return out

    # ------------------------------------------------------------------ hooks
    def modify_params(self, params):
        """Hook: the base parameters seen by the model (default: set each base key to its value)."""
        if not self.base_keys:
            return params
        vals = self.values(params)
        return params.replace(**{k: vals[k] for k in self.base_keys})

    def modify_circuit(self, circuit, params) -> None:  # noqa: D401 - hook
        """Hook: change the ladder in place (default: nothing)."""

    def strain_lag_time_s(self, params) -> float | None:
        """Hook: time constant of a charge-to-strain lag [s] (default: None)."""
        return None

    def modify_beam(self, beam, params):
        """Hook: return the beam discretisation to use (default: ``beam`` unchanged).

        The result must offer the interface of :class:`pyactuator.model.beam.Beam` that the solvers
        use: ``cells``, ``dx_m``, ``modes`` (mass-normalised), ``mass_diagonal``,
        ``stiffness``, ``active_force_operator``, ``decay_rate_1_s``,
        ``displacement_operator``, ``slope_operator``, ``dof_names``,
        ``bending_stiffness_N_m2``.
        """
        return beam

    def transform_deflection(self, beam, v_m, slope_rad, vdot_m_s=None, slope_rate_rad_s=None):
        """Hook (output non-linearity): transformed transverse displacement from the linear beam.

        ``v_m`` (N+1, T) is the linear beam's displacement at its nodes, ``slope_rad`` its
        centreline slope dv/dx there (``beam.slope_operator`` applied to the DOFs);
        ``vdot_m_s`` and ``slope_rate_rad_s`` their time derivatives, or None.  Returns
        ``(v_m, vdot_m_s)`` at the nodes (vdot None when the rates are None).  Only effects
        with ``transforms_deflection = True`` are asked.
        """
        raise NotImplementedError

    # ------------------------------------------------------------------ synthetic data, diagnosis
    def example_values(self, params) -> dict[str, float]:
        """Hook: a "truth" for synthetic records (default: :meth:`defaults`).

        A value of each parameter that is clearly detectable at the synthetic bench's default
        noise (5 uA, 0.3 um) yet of realistic size for ``params``; it must lie within the
        parameter's bounds.  :func:`pyactuator.inference.synthetic.sample_parameters` hides
        the effect with these values unless others are given.
        """
        return self.defaults(params)

    def residual_features(self, evidence) -> list[dict]:
        """Hook: the features of a residual that point at this effect, in words (default: none).

        ``evidence`` is the effect-neutral statistics of a fit's residual that the diagnosis
        computes once (:class:`pyactuator.inference.diagnose.features.ResidualEvidence`:
        plain numbers, arrays and small records, among them ``feature_z``, the number of
        standard errors a statistic must reach).  Return one dict per feature with the keys
        ``name`` (a short identifier), ``text`` (one sentence: what is seen, with its numbers,
        and what it points at), ``value``, ``unit`` and ``z`` (the statistic in standard
        errors), and optionally ``effects``: the names of the effects it points at when other
        effects can produce it too (this effect first; default: this effect alone).  Features
        of the same name from several effects are merged (their effects joined).
        """
        return []

    def __repr__(self) -> str:
        return f"<effect {self.name}>"


def _base_is_set(params, key: str) -> bool:
    from pyactuator.model.parameters import OPTIONAL_KEYS

    value = params.flat()[key]
    off = OPTIONAL_KEYS.get(key)
    return off is None or value != off


_REGISTRY: dict[str, type[Effect]] = {}
_ENTRY_POINTS_LOADED = False


def register(cls: type[Effect]) -> type[Effect]:
    """Class decorator: add an effect to the registry under ``cls.name``.

    Refuses a name that is not an identifier, a name already registered by another class,
    and base keys that are not parameters of the effect.  Registering a class with the same
    module and qualified name again (a re-import or reload) replaces the old one.
    """
    if not (isinstance(cls, type) and issubclass(cls, Effect)):
        raise ParameterError(f"register: {cls!r} is not a subclass of pyactuator.model.effects.Effect")
    if not cls.name or not cls.name.isidentifier():
        raise ParameterError(f"effect class {cls.__name__}: name {cls.name!r} must be an identifier")
    old = _REGISTRY.get(cls.name)
    if old is not None and old is not cls and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ParameterError(f"effect {cls.name!r} is already registered by "
                             f"{old.__module__}.{old.__qualname__}; choose another name")
    names = [p.name for p in cls.parameters]
    if len(set(names)) != len(names):
        raise ParameterError(f"effect {cls.name!r}: duplicate parameter names {names}")
    missing = [k for k in cls.base_keys if k not in names]
    if missing:
        raise ParameterError(f"effect {cls.name!r}: base keys {missing} must also be parameters of the effect")
    _REGISTRY[cls.name] = cls
    return cls


def unregister(name: str) -> None:
    """Remove an effect from the registry (for tests and interactive sessions)."""
    _REGISTRY.pop(name, None)


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            cls = ep.load()
        except Exception as exc:  # report which plug-in broke, never swallow it
            raise ParameterError(f"entry point {ep.name} = {ep.value!r} (group {ENTRY_POINT_GROUP}) "
                                 f"failed to load: {type(exc).__name__}: {exc}") from exc
        if not (isinstance(cls, type) and issubclass(cls, Effect)):
            raise ParameterError(f"entry point {ep.name} = {ep.value!r} (group {ENTRY_POINT_GROUP}): "
                                 f"{cls!r} is not a subclass of pyactuator.model.effects.Effect")
        if _REGISTRY.get(cls.name) is not cls:
            register(cls)
    _ENTRY_POINTS_LOADED = True


def registry() -> dict[str, type[Effect]]:
    """All registered effects, ``{name: class}`` (built-ins, entry points, user registrations)."""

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
    if isinstance(effects, (str, Effect)):
        effects = [effects]
    out: list[Effect] = []
    for e in effects:
        if isinstance(e, type) and issubclass(e, Effect):
            e = e()
        eff = get_effect(e) if isinstance(e, str) else e
        if not isinstance(eff, Effect):
            raise ParameterError(f"effect {e!r}: not an effect name or Effect instance")
        if any(o.name == eff.name for o in out):
            raise ParameterError(f"effect {eff.name!r} given twice")
        out.append(eff)
    _check_compatible(out)
    return out


def _check_compatible(effects: list[Effect]) -> None:
    """Refuse effects that cannot act together (flags and ``incompatible_with``), naming them."""
    for flag, what in (("transforms_deflection", "transform the beam deflection"),
                       ("replaces_beam", "replace the beam")):
        names = [e.name for e in effects if getattr(e, flag)]
        if len(names) > 1:
            raise ParameterError(f"effects {names} all {what}; at most one may")
    active = {e.name for e in effects}
    for e in effects:
        clash = [n for n in e.incompatible_with if n in active and n != e.name]
        if clash:
            raise ParameterError(f"effect {e.name!r} cannot be combined with {', '.join(map(repr, clash))}")


def effect_parameter_names(effect: str, where: str = "") -> list[str]:
    """Parameter names of the registered effect ``effect``; an unknown name is a ParameterError
    with "did you mean" and the registered names."""
    import difflib

    reg = registry()
    if effect not in reg:
        close = difflib.get_close_matches(effect, list(reg), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise ParameterError(f"{where}unknown effect {effect!r}{hint}; allowed: {', '.join(sorted(reg))} "
                             "(see `pyactuator effects`)")
    return [p.name for p in reg[effect].parameters]


def check_effect_tables(params, where: str = "") -> None:
    """Every ``[effects.NAME]`` table of ``params`` names a registered effect and only its
    parameters; else a ParameterError naming ``where`` (e.g. the file) with "did you mean"."""
    import difflib

    for eff, vals in params.effects.items():
        allowed = effect_parameter_names(eff, f"{where}[effects.{eff}]: ")
        for key in vals:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f" (did you mean {close[0]}?)" if close else ""
                raise ParameterError(f"{where}[effects.{eff}] unknown key {key!r}{hint}; allowed: {', '.join(allowed)}")
