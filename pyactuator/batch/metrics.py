"""Metrics of one simulated design point, each named with its unit.

Every metric is computed from one native-solver run from rest on the uniform output grid
merged with the drive's breakpoints (:func:`pyactuator.analysis.energy.energy_time_grid`:
the drive is linear between samples, so the switching instants are samples).  For a periodic
drive (square, sine) of period T = 1 / f, "the last period" is the last *complete* drive
period [k T, (k + 1) T] inside the run, "the last half period" the last complete
[k T/2, (k + 1) T/2]; a step drive, or a run shorter than one period, uses the whole run.
Integrals are trapezoidal on the output grid (cumulative, read at the window ends by linear
interpolation).

``tip_amplitude_m`` [m]
    half the peak-to-peak tip displacement over the last period (the largest |tip
    displacement| for a step drive or a run shorter than a period);
``peak_current_A`` [A]
    largest |clamp current| over the run;
``rise_time_63_s`` [s]
    from the first switch (t = 0 for square and sine, ``start_s`` for a step) to the first
    instant the tip has moved 63 % (1 - 1/e) of the way to its plateau, the tip displacement
    at the end of the first half period (of the run for a step), interpolated linearly between
    samples (NaN when the plateau equals the start);
``charge_per_half_period_C`` [C]
    |integral of the clamp current| over the last half period (the whole run for a step);
``energy_per_cycle_J`` [J]
    integral of V i over the last period (electrical energy injected at the clamp);
``efficiency_electrochemical_max``, ``efficiency_mechanical_max``, ``efficiency_global_max``,
``efficiency_conversion_max`` [1]
    the maxima over the run of the instantaneous efficiencies eta_e, eta_m, eta_g, eta_c of
    :mod:`pyactuator.analysis.energy` (fig. 15 of the paper; ratios of energies since t = 0);
    they need the fields and the energy analysis (about 3x the cost of the other metrics);
``first_resonance_Hz`` [Hz]
    lowest undamped natural frequency of the discretised beam (no drive needed).
"""

from __future__ import annotations

import math

import numpy as np

from pyactuator.model.waveforms import SineWave, SquareWave, StepWave, Waveform

__all__ = ["METRICS", "DEFAULT_METRICS", "ENERGY_METRICS", "point_metrics", "check_metrics"]

#: Every metric: name -> one-line meaning (unit in the name; efficiencies are ratios, unit 1).
METRICS: dict[str, str] = {
    "tip_amplitude_m": "half the peak-to-peak tip displacement over the last drive period [m]",
    "peak_current_A": "largest |clamp current| over the run [A]",
    "rise_time_63_s": "time from the first switch to 63 % of the tip plateau [s]",
    "charge_per_half_period_C": "|charge| through the clamp over the last half period [C]",
    "energy_per_cycle_J": "electrical energy injected at the clamp over the last period [J]",
    "efficiency_electrochemical_max": "max over the run of eta_e = E_e,st / E_e,in (energy analysis) [1]",
    "efficiency_mechanical_max": "max over the run of eta_m = E_m,st / E_m,in [1]",
    "efficiency_global_max": "max over the run of eta_g = E_m,st / E_e,in [1]",
    "efficiency_conversion_max": "max over the run of eta_c = E_m,in / E_e,in [1]",
    "first_resonance_Hz": "lowest undamped natural frequency of the beam [Hz]",
}
#: The metrics that need the energy analysis (fields on every sample).
ENERGY_METRICS = ("efficiency_electrochemical_max", "efficiency_mechanical_max", "efficiency_global_max",
                  "efficiency_conversion_max")
#: Metrics computed when none are named (the cheap ones: no energy analysis).
DEFAULT_METRICS = tuple(m for m in METRICS if m not in ENERGY_METRICS)


def check_metrics(names, option: str | None = None) -> tuple[str, ...]:
    """The metric names as a tuple: ``"default"``, ``"all"``, a comma-separated string or a list;
    an unknown name, or none at all (``""``), is a ParameterError listing the allowed ones
    (``option``, e.g. ``"--metrics"``, names where the list came from)."""
    from pyactuator.errors import ParameterError

    allowed = f"allowed: {', '.join(METRICS)}, or default / all"
    given = names
    if isinstance(names, str):
        if names.strip() == "default":
            return DEFAULT_METRICS
        if names.strip() == "all":
            return tuple(METRICS)
        names = [n.strip() for n in names.split(",") if n.strip()]
    out = tuple(names)
    bad = [n for n in out if n not in METRICS]
    if bad:
        import difflib

        close = difflib.get_close_matches(bad[0], list(METRICS), n=1)
        raise ParameterError(f"metric {bad[0]!r}: unknown{' (did you mean ' + close[0] + '?)' if close else ''}; "
                             f"{allowed}")
    if not out:
        where = f"{option} {given!r}" if option else f"metrics = {given!r}"
        raise ParameterError(f"{where}: no metric given; {allowed}")
    return out


def _period_s(wave: Waveform) -> float | None:
    if isinstance(wave, (SquareWave, SineWave)):
        return 1.0 / wave.frequency_Hz
    return None


