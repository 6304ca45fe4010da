"""Hyper-parameter search on AsymBiped-v0 with optuna (``asym-biped search``).

Each trial samples zoo hyper-parameters (:data:`SEARCH_SPACES`), trains through the same
:func:`training.train.train` that ``asym-biped train`` runs, and scores the agent with the
evaluation's seeded episodes (:func:`objective_score`): the mean share of the
:data:`OBJECTIVE_STEPS` steps walked, over :data:`OBJECTIVE_EPISODES` episodes at each of
:data:`OBJECTIVE_SCALES` times the paper's perturbation. The objective's seeds start at
:data:`OBJECTIVE_SEED`, away from the evaluation's (0, 1, ...).

The study lives in an optuna storage URL (``sqlite:///search.db`` by default). Several
processes, on one machine or several sharing the database, may run the same study at once:
that is optuna's own distributed mode. A process that dies leaves its trial RUNNING; the
heartbeat marks it failed after :data:`GRACE_PERIOD_S` and the trial is retried once, so a
search resumes by running the same command again. Give each worker its own ``--seed``: TPE's
first random trials repeat in workers that share one. On one machine, workers with
``NUMBA_NUM_THREADS=1`` each use the cores better than one worker with all of them.

``--write`` writes the best trial into a zoo YAML under ``training/hyperparams/`` with a comment
giving the budget and the best objective.
"""

from __future__ import annotations

import json
import pathlib
import time

from asym_biped_env.published import PAPER_WALK_STEPS
from training.train import HYPERPARAMS_DIR, TrainConfig, hyperparams_file, load_hyperparams, train

__all__ = ["SEARCH_SPACES", "OBJECTIVE_SCALES", "OBJECTIVE_EPISODES", "OBJECTIVE_SEED", "OBJECTIVE_STEPS",
           "objective_score", "run_search", "write_best"]

OBJECTIVE_SCALES = (1.0, 3.0, 5.0)  # x the paper's perturbation box
OBJECTIVE_EPISODES = 32  # seeded episodes per scale
OBJECTIVE_SEED = 100_000
OBJECTIVE_STEPS = PAPER_WALK_STEPS
HEARTBEAT_S = 60
GRACE_PERIOD_S = 300
TRAINING_DISTRIBUTION = {"reset_scale_range": (0.1, 10.0)}  # each episode's multiple of the paper's box


def _sample_ppo(trial) -> dict:
    n_steps = trial.suggest_categorical("n_steps", [8, 16, 32])
    arch = trial.suggest_categorical("net_arch", ["64x64", "128x128"])
    log_std = trial.suggest_float("log_std_init", -4.0, 0.0)
    return {"n_envs": 64, "n_steps": n_steps, "batch_size": trial.suggest_categorical("batch_size", [256, 512, 1024]),
            "n_epochs": trial.suggest_categorical("n_epochs", [5, 10]),
            "learning_rate": trial.suggest_float("learning_rate", 1e-4, 2e-3, log=True),
            "gamma": trial.suggest_categorical("gamma", [0.9, 0.95, 0.98, 0.99]),
            "gae_lambda": trial.suggest_categorical("gae_lambda", [0.9, 0.95, 0.98]),
            "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
            "policy_kwargs": _policy(arch, log_std)}


def _sample_sac(trial) -> dict:
    """SAC's exploration is set by its entropy target (its actor learns log_std; SB3 uses
    log_std_init only with gSDE): -6 (SB3's default, -dim A) is a std of about 0.09 per action
    unit before the tanh, -18 about 0.012."""
    arch = trial.suggest_categorical("net_arch", ["64x64", "128x128", "256x256"])
    return {"learning_rate": trial.suggest_float("learning_rate", 1e-4, 2e-3, log=True),
            "batch_size": trial.suggest_categorical("batch_size", [128, 256, 512]),
            "gamma": trial.suggest_categorical("gamma", [0.9, 0.95, 0.98, 0.99]),
            "tau": trial.suggest_categorical("tau", [0.005, 0.01, 0.02]),
            "gradient_steps": trial.suggest_categorical("gradient_steps", [2, 4, 8]),
            "target_entropy": trial.suggest_float("target_entropy", -24.0, -3.0),
            "policy_kwargs": _policy(arch)}


