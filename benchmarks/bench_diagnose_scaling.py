"""Cost of one diagnosis against the record length: is it linear in the samples?

One sine record of the bench corpus (tests/independent/bench_corpus.py, ``sine-control``:
a DAC-staircase sine, AR(1) noise, offsets, 50 Hz pick-up) is made at 30 s and sampling
rates giving about 3k, 10k, 30k and 100k samples (``--samples``), and diagnosed at the
defaults (every registered effect, non-linear ones included, up to the step cap), each in
a fresh process (``--repeats`` times; the median is reported).  Printed: seconds per
diagnosis, model evaluations, ms per evaluation, and the log-log slope of time against
samples between the smallest and the largest size (1 = linear).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS_CODE = ROOT / "tests" / "independent"
DURATION_S = 30.0


def make_record(samples: int, folder: Path) -> tuple[Path, Path]:
    """The sine-control record at ``samples`` samples over 30 s, written to ``folder``."""
    sys.path.insert(0, str(CORPUS_CODE))
    import bench_corpus as bc

    rate = (samples - 1) / DURATION_S
    bc.PROFILES["100Hz"] = (rate, samples, None)
    cols, meta = bc.generate_bench_record("sine-control", 0)
    csv = folder / f"sine_{samples}.csv"
    csv.write_text(bc.csv_text(cols, meta["drive"]))
    params = folder / "params.toml"
    params.write_text(bc.gen.NOMINAL_TOML)
    return csv, params


_CHILD = """
import json, sys, time
from pyactuator.inference.diagnose import diagnose
from pyactuator.io.measurement import read_measurement
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import load_parameters
m = read_measurement(sys.argv[1]); model = ActuatorModel(load_parameters(sys.argv[2]))
t0 = time.perf_counter(); d = diagnose(m, model); dt = time.perf_counter() - t0
print(json.dumps({"elapsed_s": dt, "nfev": d.nfev, "added": d.added_effects, "explained": d.residual_explained}))
"""


def time_one(csv: Path, params: Path) -> dict:
    """One diagnosis in a fresh process: its JSON line."""
    out = subprocess.run([sys.executable, "-c", _CHILD, str(csv), str(params)], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    """Command line: ``bench_diagnose_scaling.py [--samples N ...] [--repeats K] [--json FILE]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[3001, 10001, 30001, 100001])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    folder = Path(tempfile.mkdtemp(prefix="diagnose-scaling-"))
    rows = []
    for n in args.samples:
        t0 = time.perf_counter()
        csv, params = make_record(n, folder)
        gen = time.perf_counter() - t0
        runs = [time_one(csv, params) for _ in range(args.repeats)]
        med = statistics.median(r["elapsed_s"] for r in runs)
        row = {"samples": n, "elapsed_s": med, "nfev": runs[0]["nfev"], "added": runs[0]["added"],
               "explained": runs[0]["explained"], "generate_s": gen}
        rows.append(row)
        print(f"{n:7d} samples: diagnosis {med:7.2f} s, {row['nfev']} evaluations "
              f"({1e3 * med / max(row['nfev'], 1):.2f} ms each), added {row['added'] or 'none'}, "
              f"explained {row['explained']}", flush=True)
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        slope = math.log(b["elapsed_s"] / a["elapsed_s"]) / math.log(b["samples"] / a["samples"])
        print(f"log-log slope of time vs samples, {a['samples']} -> {b['samples']}: {slope:.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
