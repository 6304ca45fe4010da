"""The robots by name: the gait's own and the evaluation's mismatches.

A *mismatch* is a robot that differs from the one the gait was designed for, as a function of
the gait's robot (its ``BipedParams``): the gait, its constraints and the reference gains stay
nominal, the simulated plant changes (the env's ``plant_params``). The evaluation suite's
mismatch conditions, distillation's teachers' robots and the studies in ``experiments/`` all
name their robots from here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, replace

from asym_biped_env.params import BipedParams

__all__ = ["GAIT_ROBOT", "HEAVIER_TORSO", "LIGHTER_TORSO", "LONGER_LEGS", "SHORTER_LEGS", "SWAPPED_ASYMMETRY",
           "LEG_SEGMENTS", "SEGMENT_ERRORS", "MISMATCHES", "SMALL_ERRORS", "SUITE_MISMATCHES", "MODEL_ERRORS",
           "ROBOTS", "LIGHTER", "HEAVIER", "robot_params", "robot_fields", "leg_difference_moved"]

GAIT_ROBOT = "gait"  # the gait's own robot
HEAVIER_TORSO = "torso_mass+20%"
LIGHTER_TORSO = "torso_mass-20%"
LONGER_LEGS = "leg_lengths+5%"
SHORTER_LEGS = "leg_lengths-5%"
SWAPPED_ASYMMETRY = "swapped_asymmetry"  # the left and right legs swapped
LEG_SEGMENTS = ("L1", "L2", "L4", "L5")  # stance shin, stance thigh, swing thigh, swing shin (L3: the torso)


def _legs(p: BipedParams, factor: float) -> BipedParams:
    """Both legs' links (shins L1, L5 and thighs L2, L4) times ``factor``; the torso L3 as it is."""
    return replace(p, L1=factor * p.L1, L2=factor * p.L2, L4=factor * p.L4, L5=factor * p.L5)


def _scaled(field: str, factor: float) -> Callable[[BipedParams], BipedParams]:
    return lambda p: replace(p, **{field: factor * getattr(p, field)})


# name -> the mismatched robot, a function of the gait's BipedParams
MISMATCHES: dict[str, Callable[[BipedParams], BipedParams]] = {
    HEAVIER_TORSO: _scaled("m3", 1.2),
    LIGHTER_TORSO: _scaled("m3", 0.8),
    LONGER_LEGS: lambda p: _legs(p, 1.05),
    SHORTER_LEGS: lambda p: _legs(p, 0.95),
    SWAPPED_ASYMMETRY: lambda p: p.mirrored(),
}
# Small model errors (the model-error suite): the torso mass +-5 %, each leg segment +-1 % and +-0.5 %.
SEGMENT_ERRORS = (1.0, 0.5)  # %
SMALL_ERRORS: dict[str, Callable[[BipedParams], BipedParams]] = {
    "torso_mass+5%": _scaled("m3", 1.05),
    "torso_mass-5%": _scaled("m3", 0.95),
    **{f"{segment}{sign}{size:g}%": _scaled(segment, 1.0 + 0.01 * size * (1 if sign == "+" else -1))
       for size in SEGMENT_ERRORS for segment in LEG_SEGMENTS for sign in "+-"},
}
MISMATCHES.update(SMALL_ERRORS)
SUITE_MISMATCHES = (HEAVIER_TORSO, LIGHTER_TORSO, LONGER_LEGS, SHORTER_LEGS, SWAPPED_ASYMMETRY)  # the full suite's
MODEL_ERRORS = (*SMALL_ERRORS, HEAVIER_TORSO, LIGHTER_TORSO)  # the model-error suite's robots
ROBOTS = (GAIT_ROBOT, *MISMATCHES)  # every robot with a name
LIGHTER = (LIGHTER_TORSO, SHORTER_LEGS)
HEAVIER = (HEAVIER_TORSO, LONGER_LEGS)


def robot_params(name: str, gait_robot: BipedParams) -> BipedParams:
    """The robot ``name`` for a gait designed for ``gait_robot``."""
    if name == GAIT_ROBOT:
        return gait_robot
    if name not in MISMATCHES:
        raise ValueError(f"unknown robot {name!r}; expected {GAIT_ROBOT!r} or one of {sorted(MISMATCHES)}")
    return MISMATCHES[name](gait_robot)


def robot_fields(name: str, env_kwargs: dict | None = None) -> dict[str, float]:
    """plant_params of a robot by name: ``{}`` for the gait's own, else the fields of its
    :data:`MISMATCHES` entry that differ from the gait's robot (the gait of ``env_kwargs``, by
    default the default gait)."""
    from asym_biped_env.envs.config import EnvConfig

    if name == GAIT_ROBOT:
        return {}
    robot_params(name, BipedParams())  # refuses an unknown name before the gait is loaded
    gait_robot = EnvConfig.from_kwargs(**(env_kwargs or {})).loaded_gait.params
    nominal, changed = asdict(gait_robot), asdict(robot_params(name, gait_robot))
    return {k: v for k, v in changed.items() if v != nominal[k]}


def leg_difference_moved(robot: BipedParams, gait_robot: BipedParams) -> float:
    """% of a segment (L1) by which the leg-length difference (L1 + L2) - (L4 + L5) of ``robot``
    differs from the gait's robot's: what decides whether a param_noise robot walks."""
    def difference(p: BipedParams) -> float:
        return (p.L1 + p.L2) - (p.L4 + p.L5)
    return 100.0 * abs(difference(robot) - difference(gait_robot)) / gait_robot.L1