def _policy(arch: str, log_std_init: float | None = None) -> str:
    layers = [int(w) for w in arch.split("x")]
    std = "" if log_std_init is None else f", log_std_init={log_std_init:.3f}"
    return f"dict(net_arch={layers}{std})"


SEARCH_SPACES = {"ppo": _sample_ppo, "sac": _sample_sac}


def _base_hyperparams(algo: str, residual: bool) -> dict:
    """The shipped zoo values a trial starts from (its sampled keys replace them)."""
    return load_hyperparams(algo, hyperparams_file(algo, residual))


def objective_score(run_dir: pathlib.Path | str, episodes: int = OBJECTIVE_EPISODES, seed: int = OBJECTIVE_SEED,
                    scales=OBJECTIVE_SCALES) -> dict:
    """A trained agent's (or, for ``"reference"``, the reference policy's) mean share of the steps
    walked over the scales; per-scale figures too."""
    from training.evaluation import Condition, load_agent, run_condition

    agent = "reference" if run_dir == "reference" else load_agent(run_dir)
    per_scale = {}
    for scale in scales:
        res = run_condition(Condition("basin", "heuristic", float(scale)), {"agent": agent}, episodes, seed,
                            max_steps=OBJECTIVE_STEPS)["agent"]
        per_scale[f"x{scale:g}"] = {"walked": res["mean_steps"] / OBJECTIVE_STEPS, "success": res["success_rate"]}
    score = sum(v["walked"] for v in per_scale.values()) / len(per_scale)
    return {"score": score, "per_scale": per_scale}


def _storage(url: str):
    import warnings

    import optuna
    from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback

    if not url.startswith(("sqlite:", "postgresql", "mysql")):
        raise ValueError(f"--storage must be an optuna RDB URL such as sqlite:///search.db, found {url!r}")
    with warnings.catch_warnings():  # optuna marks its heartbeat experimental; it is what resumes a search
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        storage = RDBStorage(url, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_PERIOD_S,
                             heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=1))
    return storage, optuna


def run_search(algo: str, storage: str, n_trials: int, timesteps: int, out: str | pathlib.Path,
               residual_scale: float | None = None, study_name: str | None = None, seed: int = 0,
               objective_episodes: int = OBJECTIVE_EPISODES, log=print):
    """Run ``n_trials`` more trials of the study (created on first use); the study."""
    if algo not in SEARCH_SPACES:
        raise ValueError(f"algo must be one of {sorted(SEARCH_SPACES)}, found {algo!r}")
    if n_trials < 1 or timesteps < 1:
        raise ValueError(f"n_trials and timesteps must be positive, found {n_trials} and {timesteps}")
    rdb, optuna = _storage(storage)
    residual = residual_scale is not None
    name = study_name or (f"residual_{algo}" if residual else algo)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=5)
    study = optuna.create_study(study_name=name, storage=rdb, direction="maximize", sampler=sampler,
                                load_if_exists=True)
    base = _base_hyperparams(algo, residual)
    if "reference_score" not in study.user_attrs:
        study.set_user_attr("reference_score", objective_score("reference", objective_episodes))
    study.set_user_attr("algo", algo)
    study.set_user_attr("residual", residual)
    study.set_user_attr("budget", {"timesteps_per_trial": timesteps, "objective_scales": list(OBJECTIVE_SCALES),
                                   "objective_episodes": objective_episodes, "residual_scale": residual_scale,
                                   "training_env_kwargs": {k: list(v) for k, v in TRAINING_DISTRIBUTION.items()}})
    out = pathlib.Path(out)

    def objective(trial) -> float:
        import yaml

        hp = {**base, **SEARCH_SPACES[algo](trial), "n_timesteps": timesteps}
        run_dir = out / name / f"trial_{trial.number:03d}"
        run_dir.mkdir(parents=True, exist_ok=True)
        config = run_dir / "hyperparams.yml"
        config.write_text(yaml.safe_dump({"AsymBiped-v0": hp}, sort_keys=False))
        t0 = time.perf_counter()
        result = train(TrainConfig(algo=algo, total_timesteps=timesteps, seed=seed + trial.number, out=str(run_dir),
                                   config=str(config), env_kwargs=dict(TRAINING_DISTRIBUTION), progress=False,
                                   eval_freq=0, checkpoint_freq=0, residual_scale=residual_scale),
                       log=lambda *_: None)
        figures = objective_score(run_dir, objective_episodes)
        figures.update(wall_s=time.perf_counter() - t0, steps_per_s=result.steps_per_second)
        (run_dir / "objective.json").write_text(json.dumps(figures, indent=1))
        trial.set_user_attr("figures", figures)
        trial.set_user_attr("hyperparams", hp)
        log(f"{name} trial {trial.number}: objective {figures['score']:.3f} {figures['per_scale']} "
            f"({figures['wall_s']:.0f} s, {result.steps_per_second:.0f} steps/s)")
        return figures["score"]

    study.optimize(objective, n_trials=n_trials)
    return study


