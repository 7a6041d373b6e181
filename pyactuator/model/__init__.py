"""Stage 1-2, the model: parameters, drives, and the physics they define.

``parameters`` (SI parameter sets, TOML files, presets), ``waveforms`` (drive voltages),
``circuit`` (the N-cell RC ladder of the paper's eqs. 2.1-2.2), ``beam`` (finite-difference
Euler-Bernoulli cantilever, eqs. 2.5, 2.9-2.12, and the :class:`~pyactuator.model.beam.BeamModel`
protocol), ``timoshenko`` (shear + rotary inertia beam), ``effects/`` (registered physical
effects) and ``actuator`` (:class:`ActuatorModel` = parameters + effects, and its
:class:`Discretisation` = circuit + beam + coupling).  Imports nothing above itself.
"""
