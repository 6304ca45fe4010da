"""Residual agents: beta = beta_ref(z) + residual_scale * action, in the single env, the vector
env and the SB3 adapter."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from controllers import EventBasedController, ResidualVectorWrapper, ResidualWrapper

ENV_ID = "AsymBiped-v0"


def test_a_zero_residual_walks_exactly_as_the_reference(env_kwargs):
    plain = gym.make(ENV_ID, **env_kwargs)
    residual = ResidualWrapper(gym.make(ENV_ID, **env_kwargs))
    reference = EventBasedController.from_env(plain)
    assert EventBasedController.from_env(residual).gains[1].K.tolist() == reference.gains[1].K.tolist()
    obs_p, _ = plain.reset(seed=5)
    obs_r, _ = residual.reset(seed=5)
    for _ in range(3):
        obs_p, _, _, _, info_p = plain.step(reference.predict(obs_p)[0])
        obs_r, _, _, _, info_r = residual.step(np.zeros(6))
        np.testing.assert_array_equal(obs_r, obs_p)
        np.testing.assert_array_equal(info_r["beta"], info_p["beta"])


def test_a_residual_action_adds_residual_scale_radians(env_kwargs):
    env = ResidualWrapper(gym.make(ENV_ID, **env_kwargs), residual_scale=0.02)
    reference = EventBasedController.from_env(env)
    obs, _ = env.reset(seed=1)
    a = np.array([1.0, -0.5, 0.0, 0.25, 0.0, -1.0])
    expected = reference.predict(obs)[0] * reference.beta_scale + 0.02 * a
    _, _, _, _, info = env.step(a)
    np.testing.assert_allclose(info["beta"], expected, atol=1e-7)  # float32 actions of the reference


def test_the_vector_wrapper_matches_single_envs(env_kwargs):
    n = 3
    vec = ResidualVectorWrapper(gym.make_vec(ENV_ID, num_envs=n, **env_kwargs), residual_scale=0.02)
    singles = [ResidualWrapper(gym.make(ENV_ID, **env_kwargs), residual_scale=0.02) for _ in range(n)]
    obs_v, _ = vec.reset(seed=[10, 11, 12])
    obs_s = [e.reset(seed=10 + i)[0] for i, e in enumerate(singles)]
    rng = np.random.default_rng(0)
    for _ in range(2):
        a = rng.uniform(-1, 1, (n, 6))
        obs_v, *_ = vec.step(a)
        for i, e in enumerate(singles):
            obs_s[i], *_ = e.step(a[i])
        np.testing.assert_allclose(obs_v, np.array(obs_s), atol=1e-6)


def test_bad_residual_scale_and_stepping_before_reset_are_refused(env_kwargs):
    with pytest.raises(ValueError, match="residual_scale must be a positive number"):
        ResidualWrapper(gym.make(ENV_ID, **env_kwargs), residual_scale=0.0)
    with pytest.raises(RuntimeError, match="reset the residual env"):
        ResidualWrapper(gym.make(ENV_ID, **env_kwargs)).step(np.zeros(6))


def test_the_sb3_adapter_trains_and_evaluates_a_residual_agent(env_kwargs, tmp_path):
    """The CLI's path: make_vec_env(wrapper=...) under PPO, then load_agent applies the reference."""
    pytest.importorskip("stable_baselines3")
    from training.evaluation import load_agent
    from training.train import TrainConfig, train

    result = train(TrainConfig(algo="ppo", total_timesteps=64, n_envs=4, out=str(tmp_path / "run"),
                               env_kwargs=dict(env_kwargs), eval_freq=0, checkpoint_freq=0,
                               residual_scale=0.02, progress=False))
    agent = load_agent(result.out)
    assert agent.residual_scale == 0.02
    env = gym.make(ENV_ID, **env_kwargs)
    agent.bind(env.unwrapped.config)
    obs, _ = env.reset(seed=2)
    reference = EventBasedController.from_env(env)
    residual_only = agent.model.predict(obs, deterministic=True)[0]
    np.testing.assert_allclose(agent.predict(obs)[0],
                               np.clip(reference.predict(obs)[0] + residual_only * 0.02 / reference.beta_scale, -1, 1),
                               atol=1e-6)
