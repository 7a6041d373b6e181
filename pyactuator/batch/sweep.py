"""Design sweeps: a grid or a random sample of parameters and drives, one metrics row per point.

::

    import pyactuator as pa
    table = pa.sweep("paper-9375x2000x200", vary=["length_m=5e-3:15e-3:5", "thickness_m=1e-4:3e-4:3"],
                     metrics="tip_amplitude_m,peak_current_A", duration_s=10)

* **Keys** (:func:`sweep_keys`): every flat parameter key (``length_m``, ``capacitance_F``,
  ``sheet_resistance_ohm_sq``, ...), ``EFFECT.KEY`` of an active effect, and the drive's own
  numbers (``amplitude_V``, ``frequency_Hz``, ``offset_V``, ``rise_time_s`` as the waveform has them).
  A varied key replaces that value only: nothing else is rescaled (varying ``length_m`` keeps the
  whole-sample capacitance; vary ``capacitance_F`` with it, or use a parameter file per design).
* **Grid** (:func:`parse_axis`): ``KEY=START:STOP:N`` (N values evenly spaced, ends included) or
  ``KEY=START:STOP:N:log`` (geometric spacing); the points are the product of the axes, the first
  axis varying slowest.
* **Random sample** (:func:`parse_distribution`): ``KEY=normal(MEAN,SD)`` or ``KEY=uniform(LO,HI)``;
  ``samples`` points drawn by :func:`numpy.random.default_rng` (``seed``), one key after the other
  in the order given, so a seed gives the same points everywhere (uncertainty propagation).
  A draw outside a parameter's allowed range (a negative capacitance) is a failed point.
* **Metrics**: :mod:`pyactuator.batch.metrics` (units in the names).
* **Engine**: :mod:`pyactuator.batch.engine`; every point is computed the same way by every engine,
  so the tables are identical (only the ``engine`` and ``elapsed_s`` metadata differ).

The table (:class:`SweepTable`): one row per point, the varied keys, then the metrics, then
``error`` (empty, or why the point failed: its metrics are then NaN); written as the sweep CSV of
docs/formats.md by :meth:`SweepTable.to_csv` and read back by :func:`read_sweep_csv`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from pyactuator.batch.engine import Failure, run_batch
from pyactuator.batch.metrics import METRICS, check_metrics, point_metrics
from pyactuator.errors import ParameterError
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import ActuatorParameters
from pyactuator.model.waveforms import SquareWave, Waveform

__all__ = ["Axis", "Distribution", "SweepSetup", "SweepTable", "METRICS", "DRIVE_KEYS", "parse_axis",
           "parse_distribution", "sweep_keys", "grid_size", "check_grid_size", "grid_points", "MAX_POINTS",
           "sample_points", "evaluate_point", "run_sweep", "sweep", "read_sweep_csv", "as_table"]

#: Drive numbers a sweep may vary (when the waveform has them).
DRIVE_KEYS = ("amplitude_V", "frequency_Hz", "offset_V", "rise_time_s")
#: Most points one sweep may have (grid product or random sample): a point is one native run of
#: about 10-100 ms, so 1e6 points are already 3-30 hours on one core (and the table ~100 MB).
MAX_POINTS = 1_000_000
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_DIST = re.compile(rf"^(normal|uniform)\(\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\)$")


@dataclass(frozen=True)
class Axis:
    """One grid axis: ``key`` and its ``values`` (SI); ``spec`` is the text it came from."""

    key: str
    values: tuple[float, ...]
    spec: str = ""


@dataclass(frozen=True)
class Distribution:
    """One random key: ``kind`` "normal" (``a`` mean, ``b`` standard deviation) or "uniform" (``a`` low,
    ``b`` high), in SI."""

    key: str
    kind: str
    a: float
    b: float

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` values drawn from ``rng``."""
        if self.kind == "normal":
            return rng.normal(self.a, self.b, n)
        return rng.uniform(self.a, self.b, n)

    def describe(self) -> str:
        """``KEY=normal(MEAN,SD)`` / ``KEY=uniform(LO,HI)``."""
        return f"{self.key}={self.kind}({self.a!r},{self.b!r})"


