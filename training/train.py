"""SB3 training on AsymBiped-v0 through the native vector env (``asym-biped train``).

Hyper-parameters come from ``training/hyperparams/<algo>.yml`` (rl-baselines3-zoo format,
keyed by env id) or ``--config FILE``. Supported zoo keys: ``n_timesteps``, ``policy``,
``n_envs``, ``normalize`` (bool or a dict string of VecNormalize kwargs), ``policy_kwargs``
(a dict or a ``"dict(...)"`` string), ``noise_type`` / ``noise_std`` (TD3/SAC action noise),
``lin_<value>`` schedules for ``learning_rate`` / ``clip_range``; every other key goes to the
algorithm's constructor. One timestep is one walking step of one robot.

A run directory holds ``model.zip``, ``vecnormalize.pkl`` (if normalised),
``replay_buffer.pkl`` (off-policy), ``config.yml`` (everything needed to redo the run),
``best_model.zip`` and ``evaluations.npz`` (EvalCallback) and ``checkpoints/``.
Ctrl-C stops at the next vector step and saves all of it; a second Ctrl-C aborts the step
in flight and still saves. ``--resume CHECKPOINT.zip`` continues the step count
(``num_timesteps``) up to ``--total-timesteps`` in all.

Nothing heavy is imported at module level: stable-baselines3, torch and yaml are imported
by :func:`train`.
"""

from __future__ import annotations

import ast
import pathlib
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

from asym_biped_env.published import PAPER_WALK_STEPS
from training._deps import require_sb3

if TYPE_CHECKING:
    from gymnasium.vector import VectorEnv
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecEnv

__all__ = ["ENV_ID", "ALGOS", "TrainConfig", "TrainResult", "hyperparams_file", "load_hyperparams", "train",
           "HYPERPARAMS_DIR"]

ENV_ID = "AsymBiped-v0"
ALGOS = ("ppo", "sac", "td3", "a2c")
OFF_POLICY = ("sac", "td3")
HYPERPARAMS_DIR = pathlib.Path(__file__).resolve().parent / "hyperparams"
_UNSUPPORTED_ZOO_KEYS = ("env_wrapper", "frame_stack", "callback", "vec_env_wrapper")


@dataclass
class TrainConfig:
    """The settings of one training run (the CLI options)."""

    algo: str = "ppo"
    total_timesteps: int | None = None  # None: the YAML's n_timesteps
    seed: int = 0
    out: str = "runs/ppo"
    n_envs: int | None = None  # None: the YAML's n_envs
    config: str | None = None  # YAML file (zoo format keyed by env id, or a flat mapping)
    env_kwargs: dict = field(default_factory=dict)
    progress: bool | None = None  # None: on when stdout is a terminal
    tensorboard: bool = False
    resume: str | None = None
    eval_freq: int = 10_000  # walking steps between evaluations (0: no EvalCallback)
    n_eval_episodes: int = 16
    checkpoint_freq: int = 20_000  # walking steps between checkpoints (0: none)
    max_episode_steps: int = PAPER_WALK_STEPS
    residual_scale: float | None = None  # rad per action unit: a residual agent (controllers.residual)
    torch_threads: int = 1
    verbose: int = 0


@dataclass
class TrainResult:
    model_path: pathlib.Path
    num_timesteps: int
    interrupted: bool
    wall_time: float
    steps_per_second: float
    out: pathlib.Path


# ------------------------------------------------------------- hyperparameters
def hyperparams_file(algo: str, residual: bool = False) -> pathlib.Path:
    """The shipped zoo file of a method: ``residual_<algo>.yml`` for a residual agent when it
    ships, else ``<algo>.yml``."""
    residual_file = HYPERPARAMS_DIR / f"residual_{algo}.yml"
    return residual_file if residual and residual_file.exists() else HYPERPARAMS_DIR / f"{algo}.yml"


def load_hyperparams(algo: str, config: str | pathlib.Path | None = None, env_id: str = ENV_ID) -> dict:
    """The raw zoo-format hyper-parameters of ``algo`` for ``env_id``."""
    import yaml

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, found {algo!r}")
    path = pathlib.Path(config) if config else hyperparams_file(algo)
    if not path.exists():
        raise ValueError(f"no hyper-parameter file at {path}")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping, found {type(data).__name__}")
    if env_id in data:
        data = data[env_id]
    elif any(isinstance(v, dict) and ("policy" in v or "n_timesteps" in v) for v in data.values()):
        raise ValueError(f"{path} has no {env_id!r} entry (found {sorted(data)})")
    return dict(data or {})


