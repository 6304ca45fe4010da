"""training/: ``asym-biped train`` (PPO/SAC/TD3/A2C through the native vector env and the SB3 adapter).

Gait: the shipped default gait; without it the training runs are skipped
(``ASYM_BIPED_TEST_GAIT=PATH`` / ``ASYM_BIPED_TEST_MU`` select another gait, as in
tests/test_env.py). A walking step costs ~0.05-0.1 s per robot in a batch, so the runs use a
few hundred steps, short episodes (``max_episode_steps``) and small rollouts.
"""

from __future__ import annotations

import argparse
import os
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