def _split_key(text: str, option: str) -> tuple[str, str]:
    key, eq, rest = text.partition("=")
    if not eq or not key.strip() or not rest.strip():
        raise ParameterError(f"{option} {text!r}: expected KEY=...; see --help")
    return key.strip(), rest.strip()


def parse_axis(text: str) -> Axis:
    """``KEY=START:STOP:N[:log]`` -> :class:`Axis` (N >= 1 values, ends included, rounded to 15
    significant digits)."""
    key, rng = _split_key(text, "--vary")
    parts = rng.split(":")
    usage = "expected KEY=START:STOP:N or KEY=START:STOP:N:log, e.g. length_m=5e-3:15e-3:5"
    if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3].strip() != "log"):
        raise ParameterError(f"--vary {text!r}: {usage}")
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise ParameterError(f"--vary {text!r}: START and STOP must be numbers; {usage}") from None
    try:
        n = int(parts[2])
    except ValueError:
        raise ParameterError(f"--vary {text!r}: N = {parts[2]!r} must be an integer >= 1; {usage}") from None
    if n < 1:
        raise ParameterError(f"--vary {text!r}: N = {n} must be an integer >= 1")
    if n > MAX_POINTS:
        raise ParameterError(f"--vary {text!r}: N = {n} values; a sweep may have at most {MAX_POINTS} points "
                             "(one native run of ~10-100 ms each)")
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise ParameterError(f"--vary {text!r}: START and STOP must be finite")
    if len(parts) == 4:
        if start <= 0 or stop <= 0:
            raise ParameterError(f"--vary {text!r}: a log axis needs START > 0 and STOP > 0")
        values = np.geomspace(start, stop, n) if n > 1 else np.array([start])
    else:
        values = np.linspace(start, stop, n)
    # 15 significant digits: 0.01, not linspace's 0.009999999999999998 (the value meant, to 1e-15)
    return Axis(key, tuple(float(f"{v:.15g}") for v in values), text)


def parse_distribution(text: str) -> Distribution:
    """``KEY=normal(MEAN,SD)`` or ``KEY=uniform(LO,HI)`` -> :class:`Distribution`."""
    key, spec = _split_key(text, "--sample")
    m = _DIST.match(spec.replace(" ", ""))
    usage = "allowed: KEY=normal(MEAN,SD) with SD >= 0 or KEY=uniform(LO,HI) with LO < HI"
    if m is None:
        raise ParameterError(f"--sample {text!r}: distribution {spec!r} not understood; {usage}")
    kind, a, b = m.group(1), float(m.group(2)), float(m.group(3))
    if kind == "normal" and b < 0:
        raise ParameterError(f"--sample {text!r}: SD = {b!r} must be >= 0; {usage}")
    if kind == "uniform" and not a < b:
        raise ParameterError(f"--sample {text!r}: LO = {a!r} must be below HI = {b!r}; {usage}")
    return Distribution(key, kind, a, b)


def sweep_keys(model: ActuatorModel, wave: Waveform) -> list[str]:
    """The keys a sweep of ``model`` driven by ``wave`` may vary (flat, ``EFFECT.KEY``, drive)."""
    keys = list(model.params.flat())
    for eff in model.effects:
        keys += [f"{eff.name}.{p.name}" for p in eff.parameters]
    names = {f.name for f in dataclasses.fields(wave)} if dataclasses.is_dataclass(wave) else set()
    keys += [k for k in DRIVE_KEYS if k in names]
    return keys


def _check_keys(keys: Sequence[str], allowed: list[str]) -> None:
    import difflib

    from pyactuator.model.effects import registry

    seen = set()
    for key in keys:
        effect = key.partition(".")[0]
        if "." in key and effect in registry() and not any(k.startswith(effect + ".") for k in allowed):
            raise ParameterError(f"sweep key {key!r}: effect {effect} is not active; add it with --add {effect} "
                                 "(or an [effects.NAME] table in the parameter file)")
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            raise ParameterError(f"sweep key {key!r}: unknown{' (did you mean ' + close[0] + '?)' if close else ''}; "
                                 f"allowed: {', '.join(allowed)}")
        if key in seen:
            raise ParameterError(f"sweep key {key!r} given twice")
        seen.add(key)


