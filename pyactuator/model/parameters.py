"""Physical parameters of a trilayer actuator, in SI units, with TOML I/O.

The TOML format is the public contract of docs/formats.md::

    name = "paper-9375x2000x200"
    [geometry]
    length_m = 9.375e-3
    ...

Every value is a whole-sample quantity (the ladder divides it into cells later,
see :mod:`pyactuator.model.circuit`).  Required keys must be present; the optional keys
and their defaults are listed in :data:`OPTIONAL_KEYS`.  Anything else is an
error that names the file, the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from pyactuator.atomic import write_text_atomic
from pyactuator.errors import ParameterError

__all__ = [
    "Geometry",
    "Electrochemical",
    "Coupling",
    "Mechanical",
    "ActuatorParameters",
    "OPTIONAL_KEYS",
    "load_parameters",
    "save_parameters",
    "preset",
    "preset_names",
]

# Rules: (kind) "pos" > 0 finite, "nonneg" >= 0 finite, "pos_or_inf" > 0 (inf allowed).
_RULES = {
    "length_m": "pos",
    "width_m": "pos",
    "thickness_m": "pos",
    "through_resistance_ohm": "pos",
    "capacitance_F": "pos",
    "sheet_resistance_ohm_sq": "nonneg",
    "leakage_resistance_ohm": "pos_or_inf",
    "electrode_through_resistance_ohm": "nonneg",
    "contact_resistance_ohm": "nonneg",
    "strain_to_charge_m3_C": "pos",
    "young_modulus_Pa": "pos",
    "damping_N_s_m2": "nonneg",
    "density_kg_m3": "pos",
}
_RULE_TEXT = {
    "pos": "a finite number > 0",
    "nonneg": "a finite number >= 0",
    "pos_or_inf": "a number > 0, or inf",
}

#: Plausible range of each parameter (SI): far outside any trilayer, but inside what float64
#: arithmetic of the model survives (an E of 1e300 Pa overflows the beam's eigenvalues).  A value
#: outside is refused, naming the range; ``inf`` leakage is "no leakage" and stays allowed.
PLAUSIBLE_RANGE: dict[str, tuple[float, float]] = {
    "length_m": (1e-7, 10.0), "width_m": (1e-7, 10.0), "thickness_m": (1e-9, 1.0),
    "through_resistance_ohm": (1e-9, 1e15), "capacitance_F": (1e-18, 1e6),
    "sheet_resistance_ohm_sq": (0.0, 1e15), "leakage_resistance_ohm": (1e-9, math.inf),
    "electrode_through_resistance_ohm": (0.0, 1e15), "contact_resistance_ohm": (0.0, 1e15),
    "strain_to_charge_m3_C": (1e-25, 1.0), "young_modulus_Pa": (1e-3, 1e15),
    "damping_N_s_m2": (0.0, 1e9), "density_kg_m3": (1e-3, 1e6),
}

#: Optional keys and their documented defaults (everything else is required).
OPTIONAL_KEYS: dict[str, float] = {
    "sheet_resistance_ohm_sq": 0.0,
    "leakage_resistance_ohm": math.inf,
    "electrode_through_resistance_ohm": 0.0,
    "contact_resistance_ohm": 0.0,
}


def _check(key: str, value: Any, where: str) -> float:
    rule = _RULES[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(
            f"{where}{key} = {value!r}: wrong type {type(value).__name__}; "
            f"expected {_RULE_TEXT[rule]}"
        )
    v = float(value)
    bad = (
        math.isnan(v)
        or (rule == "pos" and not (0.0 < v < math.inf))
        or (rule == "nonneg" and not (0.0 <= v < math.inf))
        or (rule == "pos_or_inf" and not v > 0.0)
    )
    if bad:
        raise ParameterError(f"{where}{key} = {value!r}: must be {_RULE_TEXT[rule]}")
    lo, hi = PLAUSIBLE_RANGE[key]
    if not (lo <= v <= hi) and not (v == math.inf and hi == math.inf):
        raise ParameterError(f"{where}{key} = {value!r}: outside the plausible range {lo:g} .. {hi:g} "
                             "(SI units; see docs/formats.md)")
    return v


class _Section:
    """Validation shared by the four parameter sections."""

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, _check(f.name, getattr(self, f.name), ""))


@dataclass(frozen=True)
class Geometry(_Section):
    """Sample dimensions [m]: length along the beam, width, total thickness."""

    length_m: float
    width_m: float
    thickness_m: float

    def __post_init__(self) -> None:
        super().__post_init__()
        for other in ("thickness_m", "width_m"):
            if not self.length_m > getattr(self, other):
                raise ParameterError(
                    f"length_m = {self.length_m!r} and {other} = {getattr(self, other)!r}: the model is a beam, "
                    f"so length_m must be larger than {other} (lengths in metres)")

    @property
    def electrode_area_m2(self) -> float:
        """Electrode (face) area L w [m^2]; capacitance scales with it."""
        return self.length_m * self.width_m

    @property
    def cross_section_m2(self) -> float:
        """Beam cross-section A = w h [m^2]."""
        return self.width_m * self.thickness_m

    @property
    def second_moment_m4(self) -> float:
        """Area moment of inertia I = w h^3 / 12 [m^4]."""
        return self.width_m * self.thickness_m**3 / 12.0

    @property
    def volume_m3(self) -> float:
        """Sample volume L w h [m^3]."""
        return self.length_m * self.width_m * self.thickness_m


@dataclass(frozen=True)
class Electrochemical(_Section):
    """Whole-sample electrochemical parameters (paper section 2.1, docs/model.md section 2).

    through_resistance_ohm: shunt branch resistance 2 R_e,t + R_EHM (Table 1 "Resistance").
    capacitance_F: double-layer capacitance C_eq of the whole sample.
    sheet_resistance_ohm_sq: sheet resistance of each electrode along its surface.
    leakage_resistance_ohm: R_cc, electronic short through the membrane (inf = none).
    electrode_through_resistance_ohm: the part 2 R_e,t of through_resistance_ohm that lies
        in the PEDOT layers, in series before the R_cc || (R_EHM + C) split.
    contact_resistance_ohm: series resistance at the clamp (gold contacts, wiring).
    """

    through_resistance_ohm: float
    capacitance_F: float
    sheet_resistance_ohm_sq: float = 0.0
    leakage_resistance_ohm: float = math.inf
    electrode_through_resistance_ohm: float = 0.0
    contact_resistance_ohm: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.electrode_through_resistance_ohm >= self.through_resistance_ohm:
            raise ParameterError(
                f"electrode_through_resistance_ohm = {self.electrode_through_resistance_ohm!r}: "
                f"must be smaller than through_resistance_ohm = {self.through_resistance_ohm!r} "
                "(the ionic part R_EHM must stay > 0)"
            )

    @property
    def ionic_resistance_ohm(self) -> float:
        """R_EHM, the ionic part of the through-thickness resistance [ohm]."""
        return self.through_resistance_ohm - self.electrode_through_resistance_ohm


@dataclass(frozen=True)
class Coupling(_Section):
    """Electro-chemo-mechanical coupling (eqs. 2.13-2.14): strain = alpha * charge density."""

    strain_to_charge_m3_C: float


@dataclass(frozen=True)
class Mechanical(_Section):
    """Beam material: Young's modulus [Pa], viscous damping per length xi [N s/m^2], density."""

    young_modulus_Pa: float
    damping_N_s_m2: float
    density_kg_m3: float


