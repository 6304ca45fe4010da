"""Stable-baselines3 adapter: SB3 trains on the native batched vector env.

SB3 does not accept Gymnasium ``VectorEnv`` objects. :func:`make_vec_env` returns an SB3
``VecEnv`` over :class:`~asym_biped_env.envs.vector.AsymBipedVectorEnv` with SB3's own
semantics: same-step autoreset, ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from asym_biped_env.envs.vector import AsymBipedVectorEnv
from asym_biped_env.published import PAPER_WALK_STEPS

__all__ = ["make_vec_env", "SB3VecEnv"]


def _vec_env_base():
    try:
        from stable_baselines3.common.vec_env.base_vec_env import VecEnv
    except ImportError as exc:
        raise ImportError('the SB3 adapter needs stable-baselines3: install it with '
                          '`pip install "asym-biped[train]"`') from exc
    return VecEnv


def make_vec_env(n_envs: int = 8, max_episode_steps: int | None = PAPER_WALK_STEPS, seed: int | None = None,
                 wrapper=None, **kwargs):
    """An SB3 ``VecEnv`` of ``n_envs`` robots batched in numpy; kwargs as for AsymBiped-v0.

    ``wrapper``: a function applied to the native vector env first, which returns a Gymnasium
    ``VectorWrapper`` with the native env's ``reset_envs`` (for example
    ``controllers.residual.ResidualVectorWrapper``)."""
    if TYPE_CHECKING:
        from stable_baselines3.common.vec_env.base_vec_env import VecEnv
    else:
        VecEnv = _vec_env_base()

    class _SB3VecEnv(VecEnv):
        def __init__(self):
            native = AsymBipedVectorEnv(n_envs, max_episode_steps, **kwargs)
            self.native = native if wrapper is None else wrapper(native)
            super().__init__(n_envs, self.native.single_observation_space, self.native.single_action_space)
            if seed is not None:
                self.seed(seed)  # env i gets seed + i, as SB3's own VecEnvs
            self._actions = None

        def reset(self):
            seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
            obs, _ = self.native.reset(seed=seeds, options=self._native_options())
            self._reset_seeds()  # later resets continue the env's generators
            self._reset_options()
            self.reset_infos = [{} for _ in range(self.num_envs)]
            return obs

        def _native_options(self):
            """SB3's per-env option dicts (set_options) as the native env's options."""
            opts = self._options
            if not any(opts):
                return None
            keys = set().union(*opts)
            if any(set(o) != keys for o in opts):
                raise ValueError("set_options: every env needs the same option keys, found "
                                 f"{[sorted(o) for o in opts]}")
            merged: dict[str, Any] = {}
            for key in keys:
                if key == "perturbation":
                    merged[key] = np.stack([np.asarray(o[key], dtype=float) for o in opts])
                elif key == "state":
                    merged[key] = tuple(np.stack([np.asarray(o[key][j], dtype=float) for o in opts]) for j in (0, 1))
                else:
                    merged[key] = opts[0][key]  # the native env refuses unknown keys
            return merged

        def step_async(self, actions):
            self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)

        def step_wait(self):
            obs, rewards, terminated, truncated, infos = self.native.step(self._actions)
            dones = terminated | truncated
            out_infos = self._split_infos(infos, truncated & ~terminated)
            done_idx = np.flatnonzero(dones)
            if done_idx.size:
                for i in done_idx:
                    out_infos[i]["terminal_observation"] = obs[i].copy()
                obs = obs.copy()
                obs[done_idx] = self.native.reset_envs(done_idx)
            return obs, rewards.astype(np.float32), dones, out_infos

        def _split_infos(self, infos: dict, time_limit: np.ndarray) -> list:
            """The native env's info arrays as one dict per env (SB3's format)."""
            n = self.num_envs
            public = {k: v for k, v in infos.items() if not k.startswith("_")}
            per_env = [k for k, v in public.items() if isinstance(v, np.ndarray) and v.shape[:1] == (n,)]
            shared = {k: v for k, v in public.items() if k not in per_env}
            columns = [public[k] if public[k].ndim > 1 else public[k].tolist() for k in per_env]
            out = [dict(zip(per_env, row), **shared) for row in zip(*columns)]
            for info, flag in zip(out, time_limit.tolist()):
                info["TimeLimit.truncated"] = flag
            return out

        def close(self):
            self.native.close()

        def _owner(self, attr_name):
            """The wrapper when it has the attribute, else the native env beneath."""
            return self.native if hasattr(self.native, attr_name) else self.native.unwrapped

        def get_attr(self, attr_name, indices=None):
            return [getattr(self._owner(attr_name), attr_name) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name, value, indices=None):
            setattr(self._owner(attr_name), attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kw):
            return [getattr(self._owner(method_name), method_name)(*args, **kw) for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False for _ in self._get_indices(indices)]


    return _SB3VecEnv()


SB3VecEnv = make_vec_env  # the factory is the public name; the class needs SB3 at import time