def grid_size(axes: Sequence[Axis]) -> int:
    """Number of points of the grid (the product of the axes' lengths)."""
    return math.prod(len(a.values) for a in axes)


def check_grid_size(axes: Sequence[Axis]) -> None:
    """Refuse a grid of more than :data:`MAX_POINTS` points, naming the product and the axes."""
    n = grid_size(axes)
    if n > MAX_POINTS:
        product = " x ".join(f"{len(a.values)} ({a.key})" for a in axes)
        raise ParameterError(f"the grid of the --vary axes has {product} = {n} points; at most {MAX_POINTS} "
                             "are allowed (one native run of ~10-100 ms each): use fewer values per axis or a "
                             "random sample (--sample, --samples K)")


def grid_points(axes: Sequence[Axis]) -> list[dict[str, float]]:
    """The product of the axes (first axis slowest), one ``{key: value}`` per point
    (at most :data:`MAX_POINTS`, :func:`check_grid_size`)."""
    check_grid_size(axes)
    return [dict(zip([a.key for a in axes], combo)) for combo in itertools.product(*(a.values for a in axes))]


def sample_points(dists: Sequence[Distribution], samples: int, seed: int | None) -> list[dict[str, float]]:
    """``samples`` random points (1 to :data:`MAX_POINTS`): each distribution draws its ``samples``
    values in turn from one :func:`numpy.random.default_rng` (``seed``: an integer >= 0, or None for
    fresh entropy)."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ParameterError(f"samples = {samples!r}: must be an integer >= 1")
    if samples > MAX_POINTS:
        raise ParameterError(f"samples = {samples} (--samples): at most {MAX_POINTS} points are allowed "
                             "(one native run of ~10-100 ms each)")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise ParameterError(f"seed = {seed!r} (--seed): must be an integer >= 0, or None")
    rng = np.random.default_rng(None if seed is None else int(seed))
    cols = {d.key: d.draw(rng, int(samples)) for d in dists}
    return [{k: float(v[j]) for k, v in cols.items()} for j in range(int(samples))]


@dataclass(frozen=True)
class SweepSetup:
    """Everything a worker needs to compute one point: the base ``model``, the ``wave``, the run
    (``duration_s``, ``step_s`` [s]), ``cells``, ``layout`` and the ``metrics``."""

    model: ActuatorModel
    wave: Waveform
    duration_s: float
    step_s: float
    cells: int
    layout: str
    metrics: tuple[str, ...]


def evaluate_point(setup: SweepSetup, point: Mapping[str, float]) -> dict[str, float]:
    """The metrics of one point: the base model with the point's values, simulated natively."""
    flat = {k: v for k, v in point.items() if "." not in k and k not in DRIVE_KEYS}
    drive = {k: v for k, v in point.items() if k in DRIVE_KEYS}
    params = setup.model.params.replace(**flat) if flat else setup.model.params
    for key, v in point.items():
        if "." in key:
            eff, _, name = key.partition(".")
            params = params.with_effect_parameters(eff, **{name: v})
    wave = dataclasses.replace(setup.wave, **drive) if drive else setup.wave
    disc = setup.model.with_params(params).discretise(setup.cells, setup.layout)
    return point_metrics(disc, wave, setup.duration_s, setup.step_s, setup.metrics)


