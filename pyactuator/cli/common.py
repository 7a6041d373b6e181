"""Options shared by several commands: which sample, which model, which drive, which output."""

from __future__ import annotations

import argparse
import math

import numpy as np

from pyactuator.errors import ParameterError

__all__ = ["add_model_args", "model_from_args", "add_wave_args", "wave_from_args", "positive_int",
           "positive_float", "params_from_args", "active_effects", "write_params"]

from pyactuator.model.actuator import COUPLINGS  # noqa: E402
from pyactuator.model.circuit import LAYOUTS  # noqa: E402


def _int_at_least(text: str, low: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer (>= {low})") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= {low}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_at_least(text, 0)


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return v


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return v


def add_model_args(p: argparse.ArgumentParser, effects: bool = True, cells_default: int = 10,
                   required: bool = True) -> None:
    """--preset/--params, --set, --cells, --layout, --coupling and --add."""
    from pyactuator.model.parameters import preset_names

    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--preset", metavar="NAME", help="built-in parameter set: " + ", ".join(preset_names()))
    g.add_argument("--params", metavar="FILE", help="parameter TOML file (docs/formats.md)")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override one parameter, e.g. --set sheet_resistance_ohm_sq=20 or an effect's, "
                   "--set leakage.leakage_resistance_ohm=4000 (repeatable; wins over the file)")
    p.add_argument("--cells", type=positive_int, default=cells_default,
                   help=f"finite-difference cells N (default {cells_default})")
    p.add_argument("--layout", choices=LAYOUTS, default="centred",
                   help="ladder layout: cell-centred O(1/N^2) (default) or the paper's forward difference")
    p.add_argument("--coupling", choices=COUPLINGS, default="curvature",
                   help="coupling reading: mesh-independent free curvature (default) or literal eq. 2.13")
    if effects:
        p.add_argument("--add", metavar="EFFECT", action="append", default=[],
                       help="add a physical effect (repeatable; its defaults or --set values); see "
                       "`pyactuator effects`. Every [effects.NAME] table of the parameter file is active too")
        p.add_argument("--drop", metavar="EFFECT", action="append", default=[],
                       help="remove an effect that the parameter file makes active (repeatable)")


def params_from_args(args):
    """The parameter set chosen by --preset/--params with the --set overrides applied.

    ``--set KEY=VALUE`` sets a flat key (and the same key of an effect table that carries it,
    so the option wins over the file); ``--set EFFECT.KEY=VALUE`` an effect parameter.
    """
    return _params_and_tables(args)[0]


def _params_and_tables(args):
    """(parameters with --set applied, names of the effect tables of the file or preset)."""
    from pyactuator.model.effects import check_effect_tables, effect_parameter_names
    from pyactuator.model.parameters import load_parameters, preset

    if not (args.preset or args.params):
        raise ParameterError("give the sample: --preset NAME or --params FILE")
    params = preset(args.preset) if args.preset else load_parameters(args.params)
    check_effect_tables(params, f"{args.params}: " if args.params else "")
    if args.params:
        _instrument_table(args.params)                   # every command refuses a bad [instrument] table
        _check_effect_values(params, args.params)
    tables = list(params.effects)
    flat: dict[str, float] = {}
    effect_values: dict[str, dict[str, float]] = {}
    for item in args.set:
        if "=" not in item:
            raise ParameterError(f"--set {item!r}: expected KEY=VALUE or EFFECT.KEY=VALUE")
        key, _, value = item.partition("=")
        key = key.strip()
        try:
            v = float(value)
        except ValueError:
            raise ParameterError(f"--set {item!r}: {value!r} is not a number") from None
        if "." in key:
            eff, _, k = key.partition(".")
            allowed = effect_parameter_names(eff, f"--set {item!r}: ")
            if k not in allowed:
                import difflib

                close = difflib.get_close_matches(k, allowed, n=1)
                raise ParameterError(f"--set {item!r}: effect {eff} has no parameter {k!r}"
                                     f"{' (did you mean ' + close[0] + '?)' if close else ''}; "
                                     f"allowed: {', '.join(allowed)}")
            effect_values.setdefault(eff, {})[k] = v
        else:
            flat[key] = v
    if flat:
        params = params.replace(**flat)
        for eff, vals in params.effects.items():      # the option wins over an effect table's copy
            same = {k: flat[k] for k in vals if k in flat}
            if same:
                params = params.with_effect_parameters(eff, **same)
    for eff, vals in effect_values.items():
        params = params.with_effect_parameters(eff, **vals)
    return params, tables


