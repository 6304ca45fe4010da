"""The native vector env (batched in numpy, NEXT_STEP autoreset) and the SB3 VecEnv adapter.

The gait follows tests/test_env.py: the shipped gait, else ``ASYM_BIPED_TEST_GAIT``, else skip.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.envs import AsymBipedEnv, AsymBipedVectorEnv
from asym_biped_env.model import Stance
from controllers import EventBasedController, ZeroAction

ENV_ID = "AsymBiped-v0"


def _start(vec, failing=()):
    """Per-env reset options: perturbation 0, or a stalling one (a failing step) for ``failing``."""
    p = np.zeros((vec.num_envs, 3))
    p[list(failing), 1] = -0.9 * vec.gait.z_star(Stance.RIGHT)[1]
    return {"perturbation": p}


def _actions(n, steps, seed=0, amplitude=0.2):
    return np.random.default_rng(seed).uniform(-amplitude, amplitude, (steps, n, 6)).astype(np.float32)


# ------------------------------------------------------------- construction
def test_make_vec_uses_the_native_vector_env(env_kwargs):
    vec = gym.make_vec(ENV_ID, num_envs=3, **env_kwargs)
    assert isinstance(vec, AsymBipedVectorEnv)
    assert vec.num_envs == 3 and vec.max_episode_steps == 50
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.single_observation_space == AsymBipedEnv(**env_kwargs).observation_space
    assert vec.observation_space.shape == (3, 5) and vec.observation_space.dtype == np.float32
    assert vec.action_space.shape == (3, 6) and vec.action_space.dtype == np.float32
    obs, info = vec.reset(seed=0)
    assert obs.shape == (3, 5) and obs.dtype == np.float32 and vec.observation_space.contains(obs)
    assert info["z"].shape == (3, 3)


@pytest.mark.parametrize("kwargs, name", [
    ({"num_envs": 0}, "num_envs"), ({"num_envs": 2.5}, "num_envs"),
    ({"num_envs": 2, "max_episode_steps": 0}, "max_episode_steps"),
    ({"num_envs": 2, "mode": "euler"}, "mode"), ({"num_envs": 2, "beta_scale": -1}, "beta_scale"),
], ids=["zero", "float", "max-steps", "mode", "beta-scale"])
def test_bad_vector_kwargs_are_refused(kwargs, name):
    with pytest.raises(ValueError, match=name):
        AsymBipedVectorEnv(**kwargs)


def test_bad_vector_inputs_are_refused(env_kwargs):
    vec = AsymBipedVectorEnv(2, **env_kwargs)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 6\), found \(6,\)"):
        vec.step(np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        vec.step(np.array([[0, 0, 0, 0, 0, 0], [0, np.nan, 0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="perturbation"):
        vec.reset(options={"perturbation": [1.0]})
    with pytest.raises(ValueError, match=r"shape \(3,\) or \(2, 3\)"):
        vec.reset(options={"perturbation": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="unknown reset option"):
        vec.reset(options={"bogus": 0})


def test_vector_reset_is_seeded_per_env_like_single_envs(env_kwargs):
    vec = AsymBipedVectorEnv(3, **env_kwargs)
    obs, info = vec.reset(seed=10)
    for i in range(3):
        single_obs, single_info = AsymBipedEnv(**env_kwargs).reset(seed=10 + i)
        np.testing.assert_array_equal(obs[i], single_obs)
        np.testing.assert_array_equal(info["z"][i], single_info["z"])
    obs_list, _ = vec.reset(seed=[10, 11, 12])
    np.testing.assert_array_equal(obs_list, obs)
    assert not np.array_equal(vec.reset(seed=11)[0], obs)


def test_vector_param_noise_draws_like_single_envs(env_kwargs):
    vec = AsymBipedVectorEnv(3, param_noise=0.05, **env_kwargs)
    obs, _ = vec.reset(seed=50)
    for i in range(3):
        single = AsymBipedEnv(param_noise=0.05, **env_kwargs)
        single_obs, _ = single.reset(seed=50 + i)
        assert vec._walkers.models[i].params == single._walkers.models[0].params
        np.testing.assert_array_equal(obs[i], single_obs)
    assert len({m.params for m in vec._walkers.models}) == 3


def test_a_list_of_plants_draws_one_per_episode_like_single_envs(env_kwargs):
    """plant_params=[...]: each episode's robot is one of the list, drawn from its own seed; the
    vector env steps robots of different plants in one call, each with its own impact."""
    light, heavy = {"m3": 4.4}, {"m3": 6.6}
    vec = AsymBipedVectorEnv(8, plant_params=[light, heavy], **env_kwargs)
    obs, _ = vec.reset(seed=70)
    masses = [m.params.m3 for m in vec._walkers.models]
    assert set(masses) == {4.4, 6.6}  # both drawn among 8 robots (seeded: not by chance)
    action = np.zeros((8, 6), dtype=np.float32)
    vobs, *_ = vec.step(action)
    for i in (masses.index(4.4), masses.index(6.6)):
        single = AsymBipedEnv(plant_params=[light, heavy], **env_kwargs)
        sobs, _ = single.reset(seed=70 + i)
        assert single._walkers.models[0].params.m3 == masses[i]
        np.testing.assert_array_equal(obs[i], sobs)
        np.testing.assert_allclose(vobs[i], single.step(action[i])[0], rtol=1e-9, atol=1e-9)


# ------------------------------------------------- the same per-env semantics
@pytest.mark.parametrize("history_steps", [0, 2])
def test_vector_env_of_one_matches_the_single_env(env_kwargs, history_steps):
    vec = AsymBipedVectorEnv(1, history_steps=history_steps, **env_kwargs)
    single = gym.make(ENV_ID, history_steps=history_steps, **env_kwargs)
    vobs, _ = vec.reset(seed=4)
    sobs, _ = single.reset(seed=4)
    np.testing.assert_array_equal(vobs[0], sobs)
    for action in _actions(1, 2, seed=4):
        vobs, vrew, vterm, vtrunc, vinfo = vec.step(action)
        sobs, srew, sterm, strunc, sinfo = single.step(action[0])
        assert bool(vinfo["autoreset"][0]) is False
        np.testing.assert_allclose(vobs[0], sobs, rtol=1e-9, atol=1e-9)
        assert vrew[0] == pytest.approx(srew, rel=1e-9, abs=1e-12)
        assert (bool(vterm[0]), bool(vtrunc[0])) == (sterm, strunc)
        assert vinfo["failure"][0] == sinfo["failure"]
        for key in ("step_time", "max_friction_ratio", "min_normal_force", "reward_deviation", "reward_beta"):
            assert vinfo[key][0] == pytest.approx(sinfo[key], rel=1e-9, abs=1e-12), key
        # the single env leaves z out of a step that failed before its impact; the vector env has NaN
        np.testing.assert_allclose(vinfo["z"][0], sinfo.get("z", np.full(3, np.nan)), rtol=1e-9, atol=1e-12)
        if sterm:
            break


def test_batched_robots_match_single_envs(env_kwargs):
    """Three robots in one batch give what three separate single envs give."""
    n = 3
    vec = AsymBipedVectorEnv(n, **env_kwargs)
    vec.reset(seed=20)
    actions = _actions(n, 1, seed=20, amplitude=0.05)[0]
    vobs, vrew, vterm, _, vinfo = vec.step(actions)
    for i in range(n):
        single = AsymBipedEnv(**env_kwargs)
        single.reset(seed=20 + i)
        sobs, srew, sterm, _, sinfo = single.step(actions[i])
        # A batch shares its step sizes, so batched and single differ within the integrators'
        # accuracy (1e-6 in z each): 5e-6 in z, 1e-4 in the scaled observation.
        np.testing.assert_allclose(vinfo["z"][i], sinfo.get("z", np.full(3, np.nan)), rtol=0, atol=5e-6)
        np.testing.assert_allclose(vobs[i], sobs, rtol=0, atol=1e-4)
        assert vrew[i] == pytest.approx(srew, abs=1e-4)
        assert bool(vterm[i]) == sterm and vinfo["failure"][i] == sinfo["failure"]


def test_reward_terms_sum_to_the_vector_reward(env_kwargs):
    vec = AsymBipedVectorEnv(2, **env_kwargs)
    vec.reset(seed=0, options=_start(vec, failing=[1]))
    _, rewards, terminated, truncated, info = vec.step(np.zeros((2, 6), dtype=np.float32))
    total = sum(info[k] for k in ("reward_alive", "reward_deviation", "reward_beta", "reward_fall"))
    np.testing.assert_allclose(rewards, total, rtol=0, atol=1e-12)
    assert rewards.shape == (2,) and terminated.dtype == bool and truncated.dtype == bool
    assert not terminated[0], info["failure"][0]
    assert terminated[1] and isinstance(info["failure"][1], str)
    assert info["_failure"].tolist() == [False, True]
    assert not np.any(terminated & truncated)


# ---------------------------------------------------------------- autoreset
def test_next_step_autoreset(env_kwargs):
    vec = AsymBipedVectorEnv(2, max_episode_steps=1, **env_kwargs)
    vec.reset(seed=30, options=_start(vec, failing=[1]))
    # the reset that NEXT_STEP autoreset does draws the first numbers of each env's generator
    # (the exact-perturbation reset drew none), as a single env's first default reset does
    expected = [AsymBipedEnv(**env_kwargs).reset(seed=30 + i)[0] for i in range(2)]
    # env 0 reaches its one-step limit, env 1 fails
    _, _, term1, trunc1, info1 = vec.step(np.zeros((2, 6), dtype=np.float32))
    assert term1.tolist() == [False, True], info1["failure"]
    assert trunc1.tolist() == [True, True]  # as Gymnasium's TimeLimit: the limit also truncates a failing step
    assert not np.any(info1["autoreset"])
    # next step: both reset, the actions are ignored (even out-of-range ones)
    obs2, rew2, term2, trunc2, info2 = vec.step(np.full((2, 6), 5.0, dtype=np.float32))
    assert info2["autoreset"].tolist() == [True, True]
    assert rew2.tolist() == [0.0, 0.0] and not np.any(term2) and not np.any(trunc2)
    assert not np.any(info2["action_clipped"])
    np.testing.assert_array_equal(obs2, np.stack(expected))
    assert vec.observation_space.contains(obs2)
    # and they step again as new episodes
    _, _, term3, trunc3, info3 = vec.step(np.zeros((2, 6), dtype=np.float32))
    assert not np.any(info3["autoreset"]) and np.all(term3 | trunc3)


def test_autoreset_matches_gymnasiums_sync_vector_env(env_kwargs):
    """Oracle: Gymnasium's own NEXT_STEP SyncVectorEnv over single envs (TimeLimit of 1 step).

    Both on the fixed RK4 step: a batch takes it by default, a single env the adaptive one,
    and a step at the edge of validity can end differently under the two."""
    kwargs = {**env_kwargs, "dt": 2.5e-3}
    native = gym.make_vec(ENV_ID, num_envs=2, max_episode_steps=1, **kwargs)
    sync = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync", max_episode_steps=1, **kwargs)
    assert sync.metadata["autoreset_mode"] == native.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    n_obs, _ = native.reset(seed=40)
    s_obs, _ = sync.reset(seed=40)
    np.testing.assert_array_equal(n_obs, s_obs)
    for k, action in enumerate(_actions(2, 3, seed=40, amplitude=0.05)):
        n_obs, n_rew, n_term, n_trunc, _ = native.step(action)
        s_obs, s_rew, s_term, s_trunc, _ = sync.step(action)
        np.testing.assert_allclose(n_obs, s_obs, rtol=0, atol=1e-4)
        np.testing.assert_allclose(n_rew, s_rew, rtol=0, atol=1e-4)
        np.testing.assert_array_equal(n_term, s_term)
        np.testing.assert_array_equal(n_trunc, s_trunc)
        assert np.all(n_term | n_trunc) == (k != 1)  # step 2 is the autoreset step
    native.close()
    sync.close()


def test_vector_env_survives_pickle(env_kwargs):
    import pickle

    vec = AsymBipedVectorEnv(2, **env_kwargs)
    obs, _ = vec.reset(seed=1)
    clone = pickle.loads(pickle.dumps(vec))
    np.testing.assert_array_equal(clone._walkers.observation(), obs)
    np.testing.assert_array_equal(clone.reset()[0], vec.reset()[0])  # the generators came along


def test_autoreset_of_one_env_leaves_the_others_stepping(env_kwargs):
    vec = AsymBipedVectorEnv(2, max_episode_steps=None, **env_kwargs)
    vec.reset(seed=0, options=_start(vec, failing=[0]))
    _, _, term, trunc, info = vec.step(np.zeros((2, 6), dtype=np.float32))
    assert term.tolist() == [True, False] and not np.any(trunc), info["failure"]
    stance_before = info["stance"].copy()
    _, rewards, term, _, info = vec.step(np.zeros((2, 6), dtype=np.float32))
    assert info["autoreset"].tolist() == [True, False]
    assert rewards[0] == 0.0 and rewards[1] != 0.0
    assert info["stance"][1] == 3 - stance_before[1]  # env 1 took its next step, in the other stance


# -------------------------------------------------------------- controllers
def test_controllers_predict_on_vector_observations(env_kwargs):
    vec = gym.make_vec(ENV_ID, num_envs=3, **env_kwargs)
    obs, _ = vec.reset(seed=0)
    actions, state = ZeroAction.from_env(vec).predict(obs)
    assert actions.shape == (3, 6) and actions.dtype == np.float32 and state is None
    vec.step(actions)  # accepted by the vector env


# ------------------------------------------------------------- SB3 adapter
@pytest.fixture
def sb3():
    return pytest.importorskip("stable_baselines3")


def test_sb3_adapter_is_a_vec_env_with_sb3_semantics(env_kwargs, sb3):
    from stable_baselines3.common.vec_env import VecEnv

    from asym_biped_env.sb3 import make_vec_env

    venv = make_vec_env(2, max_episode_steps=1, seed=3, **env_kwargs)
    assert isinstance(venv, VecEnv) and venv.num_envs == 2
    obs = venv.reset()
    assert obs.shape == (2, 5) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[1], AsymBipedEnv(**env_kwargs).reset(seed=4)[0])
    venv.step_async(np.zeros((2, 6), dtype=np.float32))
    new_obs, rewards, dones, infos = venv.step_wait()
    assert dones.tolist() == [True, True]  # one-step limit (or a failure): same-step autoreset
    assert rewards.shape == (2,) and len(infos) == 2
    for i, info in enumerate(infos):
        assert "terminal_observation" in info
        assert info["TimeLimit.truncated"] == (info["failure"] is None)
        assert not np.array_equal(info["terminal_observation"], new_obs[i])
    assert venv.get_attr("num_envs") == [2, 2]


@pytest.mark.slow
def test_sb3_ppo_trains_a_few_steps_on_the_adapter(env_kwargs, sb3):
    """PPO collects one rollout (8 steps x 4 envs) through the adapter and updates its policy.

    Oracles: the rollout PPO recorded is what a fresh adapter with the same seeds gives for the
    same (clipped) actions, step by step: observations bitwise, rewards exactly (float32; none
    is a time-limit truncation, which PPO would bootstrap), episode starts = the previous
    step's dones. The first observations are the single envs' resets with seeds 0..3 (PPO's
    seed reseeds the envs). One gradient epoch changes the policy's parameters.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from asym_biped_env.sb3 import make_vec_env

    class RecordRollout(BaseCallback):
        rollout = None

        def _on_step(self):
            return True

        def _on_rollout_end(self):  # before PPO's train() flattens the buffer
            buf = self.model.rollout_buffer
            self.rollout = {k: getattr(buf, k).copy() for k in ("observations", "actions", "rewards", "episode_starts")}

    venv = make_vec_env(4, seed=0, **env_kwargs)
    model = sb3.PPO("MlpPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    record = RecordRollout()
    model.learn(total_timesteps=32, callback=record)
    assert model.num_timesteps == 32
    assert any(not torch.equal(b, a.detach()) for b, a in zip(before, model.policy.parameters()))

    r = record.rollout
    assert r["observations"].shape == (8, 4, 5) and r["actions"].shape == (8, 4, 6)
    starts = np.stack([AsymBipedEnv(**env_kwargs).reset(seed=i)[0] for i in range(4)])
    np.testing.assert_array_equal(r["observations"][0], starts)
    np.testing.assert_array_equal(r["episode_starts"][0], 1.0)
    replay = make_vec_env(4, seed=0, **env_kwargs)
    obs = replay.reset()
    low, high = replay.action_space.low, replay.action_space.high
    for t in range(8):
        np.testing.assert_array_equal(obs, r["observations"][t])
        obs, rewards, dones, infos = replay.step(np.clip(r["actions"][t], low, high))
        assert not any(info["TimeLimit.truncated"] for info in infos)  # 8 steps < the 50-step limit
        np.testing.assert_array_equal(r["rewards"][t], rewards)
        if t + 1 < 8:
            np.testing.assert_array_equal(r["episode_starts"][t + 1], dones)


@pytest.mark.slow
def test_evaluate_policy_runs_the_reference_controller(env_kwargs, sb3):
    """SB3's evaluate_policy through the adapter gives the mean and std of the returns of the
    same two episodes (seeds 0 and 1, 4 steps) run here on single envs with the same controller.

    The adapter's rewards are float32 (SB3's format), which moves a 4-step return by up to
    4 x 6e-8; batched and single integration differ less (1e-4 in the scaled observation at
    most, test_batched_robots_match_single_envs). Measured: mean 3.99156 and std 0.00205
    (both episodes walk the 4 steps); |mean - oracle| 1.5e-8, |std - oracle| 8.5e-9.
    """
    from stable_baselines3.common.evaluation import evaluate_policy

    from asym_biped_env.sb3 import make_vec_env

    venv = make_vec_env(2, max_episode_steps=4, seed=0, **env_kwargs)
    controller = EventBasedController.from_env(venv)
    mean, std = evaluate_policy(controller, venv, n_eval_episodes=2)
    returns = []
    for seed in (0, 1):
        env = gym.make(ENV_ID, max_episode_steps=4, **env_kwargs)
        obs, _ = env.reset(seed=seed)
        total, steps, terminated, truncated = 0.0, 0, False, False
        while not (terminated or truncated):
            action, _ = controller.predict(obs)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += reward
            steps += 1
        assert steps == 4 and not terminated  # the reference controller walks the episode
        returns.append(total)
    assert mean == pytest.approx(np.mean(returns), abs=2.5e-7)
    assert std == pytest.approx(np.std(returns), abs=2.5e-7)
    assert std > 1e-3  # the two episodes differ (two seeds, not one twice)


def test_sb3_adapter_seed_and_set_options(env_kwargs, sb3):
    from asym_biped_env.sb3 import make_vec_env

    venv = make_vec_env(2, **env_kwargs)
    assert venv.seed(5) == [5, 6]
    obs = venv.reset()
    for i in range(2):
        np.testing.assert_array_equal(obs[i], AsymBipedEnv(**env_kwargs).reset(seed=5 + i)[0])
    p = np.array([[0.01, 0.0, 0.0], [0.0, -0.05, 0.02]])
    venv.set_options([{"perturbation": p[0]}, {"perturbation": p[1]}])
    obs = venv.reset()
    scale = np.asarray(venv.native.config.observation_scale)
    np.testing.assert_allclose(obs[:, :3], p / scale, rtol=1e-6, atol=1e-7)
    venv.set_options({"perturbation": p[1]})
    np.testing.assert_allclose(venv.reset()[:, :3], np.broadcast_to(p[1] / scale, (2, 3)), rtol=1e-6, atol=1e-7)
    assert not np.array_equal(venv.reset(), venv.reset())  # options and seeds are used once


def test_mixed_stances_in_one_step_match_single_envs(env_kwargs):
    """Robots in left and right support in the same vector step (after uneven resets)."""
    from asym_biped_env.envs.core import Walkers

    vec = AsymBipedVectorEnv(2, **env_kwargs)
    w = vec._walkers
    assert isinstance(w, Walkers)
    vec.reset(seed=0, options={"perturbation": [0.0, 0.0, 0.0]})
    zero = np.zeros((1, 6))
    w.step(zero, np.array([0]))  # robot 0 takes its left step alone
    out = w.step(np.zeros((2, 6)))  # robot 0 steps in right support, robot 1 in left
    assert out["stance"].tolist() == [int(Stance.RIGHT), int(Stance.LEFT)]
    single = AsymBipedEnv(**env_kwargs)
    single.reset(options={"perturbation": [0.0, 0.0, 0.0]})
    first = single.step(np.zeros(6))[4]
    second = single.step(np.zeros(6))[4]
    assert out["failure"] == [None, None]
    assert first["failure"] is None and second["failure"] is None
    np.testing.assert_allclose(out["z"][1], first["z"], rtol=0, atol=5e-6)
    np.testing.assert_allclose(out["z"][0], second["z"], rtol=0, atol=5e-6)


# ------------------------------------------------- robots stepped outside the episodes
def test_step_robots_steps_only_the_given_robots_outside_the_episodes(env_kwargs):
    """step_robots: the given robots walk one step as a single env would (the same observation
    and z), the others stay; no reward, time step or autoreset; beta is EnvConfig.beta of the
    clipped actions. robot_observations and scaled_deviations read the current state."""
    vec = AsymBipedVectorEnv(3, history_steps=1, **env_kwargs)
    obs0, _ = vec.reset(seed=20)
    np.testing.assert_array_equal(vec.robot_observations(), obs0)
    layout = vec.observation_layout
    np.testing.assert_allclose(vec.scaled_deviations([0, 2]), obs0[[0, 2]][:, layout.deviation], rtol=1e-6)
    actions = np.array([[0.01] * 6, [5.0] * 6])  # the second is clipped to the box
    failures, beta = vec.step_robots(actions, [2, 0])
    assert failures == [None, None]
    np.testing.assert_array_equal(beta, vec.config.beta(np.clip(actions, -1.0, 1.0)))
    after = vec.robot_observations()
    np.testing.assert_array_equal(after[1], obs0[1])  # not stepped
    np.testing.assert_array_equal(vec.robot_observations([2, 0]), after[[2, 0]])
    single = AsymBipedEnv(history_steps=1, **env_kwargs)
    single.reset(seed=22)
    single_obs, *_ = single.step(np.full(6, 0.01, np.float32))
    np.testing.assert_allclose(after[2], single_obs, rtol=0, atol=1e-5)
    assert np.all(vec._elapsed == 0)  # outside the episodes: no time step counted
    with pytest.raises(ValueError, match=r"shape \(1, 6\)"):
        vec.step_robots(np.zeros((1, 5)), [1])
