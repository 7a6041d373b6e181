"""Confusion table of ``diagnose`` at its defaults on the bench corpus (any drive, messy bench).

The records come from ``tests/independent/bench_corpus.py``, a simulator that shares no
code with pyactuator (its README: DAC-staircase sine, triangle, multisine, square and
step drives, 100 Hz - 1 kHz sampling, AR(1) noise, offsets, mains pick-up, zero drift,
heteroscedastic noise, jittered and dropped time stamps, a drive glitch, a sample of
another size, effects inside and outside pyactuator's list).  ``--seeds K`` generates
seeds 0 .. K-1 of every case (or ``--cases``) into ``--corpus DIR`` (a temporary folder
by default), then diagnoses every record from the case's nominal ``params.toml`` with
every registered effect as a candidate and the default step cap.

A record is **exactly right** (issue "Diagnosis for any experiment"):

* control (incl. the sample of another size): no effect added, residual explained;
* one, two or three built-in effects: ``added_effects`` equals the true set (any order),
  residual explained;
* and, whenever the residual is called explained, R, C and alpha within
  max(5 sigma, 2 %) of the generator's truth (its keys are pyactuator's parameter names);
* outside effects: the residual *not* explained, with a note or feature saying where.

Printed: per case the diagnosed sets with counts and the rate; per category the pooled
rate; the time per record (median, max) and per number of samples.  ``--json FILE``
writes every row.  ``--jobs`` records are diagnosed in parallel (default 2, one per core;
each diagnosis then runs its candidates serially).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS_CODE = ROOT / "tests" / "independent"
BASE = ("through_resistance_ohm", "capacitance_F", "strain_to_charge_m3_C")


def _diagnose_one(job: tuple) -> dict:
    """Diagnose one record at the defaults; a JSON-ready row."""
    from pyactuator.inference.diagnose import diagnose
    from pyactuator.io.measurement import read_measurement
    from pyactuator.model.actuator import ActuatorModel
    from pyactuator.model.parameters import load_parameters
    from pyactuator.solvers.threads import single_blas_thread

    case, csv, params, meta = job
    m = read_measurement(csv)
    t0 = time.perf_counter()
    try:
        with single_blas_thread():
            d = diagnose(m, ActuatorModel(load_parameters(params)), workers=1)
    except Exception as exc:  # a failure is a row of the table, with its reason
        return {"case": case, "file": csv, "error": f"{type(exc).__name__}: {exc}", "samples": int(m.t_s.size),
                "elapsed_s": time.perf_counter() - t0}
    fit = d.chosen
    return {"case": case, "file": csv, "samples": int(m.t_s.size), "added": list(d.added_effects),
            "explained": bool(d.residual_explained), "elapsed_s": time.perf_counter() - t0,
            "fitted": {k: fit.values.get(k) for k in BASE}, "uncertainty": {k: fit.uncertainties.get(k) for k in BASE},
            "truth": {k: meta["truth"].get(k) for k in BASE},
            "instrument_steps": [s.instrument for s in d.steps if s.instrument],
            "features": [f.text for f in d.features], "notes": list(d.notes), "nfev": d.nfev}


def base_within_band(row: dict) -> list[str]:
    """The base parameters outside max(5 sigma, 2 %) of the truth (names with values)."""
    out = []
    for k in BASE:
        v, u, t = row["fitted"].get(k), row["uncertainty"].get(k), row["truth"].get(k)
        if v is None or t is None:
            continue
        u = u if (u is not None and math.isfinite(u)) else 0.0
        if abs(v - t) > max(5.0 * u, 0.02 * abs(t)):
            out.append(f"{k} {v:.4g} vs {t:.4g}")
    return out


def score(row: dict, case: dict) -> tuple[bool, str]:
    """(exactly right, why not) by the module docstring's rule."""
    if "error" in row:
        return False, row["error"]
    bad = base_within_band(row) if row["explained"] else []
    if row["explained"] and bad:
        return False, "explained with " + "; ".join(bad)
    if case["category"] == "outside":
        ok = not row["explained"] and bool(row["features"] or row["notes"])
        return ok, "" if ok else "called explained" if row["explained"] else "no note says where"
    want = sorted(case["effects"])
    if sorted(row["added"]) != want:
        return False, f"added {'+'.join(row['added']) or 'none'}"
    return (True, "") if row["explained"] else (False, "not explained")


