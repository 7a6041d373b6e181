"""One fit or one diagnosis per sample, in parallel: the characterisation of a batch of samples.

A *sample* is one measurement file, or the files of one sample that a regular expression groups
(:func:`group_files`: ``group_by=r"(S\\d+)_"`` puts ``S1_0.5V.csv`` and ``S1_1.5V.csv`` together,
fitted jointly).  Files are read by the caller (so the workers need no access to them) and every
sample is one task of :func:`pyactuator.batch.engine.run_batch` (in-process, LocalCluster or a
running Dask cluster); a sample whose fit raises is reported with its reason, the others go on.

* :func:`fit_each` runs :func:`pyactuator.inference.fit.fit_model` per sample and gives an
  :class:`EachTable` of fitted values with their standard uncertainties (the ``fit --json``
  object per sample, plus the spread of each parameter over the samples);
* :func:`diagnose_each` runs :func:`pyactuator.inference.diagnose.diagnose` per sample: which
  effect is missing per sample, and how often.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from pyactuator.batch.engine import Failure, run_batch
from pyactuator.errors import ParameterError

__all__ = ["EachTable", "group_files", "sample_names", "fit_each", "diagnose_each"]


def group_files(paths: Sequence[str | Path], group_by: str | None = None) -> dict[str, list[str]]:
    """Samples -> their files.  Without ``group_by`` every file is a sample (named by
    :func:`sample_names`);
    with it, files whose *names* give the same match of the regular expression (its first group when
    it has one, else the whole match) form one sample.  A file the expression does not match, or a
    bad expression, is a ParameterError."""
    if group_by is None:
        return {name: [str(p)] for name, p in zip(sample_names(paths), paths)}
    try:
        rx = re.compile(group_by)
    except re.error as exc:
        raise ParameterError(f"--group-by {group_by!r}: not a regular expression ({exc})") from None
    out = {}
    for p in paths:
        m = rx.search(Path(p).name)
        if m is None:
            raise ParameterError(f"--group-by {group_by!r}: does not match the file name {Path(p).name!r} "
                                 "(each file must belong to a sample)")
        key = m.group(1) if rx.groups and m.group(1) is not None else m.group(0)
        out.setdefault(key, []).append(str(p))
    return out


def sample_names(paths: Sequence[str | Path]) -> list[str]:
    """One name per file: its stem, or as many of its last folders as make it unique
    (``control/seed0`` beside ``strain_lag/seed0``).  The same file twice is a ParameterError."""
    parts = [Path(p).with_suffix("").parts for p in paths]
    seen: dict[Path, int] = {}
    for k, p in enumerate(paths):
        same = Path(p).resolve()
        if same in seen:
            raise ParameterError(f"{p}: given twice (as file {seen[same] + 1} and {k + 1})")
        seen[same] = k
    names = []
    for q in parts:
        depth = 1
        while depth < len(q) and sum(r[-depth:] == q[-depth:] for r in parts) > 1:
            depth += 1
        names.append("/".join(q[-depth:]))
    return names


def _samples(samples, group_by) -> dict[str, list]:
    """{sample: [Measurement, ...]} from paths, Measurements, or a dict of either."""
    from pyactuator.io.measurement import Measurement, read_measurement

    if isinstance(samples, Mapping):
        groups = {str(k): list(v) if isinstance(v, (list, tuple)) else [v] for k, v in samples.items()}
    else:
        items = list(samples)
        if all(isinstance(m, Measurement) for m in items):
            names = sample_names([m.source or f"sample {k}" for k, m in enumerate(items)])
            groups = {name: [m] for name, m in zip(names, items)}
        else:
            groups = group_files(items, group_by)
    if not groups:
        raise ParameterError("no sample given")
    return {k: [m if isinstance(m, Measurement) else read_measurement(m) for m in v] for k, v in groups.items()}


def _fit_task(model, free, kwargs, measurements) -> dict:
    from pyactuator.inference.fit import fit_model

    return fit_model(measurements, model, free, **kwargs).to_dict()


def _diagnose_task(model, kwargs, measurements) -> dict:
    from pyactuator.inference.diagnose import diagnose

    return diagnose(measurements, model, **kwargs).to_dict()


@dataclass
class EachTable:
    """Per-sample results of :func:`fit_each` / :func:`diagnose_each`.

    ``kind`` "fit" or "diagnose"; ``samples`` names; ``files`` per sample; ``results`` per sample
    the ``fit --json`` / ``diagnose --json`` object (None when it failed); ``errors`` ("" or why);
    ``free`` the fitted parameters (fit); ``meta`` (``engine``, ...).
    """

    kind: str
    samples: list[str]
    files: list[list[str]]
    results: list[dict | None]
    errors: list[str]
    free: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.samples)

    def values(self, name: str) -> np.ndarray:
        """Fitted ``name`` per sample (NaN where the sample failed or has no such value)."""
        return np.array([_get(r, "fitted", name) for r in self.results])

    def uncertainties(self, name: str) -> np.ndarray:
        """Standard uncertainty of ``name`` per sample (NaN where unknown)."""
        return np.array([_get(r, "uncertainty", name) for r in self.results])

    def spread(self) -> dict[str, dict[str, float]]:
        """Per fitted parameter over the samples that succeeded: n, mean, sd (n - 1), min, max, relative sd."""
        out = {}
        for name in self.parameter_names():
            v = self.values(name)
            v = v[np.isfinite(v)]
            sd = float(np.std(v, ddof=1)) if v.size > 1 else math.nan
            mean = float(np.mean(v)) if v.size else math.nan
            out[name] = {"n": int(v.size), "mean": mean, "sd": sd,
                         "min": float(v.min()) if v.size else math.nan,
                         "max": float(v.max()) if v.size else math.nan,
                         "relative_sd": sd / abs(mean) if v.size > 1 and mean else math.nan}
        return out

    def parameter_names(self) -> list[str]:
        """The fitted parameters (fit: ``free``; diagnose: the union of the chosen models' fitted ones)."""
        if self.kind == "fit":
            return list(self.free)
        names: list[str] = []
        for r in self.results:
            for n in (_chosen(r) or {}).get("fitted", {}):
                if n not in names:
                    names.append(n)
        return names

    def counts(self) -> dict[str, int]:
        """Diagnose: how many samples miss each effect ("none": nothing missing, "failed")."""
        out: dict[str, int] = {}
        for r, e in zip(self.results, self.errors):
            key = "failed" if e else (r.get("missing_effect") or "none")
            out[key] = out.get(key, 0) + 1
        return out

    def channels(self) -> list[str]:
        """The channels with an NRMSE in any sample."""
        names: list[str] = []
        for r in self.results:
            for c in (_chosen(r) or {}).get("nrmse", {}):
                if c not in names:
                    names.append(c)
        return names

    def rows(self) -> tuple[list[str], list[list[str]]]:
        """(header, rows of text) of the CSV table."""
        params, chans = self.parameter_names(), self.channels()
        head = ["sample", "files", "status"]
        if self.kind == "diagnose":
            head += ["missing_effect", "added_effects", "residual_explained"]
        head += [c for p in params for c in (p, f"{p}_sigma")] + ["chi2_reduced"]
        head += [f"nrmse_{c}" for c in chans] + ["error"]
        rows = []
        for k, r in enumerate(self.results):
            ch = _chosen(r) or {}
            row = [self.samples[k], ";".join(self.files[k]), "failed" if r is None else str(_status(r))]
            if self.kind == "diagnose":
                row += ["" if r is None else (r.get("missing_effect") or "none"),
                        "" if r is None else " ".join(r.get("added_effects", [])),
                        "" if r is None else str(bool(r.get("residual_explained"))).lower()]
            for p in params:
                row += [_cell(_get(r, "fitted", p)), _cell(_get(r, "uncertainty", p))]
            row += [_cell(ch.get("chi2_reduced"))] + [_cell(ch.get("nrmse", {}).get(c)) for c in chans]
            rows.append(row + [self.errors[k]])
        return head, rows

    def to_csv(self, path: str | Path) -> Path:
        """Write the table as CSV (``#`` metadata lines, one row per sample), atomically."""
        import csv
        import io

        from pyactuator.batch.sweep import _write_atomic

        buf = io.StringIO()
        buf.write("".join(f"# {k} = {v}\n" for k, v in self.meta.items()))
        head, rows = self.rows()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(head)
        writer.writerows(rows)
        return _write_atomic(Path(path), buf.getvalue())

    def to_dict(self) -> dict:
        """The JSON object: ``meta``, ``samples`` (name, files, error, result), ``spread`` (and ``counts``)."""
        out = {"kind": self.kind, "meta": dict(self.meta), "free": list(self.free),
               "samples": [{"sample": s, "files": f, "error": e or None, "result": r}
                           for s, f, r, e in zip(self.samples, self.files, self.results, self.errors)],
               "spread": self.spread()}
        if self.kind == "diagnose":
            out["counts"] = self.counts()
        return out

    def summary(self) -> str:
        """A text table: per sample its status and values, then the spread (and the counts)."""
        params = self.parameter_names()
        lines = [f"{self.kind} of {len(self)} sample(s) on {self.meta.get('engine', '?')}:"]
        for k, s in enumerate(self.samples):
            r = self.results[k]
            if r is None:
                lines.append(f"  {s}: failed: {self.errors[k]}")
                continue
            vals = ", ".join(f"{p} = {_get(r, 'fitted', p):.5g} +/- {_get(r, 'uncertainty', p):.2g}"
                             for p in params if math.isfinite(_get(r, "fitted", p)))
            extra = f" missing {r.get('missing_effect') or 'none'};" if self.kind == "diagnose" else ""
            lines.append(f"  {s}: {_status(r)};{extra} {vals}")
        for p, st in self.spread().items():
            lines.append(f"  spread {p}: mean {st['mean']:.5g}, sd {st['sd']:.3g} ({st['n']} samples)")
        if self.kind == "diagnose":
            lines.append("  missing effect: " + ", ".join(f"{k} {v}/{len(self)}" for k, v in self.counts().items()))
        return "\n".join(lines)


def _chosen(r: dict | None) -> dict | None:
    """The fit object of a result (fit: the result itself; diagnose: its chosen model)."""
    if r is None:
        return None
    return r.get("chosen", r)


def _status(r: dict) -> str:
    return r.get("status") or r.get("baseline", {}).get("status", "done")


def _get(r: dict | None, what: str, name: str) -> float:
    ch = _chosen(r)
    v = None if ch is None else ch.get(what, {}).get(name)
    return math.nan if v is None else float(v)


def _cell(v) -> str:
    return "" if v is None or not math.isfinite(float(v)) else repr(float(v))


def _run(kind, task, samples, group_by, workers, scheduler, progress, meta, free=()) -> EachTable:
    groups = _samples(samples, group_by)
    names = list(groups)
    results, engine = run_batch(task, [groups[n] for n in names], workers=workers, scheduler=scheduler,
                                chunk=1, progress=progress)
    files = [[m.source or f"{n} #{j}" for j, m in enumerate(groups[n])] for n in names]
    ok = [None if isinstance(r, Failure) else r for r in results]
    errors = [r.reason if isinstance(r, Failure) else "" for r in results]
    head = {"pyactuator": f"{kind} --each", "engine": engine.describe(), "samples": str(len(names)),
            "failed": str(sum(1 for e in errors if e)), **(meta or {})}
    return EachTable(kind, names, files, ok, errors, list(free), head)


def fit_each(samples, model, free: Sequence[str] | str, *, group_by: str | None = None, workers: int | None = None,
             scheduler: str | None = None, progress: Callable[[int, int], Any] | None = None,
             meta: Mapping[str, str] | None = None, **fit_kwargs) -> EachTable:
    """Fit ``free`` parameters of ``model`` to every sample separately (in parallel).

    ``samples``: file paths (one sample each, or grouped by the regular expression ``group_by``),
    :class:`~pyactuator.io.measurement.Measurement` objects, or ``{sample: [files or Measurements]}``.
    ``fit_kwargs`` go to :func:`pyactuator.inference.fit.fit_model` (``cells``, ``bounds``,
    ``max_nfev``, ``channels``, ``noise``, ``instrument``, ...; no ``progress``).  Engine:
    ``workers`` / ``scheduler`` as :func:`pyactuator.batch.engine.run_batch`.
    """
    from pyactuator.model.actuator import ActuatorModel

    free = [s.strip() for s in free.split(",") if s.strip()] if isinstance(free, str) else list(free)
    model = model if isinstance(model, ActuatorModel) else ActuatorModel.from_parameters(model)
    fit_kwargs.pop("progress", None)
    return _run("fit", partial(_fit_task, model, free, fit_kwargs), samples, group_by, workers, scheduler,
                progress, meta, free)


def diagnose_each(samples, model, *, group_by: str | None = None, workers: int | None = None,
                  scheduler: str | None = None, progress: Callable[[int, int], Any] | None = None,
                  meta: Mapping[str, str] | None = None, **diagnose_kwargs) -> EachTable:
    """Diagnose every sample separately (in parallel): which effect is missing, per sample and how often.

    ``samples`` and the engine as :func:`fit_each`; ``diagnose_kwargs`` go to
    :func:`pyactuator.inference.diagnose.diagnose` (``effects``, ``cells``, ``steps``, ``max_nfev``, ...).
    """
    from pyactuator.model.actuator import ActuatorModel

    model = model if isinstance(model, ActuatorModel) else ActuatorModel.from_parameters(model)
    diagnose_kwargs.pop("progress", None)
    return _run("diagnose", partial(_diagnose_task, model, diagnose_kwargs), samples, group_by, workers,
                scheduler, progress, meta)
