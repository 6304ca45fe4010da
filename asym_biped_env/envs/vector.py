"""AsymBipedVectorEnv: ``num_envs`` robots batched (not a loop over single envs).

Per-env semantics equal :class:`AsymBipedEnv`'s; robots whose coming step has the same stance
are integrated by one compiled kernel call, in parallel over the cores, each robot with its
own adaptive step size. Autoreset is ``NEXT_STEP``: after an env terminates or is truncated,
its next ``step`` ignores the action, resets it and returns the reset observation with
reward 0. With ``param_noise > 0`` every robot has its own model (in the same kernel call).

``reset(seed=s)`` seeds env i like a single env with seed ``s + i`` (or takes a list of seeds).
``options["perturbation"]`` is (3,) for every env or (num_envs, 3); ``options["state"]`` is
(q, dq), each (8,) or (num_envs, 8).

Beyond the Gymnasium API: :attr:`~AsymBipedVectorEnv.observation_layout` (the slices of an
observation); :meth:`~AsymBipedVectorEnv.reset_envs` (same-step autoreset, for the SB3 adapter);
and, for rollouts that drop robots as they fall (``training.rollout``), stepping a subset of
robots outside the episodes: :meth:`~AsymBipedVectorEnv.step_robots`,
:meth:`~AsymBipedVectorEnv.robot_observations` and :meth:`~AsymBipedVectorEnv.scaled_deviations`.
"""

from __future__ import annotations

from typing import Any, overload

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.envs.config import EnvConfig
from asym_biped_env.envs.core import FULL_ORDER_FIGURES, STEP_FIGURES, Walkers, reward_terms, validate_actions
from asym_biped_env.envs.observation import ObservationLayout
from asym_biped_env.model.biped import N_U
from asym_biped_env.published import PAPER_WALK_STEPS

__all__ = ["AsymBipedVectorEnv"]


