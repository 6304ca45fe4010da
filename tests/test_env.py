"""AsymBiped-v0, the single env: registration, validation, spaces, step, reward, reset, render.

Gait used by the fast tests: the shipped default gait when it exists; otherwise the tests that
need a gait are skipped. ``ASYM_BIPED_TEST_GAIT=PATH`` (with ``ASYM_BIPED_TEST_MU``, default
2.0) points them at another gait file for development. The walking tests (the reference
policy walks 50 steps; with beta = 0 and the actuated outputs the robot falls before 50 steps)
always use the shipped gait and are marked ``slow`` (two of them also ``ci_subset``).

One env step is one walking step (about 0.5-1 s of wall time here), so the fast tests take few
steps; 300-step and 50-step runs are ``slow``.
"""

from __future__ import annotations

import pickle
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import DependencyNotInstalled

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.envs import AsymBipedEnv
from asym_biped_env.gait.io import DEFAULT_GAIT
from asym_biped_env.model import Stance
from controllers import EventBasedController, ZeroAction

ENV_ID = "AsymBiped-v0"
INFO_KEYS = ("step_time", "stance", "z", "max_friction_ratio", "min_normal_force", "action_clipped", "failure",
             "reward_alive", "reward_deviation", "reward_beta", "reward_fall")

requires_default_gait = pytest.mark.skipif(
    not DEFAULT_GAIT.exists(), reason=f"the shipped default gait {DEFAULT_GAIT} is not there yet")


@pytest.fixture(scope="module")
def env(env_kwargs):
    e = gym.make(ENV_ID, **env_kwargs)
    yield e
    e.close()


@pytest.fixture(scope="module")
def first_step(env_kwargs):
    """One walking step with beta = 0 from the nominal post-impact state (perturbation 0)."""
    # A fresh env: gymnasium 1.4's PassiveEnvChecker breaks on the first step if the first reset raised.
    env = gym.make(ENV_ID, **env_kwargs)
    obs0, info0 = env.reset(seed=0, options={"perturbation": [0.0, 0.0, 0.0]})
    obs, reward, terminated, truncated, info = env.step(np.zeros(6, dtype=np.float32))
    return obs0, info0, obs, reward, terminated, truncated, info


def stalling_perturbation(gait) -> list:
    """A deviation that loses 90 % of the nominal dtheta: the step cannot finish (a failure)."""
    return [0.0, -0.9 * gait.z_star(Stance.RIGHT)[1], 0.0]


def _rollout(env, seed, n_steps, action_seed=0):
    """Seeded reset and random actions; resets on episode end. A list of step tuples."""
    rng = np.random.default_rng(action_seed)
    out = [env.reset(seed=seed)]
    for _ in range(n_steps):
        action = rng.uniform(-0.3, 0.3, 6).astype(np.float32)
        step = env.step(action)
        out.append(step)
        if step[2] or step[3]:
            out.append(env.reset())
    return out


def _assert_same(a, b):
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b or (a != a and b != b)  # NaN == NaN here


# ---------------------------------------------------------------- registration
def test_registration():
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == 50
    assert spec.vector_entry_point == "asym_biped_env.envs.vector:AsymBipedVectorEnv"
    assert spec.entry_point == "asym_biped_env.envs.asym_biped:AsymBipedEnv"


def test_docstring_documents_the_spaces():
    doc = AsymBipedEnv.__doc__
    for section in ("## Description", "## Action Space", "## Observation Space", "## Rewards", "## Starting State",
                    "## Episode End", "## Arguments", "## Version History"):
        assert section in doc
    assert "| index | observation | unit" in doc


# --------------------------------------------------------------- bad kwargs
BAD_KWARGS = [
    ("mode", "rk4", "hzd"),
    ("params", {"m1": 1.0}, "BipedParams"),
    ("gait", 123, "Gait or a path"),
    ("gait", "/nonexistent/gait.json", "no gait file"),
    ("beta_scale", 0.0, "positive"),
    ("beta_scale", float("nan"), "positive"),
    ("beta_scale", "big", "positive"),
    ("reset_noise", -0.1, ">= 0"),
    ("reset_noise", (0.1, 0.1), "3 numbers"),
    ("outputs", "best", "heuristic"),
    ("param_noise", -0.1, ">= 0"),
    ("param_noise", 0.7, "< 0.5"),
    ("friction_coefficient", 0.0, "positive"),
    ("friction_coefficient", float("inf"), "positive"),
    ("torque_limit", -5.0, "positive"),
    ("torque_limit", 10.0, "mode='full'"),
    ("alive_bonus", -1.0, ">= 0"),
    ("deviation_weight", float("nan"), ">= 0"),
    ("beta_weight", -0.1, ">= 0"),
    ("fall_penalty", "x", ">= 0"),
    ("observation_scale", (1.0, 0.0, 1.0), "positive"),
    ("observation_scale", (1.0, 1.0), "3 positive"),
    ("observation_clip", 0.0, "positive"),
    ("dt", -0.01, "positive"),
    ("plant_params", 2.0, "BipedParams"),
    ("plant_params", {"mass": 2.0}, "unknown BipedParams fields ['mass']"),
    ("plant_params", {"m3": -2.0}, "m3 must be finite and positive"),
    ("plant_params", [], "non-empty list"),
    ("plant_params", [{"m3": 4.4}, 3.0], "non-empty list"),
    ("plant_params", [{"m3": 4.4}, {"m9": 1.0}], "unknown BipedParams fields ['m9']"),
    ("reset_scale_range", (2.0, 1.0), "low <= high"),
    ("reset_scale_range", (0.0, 1.0), "0 < low"),
    ("reset_scale_range", 3.0, "(low, high)"),
    ("reset_scale_range", (0.1, 1.0, 10.0), "(low, high)"),
    ("history_steps", -1, "0..10"),
    ("history_steps", 11, "0..10"),
    ("history_steps", 1.5, "whole number"),
    ("history_steps", True, "whole number"),
    ("not_an_argument", 1, "expected some of"),
]


