"""Stable-baselines3 adapter: SB3 trains on the native batched vector env.

SB3 does not accept Gymnasium ``VectorEnv`` objects. :func:`make_vec_env` returns an SB3
``VecEnv`` over :class:`~asym_biped_env.envs.vector.AsymBipedVectorEnv` with SB3's own
semantics: same-step autoreset, ``infos[i]["terminal_observation"]`` and
``infos[i]["TimeLimit.truncated"]``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from asym_biped_env.envs.vector import AsymBipedVectorEnv
from asym_biped_env.published import PAPER_WALK_STEPS

__all__ = ["make_vec_env", "SB3VecEnv"]


def _vec_env_base() -> type:
    try:
        from stable_baselines3.common.vec_env.base_vec_env import VecEnv
    except ImportError as exc:
        raise ImportError('the SB3 adapter needs stable-baselines3: install it with '
                          '`pip install "asym-biped[train]"`') from exc
    return VecEnv


def _merged_options(opts: list[dict]) -> dict[str, Any] | None:
    """SB3's per-env option dicts (``set_options``) as the native env's options."""
    if not any(opts):
        return None
    keys = set().union(*opts)
    if any(set(o) != keys for o in opts):
        raise ValueError(f"set_options: every env needs the same option keys, found {[sorted(o) for o in opts]}")
    merged: dict[str, Any] = {}
    for key in keys:
        if key == "perturbation":
            merged[key] = np.stack([np.asarray(o[key], dtype=float) for o in opts])
        elif key == "state":
            merged[key] = tuple(np.stack([np.asarray(o[key][j], dtype=float) for o in opts]) for j in (0, 1))
        else:
            merged[key] = opts[0][key]  # the native env refuses unknown keys
    return merged


def _split_infos(infos: dict, n: int, time_limit: np.ndarray) -> list[dict]:
    """The native env's info arrays as one dict per env (SB3's format)."""
    public = {k: v for k, v in infos.items() if not k.startswith("_")}
    per_env = [k for k, v in public.items() if isinstance(v, np.ndarray) and v.shape[:1] == (n,)]
    shared = {k: v for k, v in public.items() if k not in per_env}
    columns = [public[k] if public[k].ndim > 1 else public[k].tolist() for k in per_env]
    out = [dict(zip(per_env, row), **shared) for row in zip(*columns)]
    for info, flag in zip(out, time_limit.tolist()):
        info["TimeLimit.truncated"] = flag
    return out


class _SB3Adapter:
    """The VecEnv methods over the native vector env (``native``); :func:`_adapter_class` puts
    SB3's ``VecEnv`` under it, which is imported only then."""

    # SB3's VecEnv, beneath in the MRO, provides these
    num_envs: int
    reset_infos: list[dict]
    _seeds: list
    _options: list[dict]
    if TYPE_CHECKING:
        def seed(self, seed: int | None = None) -> Any: ...
        def _reset_seeds(self) -> None: ...
        def _reset_options(self) -> None: ...
        def _get_indices(self, indices: Any) -> Any: ...

    def __init__(self, native: Any, seed: int | None):
        self.native = native
        super().__init__(native.num_envs, native.single_observation_space,  # type: ignore[call-arg]
                         native.single_action_space)
        if seed is not None:
            self.seed(seed)  # env i gets seed + i, as SB3's own VecEnvs
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, _ = self.native.reset(seed=seeds, options=_merged_options(self._options))
        self._reset_seeds()  # later resets continue the env's generators
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        obs, rewards, terminated, truncated, infos = self.native.step(self._actions)
        dones = terminated | truncated
        out_infos = _split_infos(infos, self.num_envs, truncated & ~terminated)
        done_idx = np.flatnonzero(dones)
        if done_idx.size:
            for i in done_idx:
                out_infos[i]["terminal_observation"] = obs[i].copy()
            obs = obs.copy()
            obs[done_idx] = self.native.reset_envs(done_idx)
        return obs, rewards.astype(np.float32), dones, out_infos

    def close(self) -> None:
        self.native.close()

    def _owner(self, attr_name: str) -> Any:
        """The wrapper when it has the attribute, else the native env beneath."""
        return self.native if hasattr(self.native, attr_name) else self.native.unwrapped

    def get_attr(self, attr_name: str, indices: Any = None) -> list:
        return [getattr(self._owner(attr_name), attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self._owner(attr_name), attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kw: Any) -> list:
        return [getattr(self._owner(method_name), method_name)(*args, **kw) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


@functools.cache
def _adapter_class() -> type:
    """The SB3 ``VecEnv`` subclass of the adapter (made once: SB3 is imported here)."""
    return type("SB3VecEnv", (_SB3Adapter, _vec_env_base()), {"__module__": __name__})


def make_vec_env(n_envs: int = 8, max_episode_steps: int | None = PAPER_WALK_STEPS, seed: int | None = None,
                 wrapper: Callable[[AsymBipedVectorEnv], Any] | None = None, **kwargs: Any) -> Any:
    """An SB3 ``VecEnv`` of ``n_envs`` robots batched in numpy; kwargs as for AsymBiped-v0.

    ``wrapper``: a function applied to the native vector env first, which returns a Gymnasium
    ``VectorWrapper`` with the native env's ``reset_envs`` (for example
    ``controllers.residual.ResidualVectorWrapper``)."""
    adapter = _adapter_class()
    native = AsymBipedVectorEnv(n_envs, max_episode_steps, **kwargs)
    return adapter(native if wrapper is None else wrapper(native), seed)


SB3VecEnv = make_vec_env  # the factory is the public name; the class needs SB3 at import time