def write_best(study, path: str | pathlib.Path | None = None, n_timesteps: int | None = None) -> pathlib.Path:
    """The best trial's hyper-parameters as a zoo file (default: the method's shipped file), with
    the search's budget and best objective as a comment; ``n_timesteps`` sets the file's
    training length (default: the shipped file's, not the trials')."""
    import optuna
    import yaml

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        raise ValueError(f"study {study.study_name!r} has no complete trial")
    best = study.best_trial
    algo, residual = study.user_attrs["algo"], study.user_attrs["residual"]
    path = pathlib.Path(path) if path else HYPERPARAMS_DIR / (f"residual_{algo}.yml" if residual else f"{algo}.yml")
    hp = _trial_hyperparams(study, best)
    if n_timesteps is None:
        n_timesteps = _base_hyperparams(algo, residual).get("n_timesteps", hp["n_timesteps"])
    hp["n_timesteps"] = float(n_timesteps)
    budget = study.user_attrs.get("budget", {})
    reference = study.user_attrs.get("reference_score") or {}
    command = f"asym-biped search --algo {algo}"
    if residual:
        command += f" --residual-scale {budget['residual_scale']:g}"
    header = (f"# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.\n"
              f"# Found by `{command}` (optuna TPE, study {study.study_name!r}): "
              f"{len(done)} complete trials of {budget.get('timesteps_per_trial')} walking steps each, trained with "
              f"{budget.get('training_env_kwargs')}.\n"
              f"# Objective: mean share of {OBJECTIVE_STEPS} steps walked over {budget.get('objective_episodes')} "
              f"seeded episodes at each of {list(OBJECTIVE_SCALES)} x the paper's perturbation. Best: {best.value:.3f} "
              f"(trial {best.number}; {best.user_attrs.get('figures', {}).get('per_scale')}).\n"
              f"# The reference policy scores {reference.get('score', float('nan')):.3f} on the same episodes "
              f"({reference.get('per_scale')}).\n")
    path.write_text(header + yaml.safe_dump({"AsymBiped-v0": hp}, sort_keys=False))
    return path


def _trial_hyperparams(study, trial) -> dict:
    """The zoo hyper-parameters a trial trained with: as recorded, or (for trials recorded
    without them) its sampled values over the shipped file."""
    import optuna

    if "hyperparams" in trial.user_attrs:
        return dict(trial.user_attrs["hyperparams"])
    fixed = optuna.trial.FixedTrial(trial.params)
    algo, residual = study.user_attrs["algo"], study.user_attrs["residual"]
    base = _base_hyperparams(algo, residual)
    return {**base, **SEARCH_SPACES[algo](fixed)}