def _check_effect_values(params, path) -> None:
    """Each ``[effects.NAME]`` table of the file ``path`` within its effect's ranges (the error names the file)."""
    from pyactuator.model.effects import get_effect

    for eff in params.effects:
        try:
            get_effect(eff).values(params)
        except ParameterError as exc:
            raise ParameterError(f"{path}: {exc}") from None


def active_effects(args, tables: list[str], params) -> list[str]:
    """Names of the active effects: every ``[effects.NAME]`` table of the parameter set, plus
    ``--add``, minus ``--drop``; ``--set EFFECT.KEY`` of an inactive effect is an error."""
    from pyactuator.model.effects import get_effect

    added = list(getattr(args, "add", []) or [])
    dropped = list(getattr(args, "drop", []) or [])
    for name in added + dropped:
        get_effect(name)                                  # unknown names list what exists
    names = [n for n in tables if n not in dropped]
    names += [n for n in added if n not in names and n not in dropped]
    both = sorted(set(added) & set(dropped))
    if both:
        raise ParameterError(f"effect(s) {', '.join(both)} given to both --add and --drop")
    for name in dropped:
        if name not in tables and not _base_set(params, get_effect(name)):
            raise ParameterError(f"--drop {name}: the effect is not active (active: "
                                 f"{', '.join(names) or 'none'})")
    for item in getattr(args, "set", []) or []:
        key = item.partition("=")[0].strip()
        if "." in key:
            eff = key.partition(".")[0]
            if eff not in names:
                raise ParameterError(f"--set {item!r}: effect {eff} is not active; add it with --add {eff}"
                                     + (" (it is dropped by --drop)" if eff in dropped else ""))
    return names


def _base_set(params, effect) -> bool:
    from pyactuator.model.parameters import OPTIONAL_KEYS

    flat = params.flat()
    return any(flat.get(k, OPTIONAL_KEYS.get(k)) != OPTIONAL_KEYS.get(k) for k in effect.base_keys)


def _without(params, names: list[str]):
    """``params`` without the tables of the effects ``names`` and with their base keys off."""
    import dataclasses

    from pyactuator.model.effects import get_effect
    from pyactuator.model.parameters import OPTIONAL_KEYS

    if not names:
        return params
    off = {k: OPTIONAL_KEYS[k] for n in names for k in get_effect(n).base_keys if k in OPTIONAL_KEYS}
    params = params.replace(**off) if off else params
    return dataclasses.replace(params, effects={k: v for k, v in params.effects.items() if k not in names})


def estimate_memory_bytes(cells: int, samples: int = 0) -> int:
    """Conservative peak memory [bytes] of a simulation with ``cells`` cells and ``samples`` output
    times: the dense state matrices (state size n = N voltages + 2 (N + 1) beam degrees of freedom;
    four n x n float64 arrays: system, modes, their inverse, work) plus the field outputs
    (samples x (n + 10) float64)."""
    n = int(cells) + 2 * (max(int(cells), 2) + 1)
    return 8 * (4 * n * n + int(samples) * (n + 10))


def available_memory_bytes() -> int:
    """Physical memory available now [bytes] (Linux ``sysconf``; 8 GiB when it cannot be read)."""
    import os

    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def check_memory(cells: int, samples: int = 0, option: str = "--cells") -> None:
    """Refuse, before allocating, a run whose estimate exceeds 80 % of the available memory."""
    need, have = estimate_memory_bytes(cells, samples), int(0.8 * available_memory_bytes())
    if need > have:
        largest = next(n for n in (20000, 10000, 5000, 3000, 2000, 1000, 500, 200, 100, 50, 20, 10, 5, 2, 1)
                       if estimate_memory_bytes(n, samples) <= have)
        what = f" ({samples} output samples)" if samples else ""
        raise ParameterError(f"{option} {cells}: the simulation would need about {need / 2**30:.3g} GiB"
                             f"{what}, more than the {have / 2**30:.3g} GiB this machine "
                             f"can give (80 % of the memory available); use {option} {largest} or fewer "
                             "(the model converges as 1/N^2: docs/model.md)")


def model_from_args(args, memory: bool = True):
    """ActuatorModel from the model options: the parameter set, its effect tables + --add - --drop.

    Refuses (exit 2) a cell count whose state matrices would not fit in memory (:func:`check_memory`;
    ``memory=False`` for a command that builds no state matrices, e.g. the netlist text)."""
    from pyactuator.model.actuator import ActuatorModel

    if memory and getattr(args, "cells", None):
        check_memory(args.cells)

    params, tables = _params_and_tables(args)
    names = active_effects(args, tables, params)
    params = _without(params, list(getattr(args, "drop", []) or []))
    return ActuatorModel(params, tuple(names), args.coupling)


