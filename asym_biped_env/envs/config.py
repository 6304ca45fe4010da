"""Validated settings of AsymBiped-v0, shared by the single and the vector environment."""

from __future__ import annotations

import pathlib
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import numpy as np

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.constraints.outputs import OutputSelection
from asym_biped_env.hybrid.step import MODES, StepOptions
from asym_biped_env.params import BipedParams
from asym_biped_env.published import PAPER_PERTURBATION

__all__ = ["EnvConfig", "OUTPUT_CHOICES", "DEFAULT_OBSERVATION_SCALE"]

OUTPUT_CHOICES = ("heuristic", "paper", "actuated")
# Units of the scaled observation: rad, rad/s, rad/s (about 5x the paper's perturbation).
DEFAULT_OBSERVATION_SCALE = (0.05, 0.25, 0.25)


def _positive(name, value, allow_none=False):
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, found {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite positive number, found {value!r}")
    return v


def _non_negative(name, value):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number >= 0, found {value!r}") from None
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, found {value!r}")
    return v


MAX_HISTORY_STEPS = 10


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
    loaded_gait: Gait = field(init=False, repr=False, compare=False)  # set by __post_init__

    @classmethod
    def from_kwargs(cls, **kwargs) -> EnvConfig:
        known = set(cls.__dataclass_fields__) - {"loaded_gait"}
        unknown = sorted(set(kwargs) - known)
        if unknown:
            raise ValueError(f"unknown AsymBiped-v0 argument(s) {unknown}; expected some of {sorted(known)}")
        return cls(**kwargs)

    def __post_init__(self):
        from asym_biped_env.gait.io import GaitMismatchError, load_gait

        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, found {self.mode!r}")
        if self.params is not None and not isinstance(self.params, BipedParams):
            raise ValueError(f"params must be a BipedParams, found {type(self.params).__name__}")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("beta_scale", _positive("beta_scale", self.beta_scale))
        try:
            noise = np.broadcast_to(np.asarray(self.reset_noise, dtype=float), (3,))
        except (TypeError, ValueError):
            noise = None
        if noise is None or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(f"reset_noise must be a number or 3 numbers >= 0 (rad, rad/s, rad/s), found "
                             f"{self.reset_noise!r}")
        set_("reset_noise", tuple(float(v) for v in noise))
        set_("param_noise", _non_negative("param_noise", self.param_noise))
        if self.param_noise >= 0.5:
            raise ValueError(f"param_noise is a relative spread and must be < 0.5, found {self.param_noise}")
        robots: list[Any] = list(self.plant_params) if isinstance(self.plant_params, (list, tuple)) else [
            self.plant_params]
        if self.plant_params is not None and not (robots and all(isinstance(r, (BipedParams, dict)) for r in robots)):
            raise ValueError(f"plant_params must be None (the gait's own robot), a BipedParams, a dict of the "
                             f"BipedParams fields that differ from the gait's robot, or a non-empty list of those "
                             f"(each episode draws one), found {self.plant_params!r}")
        if self.reset_scale_range is not None:
            try:
                low, high = (_positive("reset_scale_range", v) for v in self.reset_scale_range)
            except (TypeError, ValueError):
                low = high = np.nan
            if not low <= high:
                raise ValueError(f"reset_scale_range must be None or (low, high) with 0 < low <= high (x reset_noise), "
                                 f"found {self.reset_scale_range!r}")
            set_("reset_scale_range", (low, high))
        set_("friction_coefficient", _positive("friction_coefficient", self.friction_coefficient))
        set_("torque_limit", _positive("torque_limit", self.torque_limit, allow_none=True))
        if self.torque_limit is not None and self.mode != "full":
            raise ValueError("torque_limit needs mode='full' (the zero dynamics has no torque saturation)")
        for name in ("alive_bonus", "deviation_weight", "beta_weight", "fall_penalty"):
            set_(name, _non_negative(name, getattr(self, name)))
        try:
            scale = np.broadcast_to(np.asarray(self.observation_scale, dtype=float), (3,))
        except (TypeError, ValueError):
            scale = np.array([np.nan])
        if not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(f"observation_scale must be 3 positive numbers, found {self.observation_scale!r}")
        set_("observation_scale", tuple(float(v) for v in scale))
        set_("observation_clip", _positive("observation_clip", self.observation_clip))
        if not (isinstance(self.history_steps, (int, np.integer)) and not isinstance(self.history_steps, bool)
                and 0 <= self.history_steps <= MAX_HISTORY_STEPS):
            raise ValueError(f"history_steps must be a whole number of steps in 0..{MAX_HISTORY_STEPS}, found "
                             f"{self.history_steps!r}")
        set_("history_steps", int(self.history_steps))
        if not isinstance(self.observe_impact, (bool, np.bool_)):
            raise ValueError(f"observe_impact must be True or False, found {self.observe_impact!r}")
        set_("observe_impact", bool(self.observe_impact))
        if self.dt is not None:
            set_("dt", _positive("dt", self.dt))
        outputs = self.outputs
        if isinstance(outputs, str) and outputs not in OUTPUT_CHOICES:
            raise ValueError(f"outputs must be one of {OUTPUT_CHOICES} or (left names, right names), "
                             f"found {outputs!r}")
        gait = self.gait
        if gait is not None and not isinstance(gait, (Gait, str, pathlib.Path)):
            raise ValueError(f"gait must be None (the default gait), a shipped gait's name, a Gait or a path to a "
                             f"gait file, found "
                             f"{type(gait).__name__}")
        try:
            if isinstance(gait, Gait):  # "heuristic" keeps the gait's own selection
                loaded = gait if outputs == "heuristic" else gait.with_outputs(outputs)
            else:
                loaded = load_gait(gait, params=self.params, outputs=outputs)
        except FileNotFoundError as exc:
            hint = " (the shipped default gait is missing: reinstall, or pass gait=PATH)" if gait is None else ""
            raise ValueError(f"gait: {exc}{hint}") from None
        except GaitMismatchError as exc:
            raise ValueError(f"params: {exc}") from None
        except ValueError as exc:
            if "gait file of format" in str(exc) or str(exc).startswith("unknown gait"):
                raise ValueError(f"gait: {exc}") from None
            raise ValueError(f"outputs must be one of {OUTPUT_CHOICES} or (left names, right names) of "
                             f"controlled variables, found {outputs!r}: {exc}") from None
        if self.params is not None and loaded.params != self.params:
            raise ValueError("params differ from the gait's design parameters; design a gait for them with "
                             "`asym-biped gait design --params ...`, or use plant_params or param_noise for mismatch "
                             "studies")
        set_("loaded_gait", loaded)
        if self.plant_params is not None:
            try:
                resolved = tuple(_robot(loaded.params, r) for r in robots)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"plant_params: {exc}") from None
            set_("plant_params", resolved if isinstance(self.plant_params, (list, tuple)) else resolved[0])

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

    def step_options(self) -> StepOptions:
        return StepOptions(dt=self.dt, friction_coefficient=self.friction_coefficient, torque_limit=self.torque_limit,
                           measure_decoupling=False)  # the env tests the decoupling, it reports no sigma_min