_SECTIONS = {
    "geometry": Geometry,
    "electrochemical": Electrochemical,
    "coupling": Coupling,
    "mechanical": Mechanical,
}


@dataclass(frozen=True)
class ActuatorParameters:
    """A complete, validated parameter set for one sample (SI, whole-sample values).

    Build it from sections, from a TOML file (:func:`load_parameters`) or a preset
    (:func:`preset`).  ``effects`` holds the parameters of optional physical effects,
    ``{effect_name: {param_name: value}}`` (see :mod:`pyactuator.model.effects`).
    """

    name: str
    geometry: Geometry
    electrochemical: Electrochemical
    coupling: Coupling
    mechanical: Mechanical
    effects: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    # ----------------------------------------------------------------- flat access
    def flat(self) -> dict[str, float]:
        """All section values as one ``{key: value}`` dict (keys are unique across sections)."""
        out: dict[str, float] = {}
        for sec in _SECTIONS:
            out.update(dataclasses.asdict(getattr(self, sec)))
        return out

    def replace(self, **values: float) -> "ActuatorParameters":
        """Return a copy with some keys changed, e.g. ``p.replace(capacitance_F=3e-3)``.

        Keys are the flat TOML keys of any section; unknown keys raise ParameterError.
        """
        sections = {sec: dataclasses.asdict(getattr(self, sec)) for sec in _SECTIONS}
        name = values.pop("name", self.name)
        for key, v in values.items():
            sec = _section_of(key)
            if sec is None:
                raise ParameterError(_unknown_key_message(key, list(_RULES), ""))
            sections[sec][key] = v
        return ActuatorParameters(
            name=name,
            effects=self.effects,
            **{sec: cls(**sections[sec]) for sec, cls in _SECTIONS.items()},
        )

    def with_effect_parameters(self, effect: str, **values: float) -> "ActuatorParameters":
        """Return a copy with parameters of one effect set (merged with existing ones)."""
        effects = {k: dict(v) for k, v in self.effects.items()}
        effects.setdefault(effect, {}).update({k: float(v) for k, v in values.items()})
        return dataclasses.replace(self, effects=effects)

    def with_active_effects(self, effects) -> "ActuatorParameters":
        """The parameter set to write to a file for a model with ``effects`` active.

        ``effects`` are :class:`pyactuator.model.effects.Effect` objects.  Each gets
        an ``[effects.NAME]`` table with all its values (:meth:`Effect.values`: table, base
        key, default), a base key it owns is set to its "off" value (so a file never holds
        two values for one quantity), and tables of effects that are not active are left out
        (in a file, a table makes its effect active).  Reading the result back and activating
        its tables gives the same model.
        """
        active = list(effects)
        tables = {e.name: dict(e.values(self)) for e in active}
        off = {k: OPTIONAL_KEYS[k] for e in active for k in e.base_keys if k in OPTIONAL_KEYS}
        out = self.replace(**off) if off else self
        return dataclasses.replace(out, effects=tables)

    def scaled_to(
        self, length_m: float, width_m: float, thickness_m: float | None = None,
        *, scale_resistance: bool = True, name: str | None = None,
    ) -> "ActuatorParameters":
        """Scale to another sample size (paper section 3, Table 1 "estimated" column).

        Capacitance scales with the electrode area L w; the through-thickness
        resistances (through, electrode part, leakage) scale with 1 / area when
        ``scale_resistance`` is true.  The paper's own estimate kept 645 ohm
        unscaled: ``scale_resistance=False`` reproduces it.  Sheet and contact
        resistance, coupling and mechanical properties are material values and stay.
        Thickness changes are not a scaling of the electrode area and keep C (with a
        different thickness, the charge density and stiffness follow from geometry).
        """
        g = self.geometry
        new_g = Geometry(length_m, width_m, g.thickness_m if thickness_m is None else thickness_m)
        ratio = new_g.electrode_area_m2 / g.electrode_area_m2
        e = self.electrochemical
        r = (1.0 / ratio) if scale_resistance else 1.0
        new_e = dataclasses.replace(
            e,
            capacitance_F=e.capacitance_F * ratio,
            through_resistance_ohm=e.through_resistance_ohm * r,
            electrode_through_resistance_ohm=e.electrode_through_resistance_ohm * r,
            leakage_resistance_ohm=e.leakage_resistance_ohm * r,
        )
        return dataclasses.replace(
            self, name=name or f"{self.name}-scaled-{_um(length_m)}x{_um(width_m)}x{_um(new_g.thickness_m)}",
            geometry=new_g, electrochemical=new_e,
        )

    # ----------------------------------------------------------------- TOML
    def to_toml(self) -> str:
        """TOML text of docs/formats.md; reading it back gives an equal object."""
        lines = [f"name = {_toml_str(self.name)}"]
        # one value per quantity: a base key that an effect table carries is written at its
        # "off" value (the table is what the model uses when the effect is active)
        in_tables = {k for vals in self.effects.values() for k in vals if k in OPTIONAL_KEYS}
        for sec in _SECTIONS:
            lines.append(f"[{sec}]")
            for key, v in dataclasses.asdict(getattr(self, sec)).items():
                v = OPTIONAL_KEYS[key] if key in in_tables else v
                lines.append(f"{key} = {_toml_float(v)}")
        for eff, vals in self.effects.items():
            lines.append(f"[effects.{eff}]")
            for key, v in vals.items():
                lines.append(f"{key} = {_toml_float(v)}")
        return "\n".join(lines) + "\n"

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<mapping>") -> "ActuatorParameters":
        """Build from a parsed TOML mapping; errors name ``source`` and the key."""
        where = f"{source}: "
        # ``instrument`` belongs to the recording, not the sample: read by the fit commands
        # (pyactuator.inference.fit.instrument), ignored here
        allowed_top = ["name", *_SECTIONS, "effects", "instrument"]
        for key in data:
            if key not in allowed_top:
                raise ParameterError(_unknown_key_message(key, allowed_top, where))
        name = data.get("name", Path(source).stem if source != "<mapping>" else "unnamed")
        if not isinstance(name, str):
            raise ParameterError(f"{where}name = {name!r}: must be a string")
        built: dict[str, Any] = {}
        for sec, sec_cls in _SECTIONS.items():
            if sec not in data:
                raise ParameterError(
                    f"{where}missing section [{sec}] (required sections: "
                    + ", ".join(f"[{s}]" for s in _SECTIONS) + ")"
                )
            table = data[sec]
            if not isinstance(table, Mapping):
                raise ParameterError(f"{where}{sec} must be a table [{sec}], got {table!r}")
            keys = [f.name for f in fields(sec_cls)]
            for key in table:
                if key not in keys:
                    raise ParameterError(_unknown_key_message(key, keys, f"{where}[{sec}] "))
            values = {k: _check(k, table[k], f"{where}[{sec}] ") for k in table}
            for key in keys:
                if key not in table and key not in OPTIONAL_KEYS:
                    raise ParameterError(
                        f"{where}[{sec}] missing required key {key} ({_RULE_TEXT[_RULES[key]]})"
                    )
            try:
                built[sec] = sec_cls(**values)
            except ParameterError as exc:
                raise ParameterError(f"{where}[{sec}] {exc}") from None
        effects_in = data.get("effects", {})
        if not isinstance(effects_in, Mapping):
            raise ParameterError(f"{where}effects must be a table of [effects.NAME] tables")
        effects: dict[str, dict[str, float]] = {}
        for eff, vals in effects_in.items():
            if not isinstance(vals, Mapping):
                raise ParameterError(f"{where}[effects.{eff}] must be a table")
            effects[eff] = {}
            for k, v in vals.items():
                # names and keys are checked against the effect registry by
                # pyactuator.model.effects.check_effect_tables (the effects import this module)
                if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(float(v)):
                    raise ParameterError(f"{where}[effects.{eff}] {k} = {v!r}: must be a number")
                effects[eff][k] = float(v)
                base = built.get(_section_of(k) or "", None)
                if base is not None and k in OPTIONAL_KEYS:
                    bv = getattr(base, k)
                    if bv != OPTIONAL_KEYS[k] and bv != float(v):
                        raise ParameterError(
                            f"{where}two values for {k}: [{_section_of(k)}] {k} = {_toml_float(bv)} and "
                            f"[effects.{eff}] {k} = {_toml_float(float(v))}; keep one (the table makes the "
                            f"effect active; leave [{_section_of(k)}] {k} out or at {_toml_float(OPTIONAL_KEYS[k])})")
        return cls(name=name, effects=effects, **built)

    @classmethod
    def from_toml(cls, path: str | Path) -> "ActuatorParameters":
        """Load a parameter TOML file (see :func:`load_parameters`)."""
        return load_parameters(path)

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_toml` to ``path`` and return the path."""
        return save_parameters(self, path)


def _section_of(key: str) -> str | None:
    for sec, cls in _SECTIONS.items():
        if key in {f.name for f in fields(cls)}:
            return sec
    return None


def _unknown_key_message(key: str, allowed: list[str], where: str) -> str:
    close = difflib.get_close_matches(key, allowed, n=1)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return f"{where}unknown key {key!r}{hint}; allowed: {', '.join(allowed)}"


def _toml_float(v: float) -> str:
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(float(v))


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _um(x: float) -> str:
    return f"{x * 1e6:.0f}"


def load_parameters(path: str | Path) -> ActuatorParameters:
    """Read a parameter TOML file; raises ParameterError naming the file and key."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise ParameterError(f"{p}: cannot read parameter file: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{p}: not a UTF-8 text file ({exc.reason} at byte {exc.start}); save the parameter "
                             "file as UTF-8 (docs/formats.md)") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: not valid TOML: {exc}") from None
    return ActuatorParameters.from_mapping(data, source=str(p))


def save_parameters(params: ActuatorParameters, path: str | Path) -> Path:
    """Write ``params`` as TOML to ``path``, atomically (lossless: floats are written with repr)."""
    return write_text_atomic(path, params.to_toml())


# --------------------------------------------------------------------- presets
_PRESET_DIR = Path(__file__).with_name("presets")


def preset_names() -> list[str]:
    """Names of the built-in parameter sets (paper Table 1 and fig. 12)."""
    return sorted(p.stem for p in _PRESET_DIR.glob("*.toml"))


def preset(name: str) -> ActuatorParameters:
    """Load a built-in parameter set by name; see :func:`preset_names`."""
    path = _PRESET_DIR / f"{name}.toml"
    if not path.is_file():
        raise ParameterError(_unknown_key_message(name, preset_names(), "preset: ").replace("key", "preset"))
    return load_parameters(path)