@dataclass
class SweepTable:
    """A sweep's result: ``keys`` (varied), ``metrics``, ``columns`` (name -> array, one entry per
    point), ``errors`` (per point: "" or why it failed) and ``meta`` (``engine``, drive, run, ...)."""

    keys: list[str]
    metrics: list[str]
    columns: dict[str, np.ndarray]
    errors: list[str]
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.errors)

    @property
    def failed(self) -> list[int]:
        """Indices of the failed points."""
        return [k for k, e in enumerate(self.errors) if e]

    def to_records(self) -> np.ndarray:
        """A numpy structured array: the keys, the metrics (float) and ``error`` (str)."""
        width = max([1] + [len(e) for e in self.errors])
        dtype = [(n, float) for n in self.keys + self.metrics] + [("error", f"U{width}")]
        out = np.zeros(len(self), dtype=dtype)
        for n in self.keys + self.metrics:
            out[n] = self.columns[n]
        out["error"] = self.errors
        return out

    def to_frame(self):
        """A pandas DataFrame (pandas must be installed), ``attrs`` holding the metadata and the keys."""
        import pandas as pd

        df = pd.DataFrame({n: self.columns[n] for n in self.keys + self.metrics} | {"error": self.errors})
        df.attrs.update(self.meta)
        df.attrs["keys"] = list(self.keys)
        return df

    def to_csv(self, path: str | Path) -> Path:
        """Write the sweep CSV (docs/formats.md), atomically; returns the path."""
        lines = [f"# {k} = {v}" for k, v in self.meta.items()]
        lines.append(",".join(self.keys + self.metrics + ["error"]))
        for k in range(len(self)):
            vals = [_num(self.columns[n][k]) for n in self.keys + self.metrics]
            lines.append(",".join(vals + [_text(self.errors[k])]))
        return _write_atomic(Path(path), "\n".join(lines) + "\n")


def _num(v: float) -> str:
    return "" if not math.isfinite(v) else repr(float(v))


def _text(s: str) -> str:
    """A CSV cell: quoted when it holds a comma, quote or line break (quotes doubled)."""
    s = s.replace("\r", " ").replace("\n", " ")
    return f'"{s.replace(chr(34), chr(34) * 2)}"' if ("," in s or '"' in s) else s


