"""EventBasedController.from_env and predict through AsymBiped-v0 observations.

The gain design itself is tested on synthetic Jacobians in tests/test_event_based.py. Here the
controller is built from envs (single, wrapped, vector, SB3 adapter) with given Jacobians, so
no Poincare map is differentiated, and ``predict`` on the env's observation alone is checked
against Eq. 30 on the env's section coordinate. Designing from the real maps is ``slow``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.envs import AsymBipedEnv, AsymBipedVectorEnv
from asym_biped_env.model import Stance
from asym_biped_env.poincare import PhaseJacobians
from controllers import EventBasedController, ZeroAction

ENV_ID = "AsymBiped-v0"


@pytest.fixture(scope="module")
def jacobians():
    """Well-conditioned synthetic A_v (3, 3), F_v (3, 6): small gains, so beta stays unclipped."""
    rng = np.random.default_rng(7)
    out = []
    for stance in (Stance.LEFT, Stance.RIGHT):
        A = 0.5 * rng.standard_normal((3, 3))
        F = np.hstack([10.0 * np.eye(3), rng.standard_normal((3, 3))])
        out.append(PhaseJacobians(stance, A, F, 0.0))
    return tuple(out)


def _sb3_adapter(n, **kwargs):
    pytest.importorskip("stable_baselines3")
    from asym_biped_env.sb3 import make_vec_env

    return make_vec_env(n, **kwargs)


@pytest.mark.parametrize("make", [
    lambda kw: gym.make(ENV_ID, **kw),
    lambda kw: gym.make(ENV_ID, **kw).unwrapped,
    lambda kw: gym.wrappers.RecordEpisodeStatistics(gym.make(ENV_ID, **kw)),
    lambda kw: gym.make_vec(ENV_ID, num_envs=2, **kw),
    lambda kw: gym.wrappers.vector.RecordEpisodeStatistics(AsymBipedVectorEnv(2, **kw)),
    lambda kw: _sb3_adapter(2, **kw),
], ids=["make", "unwrapped", "wrapped", "make_vec", "wrapped-vec", "sb3-adapter"])
def test_from_env_takes_the_envs_settings(env_kwargs, jacobians, make):
    settings = {"beta_scale": 0.2, "observation_scale": (0.1, 0.5, 0.4)}
    env = make({**env_kwargs, **settings})
    ctrl = EventBasedController.from_env(env, jacobians=jacobians)
    assert ctrl.beta_scale == 0.2
    np.testing.assert_array_equal(ctrl.observation_scale, settings["observation_scale"])
    assert ctrl.gait.selection == AsymBipedEnv(**env_kwargs).gait.selection
    assert isinstance(ZeroAction.from_env(env), ZeroAction)


def test_from_env_refuses_what_is_not_the_env(env_kwargs, jacobians):
    with pytest.raises(ValueError, match="AsymBiped-v0"):
        EventBasedController.from_env(gym.make("CartPole-v1"), jacobians=jacobians)
    with pytest.raises(ValueError, match="beta_scale"):
        EventBasedController.from_env(gym.make(ENV_ID, **env_kwargs), jacobians=jacobians, beta_scale=1.0)


def test_from_env_keeps_the_envs_output_selection(env_kwargs, jacobians):
    env = gym.make(ENV_ID, **env_kwargs, outputs="actuated")
    ctrl = EventBasedController.from_env(env, jacobians=jacobians)
    assert ctrl.gait.selection == env.unwrapped.gait.selection
    assert ctrl.gait.selection != AsymBipedEnv(**env_kwargs).gait.selection


def test_predict_from_the_observation_alone_is_eq30(env_kwargs, jacobians):
    """predict(obs) * beta_scale == -K_v (z - z*) with z from info: the observation suffices."""
    env = gym.make(ENV_ID, **env_kwargs, beta_scale=0.5)
    ctrl = EventBasedController.from_env(env, jacobians=jacobians)
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        action, state = ctrl.predict(obs)
        assert state is None and action.shape == (6,) and action.dtype == np.float32
        assert env.action_space.contains(action)
        # the coming step is in left support; the last one ended right support
        expected = ctrl.beta(Stance.LEFT, info["z"])
        assert np.max(np.abs(expected)) < 0.3  # unclipped (max_beta 0.3, beta_scale 0.5)
        np.testing.assert_allclose(action * 0.5, expected, rtol=1e-5, atol=1e-7)


def test_predict_on_vector_observations(env_kwargs, jacobians):
    vec = AsymBipedVectorEnv(4, **env_kwargs)
    ctrl = EventBasedController.from_env(vec, jacobians=jacobians)
    obs, info = vec.reset(seed=0)
    actions, _ = ctrl.predict(obs)
    assert actions.shape == (4, 6) and vec.action_space.contains(actions)
    for i in range(4):
        np.testing.assert_array_equal(actions[i], ctrl.predict(obs[i])[0])
        np.testing.assert_allclose(actions[i] * ctrl.beta_scale, ctrl.beta(Stance.LEFT, info["z"][i]),
                                   rtol=1e-5, atol=1e-7)


def test_reference_controller_first_step(env_kwargs, jacobians):
    """One closed-loop step through the env: the action it sends is what the env applies."""
    env = gym.make(ENV_ID, **env_kwargs)
    ctrl = EventBasedController.from_env(env, jacobians=jacobians)
    obs, _ = env.reset(seed=1)
    action, _ = ctrl.predict(obs)
    _, _, terminated, _, info = env.step(action)
    np.testing.assert_allclose(info["beta"], env.unwrapped.config.beta_scale * action, rtol=1e-7)
    assert info["action_clipped"] is False
    assert terminated == (info["failure"] is not None)


@pytest.mark.slow
def test_from_env_designs_from_the_envs_poincare_maps(env_kwargs):
    env = gym.make(ENV_ID, **env_kwargs)
    ctrl = EventBasedController.from_env(env)
    assert ctrl.rho_closed < ctrl.rho_open
    for g in ctrl.gains.values():
        assert g.K.shape == (6, 3) and np.all(np.isfinite(g.K))
    # the Jacobians are reusable: the same design without differentiating again
    again = EventBasedController.from_env(gym.make_vec(ENV_ID, num_envs=2, **env_kwargs), jacobians=ctrl.jacobians)
    for s in (Stance.LEFT, Stance.RIGHT):
        np.testing.assert_array_equal(again.gains[s].K, ctrl.gains[s].K)


@pytest.mark.slow
def test_reference_controller_converges_through_the_env(env_kwargs):
    """From the observation alone, the designed controller shrinks the deviation; beta = 0 does not.

    A tenth of the paper's perturbation: inside the shipped gait's basin at mu = 0.6.
    """
    env = gym.make(ENV_ID, **env_kwargs, reset_noise=(0.001, 0.005, 0.005))
    controller = EventBasedController.from_env(env)
    assert controller.rho_closed < min(1.0, controller.rho_open)
    finals = {}
    deviation = env.unwrapped.observation_layout.deviation
    for name, policy in (("reference", controller), ("zero", ZeroAction.from_env(env))):
        obs, _ = env.reset(seed=0)
        start = np.linalg.norm(obs[deviation])
        for _ in range(8):
            obs, _, terminated, _, info = env.step(policy.predict(obs)[0])
            if terminated:
                break
        assert not terminated or name == "zero", info["failure"]
        finals[name] = np.inf if terminated else np.linalg.norm(obs[deviation]) / start
    assert finals["reference"] < 1.0
    assert finals["reference"] < 0.5 * finals["zero"]
