"""Validated settings of AsymBiped-v0, shared by the single and the vector environment.

Every argument that fails its check raises :class:`EnvArgumentError` (a ``ValueError``) whose
message names the argument, says what it expects and gives an example (:data:`EXAMPLES`): in
Python's form, or the command line's for ``--env-kwargs``. :func:`check_env_argument` checks
one argument on its own; :class:`EnvConfig` checks all of them, then how they combine, then
loads the gait.

The action's unit is here too: ``beta_v = beta_scale * action`` (rad), :func:`beta_of_action`,
and its inverse :func:`action_of_beta`.
"""

from __future__ import annotations

import pathlib
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.constraints.outputs import OutputSelection
from asym_biped_env.hybrid.step import MODES, StepOptions
from asym_biped_env.motion import MotionGains
from asym_biped_env.params import BipedParams
from asym_biped_env.published import PAPER_PERTURBATION

__all__ = ["EnvConfig", "EnvArgumentError", "EXAMPLES", "OUTPUT_CHOICES", "DEFAULT_OBSERVATION_SCALE",
           "MAX_HISTORY_STEPS", "check_env_argument", "beta_of_action", "action_of_beta"]

OUTPUT_CHOICES = ("heuristic", "paper", "actuated")
# Units of the scaled observation: rad, rad/s, rad/s (about 5x the paper's perturbation).
DEFAULT_OBSERVATION_SCALE = (0.05, 0.25, 0.25)
MAX_HISTORY_STEPS = 10

# A valid value of each argument, as the error messages show it (params, a BipedParams, has none:
# it is given from Python only).
EXAMPLES: dict[str, Any] = {
    "mode": "full", "gait": "paper-x1", "beta_scale": 0.3, "reset_noise": (0.01, 0.05, 0.05), "outputs": "actuated",
    "param_noise": 0.05, "plant_params": {"m3": 4.4}, "reset_scale_range": (0.1, 10.0),
    "friction_coefficient": 0.6, "torque_limit": 50.0, "alive_bonus": 1.0, "deviation_weight": 0.1,
    "beta_weight": 0.1, "fall_penalty": 10.0, "observation_scale": DEFAULT_OBSERVATION_SCALE,
    "observation_clip": 10.0, "history_steps": 2, "observe_impact": True, "dt": 0.001,
    "controller_params": {"m3": 4.4}, "epsilon": 0.05, "kp": 1.0, "kd": 2.0,
}
# The arguments of the inner loop of mode "full" (Eq. 16), meaningless in the zero dynamics.
FULL_ORDER_ONLY = ("torque_limit", "controller_params", "epsilon", "kp", "kd")


def beta_of_action(action: ArrayLike, beta_scale: float) -> NDArray:
    """beta_v (rad) of an action in the env's units: ``beta_scale * action`` (Eq. 23's parameter;
    the envs clip the action to [-1, 1] first)."""
    return beta_scale * np.asarray(action, dtype=np.float64)


def action_of_beta(beta: ArrayLike, beta_scale: float) -> NDArray:
    """The action of a beta_v (rad): ``beta / beta_scale``, not clipped (the inverse of
    :func:`beta_of_action`)."""
    return np.asarray(beta, dtype=np.float64) / beta_scale


def _command_line_form(value: Any) -> str:
    """``value`` as ``--env-kwargs KEY=VALUE`` takes it: a tuple as comma-separated numbers, a
    dict quoted for the shell."""
    if isinstance(value, tuple):
        return ",".join(repr(v) for v in value)
    if isinstance(value, str):
        return value
    text = repr(value)
    return f'"{text}"' if any(c in text for c in " {}[]()'") else text


class EnvArgumentError(ValueError):
    """A bad AsymBiped-v0 argument: its ``name``, what it ``expected``, the value ``found``;
    the message ends with an example of a valid value (:data:`EXAMPLES`)."""

    def __init__(self, name: str, expected: str, found: Any):
        self.name, self.expected, self.found = name, expected, found
        super().__init__(self.message())

    def message(self, command_line: bool = False) -> str:
        """The message, with its example in Python's form or the command line's (``--env-kwargs``)."""
        text = f"{self.name} must be {self.expected}, found {self.found!r}"
        if self.name not in EXAMPLES:
            return text
        example = EXAMPLES[self.name]
        if command_line:
            return f"{text}; for example --env-kwargs {self.name}={_command_line_form(example)}"
        return f"{text}; for example {self.name}={example!r}"


