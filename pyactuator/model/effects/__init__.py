"""Physical effects: small registered objects that both solver backends understand.

An effect has a stable ``name``, a docstring with its physics and reference, its parameters
(:class:`EffectParameter`: SI unit in the name, default, bounds, meaning), a ``signature``
(one sentence: what it looks like in the residuals of a fit, for the diagnose engine) and
hooks that change the model where the effect lives.  Every hook has a do-nothing default,
so an effect overrides only what it needs:

=================================  ===========================================================
hook                               what it changes (who calls it)
=================================  ===========================================================
``modify_params(params)``          the base parameters (``base_keys`` effects; default: sets
                                   every base key to the effect's value). ``ActuatorModel``
``modify_circuit(circuit, p)``     elements of the ladder; seen by the ngspice netlist and by
                                   the native / non-linear solvers alike. ``discretise``
``strain_lag_time_s(p)``           a first-order lag between cell charge and strain [s].
                                   ``Discretisation.state_space``, ``mechanical_blocks``
``modify_beam(beam, p)``           the beam discretisation (e.g. Timoshenko); the result must
                                   offer the :class:`pyactuator.model.beam.Beam` interface.
``transform_deflection(...)``      an output non-linearity of the beam readout (large
                                   deflection): transverse position from the linear slope.
``example_values(p)``              a clearly detectable but realistic "truth" for synthetic
                                   records (default: the defaults). ``inference.synthetic``
``residual_features(evidence)``    the features of a fit's residual that point at the effect,
                                   in words, read from the effect-neutral statistics the
                                   diagnosis computes once (default: none).
                                   ``inference.diagnose.features``
=================================  ===========================================================

Non-linear circuit elements need no hook of their own: a capacitor added or changed by
``modify_circuit`` may carry ``voltage_coefficients`` (C(v) = C_F (1 + a_1 v + a_2 v^2 + ...)),
which ngspice receives as a behavioural capacitor and :mod:`pyactuator.solvers.nonlinear` integrates.

Flags: ``linear`` says whether the response stays linear in the drive (superposition
holds); ``linear_dynamics`` (default: same as ``linear``) whether the *state equations* stay
linear, so the exact modal solver applies (``large_deflection`` is linear in its dynamics,
non-linear only in its readout).  ``replaces_beam`` marks an effect whose ``modify_beam``
returns another beam than Euler-Bernoulli's, ``transforms_deflection`` one with a readout
non-linearity (at most one active effect of each), and ``incompatible_with`` names effects
that cannot be active together with it; :func:`resolve_effects` checks all three, so an
``ActuatorModel`` never holds a combination that no solver can build.

**Parameter values.**  ``effect.values(params)`` gives the value of each parameter:

1. ``params.effects[name][param]`` when given (this is what a fit frees, e.g.
   ``"leakage.leakage_resistance_ohm"``, through ``params.with_effect_parameters``);
2. for a parameter that is a base key (``base_keys``, e.g. ``leakage_resistance_ohm``): the
   base value when it is *set*, i.e. differs from its "off" value (inf for leakage, 0 for
   sheet and contact resistance; :data:`pyactuator.model.parameters.OPTIONAL_KEYS`);
3. the effect's default, :meth:`Effect.defaults` (which may depend on the other parameters,
   e.g. leakage defaults to 10 x the through resistance).

Without the effect the base key's own value applies, as before.  With the effect active,
:meth:`Effect.modify_params` writes the value of step 1-3 into the base key, so the
circuit, the netlist and every solver see the same number.

Register a new effect with the :func:`register` decorator (duplicates are refused), or
through the ``pyactuator.model.effects`` entry-point group of an installed package
(``[project.entry-points."pyactuator.effects"] my_effect = "my_pkg.module:MyEffect"``).
"""

from pyactuator.model.effects import builtin  # noqa: E402,F401  registers the built-in effects
from pyactuator.model.effects.base import (
                                          ENTRY_POINT_GROUP,
                                          Effect,
                                          EffectParameter,
                                          check_effect_tables,
                                          effect_parameter_names,
                                          get_effect,
                                          register,
                                          registry,
                                          resolve_effects,
                                          unregister,
)

__all__ = ["Effect", "EffectParameter", "check_effect_tables", "effect_parameter_names", "register", "unregister",
           "registry", "get_effect", "resolve_effects", "ENTRY_POINT_GROUP"]