def _write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` atomically (:func:`pyactuator.atomic.write_text_atomic`)."""
    from pyactuator.atomic import write_text_atomic

    return write_text_atomic(path, text)


def read_sweep_csv(path: str | Path) -> SweepTable:
    """Read a sweep CSV written by :meth:`SweepTable.to_csv` (keys = the columns before the first metric)."""
    import csv

    p = Path(path)
    meta, rows = {}, []
    with p.open(encoding="utf-8", newline="") as fh:
        body = []
        for line in fh:
            if line.startswith("#") and not body:
                k, _, v = line[1:].partition("=")
                meta[k.strip()] = v.strip()
            else:
                body.append(line)
    reader = csv.reader(body)
    header = next(reader, None)
    if not header or header[-1] != "error":
        raise ParameterError(f"{p}: not a sweep table (the header must end with an error column)")
    rows = list(reader)
    names = header[:-1]
    first = next((k for k, n in enumerate(names) if n in METRICS), len(names))
    cols = {n: np.array([float(r[j]) if r[j] else math.nan for r in rows]) for j, n in enumerate(names)}
    return SweepTable(names[:first], names[first:], cols, [r[-1] for r in rows], meta)


def as_table(table: SweepTable):
    """What :func:`sweep` returns: a pandas DataFrame when pandas is installed, else a structured array."""
    try:
        import pandas  # noqa: F401
    except ImportError:
        return table.to_records()
    return table.to_frame()


def _model_of(params) -> ActuatorModel:
    from pyactuator.model.parameters import preset

    if isinstance(params, ActuatorModel):
        return params
    if isinstance(params, str):
        return ActuatorModel.from_parameters(preset(params))
    if isinstance(params, ActuatorParameters):
        return ActuatorModel.from_parameters(params)
    raise ParameterError(f"params = {params!r}: give a preset name, ActuatorParameters or an ActuatorModel")


def _points(vary, sample, samples, seed) -> tuple[list[str], list[dict[str, float]], dict[str, str]]:
    """(keys, points, metadata) of a grid or a random sample."""
    if vary and sample:
        raise ParameterError("give grid axes (vary) or random distributions (sample), not both")
    if sample:
        if isinstance(sample, Mapping):
            sample = [f"{k}={v}" for k, v in sample.items()]
        dists = [d if isinstance(d, Distribution) else parse_distribution(d) for d in sample]
        if samples is None:
            raise ParameterError("a random sample needs samples (--samples K)")
        pts = sample_points(dists, samples, seed)
        return [d.key for d in dists], pts, {"mode": "sample", "sample": "; ".join(d.describe() for d in dists),
                                            "samples": str(samples), "seed": str(seed)}
    if not vary:
        raise ParameterError("nothing to sweep: give grid axes (--vary KEY=START:STOP:N[:log]) or "
                             "distributions (--sample KEY=normal(MEAN,SD) --samples K)")
    if isinstance(vary, Mapping):
        axes = [Axis(k, tuple(float(x) for x in np.atleast_1d(v)), f"{k}=list") if not isinstance(v, str)
                else parse_axis(f"{k}={v}") for k, v in vary.items()]
    else:
        axes = [a if isinstance(a, Axis) else parse_axis(a) for a in vary]
    if any(len(a.values) == 0 for a in axes):
        raise ParameterError("a grid axis has no values")
    return [a.key for a in axes], grid_points(axes), {"mode": "grid", "vary": "; ".join(a.spec for a in axes)}


def run_sweep(params="paper-9375x2000x200", vary=None, sample=None, samples: int | None = None,
              seed: int | None = 0, wave: Waveform | None = None, duration_s: float = 20.0, step_s: float = 1e-3,
              metrics="default", cells: int = 10, layout: str = "centred", workers: int | None = None,
              scheduler: str | None = None, chunk: int | None = None,
              progress: Callable[[int, int], Any] | None = None, meta: Mapping[str, str] | None = None) -> SweepTable:
    """Run a sweep and return the :class:`SweepTable` (see the module docstring).

    Parameters
    ----------
    params : preset name, :class:`ActuatorParameters` or :class:`ActuatorModel` (its effects stay on).
    vary : grid axes: ``["KEY=START:STOP:N[:log]", ...]``, :class:`Axis` objects or ``{key: values}``.
    sample, samples, seed : random keys ``["KEY=normal(MEAN,SD)", "KEY=uniform(LO,HI)"]`` (or a dict
        ``{key: "normal(..)"}``), the number of points and the seed.
    wave : the drive (default ``SquareWave(1.5, 0.1)``, the paper's).
    duration_s, step_s : simulated time and output step [s].
    metrics : "default" (every metric but the efficiencies), "all", or names (list or "a,b").
    cells, layout : discretisation.
    workers, scheduler, chunk, progress : the engine (:func:`pyactuator.batch.engine.run_batch`).
    meta : extra ``# key = value`` lines for the table.
    """
    model = _model_of(params)
    wave = SquareWave(1.5, 0.1) if wave is None else wave
    names = check_metrics(metrics)
    keys, points, info = _points(vary, sample, samples, seed)
    _check_keys(keys, sweep_keys(model, wave))
    from pyactuator.solvers.native import time_grid

    time_grid(duration_s, step_s)                       # refuse a bad run before starting any engine
    setup = SweepSetup(model, wave, float(duration_s), float(step_s), int(cells), layout, names)
    t0 = time.perf_counter()
    results, engine = run_batch(partial(evaluate_point, setup), points, workers=workers, scheduler=scheduler,
                                chunk=chunk, progress=progress)
    columns = {k: np.array([p[k] for p in points]) for k in keys}
    for m in names:
        columns[m] = np.array([math.nan if isinstance(r, Failure) else r[m] for r in results])
    errors = [r.reason if isinstance(r, Failure) else "" for r in results]
    head = {"pyactuator": "sweep", "engine": engine.describe(), "params": model.params.name,
            "effects": ",".join(model.effect_names) or "none", "drive": wave.describe(),
            "duration_s": repr(float(duration_s)), "step_s": repr(float(step_s)), "cells": str(cells),
            "layout": layout, **info, "points": str(len(points)), "failed": str(sum(1 for e in errors if e)),
            "elapsed_s": f"{time.perf_counter() - t0:.3f}", "engine_start_s": f"{engine.start_s:.3f}"}
    head.update(meta or {})
    return SweepTable(keys, list(names), columns, errors, head)


def sweep(params="paper-9375x2000x200", vary=None, sample=None, samples: int | None = None,
          seed: int | None = 0, **kwargs):
    """A sweep as a table: a pandas DataFrame if pandas is installed, else a numpy structured array
    (columns: the varied keys, the metrics, ``error``).  Arguments: :func:`run_sweep`."""
    return as_table(run_sweep(params, vary, sample, samples, seed, **kwargs))