# --------------------------------------------------------------- one argument each
def _positive(name: str, value: Any, unit: str = "", allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    expected = f"{'None or ' if allow_none else ''}a finite positive number{unit}"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise EnvArgumentError(name, expected, value) from None
    if not np.isfinite(v) or v <= 0:
        raise EnvArgumentError(name, expected, value)
    return v


def _non_negative(name: str, value: Any, expected: str = "a finite number >= 0") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise EnvArgumentError(name, expected, value) from None
    if not np.isfinite(v) or v < 0:
        raise EnvArgumentError(name, expected, value)
    return v


def _per_coordinate(name: str, value: Any, expected: str, positive: bool) -> tuple[float, ...]:
    """One number for the three section coordinates, or three: each >= 0, or > 0 (``positive``)."""
    try:
        v = np.broadcast_to(np.asarray(value, dtype=float), (3,))
    except (TypeError, ValueError):
        raise EnvArgumentError(name, expected, value) from None
    if not np.all(np.isfinite(v)) or np.any(v <= 0 if positive else v < 0):
        raise EnvArgumentError(name, expected, value)
    return tuple(float(x) for x in v)


def _mode(value: Any) -> str:
    if value not in MODES:
        raise EnvArgumentError("mode", f"one of {MODES}", value)
    return cast(str, value)


def _params(value: Any) -> BipedParams | None:
    if value is not None and not isinstance(value, BipedParams):
        raise EnvArgumentError("params", "None (the gait's own) or a BipedParams (from Python)", value)
    return value


def _gait(value: Any) -> Gait | str | pathlib.Path | None:
    if value is not None and not isinstance(value, (Gait, str, pathlib.Path)):
        raise EnvArgumentError("gait", "None (the default gait), a shipped gait's name ('default', 'paper-x1'), a "
                               "Gait or a path to a gait file", value)
    return value


def _outputs(value: Any) -> OutputSelection:
    if isinstance(value, str) and value not in OUTPUT_CHOICES:
        raise EnvArgumentError("outputs", f"one of {OUTPUT_CHOICES} or (left names, right names)", value)
    return value


def _param_noise(value: Any) -> float:
    expected = "a relative spread >= 0 and < 0.5"
    spread = _non_negative("param_noise", value, expected)
    if spread >= 0.5:
        raise EnvArgumentError("param_noise", expected, value)
    return spread


def _plant_params(value: Any) -> Any:
    """plant_params' structure (its entries' fields are checked against the gait's robot later)."""
    robots = list(value) if isinstance(value, (list, tuple)) else [value]
    if value is not None and not (robots and all(isinstance(r, (BipedParams, dict)) for r in robots)):
        raise EnvArgumentError("plant_params", "None (the gait's own robot), a BipedParams, a dict of the "
                               "BipedParams fields that differ from the gait's robot, or a non-empty list of those "
                               "(each episode draws one)", value)
    return value


def _controller_params(value: Any) -> Any:
    """controller_params' structure (its fields are checked against the gait's robot later)."""
    if value is not None and not isinstance(value, (BipedParams, dict)):
        raise EnvArgumentError("controller_params", "None (the gait's robot), a BipedParams, or a dict of the "
                               "BipedParams fields that differ from the gait's robot", value)
    return value


def _reset_scale_range(value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    expected = "None or (low, high) with 0 < low <= high (x reset_noise)"
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise EnvArgumentError("reset_scale_range", expected, value) from None
    if not (np.isfinite(low) and np.isfinite(high) and 0 < low <= high):
        raise EnvArgumentError("reset_scale_range", expected, value)
    return low, high


def _history_steps(value: Any) -> int:
    whole = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not (whole and 0 <= value <= MAX_HISTORY_STEPS):
        raise EnvArgumentError("history_steps", f"a whole number of steps in 0..{MAX_HISTORY_STEPS}", value)
    return int(value)


def _observe_impact(value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise EnvArgumentError("observe_impact", "True or False", value)
    return bool(value)


_CHECKS: dict[str, Any] = {
    "mode": _mode,
    "params": _params,
    "gait": _gait,
    "beta_scale": lambda v: _positive("beta_scale", v, " (rad of beta per action unit)"),
    "reset_noise": lambda v: _per_coordinate("reset_noise", v, "a number or 3 numbers >= 0 (rad, rad/s, rad/s)",
                                             positive=False),
    "outputs": _outputs,
    "param_noise": _param_noise,
    "plant_params": _plant_params,
    "reset_scale_range": _reset_scale_range,
    "friction_coefficient": lambda v: _positive("friction_coefficient", v),
    "torque_limit": lambda v: _positive("torque_limit", v, " (N m)", allow_none=True),
    "alive_bonus": lambda v: _non_negative("alive_bonus", v),
    "deviation_weight": lambda v: _non_negative("deviation_weight", v),
    "beta_weight": lambda v: _non_negative("beta_weight", v),
    "fall_penalty": lambda v: _non_negative("fall_penalty", v),
    "observation_scale": lambda v: _per_coordinate("observation_scale", v, "3 positive numbers (rad, rad/s, rad/s)",
                                                   positive=True),
    "observation_clip": lambda v: _positive("observation_clip", v),
    "history_steps": _history_steps,
    "observe_impact": _observe_impact,
    "dt": lambda v: _positive("dt", v, " (s, a fixed RK4 step; None: adaptive)", allow_none=True),
    "controller_params": _controller_params,
    "epsilon": lambda v: _positive("epsilon", v, " (s, Eq. 16's time scale; None: 0.02)", allow_none=True),
    "kp": lambda v: _positive("kp", v, " (Eq. 16's K_P; None: 1.0)", allow_none=True),
    "kd": lambda v: _positive("kd", v, " (Eq. 16's K_D; None: 2.0)", allow_none=True),
}


def _refuse_unknown(names: Iterable[str]) -> None:
    unknown = sorted(set(names) - set(_CHECKS))
    if unknown:
        raise ValueError(f"unknown AsymBiped-v0 argument(s) {unknown}; expected some of {sorted(_CHECKS)}")


def check_env_argument(name: str, value: Any) -> Any:
    """One AsymBiped-v0 argument checked on its own (its type, shape and range; how it combines
    with the others and the gait file are :class:`EnvConfig`'s): its normalised value, or
    :class:`EnvArgumentError` naming it, what it expects and an example."""
    _refuse_unknown([name])
    return _CHECKS[name](value)


def _robot(gait_params: BipedParams, given: BipedParams | dict[str, float]) -> BipedParams:
    """A plant_params entry: a BipedParams, or the fields that differ from the gait's robot."""
    if isinstance(given, BipedParams):
        return given
    return BipedParams.from_dict({**asdict(gait_params), **given})


@dataclass(frozen=True)
class EnvConfig:
    """All AsymBiped-v0 keyword arguments, validated (see the env docstring for their meaning)."""

    mode: str = "hzd"
    params: BipedParams | None = None
    gait: Gait | str | pathlib.Path | None = None
    beta_scale: float = 0.3
    reset_noise: tuple = tuple(float(v) for v in PAPER_PERTURBATION)
    outputs: OutputSelection = "heuristic"
    param_noise: float = 0.0
    # A robot, or a list of them (each episode draws one); a dict gives the fields that differ from
    # the gait's robot. Resolved to a BipedParams or a tuple of them.
    plant_params: BipedParams | dict[str, float] | list | tuple | None = None
    reset_scale_range: tuple | None = None
    friction_coefficient: float = 0.6
    torque_limit: float | None = None
    alive_bonus: float = 1.0
    deviation_weight: float = 0.1
    beta_weight: float = 0.1
    fall_penalty: float = 10.0
    observation_scale: tuple = DEFAULT_OBSERVATION_SCALE
    observation_clip: float = 10.0
    history_steps: int = 0  # earlier steps appended to the observation: (deviation, action) each
    observe_impact: bool = False  # append the joint rates after the impact that starts the coming step
    dt: float | None = None
    # mode "full": the inner loop's model (None: the gait's robot; a dict: the fields that differ
    # from it), and the gains of Eq. 16 (None: MotionGains' defaults)
    controller_params: BipedParams | dict[str, float] | None = None
    epsilon: float | None = None
    kp: float | None = None
    kd: float | None = None
    loaded_gait: Gait = field(init=False, repr=False, compare=False)  # set by __post_init__

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> EnvConfig:
        _refuse_unknown(kwargs)
        return cls(**kwargs)

    def __post_init__(self) -> None:
        for name, check in _CHECKS.items():  # each argument on its own, normalised
            object.__setattr__(self, name, check(getattr(self, name)))
        for name in FULL_ORDER_ONLY:
            if getattr(self, name) is not None and self.mode != "full":
                raise ValueError(f"{name} needs mode='full' (the zero dynamics has no inner loop: its outputs are "
                                 f"exact), found mode={self.mode!r}; for example mode='full', "
                                 f"{name}={EXAMPLES[name]!r}")
        loaded = self._load_gait()
        if self.params is not None and loaded.params != self.params:
            raise ValueError("params differ from the gait's design parameters; design a gait for them with "
                             "`asym-biped gait design --params ...`, or use plant_params or param_noise for mismatch "
                             "studies")
        object.__setattr__(self, "loaded_gait", loaded)
        if self.plant_params is not None:
            object.__setattr__(self, "plant_params", self._resolved_plants(loaded.params))
        if self.controller_params is not None:
            try:
                controller = _robot(loaded.params, self.controller_params)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"controller_params: {exc}; for example "
                                 f"controller_params={EXAMPLES['controller_params']!r}") from None
            object.__setattr__(self, "controller_params", controller)

    def _load_gait(self) -> Gait:
        """The gait, with the output selection (its errors name the argument at fault)."""
        from asym_biped_env.gait.io import GaitMismatchError, load_gait

        gait, outputs = self.gait, self.outputs
        try:
            if isinstance(gait, Gait):  # "heuristic" keeps the gait's own selection
                return gait if outputs == "heuristic" else gait.with_outputs(outputs)
            return load_gait(gait, params=self.params, outputs=outputs)
        except FileNotFoundError as exc:
            hint = " (the shipped default gait is missing: reinstall, or pass gait=PATH)" if gait is None else ""
            raise ValueError(f"gait: {exc}{hint}; for example gait={EXAMPLES['gait']!r}") from None
        except GaitMismatchError as exc:
            raise ValueError(f"params: {exc}") from None
        except ValueError as exc:
            if "gait file of format" in str(exc) or str(exc).startswith("unknown gait"):
                raise ValueError(f"gait: {exc}; for example gait={EXAMPLES['gait']!r}") from None
            raise ValueError(f"outputs must be one of {OUTPUT_CHOICES} or (left names, right names) of "
                             f"controlled variables, found {outputs!r}: {exc}; for example "
                             f"outputs={EXAMPLES['outputs']!r}") from None

    def _resolved_plants(self, gait_params: BipedParams) -> BipedParams | tuple[BipedParams, ...]:
        """plant_params as robots: each dict completed with the gait's robot."""
        given = self.plant_params
        robots: list[Any] = list(given) if isinstance(given, (list, tuple)) else [given]
        try:
            resolved = tuple(_robot(gait_params, r) for r in robots)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"plant_params: {exc}; for example plant_params={EXAMPLES['plant_params']!r}") from None
        return resolved if isinstance(given, (list, tuple)) else resolved[0]

    def check_outputs_along_orbit(self) -> None:
        """outputs='paper' (C1/C2) can be singular along a gait's orbit: the env checks it once, by
        simulating the orbit (not in this constructor, which only validates)."""
        if self.outputs == "paper":
            from asym_biped_env.gait.selection import decoupling_along_orbit

            margins = decoupling_along_orbit(self.loaded_gait)
            if min(margins.values()) < self.step_options().decoupling_tolerance:
                raise ValueError(f"outputs='paper' (C1/C2) has no zero dynamics on this gait: the decoupling "
                                 f"matrix is singular along the orbit (smallest singular values {margins})")

    @property
    def plants(self) -> tuple[BipedParams, ...]:
        """The simulated robots, of which each episode draws one: plant_params, or the gait's own."""
        given = self.plant_params
        robots = given if isinstance(given, tuple) else (self.loaded_gait.params if given is None else given,)
        assert all(isinstance(r, BipedParams) for r in robots)  # __post_init__ resolved every entry
        return cast(tuple[BipedParams, ...], robots)

    def beta(self, action: ArrayLike) -> NDArray:
        """beta_v (rad) of an action in [-1, 1]^6: ``beta_scale * action`` (:func:`beta_of_action`)."""
        return beta_of_action(action, self.beta_scale)

    def action(self, beta: ArrayLike) -> NDArray:
        """The action of a beta_v (rad): ``beta / beta_scale``, not clipped (:func:`action_of_beta`)."""
        return action_of_beta(beta, self.beta_scale)

    @property
    def controller(self) -> BipedParams:
        """The inner loop's model in mode "full": controller_params, or the gait's robot."""
        given = self.controller_params
        return self.loaded_gait.params if given is None else cast(BipedParams, given)

    def step_options(self) -> StepOptions:
        given = {name: getattr(self, name) for name in ("kp", "kd", "epsilon") if getattr(self, name) is not None}
        gains = MotionGains(**given)
        return StepOptions(dt=self.dt, friction_coefficient=self.friction_coefficient, torque_limit=self.torque_limit,
                           gains=gains, measure_decoupling=False)  # the env tests the decoupling, reports no sigma
