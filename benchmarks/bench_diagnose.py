"""Benchmark of diagnose on the independent corpus: confusion table, false alarms, timing.

The records come from ``tests/independent`` (a simulator that shares no code with
pyactuator: 240-cell ladder, Hermite finite-element beam, exact integration, switches at
random sub-sample instants, AR(1) noise, offsets, sensor lag, sample scatter; its README
says exactly how).  ``--stored`` uses the 30 stored records (10 cases x 3 seeds);
``--seeds K`` generates seeds 0 .. K-1 of every case into a temporary folder first.

Every record is diagnosed from the nominal parameters with every registered effect as a
candidate and ``--steps 3``.  Scoring (issue "Diagnosis that holds on real bench data"):

* control: no effect added and the residual explained;
* one or two built-in effects: exactly those effects added and the residual explained;
* effects outside the built-in list: the residual *not* explained.

Printed: per case the diagnosed effect sets with counts, the hit / explained rates, the
false-alarm rate on the controls, the instrument nuisances recovered against the truth
(offsets, switch instant), the time per diagnosis and per candidate fit (median, max,
evaluations, ms per evaluation).  ``--json FILE`` writes every row.
Runs ``--workers`` processes in parallel (default 2, one per core; the candidates of each
record then run serially).  ``--single CSV PARAMS`` times one record in this process,
serially and with candidate processes (diagnose's ``workers="auto"``); ``--joint PARAMS CSV
CSV ...`` the same for several records diagnosed jointly (issue 12's "three files").
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "independent"


def _diagnose_one(job: tuple[str, str, str, list[str]]) -> dict:
    """Diagnose one record; returns a JSON-ready row."""
    from pyactuator.inference.diagnose import diagnose
    from pyactuator.io.measurement import read_measurement
    from pyactuator.model.actuator import ActuatorModel
    from pyactuator.model.parameters import load_parameters
    from pyactuator.solvers.threads import single_blas_thread

    case, csv, params, truth_effects = job[:4]
    workers = job[4] if len(job) > 4 else 1
    steps = job[5] if len(job) > 5 else 3
    m = [read_measurement(c) for c in csv] if isinstance(csv, list) else read_measurement(csv)
    t0 = time.perf_counter()
    with single_blas_thread():
        d = diagnose(m, ActuatorModel(load_parameters(params)), steps=steps, workers=workers)
    inst = d.chosen.instrument[0]
    per_candidate = {}
    for step in d.steps:
        for c in step.candidates or []:
            per_candidate.setdefault(c.effect, []).append((c.elapsed_s, c.nfev))
    return {"case": case, "file": csv, "truth": truth_effects, "added": d.added_effects,
            "missing_effect": d.missing_effect, "explained": d.residual_explained,
            "elapsed_s": time.perf_counter() - t0, "model_evaluations": d.nfev,
            "current_offset_A": inst.offsets.get("current_A", math.nan),
            "displacement_offset_m": inst.offsets.get("tip_displacement_m", math.nan),
            "drive_delay_s": inst.drive_delay_s, "fitted": d.chosen.values, "candidates": per_candidate}


def _score(row: dict, outside: bool) -> bool:
    if outside:
        return not row["explained"]
    return sorted(row["added"]) == sorted(row["truth"]) and row["explained"]


def _jobs(folder: Path, manifest: dict, steps: int = 3) -> list[tuple]:
    jobs = []
    for case, entry in sorted(manifest.items()):
        for name in sorted(entry["records"]):
            jobs.append((case, str(folder / case / name), str(folder / case / entry["nominal_params"]),
                         list(entry["effects"]), 1, steps))
    return jobs


def _instrument_errors(rows: list[dict], manifest: dict) -> dict[str, list[float]]:
    err: dict[str, list[float]] = {"current_offset_A": [], "displacement_offset_m": [], "drive_delay_s": []}
    for r in rows:
        truth = manifest[r["case"]]["records"][Path(r["file"]).name]["instrument"]
        for key in err:
            if math.isfinite(r[key]):
                err[key].append(r[key] - truth[key])
    return err


def report(rows: list[dict], manifest: dict) -> str:
    """The confusion table and rates as text."""
    lines = [f"{'case':34s} {'n':>3s} {'hit':>5s} {'explained':>9s}  diagnosed (added effects: count)"]
    by_case: dict[str, list[dict]] = {}
    for r in rows:
        by_case.setdefault(r["case"], []).append(r)
    for case, rs in sorted(by_case.items()):
        outside = manifest[case]["outside_list"]
        hits = sum(_score(r, outside) for r in rs)
        expl = sum(r["explained"] for r in rs)
        sets: dict[str, int] = {}
        for r in rs:
            key = "+".join(sorted(r["added"])) or "none"
            sets[key] = sets.get(key, 0) + 1
        lines.append(f"{case:34s} {len(rs):3d} {hits / len(rs):5.0%} {expl / len(rs):9.0%}  "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(sets.items(), key=lambda kv: -kv[1])))
    controls = by_case.get("control", [])
    if controls:
        false = sum(bool(r["added"]) or not r["explained"] for r in controls)
        lines.append(f"false alarms on the controls: {false} of {len(controls)} ({false / len(controls):.0%})")
    for key, e in _instrument_errors(rows, manifest).items():
        if e:
            scale, unit = {"current_offset_A": (1e6, "uA"), "displacement_offset_m": (1e6, "um"),
                           "drive_delay_s": (1e3, "ms")}[key]
            lines.append(f"{key}: fitted - true, mean {statistics.mean(e) * scale:+.3g} {unit}, "
                         f"RMS {math.sqrt(statistics.mean(x * x for x in e)) * scale:.3g} {unit} ({len(e)} records)")
    times = [r["elapsed_s"] for r in rows]
    lines.append(f"time per diagnosis: median {statistics.median(times):.1f} s, max {max(times):.1f} s "
                 f"({len(times)} records)")
    lines.append(candidate_table(rows))
    return "\n".join(lines)


def candidate_table(rows: list[dict]) -> str:
    """Time per candidate fit (every step of every record): median and max [s], evaluations."""
    per: dict[str, list[tuple[float, int]]] = {}
    for r in rows:
        for name, runs in r.get("candidates", {}).items():
            per.setdefault(name, []).extend(runs)
    lines = [f"{'candidate':24s} {'fits':>5s} {'median s':>9s} {'max s':>7s} {'median nfev':>12s} {'ms/eval':>8s}"]
    for name, runs in sorted(per.items(), key=lambda kv: -statistics.median(x[0] for x in kv[1])):
        t = [x[0] for x in runs]
        n = [x[1] for x in runs]
        ms = 1e3 * sum(t) / max(sum(n), 1)
        lines.append(f"{name:24s} {len(runs):5d} {statistics.median(t):9.2f} {max(t):7.2f} "
                     f"{statistics.median(n):12.0f} {ms:8.1f}")
    return "\n".join(lines)


def single_record(csv: str | list[str], params: str, steps: int, workers) -> None:
    """One record (or several, diagnosed jointly) in this process, serial and with candidate
    processes: times per candidate and in total (issue 12: one 30 s record at 100 Hz, three
    files, --effects all)."""
    for w in (1, workers):
        row = _diagnose_one(("single", csv, params, [], w, steps))
        print(f"\nworkers = {w}: {row['elapsed_s']:.2f} s in total, {row['model_evaluations']} model evaluations, "
              f"added {'+'.join(row['added']) or 'none'}")
        print(candidate_table([row]))


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--stored", action="store_true", help="the 30 stored records (default)")
    g.add_argument("--seeds", type=int, metavar="K", help="generate seeds 0..K-1 of every case first")
    ap.add_argument("--cases", nargs="*", help="only these cases")
    ap.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    ap.add_argument("--json", metavar="FILE", help="write every row as JSON")
    ap.add_argument("--single", nargs=2, metavar=("CSV", "PARAMS"),
                    help="time one record (serial and with candidate processes) instead of the corpus")
    ap.add_argument("--joint", nargs="+", metavar="FILE",
                    help="PARAMS CSV CSV ...: time a joint diagnosis of several records instead of the corpus")
    ap.add_argument("--steps", type=int, default=3, help="stepwise steps (default 3)")
    args = ap.parse_args(argv)
    if args.single:
        single_record(args.single[0], args.single[1], args.steps, "auto")
        return 0
    if args.joint:
        single_record(args.joint[1:], args.joint[0], args.steps, "auto")
        return 0
    if args.seeds:
        sys.path.insert(0, str(CORPUS))
        from generator import CASES, write_corpus

        folder = Path(tempfile.mkdtemp(prefix="pyactuator-corpus-"))
        write_corpus(folder, args.cases or list(CASES), list(range(args.seeds)))
    else:
        folder = CORPUS / "records"
    manifest = json.loads((folder / "manifest.json").read_text())
    if args.cases:
        manifest = {k: v for k, v in manifest.items() if k in args.cases}
    jobs = _jobs(folder, manifest, args.steps)
    print(f"{len(jobs)} records from {folder}", flush=True)
    rows = []
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        for row in pool.map(_diagnose_one, jobs):
            rows.append(row)
            print(f"  {row['case']:34s} {Path(row['file']).name:10s} added {'+'.join(row['added']) or 'none':36s} "
                  f"explained {row['explained']!s:5s} {row['elapsed_s']:5.1f} s", flush=True)
    print(report(rows, manifest))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