def _schedule(value):
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])

        def linear(progress_remaining: float) -> float:
            return progress_remaining * start

        return linear
    if isinstance(value, str):
        return float(value)
    return value


def _policy_kwargs(value):
    if value is None or isinstance(value, dict):
        return value or {}
    if not isinstance(value, str):
        raise ValueError(f"policy_kwargs must be a dict or a 'dict(...)' string, found {value!r}")
    tree = ast.parse(value, mode="eval").body
    namespace: dict[str, object] = {"dict": dict}
    if "nn." in value:
        import torch.nn as nn

        namespace["nn"] = nn
    # Only a dict(...) call or a dict literal of literals / nn.* names is accepted.
    allowed = (ast.Call, ast.Dict, ast.List, ast.Tuple, ast.Constant, ast.Name, ast.Load, ast.keyword,
               ast.Attribute, ast.UnaryOp, ast.USub)
    for node in ast.walk(tree):
        if not isinstance(node, allowed):
            raise ValueError(f"policy_kwargs {value!r}: unsupported expression {type(node).__name__}")
        if isinstance(node, ast.Name) and node.id not in namespace:
            raise ValueError(f"policy_kwargs {value!r}: unknown name {node.id!r}")
    return eval(compile(ast.Expression(tree), "<policy_kwargs>", "eval"), {"__builtins__": {}}, namespace)


def _normalize_kwargs(value):
    if isinstance(value, str):
        value = ast.literal_eval(value)
    if value is True:
        return {"norm_obs": True, "norm_reward": True}
    if not value:
        return None
    if not isinstance(value, dict):
        raise ValueError(f"normalize must be a bool or a dict of VecNormalize kwargs, found {value!r}")
    return dict(value)