@pytest.mark.parametrize("name, value, expected", BAD_KWARGS,
                         ids=[f"{n}={v!r}" for n, v, _ in BAD_KWARGS])
def test_bad_kwarg_is_refused_naming_it(name, value, expected):
    with pytest.raises(ValueError) as exc:  # noqa: PT011 - the message is checked below
        gym.make(ENV_ID, **{name: value})
    message = str(exc.value)
    assert name in message and expected in message, message


def test_bad_render_mode_is_refused():
    with pytest.raises(ValueError, match=r"render_mode.*rgb_array.*found 'human'"):
        AsymBipedEnv(render_mode="human")


def test_missing_default_gait_is_a_clear_error(monkeypatch):
    from asym_biped_env.gait import io

    monkeypatch.setattr(io, "_default_path", lambda: io.pathlib.Path("/nonexistent/default_gait.json"))
    with pytest.raises(ValueError, match="gait: no gait file at /nonexistent"):
        gym.make(ENV_ID)


@pytest.mark.parametrize("outputs", [(["q3"], ["q4"]), (["nope"] * 6, ["q3", "q4", "q5", "q6", "q7", "q8"]), 7],
                         ids=["too-few", "unknown-name", "not-a-selection"])
def test_bad_output_selection_is_refused(env_kwargs, outputs):
    with pytest.raises(ValueError, match="outputs"):
        gym.make(ENV_ID, **env_kwargs, outputs=outputs)


def test_a_loaded_gait_is_accepted(env_kwargs):
    from asym_biped_env import load_gait

    gait = load_gait(env_kwargs.get("gait"))
    e = gym.make(ENV_ID, **{**env_kwargs, "gait": gait}, params=gait.params)
    assert e.unwrapped.gait is gait
    actuated = gym.make(ENV_ID, **{**env_kwargs, "gait": gait}, outputs="actuated").unwrapped.gait
    assert actuated.selection == (("q3", "q4", "q5", "q6", "q7", "q8"),) * 2
    np.testing.assert_array_equal(actuated.z_star(Stance.LEFT), gait.z_star(Stance.LEFT))


@pytest.mark.slow
def test_paper_outputs_work_or_fail_clearly(env_kwargs):
    """C1/C2 may have no zero dynamics on a gait: then make says so (it checks along the orbit)."""
    try:
        e = gym.make(ENV_ID, **env_kwargs, outputs="paper")
    except ValueError as exc:  # a refusal is one of the two valid outcomes, hence no pytest.raises
        assert "outputs='paper'" in str(exc) and "zero dynamics" in str(exc)  # noqa: PT017
    else:
        assert e.unwrapped.gait.selection != AsymBipedEnv(**env_kwargs).gait.selection


def test_params_other_than_the_gaits_are_refused(env_kwargs):
    from asym_biped_env import BipedParams

    with pytest.raises(ValueError, match="params"):
        gym.make(ENV_ID, **env_kwargs, params=BipedParams.symmetric())


@pytest.mark.parametrize("options, expected", [
    ({"bogus": 1}, "perturbation"),
    ({"perturbation": [0.0, 0.0]}, "3 finite"),
    ({"perturbation": [0.0, np.nan, 0.0]}, "3 finite"),
    ({"state": (np.zeros(7), np.zeros(8))}, "shape (8,)"),
    ({"state": (np.zeros(8), np.full(8, np.inf))}, "finite"),
], ids=["unknown", "perturbation-shape", "perturbation-nan", "state-shape", "state-inf"])
def test_bad_reset_option_is_refused(env_kwargs, options, expected):
    with pytest.raises(ValueError) as exc:  # noqa: PT011 - the message is checked below
        AsymBipedEnv(**env_kwargs).reset(seed=0, options=options)
    assert expected in str(exc.value)


# ------------------------------------------------------------------ actions
@pytest.mark.parametrize("action, expected", [
    (np.full(6, np.nan), "finite"),
    (np.array([0, 0, np.inf, 0, 0, 0]), "finite"),
    (np.array([0, 0, -np.inf, 0, 0, 0]), "finite"),
    (np.zeros(5), "shape (6,), found (5,)"),
    (np.zeros((1, 6)), "shape (6,), found (1, 6)"),
    (np.zeros(7), "shape (6,), found (7,)"),
    (0.0, "shape (6,), found ()"),
], ids=["nan", "inf", "-inf", "short", "batched", "long", "scalar"])
def test_bad_action_is_refused_saying_expected_and_found(env_kwargs, action, expected):
    e = AsymBipedEnv(**env_kwargs)
    e.reset(seed=0)
    with pytest.raises(ValueError) as exc:  # noqa: PT011 - the message is checked below
        e.step(action)
    assert expected in str(exc.value)


