"""The evaluation's conditions: what a condition changes in the env, the suites, and the
``--env-kwargs`` of the command line.

Conditions: the paper's perturbation (``x1``), the basin sweep (:data:`BASIN_SCALES` times the
paper's box), model mismatch (:data:`~training.robots.MISMATCHES`: torso mass +-20 %, leg
lengths +-5 %, left and right legs swapped; the gait and the reference gains stay those of the
nominal model), a lower friction coefficient (:data:`LOW_FRICTION`), the full-order mode, each
for the heuristic and the actuated output sets.

Model error (:data:`~training.robots.MODEL_ERRORS`: the torso mass +-5 % and +-20 %, each leg
segment +-1 % and +-0.5 %, and ``param_noise`` :data:`PARAM_NOISE_LEVELS`), each in both modes: in
``"full"`` the inner loop runs on the gait's robot's model, the plant on its own.

Suites: ``"paper"`` (the default of ``asym-biped evaluate``: x1, heuristic outputs),
``"quick"`` (the basin sweep, heuristic outputs), ``"model_error"`` (model error, heuristic
outputs, x1) and ``"full"`` (everything).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from asym_biped_env.envs.config import FULL_ORDER_ONLY, EnvArgumentError, EnvConfig, check_env_argument
from asym_biped_env.hybrid.step import MODES
from asym_biped_env.published import PAPER_PERTURBATION
from training.robots import MISMATCHES, MODEL_ERRORS, SUITE_MISMATCHES

__all__ = ["SUITES", "BASIN_SCALES", "OUTPUT_SETS", "MISMATCHES", "LOW_FRICTION", "PARAM_NOISE_LEVELS", "Condition",
           "suite_conditions", "model_error_conditions", "condition_env_kwargs", "hzd_kwargs",
           "parse_env_kwargs"]

BASIN_SCALES = (0.1, 0.3, 1, 2, 3, 5, 10, 20)  # x the paper perturbation box (3: the aim of the robust gait)
SUITES = ("paper", "quick", "model_error", "full")
PARAM_NOISE_LEVELS = (0.01, 0.02, 0.05)  # the model-error suite's param_noise (relative spread)
OUTPUT_SETS = ("heuristic", "actuated")
# The lower friction coefficient of the "friction" condition. The default gait's friction ratio
# peaks at 0.347; at 1x the reference walks 97 % of 100 episodes at mu = 0.45, 73 % at 0.4
# (the others slip) and 6 % at 0.35.
LOW_FRICTION = 0.4


@dataclass(frozen=True)
class Condition:
    """One evaluation setting: output set, perturbation scale, plant mismatch, mode."""

    group: str  # "paper", "basin", "mismatch", "friction", "full_order" or "model_error"
    outputs: str = "heuristic"
    scale: float = 1.0
    mismatch: str | None = None
    mode: str = "hzd"
    friction: float | None = None  # None: the env's friction coefficient
    param_noise: float | None = None  # None: the env's (each episode's robot drawn around the plant)

    @property
    def name(self) -> str:
        parts = [self.outputs, f"x{self.scale:g}"]
        if self.mismatch:
            parts.append(self.mismatch)
        if self.friction is not None:
            parts.append(f"mu{self.friction:g}")
        if self.param_noise is not None:
            parts.append(f"param_noise{self.param_noise:g}")
        if self.mode != "hzd":
            parts.append(self.mode)
        return "/".join(parts)


def model_error_conditions(outputs: str = "heuristic") -> list[Condition]:
    """Model error at 1x, in both modes: param_noise, then each MODEL_ERRORS robot."""
    out = []
    for mode in MODES:
        out += [Condition("model_error", outputs, 1.0, mode=mode, param_noise=s) for s in PARAM_NOISE_LEVELS]
        out += [Condition("model_error", outputs, 1.0, robot, mode) for robot in MODEL_ERRORS]
    return out


def suite_conditions(suite: str = "paper", scales: Iterable[float] = BASIN_SCALES,
                     output_sets: Iterable[str] = OUTPUT_SETS,
                     mismatches: Iterable[str] = SUITE_MISMATCHES) -> list[Condition]:
    """The conditions of a suite (``scales``, ``output_sets``, ``mismatches`` trim the full one)."""
    if suite not in SUITES:
        raise ValueError(f"suite must be one of {SUITES}, found {suite!r}")
    if suite == "paper":
        return [Condition("paper")]
    if suite == "quick":
        return [Condition("paper" if s == 1 else "basin", "heuristic", float(s)) for s in scales]
    if suite == "model_error":
        return model_error_conditions()
    out = []
    for outputs in output_sets:
        out += [Condition("paper" if s == 1 else "basin", outputs, float(s)) for s in scales]
        out += [Condition("mismatch", outputs, 1.0, m) for m in mismatches]
        out.append(Condition("friction", outputs, 1.0, friction=LOW_FRICTION))
        out.append(Condition("full_order", outputs, 1.0, None, "full"))
    named = {c.name for c in out}  # the +-20 % torso in hzd is a mismatch condition already
    return out + [c for c in model_error_conditions() if c.name not in named]


def hzd_kwargs(env_kwargs: dict) -> dict[str, Any]:
    """``env_kwargs`` in mode hzd, without the full order's own settings (the inner loop's gains,
    torque limit and model, :data:`~asym_biped_env.envs.config.FULL_ORDER_ONLY`)."""
    return {**{k: v for k, v in env_kwargs.items() if k not in FULL_ORDER_ONLY}, "mode": "hzd"}


def condition_env_kwargs(cond: Condition, env_kwargs: dict | None = None) -> dict[str, Any]:
    """The env's kwargs under a condition: ``env_kwargs`` with the condition's output set and
    mode, its multiple of their ``reset_noise`` (default the paper's box), its friction and its
    mismatched plant (built from the gait's robot). The full order's own settings (``epsilon``,
    ``kp``, ``kd``, ``torque_limit``, ``controller_params``) apply to the full-order conditions."""
    kw = dict(env_kwargs or {})
    base_noise = np.asarray(check_env_argument("reset_noise", kw.pop("reset_noise", PAPER_PERTURBATION)))
    kw.update(outputs=cond.outputs, mode=cond.mode, reset_noise=tuple(cond.scale * base_noise))
    if cond.mode == "hzd":
        kw = hzd_kwargs(kw)
    if cond.friction is not None:
        kw["friction_coefficient"] = cond.friction
    if cond.param_noise is not None:
        kw["param_noise"] = cond.param_noise
    if cond.mismatch:  # the simulated robot differs; the gait and the reference stay nominal
        nominal = EnvConfig.from_kwargs(**hzd_kwargs(kw)).loaded_gait.params
        kw["plant_params"] = MISMATCHES[cond.mismatch](nominal)
    return kw


def _literal(text: str) -> Any:
    """A Python/JSON literal when ``text`` is one, else ``text`` itself (a name, a path)."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        low = text.strip().lower()
        return {"true": True, "false": False, "none": None, "null": None}.get(low, text)


def parse_env_kwargs(items: Iterable[str] | None) -> dict[str, Any]:
    """``["k=v", ...]`` -> dict; values are Python/JSON literals when they parse, else strings
    (``reset_noise=0.01,0.05,0.05`` is a tuple).

    Each value is checked on its own against AsymBiped-v0's arguments (its type, shape and
    range; how they combine is checked when the env is made): a bad one raises ``ValueError``
    naming the key, what it expects and an example. The values are returned as given.
    """
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ValueError(f"--env-kwargs entries must be key=value, found {item!r}; for example "
                             f"--env-kwargs reset_noise=0.01,0.05,0.05 observe_impact=True")
        k, v = item.split("=", 1)
        key, value = k.strip(), _literal(v)
        try:
            check_env_argument(key, value)
        except EnvArgumentError as exc:
            raise ValueError(f"--env-kwargs {item}: {exc.message(command_line=True)}") from None
        except ValueError as exc:
            raise ValueError(f"--env-kwargs {item}: {exc}") from None
        out[key] = value
    return out