def write_params(model, path, args=None):
    """Write ``model`` as a parameter TOML file: its active effects as ``[effects.NAME]`` tables at
    their values (one value per quantity) and the ``[instrument]`` table the command used."""
    from pyactuator.atomic import write_text_atomic

    params = model.params.with_active_effects(model.effects)
    text = params.to_toml()
    inst = dict(_instrument_table(getattr(args, "params", None))) if args is not None else {}
    if args is not None and getattr(args, "sensor_time", None) is not None:
        inst["sensor_time_s"] = float(args.sensor_time)
    if inst:
        text += "[instrument]\n" + "".join(f"{k} = {v!r}\n" for k, v in inst.items())
    return write_text_atomic(path, text)


def read_records(paths, require_voltage: bool = True) -> list:
    """Read measurement CSV files and print, for each, what was read: samples, rate, the channels
    used, unit conversions, ignored columns and absent channels (``Measurement.describe``)."""
    from pyactuator.io.measurement import read_measurement

    records = [read_measurement(p, require_voltage=require_voltage) for p in paths]
    for m in records:
        print(m.describe())
    return records


def add_wave_args(p: argparse.ArgumentParser) -> None:
    """--wave/--amplitude/--frequency/--offset/--rise-time, --drive CSV, --duration, --step."""
    p.add_argument("--wave", choices=["square", "sine", "step"], default="square", help="drive shape (default square)")
    p.add_argument("--amplitude", type=finite_float, default=1.5, metavar="V", help="amplitude [V] (default 1.5)")
    p.add_argument("--frequency", type=positive_float, default=0.1, metavar="HZ", help="frequency [Hz] (default 0.1)")
    p.add_argument("--offset", type=finite_float, default=0.0, metavar="V", help="offset [V] (default 0)")
    p.add_argument("--rise-time", type=positive_float, default=1e-4, metavar="S",
                   help="rise time of each switch [s] (default 1e-4)")
    p.add_argument("--drive", metavar="CSV", help="measured drive: use the time_s, voltage_V columns of this CSV "
                   "(overrides --wave; must start at t = 0; duration and step default to the file's)")
    p.add_argument("--duration", type=positive_float, metavar="S", help="simulated time [s] (default 20)")
    p.add_argument("--step", type=positive_float, default=None, metavar="S", help="output step [s] (default 1e-3)")


def wave_from_args(args):
    """(waveform, output times) from the drive options."""
    from pyactuator.model.waveforms import PiecewiseLinear, make_waveform
    from pyactuator.solvers.native import time_grid

    if args.drive:
        from pyactuator.io.measurement import read_measurement

        meas = read_measurement(args.drive)
        _check_drive_start(args.drive, meas)
        wave = PiecewiseLinear(meas.t_s, meas.voltage_V)
        if args.duration is None and args.step is None:
            return wave, meas.t_s
        if args.duration is not None and args.duration > meas.t_s[-1] * (1 + 1e-9):
            raise ParameterError(f"--drive {args.drive} ends at t = {float(meas.t_s[-1]):.6g} s but --duration is "
                                 f"{args.duration:.6g} s: its last value ({float(meas.voltage_V[-1]):.4g} V) would be "
                                 f"held for {args.duration - float(meas.t_s[-1]):.6g} s; give --duration <= "
                                 f"{float(meas.t_s[-1]):.6g} or a longer drive")
        duration = args.duration or float(meas.t_s[-1])
        step = args.step or float(np.median(np.diff(meas.t_s)))
        if step > duration:
            raise ParameterError(f"--step {step:g} is longer than the drive's {duration:g} s: give a shorter --step")
        _check_samples(duration, step)
        return wave, time_grid(duration, step)
    for option, value in (("--amplitude", args.amplitude), ("--offset", args.offset)):
        if abs(value) > MAX_DRIVE_V:
            raise ParameterError(f"{option} {value:g}: beyond the plausible drive +/-{MAX_DRIVE_V:g} V")
    duration, step = args.duration or 20.0, args.step or 1e-3
    if step > duration:
        raise ParameterError(f"--step {step:g} is longer than --duration {duration:g} s: give --step <= --duration")
    _check_samples(duration, step)
    wave = make_waveform(args.wave, args.amplitude, args.frequency, args.offset, args.rise_time)
    return wave, time_grid(duration, step)


