"""Residual reinforcement learning on AsymBiped-v0: the agent corrects the reference's beta.

The wrapped env's action ``a`` in [-1, 1]^6 is a correction to the reference policy:

    beta = beta_ref(z) + residual_scale * a

(residual RL: Johannink et al. 2019, "Residual Reinforcement Learning for Robot Control";
Silver et al. 2018, "Residual Policy Learning"). With ``a = 0`` the wrapped env walks exactly
as the reference does, so the agent starts from a stabilising policy and learns what the
linear event controller misses. The observation, reward and episode end are the env's.

:class:`ResidualWrapper` wraps ``gym.make("AsymBiped-v0", ...)``; :class:`ResidualVectorWrapper`
wraps the native vector env (``gym.make_vec``), and through ``make_vec_env(wrapper=...)`` of
:mod:`asym_biped_env.sb3` the SB3 adapter. ``EventBasedController.from_env`` works through both.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv, VectorWrapper
from numpy.typing import ArrayLike, NDArray

from controllers.event_based import EventBasedController, _env_config

if TYPE_CHECKING:
    from asym_biped_env.envs.vector import AsymBipedVectorEnv

__all__ = ["DEFAULT_RESIDUAL_SCALE", "ResidualWrapper", "ResidualVectorWrapper"]

# rad of beta per unit of action, chosen by measurement on the default gait (100 episodes of
# 50 steps from the paper's box, experiments/exploration.py). With uniform noise added to
# its beta on every joint at every step, the reference walks 97 % at +-0.01 rad (as without
# noise), 29 % at +-0.03 and 0 % at +-0.1. With the policies' log_std_init = -1 (std 0.37 per
# unit) this scale explores with a std of 0.0074 rad, inside that tolerance. (The reference's
# own beta reaches 0.02-0.07 rad per joint at its 99th percentile there.)
DEFAULT_RESIDUAL_SCALE = 0.02


class _Residual:
    """The correction shared by both wrappers: the env action of a residual action."""

    def _init_residual(self, env: object, residual_scale: float, reference: EventBasedController | None) -> None:
        config = _env_config(env)
        try:
            scale = float(residual_scale)
        except (TypeError, ValueError):
            scale = np.nan
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"residual_scale must be a positive number of rad per action unit, found "
                             f"{residual_scale!r}")
        self.reference = EventBasedController.from_env(env) if reference is None else reference
        self.residual_scale = scale
        self._per_unit = float(config.action(scale))  # env action units per residual action unit
        self._obs: np.ndarray | None = None

    def _env_action(self, action: ArrayLike) -> np.ndarray:
        """beta_ref(z) / beta_scale + (residual_scale / beta_scale) a: the env clips it to [-1, 1]."""
        if self._obs is None:
            raise RuntimeError("reset the residual env before stepping it")
        action = np.asarray(action, dtype=float)
        return self.reference.predict(self._obs)[0] + self._per_unit * action


class ResidualWrapper(_Residual, gym.Wrapper):
    """AsymBiped-v0 whose action corrects the reference policy's beta (see the module)."""

    def __init__(self, env: gym.Env, residual_scale: float = DEFAULT_RESIDUAL_SCALE,
                 reference: EventBasedController | None = None) -> None:
        gym.Wrapper.__init__(self, env)
        self._init_residual(env, residual_scale, reference)

    def reset(self, **kwargs: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(self._env_action(action))
        self._obs = obs
        return obs, reward, terminated, truncated, {**info, "residual_action": np.asarray(action, dtype=float)}


class ResidualVectorWrapper(_Residual, VectorWrapper):
    """The native vector env whose actions correct the reference policy's beta, robot by robot."""

    env: AsymBipedVectorEnv  # the native env (its reset_envs), not any VectorEnv

    def __init__(self, env: VectorEnv, residual_scale: float = DEFAULT_RESIDUAL_SCALE,
                 reference: EventBasedController | None = None) -> None:
        VectorWrapper.__init__(self, env)
        self._init_residual(env, residual_scale, reference)

    def reset(self, **kwargs: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs.copy()
        return obs, info

    def step(self, actions: ArrayLike
             ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        obs, rewards, terminated, truncated, info = self.env.step(self._env_action(actions))
        self._obs = obs.copy()
        return obs, rewards, terminated, truncated, info

    def reset_envs(self, idx: ArrayLike) -> np.ndarray:
        """As the native env's (same-step autoreset for the SB3 adapter)."""
        obs = self.env.reset_envs(idx)
        assert self._obs is not None  # set by reset(), which comes first
        self._obs[np.atleast_1d(idx)] = obs
        return obs
