"""Synthetic free decay for the damping method (paper fig. 10b): the beam released from a tip load."""

from __future__ import annotations

import numpy as np

from pyactuator.io.measurement import Measurement
from pyactuator.model.parameters import ActuatorParameters

__all__ = ["simulate_release"]


def simulate_release(params: ActuatorParameters, t_s: np.ndarray, tip_force_N: float = 1e-4,
                     cells: int = 10) -> Measurement:
    """Free decay of the cantilever released at t = 0 [s] from the static deflection under a tip force [N].

    Exact modal solution of the finite-difference beam (:class:`pyactuator.model.beam.Beam` with
    the segments ``ActuatorModel.discretise(cells)`` gives it: ``cells`` up to 208; every mode
    decaying at gamma = xi / (2 rho A)): each mode starts at its static value
    with zero velocity, q(t) = q0 (l+ e^(l- t) - l- e^(l+ t)) / (l+ - l-),
    l+- = -gamma +- sqrt(gamma^2 - omega^2).  Returns a Measurement with the tip
    displacement [m] (no voltage, no current), the synthetic record of paper fig. 10b.
    """
    from pyactuator.model.beam import Beam, default_beam_segments

    t = np.asarray(t_s, dtype=float)
    beam = Beam(params.geometry, params.mechanical, default_beam_segments(cells))
    force = np.zeros(beam.cells)
    force[-1] = float(tip_force_N)
    static_m = beam.static_displacement(nodal_force_N=force)[1:]
    omega, shapes = beam.modes
    q0 = shapes.T @ (beam.mass_diagonal * static_m)
    gamma = beam.decay_rate_1_s
    root = np.sqrt(gamma**2 - omega.astype(complex) ** 2)
    # a critically damped mode: split its double root slightly
    root = np.where(np.abs(root) < 1e-9 * np.maximum(omega, 1.0), 1e-6 * np.maximum(omega, 1.0), root)
    plus, minus = -gamma + root, -gamma - root
    modal = (q0[:, None] * (plus[:, None] * np.exp(np.outer(minus, t)) - minus[:, None] * np.exp(np.outer(plus, t)))
             / (plus - minus)[:, None])
    tip = np.real(shapes[-1] @ modal)
    meta = {"parameters": params.name, "cells": cells, "record": f"free decay after release from a tip force "
            f"{tip_force_N:g} N (static tip deflection {static_m[-1]:.6g} m)"}
    return Measurement(t, None, None, tip, {}, meta, [], "")