class AsymBipedVectorEnv(VectorEnv):
    # gymnasium's VectorEnv declares metadata an attribute (dict[str, Any]), not a ClassVar
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = PAPER_WALK_STEPS, **kwargs: Any) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, found {num_envs!r}")
        if max_episode_steps is not None and (not isinstance(max_episode_steps, (int, np.integer))
                                              or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be None or a positive integer, found {max_episode_steps!r}")
        kwargs.pop("render_mode", None)
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.num_envs = int(num_envs)
        self.max_episode_steps = max_episode_steps
        clip = self.config.observation_clip
        layout = ObservationLayout.of(self.config)
        self.single_observation_space = spaces.Box(-clip, clip, (layout.size,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (N_U,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._walkers = Walkers(self.config, self.num_envs)
        self._elapsed = np.zeros(self.num_envs, dtype=int)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._rngs: list[np.random.Generator] = []

    @property
    def gait(self) -> Gait:
        return self.config.loaded_gait

    @property
    def observation_layout(self) -> ObservationLayout:
        """Where each part of an observation lies (deviation, stance, history, impact rates)."""
        return self._walkers.layout

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed if isinstance(seed, int) or seed is None else None)
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            if len(seed) != self.num_envs:
                raise ValueError(f"seed must be an int or a list of {self.num_envs} seeds, found {len(seed)}")
            seeds = list(seed)
        if seed is not None or not self._rngs:
            # One generator per env, seeded like a single env with seed + i.
            self._rngs = [np.random.default_rng(s) if s is not None else np.random.default_rng(
                self.np_random.integers(2**63)) for s in seeds]
        options = options or {}
        unknown = sorted(set(options) - {"perturbation", "state"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; expected 'perturbation' or 'state'")
        perturbation, state = self._per_env(options.get("perturbation"), 3, "perturbation"), None
        if options.get("state") is not None:
            try:
                q, dq = options["state"]
            except (TypeError, ValueError):
                raise ValueError("options['state'] must be (q, dq), each of shape (8,) or (num_envs, 8)") from None
            state = (self._per_env(q, 8, "state"), self._per_env(dq, 8, "state"))
        # one batched reset; env i draws from its own generator what a single env would
        self._walkers.reset(np.arange(self.num_envs), self._rngs, perturbation, state)
        self._elapsed[:] = 0
        self._autoreset[:] = False
        obs = self._walkers.observation()
        return obs, {"z": self._walkers.z_prev.copy(), "stance": self._walkers.stance_prev.copy()}

    @overload
    def _per_env(self, value: None, size: int, name: str) -> None: ...
    @overload
    def _per_env(self, value: ArrayLike, size: int, name: str) -> NDArray[np.float64]: ...

    def _per_env(self, value: ArrayLike | None, size: int, name: str) -> NDArray[np.float64] | None:
        """A reset option for every env: one (size,) value for all, or (num_envs, size)."""
        if value is None:
            return None
        v = np.asarray(value, dtype=float)
        if v.shape == (size,):
            return np.broadcast_to(v, (self.num_envs, size))
        if v.shape == (self.num_envs, size):
            return v
        raise ValueError(f"options[{name!r}] must have shape ({size},) or ({self.num_envs}, {size}), found {v.shape}")

    def step(self, actions: ArrayLike
             ) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], dict[str, Any]]:
        clipped, was_clipped = validate_actions(actions, (self.num_envs, N_U))
        beta = self.config.beta(clipped)
        n = self.num_envs
        resetting = np.flatnonzero(self._autoreset)
        stepping = np.flatnonzero(~self._autoreset)
        w = self._walkers
        rewards = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        failure = np.full(n, None, dtype=object)
        terms = {k: np.zeros(n) for k in ("reward_alive", "reward_deviation", "reward_beta", "reward_fall")}
        info_arrays = {k: np.zeros(n) for k in STEP_FIGURES if k != "z"}
        stance = w.stance_prev.copy()
        z = np.full((n, 3), np.nan)
        if stepping.size:
            res = w.step(beta[stepping], stepping)
            failed = np.array([f is not None for f in res["failure"]])
            t = reward_terms(self.config, w.scaled_deviation(stepping), beta[stepping], failed)
            for k, v in t.items():
                terms[k][stepping] = v
            rewards[stepping] = sum(t.values())
            terminated[stepping] = failed
            failure[stepping] = res["failure"]
            for k in info_arrays:
                info_arrays[k][stepping] = res[k]
            stance[stepping] = res["stance"]
            z[stepping] = res["z"]
            self._elapsed[stepping] += 1
            if self.max_episode_steps is not None:
                # as Gymnasium's TimeLimit: the limit truncates even a step that also terminates
                truncated[stepping] = self._elapsed[stepping] >= self.max_episode_steps
        if resetting.size:
            w.reset(resetting, [self._rngs[i] for i in resetting])
            self._elapsed[resetting] = 0
        self._autoreset = terminated | truncated
        infos = {
            **terms, **info_arrays, "stance": stance, "z": z, "failure": failure,
            "action_clipped": was_clipped & ~self._mask(resetting),
            "beta": beta, "_failure": terminated.copy(), "autoreset": self._mask(resetting),
        }
        if self.config.mode != "full":
            for key in FULL_ORDER_FIGURES:
                infos.pop(key)
        return w.observation(), rewards, terminated, truncated, infos

    def reset_envs(self, idx: ArrayLike) -> np.ndarray:
        """Reset envs ``idx`` now (same-step autoreset, for the SB3 adapter); their observations."""
        idx = np.atleast_1d(idx)
        self._walkers.reset(idx, [self._rngs[i] for i in idx])
        self._elapsed[idx] = 0
        self._autoreset[idx] = False
        return self._walkers.observation()[idx]

    # ------------------------------------------------------ robots outside the episodes
    def step_robots(self, actions: ArrayLike, idx: ArrayLike) -> tuple[list[str | None], np.ndarray]:
        """One walking step of robots ``idx`` with ``actions`` (len(idx), 6), outside the
        episodes: no reward, no time step, no autoreset (for rollouts that stop stepping a robot
        once it falls). Actions are clipped to [-1, 1]; a failed step is not applied.

        Returns
        -------
        failures: each robot's failure reason, None for a valid step.
        beta: (len(idx), 6) the beta_v it walked with, rad.
        """
        idx = np.atleast_1d(idx)
        actions = np.asarray(actions, dtype=np.float64)
        clipped, _ = validate_actions(actions, (len(idx), N_U))
        beta = self.config.beta(clipped)
        return list(self._walkers.step(beta, idx)["failure"]), beta

    def robot_observations(self, idx: ArrayLike | None = None) -> np.ndarray:
        """The current observations of robots ``idx`` (default all), as ``step`` returns them."""
        obs = self._walkers.observation()
        return obs if idx is None else obs[np.asarray(idx, dtype=np.intp)]

    def scaled_deviations(self, idx: ArrayLike | None = None) -> np.ndarray:
        """(len(idx), 3): each robot's section deviation at its last impact over
        ``observation_scale``, ``(z - z*) / scale``: the observation's first entries, unclipped."""
        return self._walkers.scaled_deviation(None if idx is None else np.atleast_1d(idx))

    def _mask(self, idx: NDArray[np.intp]) -> NDArray[np.bool_]:
        m = np.zeros(self.num_envs, dtype=bool)
        m[idx] = True
        return m
