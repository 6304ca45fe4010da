"""controllers/opening.py: every episode's first step taken by another policy, through the native
vector env's step_envs (a step that the episode does not count)."""

from __future__ import annotations

import numpy as np
import pytest

from asym_biped_env.envs.vector import AsymBipedVectorEnv
from controllers import EventBasedController, OpeningStepVectorWrapper, ZeroAction


def test_the_agent_starts_where_the_opening_step_left_the_robot(env_kwargs):
    """The wrapped env after reset equals a plain env stepped once with the opening's action."""
    plain = AsymBipedVectorEnv(4, 2, history_steps=1, **env_kwargs)
    reference = EventBasedController.from_env(plain)
    opened = OpeningStepVectorWrapper(AsymBipedVectorEnv(4, 2, history_steps=1, **env_kwargs), reference)
    obs_plain, _ = plain.reset(seed=3)
    obs_plain, *_ = plain.step(reference.predict(obs_plain)[0])
    obs, _ = opened.reset(seed=3)
    np.testing.assert_array_equal(obs, obs_plain)
    assert np.all(obs[:, 5:8] != 0) and opened.openings_failed == 0  # the opening is in the history
    # The opening is not one of the episode's steps: max_episode_steps=2 truncates after two agent steps.
    for k in range(2):
        obs, _, terminated, truncated, _ = opened.step(reference.predict(obs)[0])
        assert not terminated.any() and truncated.all() == (k == 1)
    obs, *_ = opened.step(np.zeros((4, 6)))  # the autoreset: each robot opens again
    assert np.all(obs[:, 5:8] != 0)


def test_a_robot_whose_opening_always_fails_starts_without_one(env_kwargs):
    """On the swapped robot no beta of the box makes the first step valid (bench_mismatch_reach)."""
    swapped = AsymBipedVectorEnv(1, 5, **env_kwargs).config.loaded_gait.params.mirrored()
    env = AsymBipedVectorEnv(3, 5, history_steps=1, plant_params=swapped, **env_kwargs)
    opened = OpeningStepVectorWrapper(env, ZeroAction(), attempts=2)
    obs, _ = opened.reset(seed=0)
    assert opened.openings_failed == 3
    np.testing.assert_array_equal(obs[:, 5:], 0.0)  # no step in the history: the episode starts at the reset


def test_within_opens_only_the_robots_that_start_inside_that_multiple_of_the_box(env_kwargs):
    from controllers.opening import perturbation_multiple

    kwargs = {"history_steps": 1, "reset_scale_range": (0.1, 10.0), **env_kwargs}
    plain = AsymBipedVectorEnv(16, 5, **kwargs)
    opened = OpeningStepVectorWrapper(AsymBipedVectorEnv(16, 5, **kwargs), EventBasedController.from_env(plain),
                                      within=1.0)
    start, _ = plain.reset(seed=7)
    obs, _ = opened.reset(seed=7)
    inside = perturbation_multiple(start, plain.config) <= 1.0
    assert 0 < inside.sum() < 16  # the log-uniform scales put some starts inside the box, some outside
    np.testing.assert_array_equal(obs[~inside], start[~inside])  # no opening: the reset state itself
    assert opened.openings_failed == 0 and np.all(obs[inside, 5:8] != 0)  # the others took the opening
    for bad in (0.0, "1", float("nan")):
        with pytest.raises(ValueError, match="within must be None or a positive multiple"):
            OpeningStepVectorWrapper(plain, ZeroAction(), within=bad)


def test_step_envs_does_not_count_and_refuses_bad_actions(env_kwargs):
    env = AsymBipedVectorEnv(2, 50, history_steps=1, **env_kwargs)
    env.reset(seed=0)
    failure = env.step_envs(np.zeros((1, 6)), [1])
    assert len(failure) == 1 and env._elapsed.tolist() == [0, 0]
    with pytest.raises(ValueError, match=r"action must have shape \(1, 6\)"):
        env.step_envs(np.zeros(6), [0])
    with pytest.raises(ValueError, match="opening must be a policy with predict"):
        OpeningStepVectorWrapper(env, object())
    with pytest.raises(ValueError, match="attempts must be a positive whole number"):
        OpeningStepVectorWrapper(env, ZeroAction(), attempts=0)


def test_train_refuses_an_opening_with_a_residual_agent_or_without_its_agent():
    pytest.importorskip("stable_baselines3")
    from training.train import TrainConfig, _wrapper

    with pytest.raises(ValueError, match="--residual-scale and --opening-agent do not combine"):
        _wrapper(TrainConfig(residual_scale=0.02, opening_agent="pretrained:sac"))
    with pytest.raises(ValueError, match="--opening-within needs --opening-agent"):
        _wrapper(TrainConfig(opening_within=1.0))