def split_hyperparams(algo: str, hp: dict, n_actions: int = 6) -> tuple[dict, dict]:
    """Zoo hyper-parameters -> (run settings, algorithm kwargs)."""
    hp = dict(hp)
    bad = [k for k in _UNSUPPORTED_ZOO_KEYS if k in hp]
    if bad:
        raise ValueError(f"hyper-parameter keys {bad} are not supported by asym-biped train (use rl_zoo3)")
    run = {"n_timesteps": hp.pop("n_timesteps", None), "policy": hp.pop("policy", "MlpPolicy"),
           "n_envs": hp.pop("n_envs", None), "normalize": _normalize_kwargs(hp.pop("normalize", False))}
    kwargs = {}
    noise_type, noise_std = hp.pop("noise_type", None), hp.pop("noise_std", None)
    if noise_type is not None:
        import numpy as np
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        classes = {"normal": NormalActionNoise, "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise}
        if noise_type not in classes:
            raise ValueError(f"noise_type must be one of {sorted(classes)}, found {noise_type!r}")
        std = float(noise_std if noise_std is not None else 0.1)
        kwargs["action_noise"] = classes[noise_type](np.zeros(n_actions), std * np.ones(n_actions))
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in hp:
            kwargs[key] = _schedule(hp.pop(key))
    if "policy_kwargs" in hp:
        kwargs["policy_kwargs"] = _policy_kwargs(hp.pop("policy_kwargs"))
    for key, value in hp.items():
        number = isinstance(value, str) and re.fullmatch(r"[-+]?\d*\.?\d+(e[-+]?\d+)?", value.strip(), re.I)
        kwargs[key] = float(value) if number else value
    if algo in ("ppo", "a2c") and "train_freq" in kwargs:
        raise ValueError(f"train_freq is not an option of {algo}")
    return run, kwargs


# ---------------------------------------------------------------------- train
def _companion(model_path: pathlib.Path, kind: str) -> pathlib.Path | None:
    """vecnormalize / replay_buffer file next to a model or a CheckpointCallback checkpoint."""
    m = re.fullmatch(r"(.*)_(\d+)_steps", model_path.stem)
    candidates = []
    if m:
        candidates.append(model_path.with_name(f"{m.group(1)}_{kind}_{m.group(2)}_steps.pkl"))
    candidates += [model_path.with_name(f"{kind}.pkl"), model_path.parent.parent / f"{kind}.pkl"]
    return next((c for c in candidates if c.exists()), None)


def software_versions() -> dict:
    import gymnasium
    import numpy
    import stable_baselines3
    import torch

    import asym_biped_env

    return {"python": sys.version.split()[0], "asym_biped": asym_biped_env.__version__,
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "gymnasium": gymnasium.__version__, "numpy": numpy.__version__}


def _started_from(resume: pathlib.Path | None, out: pathlib.Path) -> str | None:
    """The model this run was tuned from: a ``--resume`` outside the run's own directory, or
    what the run's earlier part recorded when it resumes one of its own checkpoints."""
    import yaml

    if resume is None:
        return None
    if out.resolve() not in resume.resolve().parents:
        return str(resume)
    earlier = out / "config.yml"
    return (yaml.safe_load(earlier.read_text()) or {}).get("started_from") if earlier.exists() else None


def _wrapper(cfg: TrainConfig) -> Callable[[VectorEnv], VectorEnv] | None:
    """The native vector env's wrapper of a residual agent, or None."""
    if cfg.residual_scale is None:
        return None
    from controllers.residual import ResidualVectorWrapper

    residual_scale = cfg.residual_scale  # beta = beta_ref(z) + residual_scale * action
    return lambda native: ResidualVectorWrapper(native, residual_scale)


class _Settings(NamedTuple):
    """What a run trains with: the algorithm, its hyper-parameters and the run's size."""

    algo_class: type[BaseAlgorithm]
    config_file: pathlib.Path  # the zoo YAML file the hyper-parameters come from
    hyperparams: dict  # as read from config_file
    run: dict  # split_hyperparams' run settings: n_timesteps, policy, n_envs, normalize
    algo_kwargs: dict  # the algorithm's constructor arguments
    n_envs: int
    total: int  # walking steps to train in all


def _settings(cfg: TrainConfig) -> _Settings:
    """The run's algorithm and hyper-parameters (``cfg.config``, else the shipped file), with
    ``cfg``'s overrides of the number of envs and of timesteps, checked."""
    from stable_baselines3 import A2C, PPO, SAC, TD3

    if cfg.algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, found {cfg.algo!r}")
    classes: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC, "td3": TD3, "a2c": A2C}
    config_file = pathlib.Path(cfg.config) if cfg.config else hyperparams_file(cfg.algo, cfg.residual_scale is not None)
    hp = load_hyperparams(cfg.algo, config_file)
    run, algo_kwargs = split_hyperparams(cfg.algo, hp)
    n_envs = int(cfg.n_envs or run["n_envs"] or 8)
    total = cfg.total_timesteps if cfg.total_timesteps is not None else run["n_timesteps"]
    if total is None or int(total) < 1:
        raise ValueError(f"--total-timesteps must be a positive number, found {total!r}")
    if n_envs < 1:
        raise ValueError(f"--n-envs must be >= 1, found {n_envs}")
    return _Settings(classes[cfg.algo], config_file, hp, run, algo_kwargs, n_envs, int(total))


def _resume_checkpoint(cfg: TrainConfig) -> pathlib.Path | None:
    """``--resume``'s model file (a run directory's model.zip), which must exist; None without it."""
    resume = pathlib.Path(cfg.resume) if cfg.resume else None
    if resume is not None and resume.is_dir():
        resume = resume / "model.zip"
    if resume is not None and not resume.exists():
        raise ValueError(f"--resume: no checkpoint at {resume}")
    return resume


