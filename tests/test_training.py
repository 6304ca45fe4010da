"""training/: ``asym-biped train`` (PPO/SAC/TD3/A2C through the native vector env and the SB3 adapter).

Gait: the shipped default gait; without it the training runs are skipped
(``ASYM_BIPED_TEST_GAIT=PATH`` / ``ASYM_BIPED_TEST_MU`` select another gait, as in
tests/test_env.py). A walking step costs ~0.05-0.1 s per robot in a batch, so the runs use a
few hundred steps, short episodes (``max_episode_steps``) and small rollouts.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pathlib
import signal
import sys

import numpy as np
import pytest

from training._deps import INSTALL_HINT, MissingExtraError, require_sb3

pytest.importorskip("stable_baselines3")
pytest.importorskip("yaml")

from stable_baselines3.common.callbacks import BaseCallback

from training.train import ALGOS, HYPERPARAMS_DIR, TrainConfig, load_hyperparams, split_hyperparams, train

TINY_PPO = """\
AsymBiped-v0:
  policy: MlpPolicy
  n_envs: 8
  n_steps: 16
  batch_size: 64
  n_epochs: 2
  learning_rate: lin_3e-4
  policy_kwargs: "dict(net_arch=[16, 16])"
"""

TINY_SAC = """\
AsymBiped-v0:
  policy: MlpPolicy
  n_envs: 8
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  buffer_size: 1000
  batch_size: 32
  learning_starts: 16
  gradient_steps: 1
  policy_kwargs: "dict(net_arch=[16, 16])"
