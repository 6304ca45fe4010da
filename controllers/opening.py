"""An opening step by another policy: the agent's episodes start after it.

:class:`OpeningStepVectorWrapper` wraps the native vector env. Whenever a robot is reset, its
first walking step is taken at once by ``opening`` (any policy with ``predict(observation)``, in
the env's action units), and the agent's episode starts from the state after it: its first
observation holds that step in its history (``history_steps``), and the step costs no reward
and no time step. A robot whose opening step fails is reset again, up to ``attempts`` times;
after that its episode starts without an opening. With ``within``, only robots that start
within that multiple of the paper's perturbation box (:func:`perturbation_multiple`) take the
opening; the others take their first step themselves.

This trains an agent to take over from another policy's first step. ``training.distill`` needs
such teachers: a student that cannot yet tell the robots apart must take one first step for all
of them, and each robot's teacher must walk on from it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from gymnasium.vector import VectorWrapper

from asym_biped_env.published import PAPER_PERTURBATION

if TYPE_CHECKING:
    from asym_biped_env.envs.vector import AsymBipedVectorEnv

__all__ = ["OpeningStepVectorWrapper", "perturbation_multiple"]


def perturbation_multiple(observation, config) -> np.ndarray:
    """Each robot's section deviation (in its observation) as a multiple of the paper's
    perturbation box: the largest of its three coordinates' ratios."""
    deviation = np.asarray(observation, dtype=float)[..., :3] * np.asarray(config.observation_scale)
    return np.max(np.abs(deviation) / np.asarray(PAPER_PERTURBATION), axis=-1)


class OpeningStepVectorWrapper(VectorWrapper):
    """The native vector env whose robots each take an opening step by ``opening`` after a reset."""

    env: AsymBipedVectorEnv  # the native env (its reset_envs and step_envs), not any VectorEnv

    def __init__(self, env, opening, attempts: int = 10, within: float | None = None):
        VectorWrapper.__init__(self, env)
        if within is not None and not (isinstance(within, (int, float)) and np.isfinite(within) and within > 0):
            raise ValueError(f"within must be None or a positive multiple of the paper's box, found {within!r}")
        self.within = within
        if not callable(getattr(opening, "predict", None)):
            raise ValueError(f"opening must be a policy with predict(observation), found {type(opening).__name__}")
        if not isinstance(attempts, int) or attempts < 1:
            raise ValueError(f"attempts must be a positive whole number, found {attempts!r}")
        self.opening = opening.bind(env.config) if hasattr(opening, "bind") else opening
        self.attempts = attempts
        self.openings_failed = 0  # robots whose episode started without an opening

    def _to_open(self, idx: np.ndarray) -> np.ndarray:
        """The robots of ``idx`` that take the opening (those within ``within``, if it is set)."""
        if self.within is None or not idx.size:
            return idx
        return idx[perturbation_multiple(self.env.observations()[idx], self.env.config) <= self.within]

    def _open(self, idx) -> None:
        """The opening step of robots ``idx``, just reset; a robot whose step fails is reset and tries again."""
        pending = self._to_open(np.atleast_1d(idx))
        for _ in range(self.attempts):
            if not pending.size:
                return
            actions = np.asarray(self.opening.predict(self.env.observations()[pending])[0], dtype=np.float64)
            failure = self.env.step_envs(actions.reshape(len(pending), -1), pending)  # it clips to the box
            failed = pending[[f is not None for f in failure]]
            if failed.size:
                self.env.reset_envs(failed)
            pending = self._to_open(failed)
        self.openings_failed += len(pending)

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        self._open(np.arange(self.num_envs))
        return self.env.observations(), info

    def step(self, actions):
        obs, rewards, terminated, truncated, info = self.env.step(actions)
        reset = np.flatnonzero(info["autoreset"])  # reset in this step (NEXT_STEP autoreset)
        if reset.size:
            self._open(reset)
            obs = self.env.observations()
        return obs, rewards, terminated, truncated, info

    def reset_envs(self, idx) -> np.ndarray:
        """As the native env's (same-step autoreset for the SB3 adapter), with the opening step."""
        idx = np.atleast_1d(idx)
        self.env.reset_envs(idx)
        self._open(idx)
        return self.env.observations()[idx]
