"""Parameter identification on the bench, the four methods of paper section 3.

Each method is a function returning a result object with ``.to_dict()`` (JSON-ready; an
infinite or undefined value is written as ``null``), ``.summary()`` (text) and
``.parameters()`` (the identified values under their parameter-file keys); the drawings
are in :mod:`pyactuator.plotting.identify`:

==========================  =====================================  ==========================
function (module)           data                                   gives
==========================  =====================================  ==========================
:func:`identify_rc`         clamp current under a square voltage   R, C (eq. 3.1), leakage R_cc
(``rc``)
:func:`identify_coupling`   current + tip displacement, square     alpha (eqs. 3.2-3.3)
(``coupling``)
:func:`identify_stiffness`  force-displacement ramp (flexure)      k, E (eqs. 3.4-3.5)
(``stiffness``)
:func:`identify_damping`    free decay of the tip displacement     gamma, T_a, xi (eqs. 3.6-3.7)
(``damping``)
==========================  =====================================  ==========================

Uncertainties are standard uncertainties (one sigma).  Where a method combines several
half periods, the result is the inverse-variance weighted mean of the per-half-period
values and its uncertainty the larger of the internal one (from the individual fits) and
the external one (from their scatter, Birge ratio; :mod:`.results`); systematic terms are
added in quadrature and named in the docstrings.

:mod:`.signals` holds the signal helpers the methods share with fit, compare and diagnose
(:func:`noise_sigma`, :func:`find_switches`, half periods); :func:`simulate_release`
(:mod:`.release`) makes a synthetic free decay (the beam released from a static tip
deflection) for examples and tests.
"""

from __future__ import annotations

from pyactuator.inference.identify.coupling import (
    CouplingResult,
    CouplingSwing,
    identify_coupling,
)
from pyactuator.inference.identify.damping import DampingResult, identify_damping
from pyactuator.inference.identify.rc import RCResult, RCSegment, identify_rc
from pyactuator.inference.identify.release import simulate_release
from pyactuator.inference.identify.results import jsonable
from pyactuator.inference.identify.results import jsonable as _jsonable  # noqa: F401  (fit, compare, diagnose)
from pyactuator.inference.identify.signals import (
    HalfPeriod,
    Switch,
    find_switches,
    half_periods,
    noise_sigma,
)
from pyactuator.inference.identify.stiffness import StiffnessResult, identify_stiffness

__all__ = [
    "identify_rc", "RCResult", "RCSegment",
    "identify_coupling", "CouplingResult", "CouplingSwing",
    "identify_stiffness", "StiffnessResult",
    "identify_damping", "DampingResult",
    "find_switches", "Switch", "half_periods", "HalfPeriod", "noise_sigma", "simulate_release", "jsonable",
]