"""


def _config(tmp_path, text, **kw) -> TrainConfig:
    path = tmp_path / "hp.yml"
    path.write_text(text)
    defaults = dict(config=str(path), out=str(tmp_path / "run"), eval_freq=0, checkpoint_freq=0, progress=False,
                    max_episode_steps=5, n_eval_episodes=2)
    defaults.update(kw)
    return TrainConfig(**defaults)


# ------------------------------------------------------------ no simulation
def test_missing_train_extra_names_the_install_command(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # import raises ImportError
    with pytest.raises(MissingExtraError, match="stable-baselines3") as err:
        require_sb3()
    assert INSTALL_HINT in str(err.value) and INSTALL_HINT == 'pip install "asym-biped[train]"'
    from training.cli import main

    assert main(["train", "--algo", "ppo", "--total-timesteps", "10", "--out", "/nonexistent/x"]) == 1
    assert INSTALL_HINT in capsys.readouterr().err


@pytest.mark.parametrize("algo", ALGOS)
def test_shipped_hyperparams_are_zoo_files_keyed_by_env_id(algo):
    import yaml

    raw = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    assert list(raw) == ["AsymBiped-v0"]
    hp = load_hyperparams(algo)
    run, kwargs = split_hyperparams(algo, hp)
    assert run["policy"] == "MlpPolicy" and run["n_envs"] >= 1 and run["n_timesteps"] > 0
    assert isinstance(kwargs.get("policy_kwargs"), dict)
    if algo == "td3":
        assert kwargs["action_noise"] is not None


def test_hyperparams_refusals(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("Other-v0:\n  policy: MlpPolicy\n")
    with pytest.raises(ValueError, match="no 'AsymBiped-v0' entry"):
        load_hyperparams("ppo", bad)
    with pytest.raises(ValueError, match="algo must be one of"):
        load_hyperparams("dqn")
    with pytest.raises(ValueError, match=r"unsupported expression|unknown name"):
        split_hyperparams("ppo", {"policy_kwargs": "__import__('os').system('true')"})
    with pytest.raises(ValueError, match="not supported"):
        split_hyperparams("ppo", {"frame_stack": 4})
    _, kw = split_hyperparams("ppo", {"learning_rate": "lin_1e-3", "clip_range": 0.1})
    assert kw["learning_rate"](0.5) == pytest.approx(5e-4) and kw["clip_range"] == 0.1


def test_train_parser_has_the_issue_options():
    from training.cli import add_train_parser
    from training.train import config_from_args

    parser = argparse.ArgumentParser()
    add_train_parser(parser.add_subparsers(dest="command"))
    a = parser.parse_args(["train", "--algo", "sac", "--total-timesteps", "1e5", "--seed", "3", "--out", "runs/x",
                           "--n-envs", "4", "--config", "c.yml", "--env-kwargs", "outputs=actuated", "beta_scale=0.2",
                           "--no-progress", "--tensorboard", "--resume", "runs/x/model.zip"])
    cfg = config_from_args(a)
    assert (cfg.algo, cfg.total_timesteps, cfg.seed, cfg.out, cfg.n_envs, cfg.config) == (
        "sac", 100000, 3, "runs/x", 4, "c.yml")
    assert cfg.env_kwargs == {"outputs": "actuated", "beta_scale": 0.2}
    assert (cfg.progress, cfg.tensorboard, cfg.resume) == (False, True, "runs/x/model.zip")
    cfg = config_from_args(parser.parse_args(["train", "--algo", "td3", "--progress"]))
    assert cfg.progress is True and cfg.out == "runs/td3" and cfg.total_timesteps is None
    assert config_from_args(parser.parse_args(["train"])).progress is None  # default: isatty
    for bad in (["--algo", "dqn"], ["--total-timesteps", "-5"], ["--n-envs", "0"]):
        with pytest.raises(SystemExit):
            parser.parse_args(["train", *bad])


# --------------------------------------------------------------- training
@pytest.mark.slow
@pytest.mark.ci_subset
def test_smoke_train_512_steps_save_load_evaluate(env_kwargs, tmp_path):
    from stable_baselines3 import PPO

    from training.evaluation import evaluate_main, load_agent

    cfg = _config(tmp_path, TINY_PPO, algo="ppo", total_timesteps=512, seed=1, env_kwargs=env_kwargs, n_envs=32,
                  eval_freq=256, checkpoint_freq=256)
    result = train(cfg, log=lambda *a: None)
    run = tmp_path / "run"
    assert not result.interrupted and result.num_timesteps == 512
    for name in ("model.zip", "config.yml", "evaluations.npz", "best_model.zip"):
        assert (run / name).exists(), name
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["model_256_steps.zip", "model_512_steps.zip"]
    ev = np.load(run / "evaluations.npz")
    assert list(ev["timesteps"]) == [256, 512]
    import yaml

    recorded = yaml.safe_load((run / "config.yml").read_text())
    assert recorded["algo"] == "ppo" and recorded["total_timesteps"] == 512 and recorded["n_envs"] == 32
    assert recorded["hyperparams"]["n_steps"] == 16 and recorded["env_kwargs"] == env_kwargs
    model = PPO.load(run / "model.zip")
    assert model.num_timesteps == 512
    agent = load_agent(run)
    assert agent.algo == "ppo"
    results = evaluate_main([str(run)], out=str(tmp_path / "eval"), episodes=2, seed=0, env_kwargs=env_kwargs,
                            max_steps=1, plots=True, verbose=False)
    assert set(results["methods"]) == {"reference", "beta0", "ppo"}
    res = results["conditions"][0]["results"]
    assert res["ppo"]["seeds"] == res["reference"]["seeds"] == res["beta0"]["seeds"] == [0, 1]
    np.testing.assert_array_equal(res["ppo"]["initial_deviation"], res["beta0"]["initial_deviation"])
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return
    assert (tmp_path / "eval" / "training_curve.png").exists()


class _SigintAfter(BaseCallback):
    """Send SIGINT to this process after ``n`` vector steps (a simulated Ctrl-C)."""

    def __init__(self, n: int):
        super().__init__()
        self.n = n

    def _on_step(self) -> bool:
        if self.n_calls == self.n:
            os.kill(os.getpid(), signal.SIGINT)
        return True


@pytest.mark.slow
def test_ctrl_c_saves_a_loadable_model(env_kwargs, tmp_path):
    from stable_baselines3 import PPO

    cfg = _config(tmp_path, TINY_PPO, algo="ppo", total_timesteps=10_000, env_kwargs=env_kwargs, n_envs=4)
    result = train(cfg, callbacks=[_SigintAfter(3)], log=lambda *a: None)
    assert result.interrupted
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored
    model = PPO.load(tmp_path / "run" / "model.zip")
    assert 0 < model.num_timesteps < 10_000
    assert model.num_timesteps == result.num_timesteps
    obs = np.zeros((1, 5), dtype=np.float32)
    assert model.predict(obs, deterministic=True)[0].shape == (1, 6)


@pytest.mark.slow
def test_resume_continues_the_step_count(env_kwargs, tmp_path):
    from stable_baselines3 import PPO

    # 4 envs x n_steps 16: rollouts of 64 steps, a checkpoint every 32.
    cfg = _config(tmp_path, TINY_PPO, algo="ppo", total_timesteps=64, env_kwargs=env_kwargs, n_envs=4,
                  checkpoint_freq=32, out=str(tmp_path / "a"))
    train(cfg, log=lambda *a: None)
    ckpt = tmp_path / "a" / "checkpoints" / "model_32_steps.zip"
    assert ckpt.exists()
    cfg2 = _config(tmp_path, TINY_PPO, algo="ppo", total_timesteps=96, env_kwargs=env_kwargs, n_envs=4,
                   resume=str(ckpt), out=str(tmp_path / "b"))
    result = train(cfg2, log=lambda *a: None)
    assert result.num_timesteps == 96
    assert PPO.load(tmp_path / "b" / "model.zip").num_timesteps == 96


@pytest.mark.slow
def test_sac_with_vecnormalize_saves_stats_and_replay_buffer(env_kwargs, tmp_path):
    from training.evaluation import load_agent

    cfg = _config(tmp_path, TINY_SAC, algo="sac", total_timesteps=48, env_kwargs=env_kwargs, checkpoint_freq=24)
    train(cfg, log=lambda *a: None)
    run = tmp_path / "run"
    for name in ("model.zip", "vecnormalize.pkl", "replay_buffer.pkl", "checkpoints/model_vecnormalize_24_steps.pkl",
                 "checkpoints/model_replay_buffer_24_steps.pkl"):
        assert (run / name).exists(), name
    agent = load_agent(run / "model.zip")
    assert agent.algo == "sac" and agent.vecnormalize is not None
    from asym_biped_env.envs.config import EnvConfig

    agent.bind(EnvConfig.from_kwargs(**env_kwargs))
    actions, _ = agent.predict(np.zeros((3, 5), dtype=np.float32))
    assert actions.shape == (3, 6) and np.all(np.abs(actions) <= 1)
    result = train(_config(tmp_path, TINY_SAC, algo="sac", total_timesteps=64, env_kwargs=env_kwargs,
                           resume=str(run / "checkpoints" / "model_24_steps.zip"), out=str(tmp_path / "c")),
                   log=lambda *a: None)
    assert result.num_timesteps == 64
    # A run that starts from another run's model records it, and keeps it when it resumes itself.
    tuned = tmp_path / "c"
    assert load_agent(tuned).started_from == str(run / "checkpoints" / "model_24_steps.zip")
    assert load_agent(tuned).method == "sac-tuned"
    train(_config(tmp_path, TINY_SAC, algo="sac", total_timesteps=80, env_kwargs=env_kwargs, checkpoint_freq=8,
                  resume=str(tuned / "model.zip"), out=str(tuned)), log=lambda *a: None)
    assert load_agent(tuned).started_from == str(run / "checkpoints" / "model_24_steps.zip")
    assert load_agent(run).started_from is None


def _bench_module(name: str):
    """benchmarks/<name>.py, imported from its file (the benchmarks are scripts, not a package)."""
    path = pathlib.Path(__file__).resolve().parent.parent / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_rl_starts_a_run_once_the_runs_it_needs_have_finished(tmp_path):
    bench = _bench_module("bench_rl")
    assert bench._needs("sac-mismatch-h2-distilled") == {"sac", "sac-after-opening", "sac-lighter-torso",
                                                         "sac-shorter-legs"}
    assert bench._needs("sac-after-opening") == {"sac-lighter-torso"} and bench._needs("sac") == set()
    pending = [("sac-after-opening", 0), ("sac-lighter-torso", 0)]
    assert bench._next_ready(tmp_path, pending, running=[]) == ("sac-lighter-torso", 0)
    assert bench._next_ready(tmp_path, pending, running=["sac-lighter-torso seed 0"]) is None  # wait for it
    with pytest.raises(SystemExit, match=r"sac-after-opening seed 0 needs \['sac-lighter-torso'\] seed 0 first"):
        bench._next_ready(tmp_path, pending, running=[])
    (tmp_path / "sac-lighter-torso" / "seed0").mkdir(parents=True)
    (tmp_path / "sac-lighter-torso" / "seed0" / "done.json").write_text("{}")
    assert bench._next_ready(tmp_path, pending, running=[]) == ("sac-after-opening", 0) and pending == []


@pytest.mark.slow
def test_bench_rl_trains_resumes_ships_and_evaluates_on_a_tiny_budget(env_kwargs, tmp_path):
    """benchmarks/bench_rl.py end to end with every run cut to a few hundred steps."""
    if env_kwargs:
        pytest.skip("bench_rl trains on the shipped gait")
    bench = _bench_module("bench_rl")
    args = ["--out", str(tmp_path / "runs"), "--steps-scale", "3e-4", "--agents-dir", str(tmp_path / "agents"),
            "--results", str(tmp_path / "results"), "--figure", str(tmp_path / "curves.png"), "--episodes", "1",
            "--suite", "paper"]
    assert bench.main([*args, "--stage", "train"]) == 0
    done = sorted(p.parent.name + "/" + p.parent.parent.name for p in (tmp_path / "runs").glob("*/*/done.json"))
    assert len(done) == sum(len(m.seeds) for m in bench.METHODS.values()) == 26
    import yaml

    distilled = yaml.safe_load((tmp_path / "runs" / "sac-mismatch-h2-distilled" / "seed1" / "config.yml").read_text())
    assert distilled["distilled_from"] == {
        robot: f"sac:{tmp_path / 'runs' / teacher / 'seed1'}"
        for robot, teacher in bench.METHODS["sac-mismatch-h2-distilled"].distill.teachers.items()}
    impact = yaml.safe_load((tmp_path / "runs" / "sac-mismatch-h2-impact-distilled" / "seed0" / "config.yml")
                            .read_text())
    assert impact["env_kwargs"]["observe_impact"] is True and impact["distill"]["first_step_teacher"] is None

    tuned = yaml.safe_load((tmp_path / "runs" / "sac-mismatch-tuned" / "seed0" / "config.yml").read_text())
    assert tuned["started_from"] == str(tmp_path / "runs" / "sac" / "seed0" / "model.zip")
    assert tuned["total_timesteps"] == bench._total_steps("sac", 3e-4) + bench._steps("sac-mismatch-tuned", 3e-4)
    assert bench.main(args) == 0  # every run is done: the train stage is skipped, the rest runs
    assert sorted(p.name for p in (tmp_path / "agents").iterdir()) == sorted(bench.SHIPPED)
    for method in bench.SHIPPED:
        shipped = tmp_path / "agents" / method
        assert (shipped / "model.zip").exists() and (shipped / "config.yml").exists()
        selection = json.loads((shipped / "selection.json").read_text())
        assert selection["best_seed"] in bench.METHODS[method][2]
    results = json.loads((tmp_path / "results" / "results.json").read_text())
    groups = {info["group"] for info in results["methods"].values()}
    assert groups == {"reference", "beta0", *(m for m, spec in bench.METHODS.items() if spec.evaluated)}
    assert set(results["aggregates"]) == groups


def test_bench_first_step_takes_the_opening_at_the_first_step_only():
    bench = _bench_module("bench_first_step")

    class Constant:
        def __init__(self, value):
            self.value = value

        def predict(self, obs, **_):
            return np.full((len(obs), 6), self.value), None

    composite = bench.Composite(lambda o: np.full((len(o), 6), 0.5), Constant(0.1), [])
    obs = np.zeros((2, 5 + 9), np.float32)
    obs[1, 5:] = 0.2  # a step in its history: not the first
    np.testing.assert_array_equal(composite.predict(obs)[0][:, 0], [0.5, 0.1])
    assert bench._score({"gait": 1.0, "torso_mass-20%": 0.1, "leg_lengths-5%": 0.3}) == pytest.approx(0.5)
    assert bench._score({"torso_mass-20%": 0.0, "leg_lengths-5%": 0.2}) == 0.0  # stopped early: no gait entry


def test_bench_mismatch_reach_searches_beta_sequences(tmp_path):
    """The mismatch-reach benchmark runs on a tiny budget and reports each stage's outcomes."""
    bench = _bench_module("bench_mismatch_reach")
    out = tmp_path / "reach.json"
    assert bench.main(["--beam", "2", "--branch", "3", "--steps", "2", "--mismatch", "torso_mass-20%",
                       "--first-step", "4", "--json", str(out)]) == 0
    row = json.loads(out.read_text())["rows"][0]
    stage = row["stages"][0]
    assert stage["tried"] == 3 and stage["valid"] + sum(stage["failures"].values()) == 3
    assert row["steps_reached"] == sum(s["valid"] > 0 for s in row["stages"])
    first = row["first_step"]
    assert first["tried"] == 4 and first["valid_both"] <= min(first["valid_gait"], first["valid_mismatch"])
    assert first["valid_gait"] >= 3  # 99 % of such betas are valid on the gait's own robot (8192 drawn)