def _check_drive_start(path, meas) -> None:
    """A ``--drive`` file must start at t = 0, where the model starts from rest (nothing is assumed
    before the first sample)."""
    t0, v0 = float(meas.t_s[0]), float(meas.voltage_V[0])
    if t0 < 0:
        raise ParameterError(f"--drive {path}: the time starts at t = {t0:.6g} s; the model starts from rest at "
                             "t = 0: shift the time axis so that the first row is at t = 0")
    if t0 > 0:
        raise ParameterError(f"--drive {path}: the first sample is at t = {t0:.6g} s ({v0:.4g} V), not at t = 0 "
                             "where the model starts from rest; add a row at t = 0 with the voltage applied "
                             "then (e.g. 0,0) or shift the time axis")


#: Largest drive voltage accepted from the command line [V] (the trilayers work at 0.5-3 V).
MAX_DRIVE_V = 1e3
#: Most output samples one run may ask for (50 million: 2 GB of CSV text per channel set).
MAX_SAMPLES = 50_000_000


def _check_samples(duration_s: float, step_s: float) -> None:
    n = duration_s / step_s + 1
    if n > MAX_SAMPLES:
        raise ParameterError(f"--duration {duration_s:g} / --step {step_s:g} gives {n:.3g} output samples; at most "
                             f"{MAX_SAMPLES:.3g} are allowed: use a longer --step or a shorter --duration")


def add_instrument_args(p: argparse.ArgumentParser) -> None:
    """--drive-hold, --sensor-time, --no-offsets: how the recording is read (instrument model)."""
    from pyactuator.io.drive import DRIVE_HOLDS

    p.add_argument("--drive-hold", choices=DRIVE_HOLDS, default=None,
                   help="how the voltage column maps to the applied drive between samples: auto (steps "
                   "detected, placed at a fitted sub-sample instant), zoh (steps at the sample where they "
                   "show), linear (straight lines); default: the file's `# drive_hold` line, else auto")
    p.add_argument("--sensor-time", type=nonneg_float, default=None, metavar="S",
                   help="first-order lag of the displacement sensor [s] (default 0, or the parameter "
                   "file's [instrument] sensor_time_s)")
    p.add_argument("--no-offsets", action="store_true",
                   help="do not fit a constant offset per channel (compare with the raw data)")


def instrument_from_args(args):
    """The :class:`~pyactuator.inference.fit.Instrument` of the options and of the parameter
    file's optional ``[instrument]`` table (the options win)."""
    from pyactuator.inference.fit import Instrument

    fixed = dict(_instrument_table(getattr(args, "params", None)))
    tau = fixed.pop("sensor_time_s", 0.0)
    if getattr(args, "sensor_time", None) is not None:
        tau = args.sensor_time
    return Instrument(offsets=not getattr(args, "no_offsets", False), sensor_time_s=float(tau), fixed=fixed)


