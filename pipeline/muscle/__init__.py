"""The muscle-model library: seed 000's NMES quadriceps Hill model, seed 003's isokinetic
cycling model, parameter fitting and the parameter-interaction experiment.

A library, not a stage: the simulator, the model stage (:mod:`pipeline.models`) and the
``nmes model`` commands use it; it imports nothing above :mod:`pipeline.inference`.

Modules: :mod:`.params` (frozen parameter dataclasses, JSON form), :mod:`.curves` (force–length,
force–velocity, tendon, pennation), :mod:`.quadriceps` (units, moment arm, isometric
equilibrium, dynamics), :mod:`.cycling` (leg geometry, muscles, crank torque), :mod:`.fitting`
(slack lengths, moment arm, Hill constants, strength, variant comparison), :mod:`.interaction`
(000 §5.4). ``docs/model.md`` compares the model's predictions with
seed 000's outcomes.
"""

from .params import (
    ActivationParams, CyclingMuscleParams, CyclingParams, HillParams, MomentArmQuadratic,
    MTUParams, QuadricepsParams, SarcomereParams, default_cycling, default_quadriceps,
    from_dict, load_params, save_params, to_dict,
)
from .quadriceps import (
    isokinetic_contraction, isokinetic_curve, isokinetic_torque, isometric_curve,
    isometric_torque_nm, knee_moment_arm_m,
)

__all__ = ["ActivationParams", "CyclingMuscleParams", "CyclingParams", "HillParams",
           "MomentArmQuadratic", "MTUParams", "QuadricepsParams", "SarcomereParams",
           "default_cycling", "default_quadriceps", "from_dict", "load_params", "save_params",
           "to_dict", "isokinetic_contraction", "isokinetic_curve", "isokinetic_torque",
           "isometric_curve", "isometric_torque_nm", "knee_moment_arm_m"]