def test_bench_walk_on_draws_candidates_and_counts_shared_first_steps():
    bench = _bench_module("bench_walk_on")
    own = {"gait": np.full(6, 0.4), "torso_mass-20%": np.full(6, -0.4), "leg_lengths-5%": np.full(6, 0.1)}
    first = bench.candidate_first_steps(np.random.default_rng(0), own, 40)
    assert first.shape == (40, 6) and np.all(np.abs(first) <= 1.0)
    # the teachers' own, zero, then 0.25 SAC + 0.75 specialist
    np.testing.assert_allclose(first[:5], [own["gait"], own["torso_mass-20%"], own["leg_lengths-5%"], np.zeros(6),
                                           np.full(6, -0.2)])
    with pytest.raises(ValueError, match="candidates must be at least 7"):
        bench.candidate_first_steps(np.random.default_rng(0), own, 6)
    # four first steps: the gait's robot walks on from 0 and 1, the lighter torso from 1, 2 and 3
    first = np.linspace(-0.5, 0.5, 4)[:, None] * np.ones(6)
    one = bench.summarise_start(np.zeros(3), first, {"gait": np.array([6, 6, 0, -1]),
                                                     "torso_mass-20%": np.array([1, 6, 6, 6])}, 6)
    assert one["walk_on"] == {"gait": 2, "torso_mass-20%": 3}
    assert one["shared_with_gait"] == {"torso_mass-20%": 1}
    assert one["reach_after_gait_walk_on"] == {"torso_mass-20%": 6}
    assert one["gait_reach_after_walk_on"] == {"torso_mass-20%": 6}
    np.testing.assert_allclose(one["walk_on_action_range"]["gait"], [np.full(6, -0.5), np.full(6, -0.167)])
    other = bench.summarise_start(np.zeros(3), first[:2], {"gait": np.array([6, 0]),
                                                           "torso_mass-20%": np.array([2, 6])}, 6)
    assert other["shared_with_gait"] == {"torso_mass-20%": 0} and other["reach_after_gait_walk_on"] == {
        "torso_mass-20%": 2}
    total = bench.summary([one, other])["torso_mass-20%"]
    assert (total["starts"], total["walk_on"], total["walk_on_gait"], total["shared"]) == (2, 2, 2, 1)
    assert total["shared_interval"][0] < 0.5 < total["shared_interval"][1]