def _model(cfg: TrainConfig, settings: _Settings, venv: VecEnv, resume: pathlib.Path | None, out: pathlib.Path,
           log: Callable[[str], Any]) -> BaseAlgorithm:
    """The model: loaded from ``resume`` (with its replay buffer, off-policy), else new."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    tb = str(out / "tensorboard") if cfg.tensorboard else None
    if resume is None:
        return settings.algo_class(settings.run["policy"], venv, seed=cfg.seed, device="cpu", tensorboard_log=tb,
                                   verbose=cfg.verbose, **settings.algo_kwargs)
    model = settings.algo_class.load(str(resume), env=venv, device="cpu", tensorboard_log=tb)
    if isinstance(model, OffPolicyAlgorithm):
        buf = _companion(resume, "replay_buffer")
        if buf:
            model.load_replay_buffer(str(buf))
    log(f"resumed {resume} at {model.num_timesteps} timesteps")
    return model


def _write_record(cfg: TrainConfig, settings: _Settings, resume: pathlib.Path | None, out: pathlib.Path) -> None:
    """``out/config.yml``: everything needed to redo the run."""
    import yaml

    record = {
        "algo": cfg.algo, "env_id": ENV_ID, "seed": cfg.seed, "total_timesteps": settings.total,
        "n_envs": settings.n_envs, "env_kwargs": dict(cfg.env_kwargs), "max_episode_steps": cfg.max_episode_steps,
        "residual_scale": cfg.residual_scale, "hyperparams_file": str(settings.config_file),
        "hyperparams": settings.hyperparams, "eval_freq": cfg.eval_freq, "n_eval_episodes": cfg.n_eval_episodes,
        "checkpoint_freq": cfg.checkpoint_freq, "resume": str(resume) if resume else None,
        "started_from": _started_from(resume, out),
        "command": " ".join(sys.argv), "versions": software_versions(),
    }
    (out / "config.yml").write_text(yaml.safe_dump(yaml_plain(record), sort_keys=False))


def _stop_and_chain() -> tuple[Any, type]:
    """A callback that stops training once its ``requested`` is set (Ctrl-C), and the CallbackList
    that stops at the first callback that asks to stop (the later ones, e.g. evaluation, do not run)."""
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    class _StopOnRequest(BaseCallback):
        requested = False

        def _on_step(self) -> bool:
            return not self.requested

    class _Chain(CallbackList):
        def _on_step(self) -> bool:
            return all(cb.on_step() for cb in self.callbacks)

    return _StopOnRequest(), _Chain


def _periodic_callbacks(cfg: TrainConfig, settings: _Settings, make: Callable[[int, int], VecEnv],
                        out: pathlib.Path) -> list:
    """The EvalCallback (on its own envs, seeds from ``cfg.seed + 10000``) and the CheckpointCallback,
    each when its frequency is not 0."""
    import numpy as np
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    normalize, n_envs = settings.run["normalize"], settings.n_envs
    cbs: list = []
    if cfg.eval_freq:
        eval_env = make(min(cfg.n_eval_episodes, 16), cfg.seed + 10_000)
        if normalize is not None:
            eval_env = VecNormalize(eval_env, training=False, norm_obs=normalize.get("norm_obs", True),
                                    norm_reward=False)
        eval_cb = EvalCallback(eval_env, n_eval_episodes=cfg.n_eval_episodes, eval_freq=max(cfg.eval_freq // n_envs, 1),
                               best_model_save_path=str(out), log_path=str(out), deterministic=True, verbose=0)
        _restore_evaluations(eval_cb, out / "evaluations.npz", np)
        cbs.append(eval_cb)
    if cfg.checkpoint_freq:
        cbs.append(CheckpointCallback(max(cfg.checkpoint_freq // n_envs, 1), str(out / "checkpoints"), "model",
                                      save_replay_buffer=cfg.algo in OFF_POLICY,
                                      save_vecnormalize=normalize is not None))
    return cbs


def _learn_and_save(model: BaseAlgorithm, venv: VecEnv, cbs: list, stop: Any, chain: type, cfg: TrainConfig,
                    total: int, out: pathlib.Path, log: Callable[[str], Any]) -> TrainResult:
    """Train up to ``total`` timesteps in all; Ctrl-C stops after the step in flight (a second one
    aborts it). The model, VecNormalize statistics and replay buffer are saved either way."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import VecNormalize

    progress = sys.stdout.isatty() if cfg.progress is None else bool(cfg.progress)
    remaining = total - model.num_timesteps
    interrupted = False
    start_steps = model.num_timesteps
    t0 = time.perf_counter()

    def on_sigint(signum: int, frame: Any) -> None:
        nonlocal interrupted
        if stop.requested:  # second Ctrl-C: abort the step in flight
            raise KeyboardInterrupt
        stop.requested = interrupted = True
        print("\nCtrl-C: stopping after this step and saving (Ctrl-C again to abort the step)", file=sys.stderr)

    in_main = threading.current_thread() is threading.main_thread()
    old_handler = signal.signal(signal.SIGINT, on_sigint) if in_main else None
    try:
        if remaining > 0:
            model.learn(remaining, callback=chain(cbs), reset_num_timesteps=False, progress_bar=progress,
                        tb_log_name=cfg.algo)
        else:
            log(f"already at {model.num_timesteps} >= {total} timesteps: nothing to train")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if in_main:
            signal.signal(signal.SIGINT, old_handler)
        wall = time.perf_counter() - t0
        model_path = out / "model.zip"
        model.save(str(model_path))
        if isinstance(venv, VecNormalize):
            venv.save(str(out / "vecnormalize.pkl"))
        if isinstance(model, OffPolicyAlgorithm):
            model.save_replay_buffer(str(out / "replay_buffer.pkl"))
        venv.close()
    done = model.num_timesteps - start_steps
    rate = done / wall if wall > 0 else float("nan")
    log(f"{'interrupted' if interrupted else 'finished'} at {model.num_timesteps} timesteps "
        f"({done} in {wall:.0f} s, {rate:.1f} steps/s); saved {model_path}")
    return TrainResult(model_path, int(model.num_timesteps), interrupted, wall, rate, out)