def _instrument_table(path) -> dict:
    """The ``[instrument]`` table of a parameter TOML file (empty without a file or table)."""
    if not path:
        return {}
    import tomllib

    from pyactuator.inference.fit.instrument import INSTRUMENT_KEYS

    try:
        with open(path, encoding="utf-8-sig") as fh:
            table = tomllib.loads(fh.read()).get("instrument", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return {}                        # load_parameters reports an unreadable file
    if not isinstance(table, dict):
        raise ParameterError(f"{path}: instrument = {table!r}: must be a table [instrument] with keys "
                             f"{', '.join(INSTRUMENT_KEYS)} (docs/formats.md)")
    out = {}
    for key, value in table.items():
        if key not in INSTRUMENT_KEYS:
            import difflib

            close = difflib.get_close_matches(key, INSTRUMENT_KEYS, n=1)
            raise ParameterError(f"{path}: [instrument] {key}: unknown key"
                                 f"{' (did you mean ' + close[0] + '?)' if close else ''}; "
                                 f"allowed: {', '.join(INSTRUMENT_KEYS)}")
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ParameterError(f"{path}: [instrument] {key} = {value!r}: expected a number (SI units)")
        if not math.isfinite(value) or (key == "sensor_time_s" and value < 0):
            raise ParameterError(f"{path}: [instrument] {key} = {value!r}: must be a finite number"
                                 + (" >= 0 [s]" if key == "sensor_time_s" else " (SI units)"))
        out[key] = float(value)
    return out


#: Figure formats the ``--plot`` options accept (matplotlib's raster and vector back-ends).
PLOT_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff", ".webp")


# the file formats each output option writes (suffix, case-insensitive); an option not listed takes any name
OUTPUT_SUFFIXES = {
    "plot": PLOT_SUFFIXES,
    "plot_steps": PLOT_SUFFIXES,
    "fields": (".npz",),
    "report": (".html", ".htm"),
    "json": (".json",),
}


def check_outputs(args, names: tuple[str, ...] = ("out", "json", "plot", "report", "plot_steps", "fields"),
                  suffixes: dict[str, tuple[str, ...]] | None = None, folders: tuple[str, ...] = ()) -> None:
    """Refuse, before any work, an output path that cannot be written (exit 2, naming the path).

    Every output's folder must exist and be writable (no command creates missing folders, except
    an option in ``folders``, which names a directory that is created inside an existing one);
    the suffix must be one the option writes (:data:`OUTPUT_SUFFIXES`, updated by ``suffixes``,
    e.g. ``{"out": (".toml",)}``); an output may not be an input or another output of the command;
    an existing output file that is write-protected (:func:`_write_protected`) is refused, not replaced.
    """
    from pathlib import Path

    allowed = {**OUTPUT_SUFFIXES, **(suffixes or {})}
    seen: dict[Path, str] = {}
    for name in names:
        value = getattr(args, name, None)
        if not value:
            continue
        option = "--" + name.replace("_", "-")
        path = Path(value).resolve()
        if name in folders:
            _check_writable_folder(option, value, path.parent)
            if path.exists() and not path.is_dir():
                raise ParameterError(f"{option} {value}: exists and is not a folder")
            continue
        _check_writable_folder(option, value, path.parent)
        if path.is_dir():
            raise ParameterError(f"{option} {value}: is a folder; give a file name")
        if path.exists() and _write_protected(path):
            raise ParameterError(f"{option} {value}: the file exists and is write-protected; remove it or "
                                 "give another name (it is not replaced)")
        ok = allowed.get(name)
        if ok and path.suffix.lower() not in ok:
            raise ParameterError(f"{option} {value}: unsupported file type {path.suffix or '(none)'!r}; "
                                 f"allowed: {', '.join(ok)} (docs/formats.md)")
        if path in seen:
            raise ParameterError(f"{option} {value}: the same file as {seen[path]}")
        seen[path] = option
    _check_not_an_input(args, seen)


def _write_protected(path) -> bool:
    """True for a file the user may not write, or one without any write permission bit (``chmod 444``:
    refused even for root, who may write anything, since the protection says "keep this file")."""
    import os
    import stat

    return not os.access(path, os.W_OK) or not (path.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))


def _check_writable_folder(option: str, value: str, folder) -> None:
    import os

    if not folder.is_dir():
        raise ParameterError(f"{option} {value}: the folder {folder} does not exist (create it first)")
    if not os.access(folder, os.W_OK):
        raise ParameterError(f"{option} {value}: the folder {folder} is not writable")


def _check_not_an_input(args, outputs: dict) -> None:
    """An output that would overwrite one of the command's input files is refused."""
    from pathlib import Path

    inputs = [getattr(args, k, None) for k in ("params", "drive", "file")]
    inputs += list(getattr(args, "files", None) or []) + list(getattr(args, "data", None) or [])
    for item in inputs:
        if isinstance(item, str) and Path(item).resolve() in outputs:
            raise ParameterError(f"{outputs[Path(item).resolve()]} {item}: would overwrite an input file")


class Progress:
    """Elapsed-time progress on stderr for a long step (a context manager).

    Silent for steps shorter than ``after_s``; then one line every ``every_s`` seconds
    (``simulating with ngspice, 1000 cells: 6 s``), rewritten in place on a terminal.
    The line is finished (``... done in 14.5 s``) when the step ends.
    """

    def __init__(self, what: str, after_s: float = 2.0, every_s: float = 2.0, stream=None):
        import sys

        self.what, self.after_s, self.every_s = what, after_s, every_s
        self.stream = stream if stream is not None else sys.stderr
        self._shown = False

    def __enter__(self):
        import threading
        import time

        self._t0 = time.perf_counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        import time

        if self._stop.wait(self.after_s):
            return
        while True:
            self._line(f"{self.what}: {time.perf_counter() - self._t0:.0f} s")
            if self._stop.wait(self.every_s):
                return

    def _line(self, text: str, end: bool = False) -> None:
        tty = getattr(self.stream, "isatty", lambda: False)()
        self.stream.write(("\r" + text + ("\n" if end else "")) if tty else text + "\n")
        self.stream.flush()
        self._shown = True

    def __exit__(self, *exc) -> None:
        import time

        self._stop.set()
        self._thread.join()
        if self._shown:
            self._line(f"{self.what}: done in {time.perf_counter() - self._t0:.1f} s", end=True)
