"""training/distill.py: teacher-student distillation (DAgger) into one policy with history.

The fast tests check the settings, the robots' names and the supervised fit on a known
function. The slow one (also in CI) distils the shipped SAC for two robots in a few tiny
iterations, resumes, and checks the labels against the teachers themselves.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("yaml")

from training.distill import GAIT_ROBOT, DistillConfig, _fit, distill, robot_fields
from training.evaluation import MISMATCHES


def test_robot_fields_are_the_fields_each_mismatch_changes():
    from asym_biped_env.envs.config import EnvConfig

    gait_robot = EnvConfig.from_kwargs().loaded_gait.params
    assert robot_fields(GAIT_ROBOT) == {}
    assert robot_fields("torso_mass-20%") == {"m3": pytest.approx(0.8 * gait_robot.m3)}
    assert sorted(robot_fields("leg_lengths+5%")) == ["L1", "L2", "L4", "L5"]
    with pytest.raises(ValueError, match=r"unknown robot 'torso'; expected 'gait' or one of \[.*'leg_lengths\+5%'"):
        robot_fields("torso")
    assert set(MISMATCHES) >= {"torso_mass-20%", "leg_lengths-5%"}


@pytest.mark.parametrize("change, message", [
    ({"teachers": {}}, "at least one teacher"),
    ({"teachers": {"legs": "sac:x"}}, "unknown robot 'legs'"),
    ({"weights": {"torso_mass+20%": 2.0}}, r"weights for robots without a teacher: \['torso_mass\+20%'\]"),
    ({"weights": {GAIT_ROBOT: 0.0}}, "weights must be positive"),
    ({"teacher_share": 1.5}, r"teacher_share must be in \[0, 1\]"),
    ({"iterations": 0}, "iterations must be a positive whole number"),
    ({"history_steps": -1}, "history_steps must be a positive whole number"),
    ({"env_kwargs": {"plant_params": {"m3": 1.0}}}, r"env_kwargs may not set \['plant_params'\]"),
])
def test_settings_are_refused_with_what_was_expected(change, message):
    settings = {"teachers": {GAIT_ROBOT: "pretrained:sac", "torso_mass-20%": "pretrained:sac"}, **change}
    with pytest.raises(ValueError, match=message):
        DistillConfig(**settings).validate()


def test_episodes_are_shared_by_weight():
    cfg = DistillConfig(teachers={GAIT_ROBOT: "a", "torso_mass-20%": "b", "leg_lengths-5%": "c"},
                        weights={GAIT_ROBOT: 2.0}, episodes=400)
    assert cfg.episodes_per_robot() == {GAIT_ROBOT: 200, "torso_mass-20%": 100, "leg_lengths-5%": 100}


def test_the_fit_learns_a_known_policy():
    """The student's actor fitted to labels of a known squashed linear map reproduces it."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    import asym_biped_env  # noqa: F401

    env = gym.make("AsymBiped-v0", history_steps=1)
    model = SAC("MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [64, 64]})
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(4096, env.observation_space.shape[0])).astype(np.float32)
    weights = rng.normal(scale=0.3, size=(obs.shape[1], 6))
    labels = np.tanh(obs @ weights).astype(np.float32)
    cfg = DistillConfig(teachers={GAIT_ROBOT: "x"}, epochs=1, batch_size=256)
    first = _fit(model.actor, obs, labels, cfg, rng)
    cfg.epochs = 30
    last = _fit(model.actor, obs, labels, cfg, rng)
    predicted = model.predict(obs[:256], deterministic=True)[0]
    assert last < 0.1 * first
    assert np.sqrt(np.mean((predicted - labels[:256]) ** 2)) < 0.1 * np.std(labels)


def test_distill_parser_and_malformed_pairs(capsys):
    from training.cli import main

    assert main(["distill", "--teacher", "gait", "--out", "/tmp/never"]) == 2
    assert "--teacher must be ROBOT=VALUE, found 'gait'" in capsys.readouterr().err
    assert main(["distill", "--teacher", "gait=pretrained:sac", "--weight", "gait=much"]) == 2
    assert "'much' is not a number" in capsys.readouterr().err
    assert main(["distill", "--teacher", "gait=pretrained:sac", "--weight", "torso_mass-20%=2"]) == 2
    assert "weights for robots without a teacher: ['torso_mass-20%']" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.ci_subset
def test_a_tiny_distillation_labels_with_the_teachers_resumes_and_loads(env_kwargs, tmp_path):
    from training.evaluation import WalkerBatch, load_agent

    teachers = {GAIT_ROBOT: "pretrained:sac", "torso_mass-20%": "pretrained:sac"}
    cfg = DistillConfig(teachers=teachers, out=str(tmp_path / "student"), iterations=2, episodes=8, epochs=2,
                        eval_episodes=2, max_episode_steps=3,
                        env_kwargs={**env_kwargs, "reset_scale_range": (0.1, 1.0)})
    model_path = distill(cfg, log=lambda *a: None)
    log = [json.loads(line) for line in (tmp_path / "student" / "distill_log.jsonl").read_text().splitlines()]
    assert [e["teacher_share"] for e in log] == [1.0, 0.5]
    data = np.load(tmp_path / "student" / "data.npz")
    assert len(data["obs"]) == log[-1]["samples"] > 8
    assert data["obs"].shape[1] == 5 + 9 * 2
    # Every label is the teacher's action on that observation (one teacher here, for both robots).
    teacher = load_agent("pretrained:sac").bind(WalkerBatch(1, 3, {**env_kwargs, "history_steps": 2}).config)
    np.testing.assert_allclose(teacher.predict(data["obs"])[0], data["actions"], atol=1e-6)

    cfg.iterations = 3  # resume: one more iteration on top of the saved data and student
    distill(cfg, log=lambda *a: None)
    log = [json.loads(line) for line in (tmp_path / "student" / "distill_log.jsonl").read_text().splitlines()]
    assert [e["iteration"] for e in log] == [0, 1, 2] and log[2]["samples"] > log[1]["samples"]

    student = load_agent(model_path)
    assert student.method == "sac-mismatch-h2-distilled" and student.history_steps == 2
    assert student.distilled_from == teachers
    action = student.bind(WalkerBatch(1, 3, {**env_kwargs, "history_steps": 3}).config).predict(
        np.zeros((4, 5 + 9 * 3), np.float32))[0]
    assert action.shape == (4, 6) and np.all(np.abs(action) <= 1)