def test_bench_walk_on_walks_the_guide_and_searches_beyond_it(env_kwargs):
    """Guided by the reference, the gait's robot walks on from the reference's own first step,
    and the beam search finds at least one further step wherever the guide does."""
    from asym_biped_env.envs.config import EnvConfig
    from training.evaluation import reference_policy

    bench = _bench_module("bench_walk_on")
    config = EnvConfig.from_kwargs(**env_kwargs)
    guide = reference_policy(config.loaded_gait, config)
    robots = {name: bench.Robot(name, guide, 0, env_kwargs) for name in ("gait", *bench.LIGHTER)}
    rng = np.random.default_rng(3)
    first, reach = bench.walk_on_from(robots, np.zeros(3), 8, 2, rng, beam=None)
    assert first.shape == (8, 6) and set(reach) == set(robots)
    assert reach["gait"][0] == 2  # the reference's own first step, then the reference: it walks on
    assert all(np.all((-1 <= r) & (r <= 2)) for r in reach.values())
    _, searched = bench.walk_on_from(robots, np.zeros(3), 8, 2, np.random.default_rng(3), beam=(2, 3))
    np.testing.assert_array_equal(searched["gait"] == -1, reach["gait"] == -1)  # the same first steps fail
    assert np.all(searched["gait"] >= reach["gait"])  # the search adds to the guide's own walk
    differences = bench.impact_rate_differences(robots, np.zeros((2, 3)))
    assert set(differences) == set(bench.LIGHTER)
    lighter = differences["torso_mass-20%"]
    np.testing.assert_allclose(lighter["min"], lighter["max"])  # the same start twice
    assert np.abs(lighter["mean"]).max() > 0.05  # a lighter torso changes the impact