def _start_s(wave: Waveform) -> float:
    return float(wave.start_s) if isinstance(wave, StepWave) else 0.0


def _last_window(t: np.ndarray, length_s: float | None) -> tuple[float, float]:
    """The last complete [k L, (k + 1) L] inside the run (the whole run without one)."""
    if length_s is None or t[-1] - t[0] < length_s * (1 - 1e-9):
        return float(t[0]), float(t[-1])
    k = math.floor(t[-1] / length_s * (1 + 1e-12)) - 1
    return k * length_s, (k + 1) * length_s


def _window_integral(t: np.ndarray, y: np.ndarray, lo: float, hi: float) -> float:
    cum = np.concatenate([[0.0], np.cumsum(np.diff(t) * (y[1:] + y[:-1]) / 2)])     # trapezoid rule
    return float(np.interp(hi, t, cum) - np.interp(lo, t, cum))


def _window(t: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Sample mask of [lo, hi] (a tolerance of 1e-9 of the span: breakpoints are samples)."""
    tol = 1e-9 * (t[-1] - t[0])
    return (t >= lo - tol) & (t <= hi + tol)


def tip_amplitude_m(t, x, wave) -> float:
    """Half the peak-to-peak tip displacement [m] over the last period (max |x| without one)."""
    period = _period_s(wave)
    if period is None or t[-1] - t[0] < period * (1 - 1e-9):
        return float(np.max(np.abs(x)))
    lo, hi = _last_window(t, period)
    seg = x[_window(t, lo, hi)]
    return float((seg.max() - seg.min()) / 2)


def rise_time_63_s(t, x, wave) -> float:
    """From the first switch to 63 % of the way to the plateau [s] (see the module docstring)."""
    t_on = _start_s(wave)
    period = _period_s(wave)
    t_end = min(float(t[-1]), t_on + period / 2) if period is not None else float(t[-1])
    sel = _window(t, t_on, t_end)
    ts, xs = t[sel], x[sel]
    if ts.size < 2:
        return math.nan
    x0, plateau = xs[0], xs[-1]
    if plateau == x0:
        return math.nan
    moved = (xs - x0) / (plateau - x0)
    target = 1.0 - math.exp(-1.0)
    k = int(np.argmax(moved >= target))
    if k == 0:
        return float(ts[0] - t_on)
    frac = (target - moved[k - 1]) / (moved[k] - moved[k - 1])
    return float(ts[k - 1] + frac * (ts[k] - ts[k - 1]) - t_on)


def charge_per_half_period_C(t, i, wave) -> float:
    """|integral of i| over the last half period [C] (whole run for a step)."""
    period = _period_s(wave)
    lo, hi = _last_window(t, None if period is None else period / 2)
    return abs(_window_integral(t, i, lo, hi))


def energy_per_cycle_J(t, v, i, wave) -> float:
    """Integral of V i over the last period [J] (whole run for a step)."""
    lo, hi = _last_window(t, _period_s(wave))
    return _window_integral(t, v * i, lo, hi)


def _efficiencies(sol, wave) -> dict[str, float]:
    from pyactuator.analysis.energy import analyse

    eff = analyse(sol, wave=wave, junctions=False).summary()["efficiency"]
    return {f"efficiency_{k}_max": (math.nan if v["max"] is None else float(v["max"])) for k, v in eff.items()}


def point_metrics(disc, wave: Waveform, duration_s: float, step_s: float, metrics) -> dict[str, float]:
    """The ``metrics`` of one run of ``disc`` (a Discretisation) driven by ``wave`` from rest for
    ``duration_s`` [s] on output step ``step_s`` [s], with the native solver."""
    from pyactuator.analysis.integration import energy_time_grid
    from pyactuator.solvers import make_solver

    out: dict[str, float] = {}
    if "first_resonance_Hz" in metrics:
        out["first_resonance_Hz"] = float(disc.beam.natural_frequencies_Hz(1)[0])
    driven = [m for m in metrics if m != "first_resonance_Hz"]
    if not driven:
        return out
    t = energy_time_grid(wave, duration_s, step_s)
    solver = make_solver(disc, solver="native")
    energy = any(m in ENERGY_METRICS for m in metrics)
    if energy:
        sol = solver.solve(wave, t, fields=True)
        v, i, x = sol.voltage_V, sol.current_A, sol.tip_displacement_m
        out.update(_efficiencies(sol, wave))
    else:
        r = solver.response(wave, t, ["current_A", "tip_displacement_m"])
        v, i, x = (np.ravel(r[k]) for k in ("voltage_V", "current_A", "tip_displacement_m"))
    values = {
        "tip_amplitude_m": lambda: tip_amplitude_m(t, x, wave),
        "peak_current_A": lambda: float(np.max(np.abs(i))),
        "rise_time_63_s": lambda: rise_time_63_s(t, x, wave),
        "charge_per_half_period_C": lambda: charge_per_half_period_C(t, i, wave),
        "energy_per_cycle_J": lambda: energy_per_cycle_J(t, v, i, wave),
    }
    for name in driven:
        if name in values:
            out[name] = values[name]()
    return {m: out[m] for m in metrics}