def test_step_before_reset_is_an_error(env_kwargs):
    with pytest.raises(RuntimeError, match="reset"):
        AsymBipedEnv(**env_kwargs).step(np.zeros(6))


def test_out_of_range_action_is_clipped_and_flagged(env_kwargs):
    e = AsymBipedEnv(**env_kwargs)
    start = {"perturbation": [0.0, 0.0, 0.0]}
    inside = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0], dtype=np.float32)
    e.reset(seed=0, options=start)
    obs_in, r_in, term_in, _, info_in = e.step(inside)
    e.reset(seed=0, options=start)
    obs_out, r_out, term_out, _, info_out = e.step(inside * 3.0)
    assert info_in["action_clipped"] is False
    assert info_out["action_clipped"] is True
    np.testing.assert_array_equal(obs_in, obs_out)
    assert r_in == r_out and term_in == term_out
    np.testing.assert_allclose(info_out["beta"], e.config.beta_scale * inside)


# ----------------------------------------------------------- checkers
def test_gymnasium_check_env_without_warnings(env_kwargs):
    from gymnasium.utils.env_checker import check_env

    e = gym.make(ENV_ID, **env_kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(e.unwrapped)  # also renders through the spec's render modes


@pytest.mark.slow
def test_gymnasium_check_env_full_mode(env_kwargs):
    from gymnasium.utils.env_checker import check_env

    e = gym.make(ENV_ID, **env_kwargs, mode="full")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(e.unwrapped, skip_render_check=True)


def test_sb3_check_env_without_warnings(env_kwargs):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    e = gym.make(ENV_ID, **env_kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(e)


# ----------------------------------------------------------- spaces, step, info
def test_spaces(env):
    obs_space, act_space = env.observation_space, env.action_space
    assert isinstance(obs_space, gym.spaces.Box) and obs_space.dtype == np.float32 and obs_space.shape == (5,)
    assert obs_space.is_bounded()
    assert isinstance(act_space, gym.spaces.Box) and act_space.dtype == np.float32 and act_space.shape == (6,)
    np.testing.assert_array_equal(act_space.low, -1.0)
    np.testing.assert_array_equal(act_space.high, 1.0)


def test_first_step_types_and_info(env, first_step):
    obs0, _info0, obs, reward, terminated, truncated, info = first_step
    for o in (obs0, obs):
        assert o.dtype == np.float32 and o.shape == (5,) and env.observation_space.contains(o)
    assert not np.shares_memory(obs0, obs)
    assert type(reward) is float
    assert type(terminated) is bool and type(truncated) is bool
    assert not terminated, info["failure"]
    assert not truncated
    for key in INFO_KEYS:
        assert key in info, key
    assert info["failure"] is None
    assert info["stance"] == int(Stance.LEFT)  # the episode starts at the end of right support
    assert 0.05 < info["step_time"] < 2.0
    assert info["z"].shape == (3,) and np.all(np.isfinite(info["z"]))
    assert 0.0 <= info["max_friction_ratio"] <= env.unwrapped.config.friction_coefficient
    assert info["min_normal_force"] > 0.0
    assert "peak_torque" not in info  # hzd mode: the zero dynamics has no torque
    # the coming step is in right support; the one-hot says so
    np.testing.assert_array_equal(obs0[3:], [1.0, 0.0])
    np.testing.assert_array_equal(obs[3:], [0.0, 1.0])


def test_reward_terms_sum_to_the_reward(env, first_step):
    *_, reward, _, _, info = first_step
    terms = {k: v for k, v in info.items() if k.startswith("reward_")}
    assert set(terms) == {"reward_alive", "reward_deviation", "reward_beta", "reward_fall"}
    assert all(type(v) is float for v in terms.values())
    assert reward == pytest.approx(sum(terms.values()), abs=1e-12)
    config = env.unwrapped.config
    assert terms["reward_alive"] == config.alive_bonus and terms["reward_fall"] == 0.0
    assert terms["reward_beta"] == 0.0  # beta = 0


def test_observation_is_the_scaled_deviation_of_the_last_impact(env, first_step):
    *_, obs, _, _, _, info = first_step
    u = env.unwrapped
    dz = (info["z"] - u.gait.z_star(Stance.LEFT)) / np.asarray(u.config.observation_scale)
    np.testing.assert_allclose(obs[:3], dz, rtol=1e-6, atol=1e-6)
    assert np.all(np.abs(dz) < 0.05)  # beta = 0 from the fixed point stays near it


# ------------------------------------------------------------------- reset
def test_reset_perturbation_sets_the_exact_deviation(env):
    u = env.unwrapped
    p = np.array([0.01, -0.05, 0.05])
    obs, info = env.reset(seed=3, options={"perturbation": p})
    np.testing.assert_allclose(info["z"], u.gait.z_star(Stance.RIGHT) + p, atol=1e-12)
    np.testing.assert_allclose(obs[:3], p / np.asarray(u.config.observation_scale), rtol=1e-6)
    assert info["stance"] == int(Stance.RIGHT)


def test_observation_is_clipped_to_its_bounds(env):
    obs, _ = env.reset(options={"perturbation": [0.6, -2.0, 3.0]})  # 12, 8 and 12 scales away
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs[:3], np.array([10.0, -8.0, 10.0], dtype=np.float32))


def test_reset_state_sets_the_exact_pre_impact_state(env):
    u = env.unwrapped
    q, dq = u.gait.q_minus[Stance.RIGHT], u.gait.dq_minus[Stance.RIGHT]
    obs, info = env.reset(options={"state": (q, dq)})
    np.testing.assert_array_equal(u._walkers.q_minus[0], q)
    np.testing.assert_array_equal(u._walkers.dq_minus[0], dq)
    np.testing.assert_allclose(info["z"], u.gait.z_star(Stance.RIGHT), atol=1e-12)
    np.testing.assert_allclose(obs[:3], 0.0, atol=1e-6)


def test_default_reset_is_the_papers_perturbation_and_seeded(env):
    u = env.unwrapped
    z_star = u.gait.z_star(Stance.RIGHT)
    devs = np.array([env.reset(seed=s)[1]["z"] - z_star for s in range(40)])
    bound = np.array([0.01, 0.05, 0.05])
    assert np.all(np.abs(devs) <= bound + 1e-12)
    assert np.all(np.abs(devs).max(axis=0) > 0.5 * bound)  # uniform over the box, not a point
    np.testing.assert_array_equal(env.reset(seed=7)[0], env.reset(seed=7)[0])
    assert not np.array_equal(env.reset(seed=7)[0], env.reset(seed=8)[0])


def test_all_randomness_comes_from_np_random(env):
    env.reset(seed=11)
    state = env.unwrapped.np_random.bit_generator.state
    obs_a, _ = env.reset()
    env.reset(seed=11)
    env.unwrapped.np_random.bit_generator.state = state
    obs_b, _ = env.reset()
    np.testing.assert_array_equal(obs_a, obs_b)


def test_param_noise_randomises_the_model_per_episode(env_kwargs):
    e = AsymBipedEnv(**env_kwargs, param_noise=0.1)
    nominal = e.gait.params
    e.reset(seed=0)
    p0 = e._walkers.models[0].params
    e.reset(seed=1)
    p1 = e._walkers.models[0].params
    assert p0 != p1 and p0 != nominal
    for p in (p0, p1):
        for name in ("m1", "L1", "W"):
            assert abs(getattr(p, name) / getattr(nominal, name) - 1.0) <= 0.1 + 1e-12
    e.reset(seed=0)
    assert e._walkers.models[0].params == p0


# --------------------------------------------------------- determinism, pickle
def test_same_seed_same_rollout(env_kwargs):
    a = _rollout(gym.make(ENV_ID, **env_kwargs), seed=5, n_steps=2)
    b = _rollout(gym.make(ENV_ID, **env_kwargs), seed=5, n_steps=2)
    _assert_same(a, b)


def test_pickle_round_trip(env_kwargs):
    e = gym.make(ENV_ID, **env_kwargs)
    e.reset(seed=2)
    clone = pickle.loads(pickle.dumps(e))
    action = np.full(6, 0.1, dtype=np.float32)
    _assert_same(e.step(action), clone.step(action))
    fresh = pickle.loads(pickle.dumps(gym.make(ENV_ID, **env_kwargs)))  # before any reset
    _assert_same(fresh.reset(seed=2), gym.make(ENV_ID, **env_kwargs).reset(seed=2))


# ------------------------------------------------------- failures and limits
def test_failure_terminates_with_the_reason(env_kwargs):
    e = gym.make(ENV_ID, **env_kwargs)
    e.reset(seed=0, options={"perturbation": stalling_perturbation(e.unwrapped.gait)})
    obs, reward, terminated, truncated, info = e.step(np.zeros(6, dtype=np.float32))
    assert terminated and not truncated
    assert isinstance(info["failure"], str) and info["failure"]
    assert info["reward_fall"] == -e.unwrapped.config.fall_penalty and info["reward_alive"] == 0.0
    assert reward == pytest.approx(sum(v for k, v in info.items() if k.startswith("reward_")))
    assert e.observation_space.contains(obs)


def test_only_the_time_limit_truncates(env_kwargs):
    e = gym.make(ENV_ID, **env_kwargs, max_episode_steps=1)
    e.reset(seed=0, options={"perturbation": [0.0, 0.0, 0.0]})
    _, _, terminated, truncated, info = e.step(np.zeros(6, dtype=np.float32))
    assert not terminated, info["failure"]
    assert truncated


def test_random_actions_with_resets_never_crash(env_kwargs):
    _random_steps(env_kwargs, n_steps=8, seed=1)


@pytest.mark.slow
def test_300_random_steps_never_crash(env_kwargs):
    _random_steps(env_kwargs, n_steps=300, seed=2)


def _random_steps(env_kwargs, n_steps, seed):
    e = gym.make(ENV_ID, **env_kwargs)
    e.action_space.seed(seed)
    obs, _ = e.reset(seed=seed)
    failures = 0
    for _ in range(n_steps):
        assert e.observation_space.contains(obs) and np.all(np.isfinite(obs))
        obs, reward, terminated, truncated, info = e.step(e.action_space.sample())
        assert np.isfinite(reward)
        assert terminated == (info["failure"] is not None)
        if terminated or truncated:
            failures += terminated
            obs, _ = e.reset()
    assert e.observation_space.contains(obs)


# ---------------------------------------------------------------- rendering
def test_render_rgb_array(env_kwargs):
    pytest.importorskip("matplotlib")
    e = gym.make(ENV_ID, **env_kwargs, render_mode="rgb_array")
    e.reset(seed=0)
    frame = e.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.min() < 128 < frame.max()  # something is drawn
    plain = gym.make(ENV_ID, **env_kwargs)
    plain.reset(seed=0)
    assert plain.render() is None  # render_mode None: nothing


def test_render_rgb_array_list_samples_each_step_at_real_time(env_kwargs):
    """Frames inside the step at render_fps, the figure carried to the swing foot at the impact,
    and the same walk as without rendering, bit for bit."""
    pytest.importorskip("matplotlib")
    e = gym.make(ENV_ID, **env_kwargs, render_mode="rgb_array_list")
    plain = gym.make(ENV_ID, **env_kwargs)
    obs, _ = e.reset(seed=3)
    plain.reset(seed=3)
    first = e.render()
    assert len(first) == 1 and first[0].shape[2] == 3  # the reset pose
    action = np.zeros(6, dtype=np.float32)
    obs, _, terminated, _, info = e.step(action)
    obs_plain, *_ = plain.step(action)
    np.testing.assert_array_equal(obs, obs_plain)
    assert not terminated
    track = e.unwrapped._track
    poses = list(track.pending)
    fps = e.metadata["render_fps"]
    assert fps == 30
    # samples k / fps for k = 0 .. floor(T fps), then the impact itself
    assert len(poses) == int(info["step_time"] * fps) + 2
    assert all(np.array_equal(p.origin, np.zeros(3)) for p in poses)
    model = e.unwrapped._walkers.models[0]
    foot = model.swing_foot_position(poses[-1].q, poses[-1].stance)
    np.testing.assert_allclose(track.origin[:2], foot[:2], rtol=0, atol=1e-12)
    assert abs(foot[2]) < 1e-9  # the last sample is the impact: the swing foot on the ground
    frames = e.render()
    assert len(frames) == len(poses) and e.render() == []  # each frame once


def test_render_without_matplotlib_says_how_to_install(env_kwargs, monkeypatch):
    e = gym.make(ENV_ID, **env_kwargs, render_mode="rgb_array")
    e.reset(seed=0)
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(DependencyNotInstalled, match="pip install"):
        e.render()


# ------------------------------------------------------------------- full mode
@pytest.mark.slow
def test_full_mode_step_reports_peak_torque(env_kwargs):
    e = gym.make(ENV_ID, **env_kwargs, mode="full")
    e.reset(seed=0, options={"perturbation": [0.0, 0.0, 0.0]})
    _, _, terminated, _, info = e.step(np.zeros(6, dtype=np.float32))
    assert not terminated, info["failure"]
    assert type(info["peak_torque"]) is float and 0.0 < info["peak_torque"] < np.inf


# ------------------------------------------- the paper's claims, through the env
def _episode(env, policy, seed):
    """Steps survived by ``policy`` from a seeded default reset, and how the episode ended."""
    obs, _ = env.reset(seed=seed)
    for k in range(1, 10_000):
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        assert env.observation_space.contains(obs)
        if terminated:
            return k - 1, info["failure"]
        if truncated:
            return k, None
    raise AssertionError("the TimeLimit never truncated")


# A tenth of the paper's perturbation: well inside the default gait's basin at mu = 0.6 (the
# reference walks 97 % of the episodes from the full box; see the README's env table).
BASIN_NOISE = (0.001, 0.005, 0.005)


@pytest.fixture(scope="module")
def shipped_env_and_controller():
    """The shipped gait, the reference policy designed through the env, resets inside the basin."""
    env = gym.make(ENV_ID, reset_noise=BASIN_NOISE)
    return env, EventBasedController.from_env(env)


@requires_default_gait
@pytest.mark.slow
@pytest.mark.ci_subset
def test_reference_policy_walks_50_steps(shipped_env_and_controller):
    env, controller = shipped_env_and_controller
    steps, failure = _episode(env, controller, seed=0)
    assert (steps, failure) == (50, None)


@requires_default_gait
@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_reference_policy_walks_50_steps_other_seeds(shipped_env_and_controller, seed):
    env, controller = shipped_env_and_controller
    steps, failure = _episode(env, controller, seed=seed)
    assert (steps, failure) == (50, None)


@requires_default_gait
@pytest.mark.slow
def test_reference_policy_walks_50_steps_with_actuated_outputs():
    env = gym.make(ENV_ID, outputs="actuated", reset_noise=BASIN_NOISE)
    steps, failure = _episode(env, EventBasedController.from_env(env), seed=0)
    assert (steps, failure) == (50, None)


@requires_default_gait
@pytest.mark.slow
@pytest.mark.ci_subset
def test_zero_beta_with_actuated_outputs_falls():
    env = gym.make(ENV_ID, outputs="actuated", reset_noise=BASIN_NOISE)  # rho(A) = 6.6: open loop unstable
    steps, failure = _episode(env, ZeroAction.from_env(env), seed=0)
    assert failure is not None and steps < 50


def test_render_leaves_the_matplotlib_backend_alone(env_kwargs):
    matplotlib = pytest.importorskip("matplotlib")
    before = matplotlib.get_backend()
    e = gym.make(ENV_ID, **env_kwargs, render_mode="rgb_array")
    e.reset(seed=0)
    e.render()
    assert matplotlib.get_backend() == before


# ----------------------------------------------------- the simulated robot, the reset scale
def test_plant_params_simulate_another_robot_on_the_nominal_gait(env_kwargs):
    """A mismatch: the plant differs, the gait and the reference gains do not."""
    from dataclasses import replace

    nominal = gym.make(ENV_ID, **env_kwargs)
    params = nominal.unwrapped.gait.params
    same = gym.make(ENV_ID, plant_params=params, **env_kwargs)
    heavy = gym.make(ENV_ID, plant_params=replace(params, m3=1.05 * params.m3), **env_kwargs)
    policy = EventBasedController.from_env(nominal)
    for env in (same, heavy):
        assert env.unwrapped.gait.params == params
        np.testing.assert_array_equal(EventBasedController.from_env(env).gains[Stance.LEFT].K,
                                      policy.gains[Stance.LEFT].K)
    z = {}
    for name, env in (("nominal", nominal), ("same", same), ("heavy", heavy)):
        obs, _ = env.reset(seed=3)
        _, _, _, _, info = env.step(policy.predict(obs)[0])
        z[name] = info["z"]
    np.testing.assert_array_equal(z["same"], z["nominal"])
    assert np.max(np.abs(z["heavy"] - z["nominal"])) > 1e-4  # 5 % more torso mass walks differently
    # The command line's form, the fields that differ, is the same robot.
    by_fields = gym.make(ENV_ID, plant_params={"m3": 1.05 * params.m3}, **env_kwargs)
    assert by_fields.unwrapped.config.plant_params == heavy.unwrapped.config.plant_params
    walkers = heavy.unwrapped._walkers  # the impact too is the plant's (it once was the gait's model)
    _, dq_plus = walkers._post_impact(np.array([0]), Stance(int(walkers.stance_prev[0])))
    own = walkers.plants[0].impact(walkers.q_minus[0], walkers.dq_minus[0], Stance(int(walkers.stance_prev[0])))
    assert walkers.plants[0].params.m3 == 1.05 * params.m3
    np.testing.assert_array_equal(dq_plus[0], own.dq_plus)


def test_reset_scale_range_draws_each_episode_its_multiple(env_kwargs):
    from gymnasium.envs.registration import make_vec

    noise = np.array([0.01, 0.05, 0.05])
    n = 400

    def deviations(**kw):
        vec = make_vec(ENV_ID, num_envs=n, reset_noise=tuple(noise), **kw, **env_kwargs)
        obs, _ = vec.reset(seed=0)
        return obs[:, :3] * np.asarray(vec.unwrapped.config.observation_scale) / noise  # in units of the noise

    fixed = np.abs(deviations(reset_scale_range=(3.0, 3.0)))
    assert fixed.max() <= 3.0 and fixed.max() > 2.5 and np.mean(fixed.max(axis=1) > 1.0) > 0.5
    spread = np.abs(deviations(reset_scale_range=(0.1, 10.0))).max(axis=1)
    assert spread.max() <= 10.0 and spread.min() < 0.1 and np.mean(spread > 1.0) > 0.3  # log-uniform: half above 1
    assert np.abs(deviations()).max() <= 1.0  # the default: the box itself


def test_history_steps_append_the_earlier_steps_deviation_and_action(env_kwargs):
    """history_steps=2: after the stance, each earlier step's scaled deviation at its start and
    its action, the latest first; zeros before the episode's first steps and after a reset."""
    e = gym.make(ENV_ID, history_steps=2, reset_noise=(0.001, 0.005, 0.005), **env_kwargs)
    assert e.observation_space.shape == (5 + 2 * 9,)
    layout = e.unwrapped.observation_layout
    latest, before = layout.earlier_step(0), layout.earlier_step(1)
    obs0, _ = e.reset(seed=5)
    np.testing.assert_array_equal(obs0[layout.history], 0.0)
    a1, a2 = np.full(6, 0.01, np.float32), np.full(6, -0.02, np.float32)
    obs1, *_ = e.step(a1)
    np.testing.assert_array_equal(obs1[layout.earlier_deviation(0)], obs0[layout.deviation])
    np.testing.assert_allclose(obs1[layout.earlier_action(0)], a1, rtol=1e-6)
    np.testing.assert_array_equal(obs1[before], 0.0)
    obs2, _, terminated, _, _ = e.step(a2)
    assert not terminated
    np.testing.assert_array_equal(obs2[layout.earlier_deviation(0)], obs1[layout.deviation])
    np.testing.assert_allclose(obs2[layout.earlier_action(0)], a2, rtol=1e-6)
    np.testing.assert_array_equal(obs2[before], obs1[latest])
    plain = gym.make(ENV_ID, reset_noise=(0.001, 0.005, 0.005), **env_kwargs)  # no history: the same walk
    plain.reset(seed=5)
    plain.step(a1)
    np.testing.assert_array_equal(obs2[:layout.history.start], plain.step(a2)[0])
    obs3, _ = e.reset(seed=5)
    np.testing.assert_array_equal(obs3, obs0)


def test_observe_impact_appends_the_joint_rates_after_the_impact(env_kwargs):
    """The 8 entries are the post-impact joint rates minus the fixed point's, over the rate
    scale: zero on the orbit (at its fixed point and one beta = 0 step later, by periodicity), and
    different for robots that show the same z but differ in their masses or lengths."""
    from asym_biped_env.coordinates import Stance
    from asym_biped_env.hybrid.section import pre_impact_state

    env = gym.make("AsymBiped-v0", observe_impact=True, history_steps=1, **env_kwargs)
    assert env.observation_space.shape == (5 + 9 + 8,)
    rates = env.unwrapped.observation_layout.impact_rates
    obs, _ = env.reset(seed=0, options={"perturbation": (0.0, 0.0, 0.0)})
    np.testing.assert_allclose(obs[rates], 0.0, atol=1e-6)
    obs, *_ = env.step(np.zeros(6))
    np.testing.assert_allclose(obs[rates], 0.0, atol=1e-3)  # the orbit's next impact: the other stance's fixed point
    gait = env.unwrapped.config.loaded_gait
    lighter = gym.make("AsymBiped-v0", observe_impact=True, plant_params={"m3": 0.8 * gait.params.m3}, **env_kwargs)
    deviation = (0.004, -0.02, 0.03)
    obs_gait, _ = env.reset(seed=1, options={"perturbation": deviation})
    obs_lighter, _ = lighter.reset(seed=1, options={"perturbation": deviation})
    lighter_rates = lighter.unwrapped.observation_layout.impact_rates  # no history there
    np.testing.assert_array_equal(obs_lighter[:lighter_rates.start], obs_gait[:5])  # the same section deviation
    assert np.abs(obs_lighter[lighter_rates] - obs_gait[rates]).max() > 0.1  # but not the same impact
    # the entries, from the impact of each robot's own pre-impact state
    scale = env.unwrapped.config.observation_scale[1]
    z_star = gait.z_star(Stance.RIGHT)[None]
    q, dq, _ = pre_impact_state(gait.model, gait.phase(Stance.RIGHT), z_star)
    star = gait.model.impact(q, dq, Stance.RIGHT).dq_plus[0]
    q, dq, _ = pre_impact_state(gait.model, gait.phase(Stance.RIGHT), z_star + np.asarray(deviation))
    np.testing.assert_allclose(obs_gait[rates], (gait.model.impact(q, dq, Stance.RIGHT).dq_plus[0] - star) / scale,
                               rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="observe_impact must be True or False"):
        gym.make("AsymBiped-v0", observe_impact="yes", **env_kwargs)


# ------------------------------------------------------------ the observation layout
LAYOUTS = [(0, False), (0, True), (2, False), (2, True)]


@pytest.mark.parametrize("history_steps, observe_impact", LAYOUTS, ids=[f"h{h}-impact{i}" for h, i in LAYOUTS])
def test_the_observation_layout_covers_the_observation_exactly(env_kwargs, history_steps, observe_impact):
    """Its parts follow each other from 0 to the observation's end, in the documented sizes
    (5, 9 per earlier step, then 8 with observe_impact); the single and the vector env agree."""
    from asym_biped_env.envs import AsymBipedVectorEnv

    e = gym.make(ENV_ID, history_steps=history_steps, observe_impact=observe_impact, **env_kwargs)
    layout = e.unwrapped.observation_layout
    assert (layout.history_steps, layout.observe_impact) == (history_steps, observe_impact)
    assert layout.size == e.observation_space.shape[0] == 5 + 9 * history_steps + (8 if observe_impact else 0)
    starts = [part.start for part in layout.parts.values()]
    stops = [part.stop for part in layout.parts.values()]
    assert starts == [0, *stops[:-1]] and stops[-1] == layout.size  # contiguous, in order, to the end
    sizes = {name: part.stop - part.start for name, part in layout.parts.items()}
    assert sizes == {"deviation": 3, "stance": 2, "history": 9 * history_steps,
                     "impact_rates": 8 if observe_impact else 0}
    covered = np.concatenate([np.arange(layout.size)[part] for part in layout.parts.values()])
    np.testing.assert_array_equal(covered, np.arange(layout.size))
    for k in range(history_steps):
        assert layout.earlier_deviation(k).stop == layout.earlier_action(k).start
        assert layout.earlier_action(k).stop - layout.earlier_deviation(k).start == 9
    with pytest.raises(IndexError, match="outside the history"):
        layout.earlier_step(history_steps)
    vec = AsymBipedVectorEnv(2, history_steps=history_steps, observe_impact=observe_impact, **env_kwargs)
    assert vec.observation_layout == layout and vec.single_observation_space.shape == (layout.size,)


def test_the_layout_decodes_the_observation(env_kwargs):
    """Deviation, stance, earlier step and impact rates, read through the layout, are what the
    env put there (info's z, the stance, the step's own deviation and action)."""
    e = gym.make(ENV_ID, history_steps=1, observe_impact=True, reset_noise=(0.001, 0.005, 0.005), **env_kwargs)
    layout, config = e.unwrapped.observation_layout, e.unwrapped.config
    obs0, info0 = e.reset(seed=2)
    scale = np.asarray(config.observation_scale)
    z_star = e.unwrapped.gait.z_star(Stance.RIGHT)
    np.testing.assert_allclose(obs0[layout.deviation], (info0["z"] - z_star) / scale, rtol=1e-5, atol=1e-6)
    assert layout.coming_left(obs0)  # a reset ends right support: the coming step is in left support
    assert layout.first_step(obs0)
    action = np.full(6, 0.01, np.float32)
    obs1, *_ = e.step(action)
    assert layout.coming_left(obs1) != layout.coming_left(obs0) and not layout.first_step(obs1)
    np.testing.assert_array_equal(obs1[layout.earlier_deviation(0)], obs0[layout.deviation])
    np.testing.assert_allclose(obs1[layout.earlier_action(0)], action, rtol=1e-6)
    walkers = e.unwrapped._walkers
    np.testing.assert_allclose(obs1[layout.impact_rates], np.clip(walkers.impact_rates()[0], -10, 10), rtol=1e-6)


def test_extract_takes_a_smaller_layouts_entries(env_kwargs):
    from asym_biped_env.envs import ObservationLayout

    big, small = ObservationLayout(3, True), ObservationLayout(1, True)
    obs = np.arange(big.size, dtype=np.float32)[None]
    own = small.extract(obs, big)
    assert own.shape == (1, small.size)
    np.testing.assert_array_equal(own[0, :small.history.stop], obs[0, :small.history.stop])
    np.testing.assert_array_equal(own[0, small.impact_rates], obs[0, big.impact_rates])
    with pytest.raises(ValueError, match="does not hold"):
        big.extract(own, small)
    with pytest.raises(ValueError, match="does not hold"):
        small.extract(obs[:, :ObservationLayout(3).size], ObservationLayout(3))


# ------------------------------------------------------------------ action -> beta
def test_action_to_beta_is_the_configs(env_kwargs):
    """beta = beta_scale * action, by EnvConfig.beta in the env, the vector env and the history;
    EnvConfig.action is its inverse."""
    from asym_biped_env.envs import AsymBipedVectorEnv
    from asym_biped_env.envs.config import action_of_beta, beta_of_action

    e = gym.make(ENV_ID, beta_scale=0.2, history_steps=1, **env_kwargs)
    config = e.unwrapped.config
    action = np.array([0.1, -0.2, 0.05, 0.0, 0.3, -0.1], dtype=np.float32)
    e.reset(seed=0)
    obs, *_, info = e.step(action)
    np.testing.assert_array_equal(info["beta"], config.beta(action))
    np.testing.assert_array_equal(info["beta"], 0.2 * action.astype(np.float64))
    np.testing.assert_array_equal(beta_of_action(action, 0.2), config.beta(action))
    np.testing.assert_allclose(config.action(config.beta(action)), action, rtol=1e-12)
    np.testing.assert_array_equal(action_of_beta(info["beta"], 0.2), config.action(info["beta"]))
    np.testing.assert_allclose(obs[e.unwrapped.observation_layout.earlier_action(0)], action, rtol=1e-6)
    vec = AsymBipedVectorEnv(2, beta_scale=0.2, **env_kwargs)
    vec.reset(seed=0)
    *_, vinfo = vec.step(np.stack([action, -action]))
    np.testing.assert_array_equal(vinfo["beta"], vec.config.beta(np.stack([action, -action])))


# ------------------------------------------------------------------ one impact per step
def test_the_impact_is_computed_once_per_step(env_kwargs, monkeypatch):
    """With observe_impact, a step computes its impact once, in the step kernel: no impact map
    is evaluated again for the coming step or for the observation's rates, and the stored
    post-impact state is the impact map's at the pre-impact state, bit for bit."""
    from asym_biped_env.model import BipedModel

    e = gym.make(ENV_ID, observe_impact=True, **env_kwargs)
    e.reset(seed=4, options={"perturbation": (0.0, 0.0, 0.0)})  # it computes its start's impact
    calls = []
    impact = BipedModel.impact
    monkeypatch.setattr(BipedModel, "impact", lambda self, *a, **k: calls.append(1) or impact(self, *a, **k))
    for _ in range(3):
        _, _, terminated, _, _ = e.step(np.zeros(6, np.float32))
        assert not terminated
    assert calls == []  # neither the steps nor the observations evaluated an impact
    monkeypatch.setattr(BipedModel, "impact", impact)
    w = e.unwrapped._walkers
    again = w.models[0].impact(w.q_minus, w.dq_minus, Stance(int(w.stance_prev[0])))
    np.testing.assert_array_equal(w.dq_plus, again.dq_plus)
    np.testing.assert_array_equal(w.q_plus, again.q_plus)


# ---------------------------------------------------------------- argument messages
@pytest.mark.parametrize("name, value, expected", [b for b in BAD_KWARGS if b[0] not in ("not_an_argument",)],
                         ids=[f"{n}={v!r}" for n, v, _ in BAD_KWARGS if n != "not_an_argument"])
def test_a_bad_argument_names_an_example(name, value, expected):
    from asym_biped_env.envs.config import EXAMPLES

    with pytest.raises(ValueError) as exc:  # noqa: PT011 - the message is checked below
        gym.make(ENV_ID, **{name: value})
    message = str(exc.value)
    shown = name if name in EXAMPLES else ("mode" if name == "torque_limit" else None)
    if shown is not None and name != "params":
        assert "for example" in message and f"{shown}=" in message.split("for example")[-1], message


def test_every_example_is_accepted():
    from asym_biped_env.envs.config import EXAMPLES, EnvConfig, check_env_argument

    for name, value in EXAMPLES.items():
        check_env_argument(name, value)
    EnvConfig.from_kwargs(**{**EXAMPLES, "gait": None, "outputs": "heuristic"})
    with pytest.raises(ValueError, match="unknown AsymBiped-v0 argument"):
        check_env_argument("reset_nois", 0.1)


# ------------------------------------------------------------------ the package
def test_envs_is_reachable_after_importing_the_package():
    """``help(asym_biped_env.envs.AsymBipedEnv)`` after a plain ``import asym_biped_env``."""
    import subprocess

    code = ("import asym_biped_env, pydoc; text = pydoc.render_doc(asym_biped_env.envs.AsymBipedEnv); "
            "assert 'numba-compiled' in text and 'numpy/scipy' not in text, text[:500]")
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