def _jobs(folder: Path, manifest: dict) -> list[tuple]:
    jobs = []
    for case, entry in manifest.items():
        for name, meta in entry["records"].items():
            jobs.append((case, str(folder / case / name), str(folder / case / entry["nominal_params"]), meta))
    return jobs


def report(rows: list[dict], manifest: dict) -> str:
    """The confusion table: per case, per category, and timing."""
    lines, by_cat = [], defaultdict(list)
    per_case = defaultdict(list)
    for r in rows:
        per_case[r["case"]].append(r)
    lines.append(f"{'case':50s} {'category':9s} {'right':>7s}  diagnosed (count)")
    for case in manifest:
        rs = per_case.get(case, [])
        if not rs:
            continue
        cat = manifest[case]["category"]
        results = [score(r, manifest[case]) for r in rs]
        right = sum(ok for ok, _ in results)
        by_cat[cat] += [ok for ok, _ in results]
        got = Counter(("error" if "error" in r else ("+".join(sorted(r["added"])) or "none")
                       + (", explained" if r.get("explained") else ", not explained")) for r in rs)
        why = Counter(w for ok, w in results if not ok)
        lines.append(f"{case:50s} {cat:9s} {right:3d}/{len(rs):<3d}  " + "; ".join(f"{k} ({v})" for k, v in got.items())
                     + (("  | misses: " + "; ".join(f"{k} ({v})" for k, v in why.items())) if why else ""))
    lines.append("")
    for cat, oks in by_cat.items():
        lines.append(f"  {cat:9s} {sum(oks):4d}/{len(oks):<4d} = {100 * sum(oks) / len(oks):5.1f} % exactly right")
    times = [r["elapsed_s"] for r in rows]
    lines.append(f"  time per record: median {statistics.median(times):.2f} s, max {max(times):.2f} s")
    by_size = defaultdict(list)
    for r in rows:
        by_size[r["samples"]].append(r["elapsed_s"])
    for n, ts in sorted(by_size.items()):
        lines.append(f"    {n:6d} samples: median {statistics.median(ts):.2f} s, max {max(ts):.2f} s "
                     f"({len(ts)} records)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``bench_diagnose_corpus.py [--seeds K] [--cases ...] [--corpus DIR] [--json FILE]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0 .. K-1 per case (default 10)")
    ap.add_argument("--cases", nargs="+", default=None, help="cases (default: all of bench_corpus.CASES)")
    ap.add_argument("--corpus", default=None, help="folder of the records (generated when it has no manifest)")
    ap.add_argument("--jobs", type=int, default=2, help="records diagnosed in parallel (default 2)")
    ap.add_argument("--json", default=None, help="write every row here")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(CORPUS_CODE))
    from bench_corpus import CASES, write_bench_corpus

    folder = Path(args.corpus or tempfile.mkdtemp(prefix="bench-corpus-"))
    cases = args.cases or list(CASES)
    if not (folder / "manifest.json").exists():
        t0 = time.perf_counter()
        write_bench_corpus(folder, cases, range(args.seeds))
        print(f"generated {len(cases)} cases x {args.seeds} seeds in {folder} ({time.perf_counter() - t0:.0f} s)")
    manifest = {k: v for k, v in json.loads((folder / "manifest.json").read_text()).items() if k in cases}
    jobs = _jobs(folder, manifest)
    rows = []
    with ProcessPoolExecutor(max(1, args.jobs)) as pool:
        for row in pool.map(_diagnose_one, jobs):
            rows.append(row)
            what = row.get("error") or f"added {'+'.join(row['added']) or 'none':40s} explained {row['explained']!s:5s}"
            print(f"  {row['case']:48s} {Path(row['file']).name:10s} {what} {row['elapsed_s']:6.1f} s", flush=True)
    print(report(rows, manifest))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
