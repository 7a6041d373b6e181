"""Run every example script with --out DIR (what `make demo` does)."""

from __future__ import annotations

import argparse
import runpy
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def scripts() -> list[Path]:
    """The example scripts (every examples/*.py except helpers and this runner)."""
    return sorted(p for p in HERE.glob("*.py") if not p.name.startswith("_") and p.name != "run_all.py")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default="demo-output")
    args = p.parse_args(argv)
    sys.path.insert(0, str(HERE))
    failed = []
    for i, script in enumerate(scripts(), 1):
        print(f"[{i}/{len(scripts())}] {script.name}", flush=True)
        t0 = time.perf_counter()
        mod = runpy.run_path(str(script), run_name="example")
        code = mod["main"](["--out", args.out])
        print(f"    done in {time.perf_counter() - t0:.1f} s", flush=True)
        if code:
            failed.append(script.name)
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