def train(cfg: TrainConfig, callbacks: Sequence[BaseCallback] = (), log: Callable[[str], Any] = print) -> TrainResult:
    """Train ``cfg.algo`` on AsymBiped-v0 and save the run into ``cfg.out``."""
    require_sb3("asym-biped train")
    import torch
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from asym_biped_env.sb3 import make_vec_env

    settings = _settings(cfg)
    if cfg.torch_threads:
        torch.set_num_threads(int(cfg.torch_threads))
    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs, wrapper, normalize = dict(cfg.env_kwargs), _wrapper(cfg), settings.run["normalize"]

    def make(n: int, seed: int) -> VecEnv:
        return VecMonitor(make_vec_env(n, max_episode_steps=cfg.max_episode_steps, seed=seed, wrapper=wrapper,
                                       **env_kwargs))

    venv: VecEnv = make(settings.n_envs, cfg.seed)
    resume = _resume_checkpoint(cfg)
    if normalize is not None:
        stats = _companion(resume, "vecnormalize") if resume else None
        venv = VecNormalize.load(str(stats), venv) if stats else VecNormalize(venv, **normalize)
        venv.training = True
    model = _model(cfg, settings, venv, resume, out, log)
    _write_record(cfg, settings, resume, out)
    stop, chain = _stop_and_chain()
    # the caller's callbacks (e.g. a wall-clock budget) run before the evaluation
    cbs = [stop, *callbacks, *_periodic_callbacks(cfg, settings, make, out)]
    return _learn_and_save(model, venv, cbs, stop, chain, cfg, settings.total, out, log)


def _restore_evaluations(eval_cb: Any, npz: pathlib.Path, np: Any) -> None:
    """Keep the evaluations of an earlier (resumed) run in evaluations.npz."""
    if not npz.exists():
        return
    d = np.load(npz)
    eval_cb.evaluations_timesteps = list(d["timesteps"])
    eval_cb.evaluations_results = [list(r) for r in d["results"]]
    eval_cb.evaluations_length = [list(r) for r in d["ep_lengths"]]
    if len(eval_cb.evaluations_results):
        eval_cb.best_mean_reward = float(max(np.mean(r) for r in eval_cb.evaluations_results))


def yaml_plain(v):
    """A YAML-safe copy (numbers, strings, lists, dicts)."""
    if isinstance(v, dict):
        return {str(k): yaml_plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [yaml_plain(x) for x in v]
    if isinstance(v, str):
        return str(v)  # also str subclasses such as torch's TorchVersion
    if isinstance(v, bool) or v is None:
        return v
    if isinstance(v, int):
        return int(v)
    if isinstance(v, float):
        return float(v)
    if hasattr(v, "item"):
        return v.item()
    return str(v)


def config_from_args(args) -> TrainConfig:
    from training.evaluation import parse_env_kwargs

    fields = TrainConfig.__dataclass_fields__
    values = {k: getattr(args, k) for k in fields if hasattr(args, k) and k != "env_kwargs"}
    values["env_kwargs"] = parse_env_kwargs(getattr(args, "env_kwargs", None))
    if not values.get("out"):
        values["out"] = f"runs/{values.get('algo', 'ppo')}"
    return TrainConfig(**values)


def asdict_config(cfg: TrainConfig) -> dict:
    return asdict(cfg)

