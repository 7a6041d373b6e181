"""The modal recursion on grids with dropped samples: lfilter per run, one scan, the filled grid.

``ModalSystem.simulate`` steps the exact recursion over every grid interval when the drive
is not piecewise linear on few segments (a sine, a multisine, a measured drive).  Runs of
equal steps of at least ``LFILTER_MIN_RUN`` samples go through ``scipy.signal.lfilter``
(one call per mode and run); shorter runs are scanned, all modes at once.  A DAQ that drops
a few per cent of its samples makes runs of ~20-50 equal steps: per-run lfilter calls then
cost far more than the arithmetic.  This benchmark times one response of the native solver
(clamp current and tip, N = 10, paper preset + 20 ohm/sq sheet, the fit's call) to a 0.2 Hz
sine sampled at 1 kHz for 25 s, on the uniform grid and with 2 % of the samples dropped
at random, in three configurations in the same run (best of ``--repeats``): lfilter per run
of >= 24 equal steps, no filling (the code before this benchmark); runs under 256 scanned;
and the default, a grid with dropped samples filled to its uniform superset
(``modal.uniform_fill``: one lfilter per mode).  Printed with the largest difference from
the first configuration (the same exact recursion, reordered).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import pyactuator.solvers.modal as modal
from pyactuator.model.actuator import ActuatorModel
from pyactuator.model.parameters import preset
from pyactuator.model.waveforms import PiecewiseLinear
from pyactuator.solvers import make_solver

OUTPUTS = ["current_A", "tip_displacement_m"]


def grids(rate_Hz: float = 1000.0, duration_s: float = 25.0, drop: float = 0.02, seed: int = 0):
    """{"uniform": t, "dropped 2 %": t} [s]."""
    t = np.arange(int(rate_Hz * duration_s) + 1) / rate_Hz
    keep = np.random.default_rng(seed).random(t.size) > drop
    keep[[0, -1]] = True
    return {"uniform": t, f"dropped {drop:.0%}": t[keep]}


def best_time(call, repeats: int) -> tuple[float, dict]:
    """Best wall time [s] of ``repeats`` calls and the last result."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = call()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv: list[str] | None = None) -> int:
    """Command line: ``bench_modal_grid.py [--repeats K] [--thresholds N ...]``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    model = ActuatorModel(preset("paper-9375x2000x200").replace(sheet_resistance_ohm_sq=20.0))
    solver = make_solver(model, 10)
    default = modal.LFILTER_MIN_RUN, modal.FILL_MAX_ADDED
    configs = {"lfilter runs >= 24, no fill": (24, -1.0), "scan runs < 256, no fill": (256, -1.0),
               "filled grid (default)": default}
    for name, t in grids().items():
        wave = PiecewiseLinear(t, 1.5 * np.sin(2 * np.pi * 0.2 * t))
        ref = None
        for label, (modal.LFILTER_MIN_RUN, modal.FILL_MAX_ADDED) in configs.items():
            dt, out = best_time(lambda: solver.response(wave, t, OUTPUTS), args.repeats)
            ref = out if ref is None else ref
            diff = max(float(np.max(np.abs(out[k] - ref[k])) / np.max(np.abs(ref[k]))) for k in OUTPUTS)
            print(f"{name:12s} {t.size:6d} samples  {label:28s}: {dt * 1e3:8.2f} ms"
                  f"  (max diff vs the first {diff:.1e} of the peak)")
    modal.LFILTER_MIN_RUN, modal.FILL_MAX_ADDED = default
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
