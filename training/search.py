"""Hyper-parameter search on AsymBiped-v0 with optuna (``asym-biped search``).

Each trial samples zoo hyper-parameters (:data:`SEARCH_SPACES`), trains through the same
:func:`training.train.train` that ``asym-biped train`` runs, and scores the agent with the
evaluation's seeded episodes (:func:`objective_score`): the mean share of the
:data:`OBJECTIVE_STEPS` steps walked, over :data:`OBJECTIVE_EPISODES` episodes at each of
:data:`OBJECTIVE_SCALES` times the paper's perturbation. The objective's seeds start at
:data:`OBJECTIVE_SEED`, away from the evaluation's (0, 1, ...).

The study lives in an optuna storage URL (``sqlite:///search.db`` by default; a
``postgresql://`` URL needs the ``postgres`` extra's driver). Several processes, on one machine
or several sharing the database, may run the same study at once: that is optuna's own
distributed mode. ``asym-biped search --create`` (:func:`open_study`) creates the database's
tables and the study once, before the workers start; a worker that finds neither creates them
itself, retrying while another worker does the same (optuna's schema-creation race, its issue
#1092), so workers started together on a fresh database all run. A process that dies leaves its
trial RUNNING; the heartbeat marks it failed after :data:`GRACE_PERIOD_S` and the trial is
retried once, so a search resumes by running the same command again. Give each worker its own
``--seed``: TPE's first random trials repeat in workers that share one. On one machine, workers
with ``NUMBA_NUM_THREADS=1`` each use the cores better than one worker with all of them.

``--write PATH`` writes the best trial into a zoo YAML file with a comment giving the budget and
the best objective (:func:`write_best`). It refuses to replace a file that records a better best
objective (such as a shipped ``training/hyperparams/<algo>.yml``) unless forced.
"""

from __future__ import annotations

import json
import pathlib
import random
import re
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

from asym_biped_env.published import PAPER_WALK_STEPS
from training._deps import MissingExtraError
from training.train import HYPERPARAMS_DIR, TrainConfig, hyperparams_file, load_hyperparams, train

if TYPE_CHECKING:
    from optuna import Study
    from optuna.storages import RDBStorage

__all__ = ["SEARCH_SPACES", "OBJECTIVE_SCALES", "OBJECTIVE_EPISODES", "OBJECTIVE_SEED", "OBJECTIVE_STEPS",
           "STORAGE_ATTEMPTS", "objective_score", "open_study", "run_search", "recorded_best", "write_best",
           "write_best_described", "is_shipped"]

_T = TypeVar("_T")

OBJECTIVE_SCALES = (1.0, 3.0, 5.0)  # x the paper's perturbation box
OBJECTIVE_EPISODES = 32  # seeded episodes per scale
OBJECTIVE_SEED = 100_000
OBJECTIVE_STEPS = PAPER_WALK_STEPS
HEARTBEAT_S = 60
GRACE_PERIOD_S = 300
STORAGE_ATTEMPTS = 8  # tries at opening a storage whose tables or study another worker is creating
SQLITE_BUSY_TIMEOUT_S = 60  # a worker waits this long for another's write to a shared sqlite file
# URL dialect -> (its driver modules, their pip packages, the extra that installs them); SQLAlchemy 2.1 opens
# postgresql:// with psycopg (3), SQLAlchemy 2.0 with psycopg2
DATABASE_DRIVERS = {"postgresql": (("psycopg", "psycopg2"), "psycopg[binary] and psycopg2-binary", "postgres")}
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


def _storage(url: str) -> RDBStorage:
    """The optuna storage at ``url``, its tables created if missing (with retry: see
    :func:`_retrying`); a missing database driver raises MissingExtraError naming it."""
    import warnings

    import optuna
    from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback

    if not url.startswith(("sqlite:", "postgresql", "mysql")):
        raise ValueError(f"--storage must be an optuna RDB URL such as sqlite:///search.db, found {url!r}")
    engine_kwargs = {"connect_args": {"timeout": SQLITE_BUSY_TIMEOUT_S}} if url.startswith("sqlite:") else {}

    def open_storage() -> RDBStorage:
        with warnings.catch_warnings():  # optuna marks its heartbeat experimental; it is what resumes a search
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return RDBStorage(url, engine_kwargs=engine_kwargs, heartbeat_interval=HEARTBEAT_S,
                              grace_period=GRACE_PERIOD_S,
                              heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=1))

    try:
        return _retrying(open_storage, url)
    except ImportError as exc:  # optuna's "Failed to import DB access module", from sqlalchemy's dialect
        raise _missing_driver(url, exc) from exc


def _missing_driver(url: str, exc: ImportError) -> MissingExtraError:
    dialect = url.split(":", 1)[0].partition("+")[0]
    module = getattr(exc.__cause__, "name", None) or "its driver"
    if dialect in DATABASE_DRIVERS and module in DATABASE_DRIVERS[dialect][0]:
        _, packages, extra = DATABASE_DRIVERS[dialect]
        return MissingExtraError(f"a {dialect}:// storage needs a database driver (module {module} is missing): "
                                 f"install {packages} with the '{extra}' extra: `pip install \"asym-biped[{extra}]\"`")
    return MissingExtraError(f"the storage {_display_url(url)} needs a database driver that is not installed "
                             f"(module {module} is missing): install it with pip")


def _display_url(url: str) -> str:
    """``url`` with its password hidden."""
    from sqlalchemy.engine import make_url

    try:
        return repr(make_url(url).render_as_string(hide_password=True))
    except Exception:  # noqa: BLE001 -- a URL sqlalchemy cannot parse is shown as the user typed it
        return repr(url)


def _retrying(action: Callable[[], _T], url: str) -> _T:
    """``action()``, tried again after a short random pause while it fails as optuna's
    storage does when several workers create one database's tables or study at once (optuna
    issue #1092: sqlite's "table ... already exists", PostgreSQL's duplicate-key IntegrityError,
    a locked database); after :data:`STORAGE_ATTEMPTS` failures, a ValueError naming the URL."""
    import sqlalchemy.exc
    from optuna.exceptions import StorageInternalError

    race = (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.OperationalError, sqlalchemy.exc.ProgrammingError,
            StorageInternalError)
    for attempt in range(1, STORAGE_ATTEMPTS + 1):
        try:
            return action()
        except race as exc:
            if attempt == STORAGE_ATTEMPTS:
                reason = str(exc.__cause__ or exc).strip().splitlines()[0]
                raise ValueError(f"could not open the optuna storage {_display_url(url)} in {attempt} attempts: "
                                 f"{reason}") from exc
            time.sleep(random.uniform(0.05, 0.25) * attempt)  # jitter: the workers' next tries do not collide
    raise AssertionError("unreachable")


def open_study(algo: str, storage: str, residual_scale: float | None = None, study_name: str | None = None,
               seed: int = 0, objective_episodes: int = OBJECTIVE_EPISODES) -> Study:
    """The search's study in ``storage``: its tables and the study are created when missing
    (``asym-biped search --create`` runs this alone, once, before several workers start), and
    the reference policy's objective is recorded once.

    Parameters: ``algo`` (a key of :data:`SEARCH_SPACES`), ``storage`` (an optuna RDB URL),
    ``residual_scale`` (a residual agent's scale, or None), ``study_name`` (default ``algo`` or
    ``residual_<algo>``), ``seed`` (the TPE sampler's), ``objective_episodes`` (per scale).
    Returns the optuna study.
    """
    import optuna

    if algo not in SEARCH_SPACES:
        raise ValueError(f"algo must be one of {sorted(SEARCH_SPACES)}, found {algo!r}")
    rdb = _storage(storage)
    residual = residual_scale is not None
    name = study_name or (f"residual_{algo}" if residual else algo)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=5)
    study = _retrying(lambda: optuna.create_study(study_name=name, storage=rdb, direction="maximize", sampler=sampler,
                                                  load_if_exists=True), storage)
    if "reference_score" not in study.user_attrs:
        study.set_user_attr("reference_score", objective_score("reference", objective_episodes))
    study.set_user_attr("algo", algo)
    study.set_user_attr("residual", residual)
    return study


def run_search(algo: str, storage: str, n_trials: int, timesteps: int, out: str | pathlib.Path,
               residual_scale: float | None = None, study_name: str | None = None, seed: int = 0,
               objective_episodes: int = OBJECTIVE_EPISODES, log: Callable[[str], Any] = print) -> Study:
    """Run ``n_trials`` more trials of the study (created on first use: :func:`open_study`); the study."""
    if algo not in SEARCH_SPACES:
        raise ValueError(f"algo must be one of {sorted(SEARCH_SPACES)}, found {algo!r}")
    if n_trials < 1 or timesteps < 1:
        raise ValueError(f"n_trials and timesteps must be positive, found {n_trials} and {timesteps}")
    study = open_study(algo, storage, residual_scale, study_name, seed, objective_episodes)
    study.set_user_attr("budget", {"timesteps_per_trial": timesteps, "objective_scales": list(OBJECTIVE_SCALES),
                                   "objective_episodes": objective_episodes, "residual_scale": residual_scale,
                                   "training_env_kwargs": {k: list(v) for k, v in TRAINING_DISTRIBUTION.items()}})
    study.optimize(_objective(study, algo, timesteps, pathlib.Path(out), residual_scale, seed, objective_episodes,
                              log), n_trials=n_trials)
    return study


def _objective(study: Study, algo: str, timesteps: int, out: pathlib.Path, residual_scale: float | None, seed: int,
               objective_episodes: int, log: Callable[[str], Any]) -> Callable[[Any], float]:
    """The function optuna maximises: train one trial's agent into ``out/<study>/trial_NNN``
    and score it."""
    base = _base_hyperparams(algo, residual_scale is not None)
    name = study.study_name

    def objective(trial: Any) -> float:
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

    return objective


def recorded_best(path: str | pathlib.Path) -> float | None:
    """The best objective a zoo file's header records (as :func:`write_best` writes it), or
    None when the file does not exist or records none."""
    path = pathlib.Path(path)
    if not path.is_file():
        return None
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        found = _RECORDED_BEST.search(line)
        if found:
            return float(found.group(1))
    return None


_RECORDED_BEST = re.compile(r"\bBest: (-?\d+(?:\.\d+)?)\b")


def write_best(study: Study, path: str | pathlib.Path, n_timesteps: int | None = None,
               force: bool = False) -> pathlib.Path:
    """Write the best trial's hyper-parameters as a zoo file at ``path``, with the search's
    budget and best objective as a comment.

    Parameters: ``n_timesteps`` sets the file's training length (default: the method's shipped
    file's, not the trials'); ``force`` replaces a file that records a better best objective,
    which is refused otherwise (a ValueError), so that a short search does not silently replace
    a shipped ``training/hyperparams`` file. Returns ``path``.
    """
    import optuna
    import yaml

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        raise ValueError(f"study {study.study_name!r} has no complete trial")
    path = pathlib.Path(path)
    previous = recorded_best(path)
    if previous is not None and round(study.best_value, 3) < previous and not force:
        raise ValueError(f"{path} records a best objective of {previous:.3f}, better than this study's "
                         f"{study.best_value:.3f} ({len(done)} complete trials): not replaced (the study keeps "
                         f"its trials; write to another file, or replace it with --force, force=True in Python)")
    algo, residual = study.user_attrs["algo"], study.user_attrs["residual"]
    hp = _trial_hyperparams(study, study.best_trial)
    if n_timesteps is None:
        n_timesteps = _base_hyperparams(algo, residual).get("n_timesteps", hp["n_timesteps"])
    hp["n_timesteps"] = float(n_timesteps)
    path.write_text(_zoo_header(study, len(done)) + yaml.safe_dump({"AsymBiped-v0": hp}, sort_keys=False))
    return path


def write_best_described(study: Study, path: str | pathlib.Path, force: bool = False) -> str:
    """:func:`write_best` to ``path``, and a line saying what was written and what it replaced
    (``asym-biped search --write PATH`` prints it)."""
    path = pathlib.Path(path)
    previous, existed = recorded_best(path), path.exists()
    write_best(study, path, force=force)
    line = f"wrote {path}: trial {study.best_trial.number}'s hyper-parameters, objective {study.best_value:.3f}"
    if existed:
        what = "the shipped hyper-parameter file" if is_shipped(path) else "a file"
        recorded = f"best {previous:.3f}" if previous is not None else "no best objective"
        line += f", replacing {what} that recorded {recorded}"
    return line


def is_shipped(path: str | pathlib.Path) -> bool:
    """Whether ``path`` is one of the package's ``training/hyperparams`` files."""
    return pathlib.Path(path).resolve().parent == HYPERPARAMS_DIR.resolve()


def _zoo_header(study: Study, n_complete: int) -> str:
    """The comment lines of a written zoo file: the command, the budget and the best objective."""
    best = study.best_trial
    algo, residual = study.user_attrs["algo"], study.user_attrs["residual"]
    budget = study.user_attrs.get("budget", {})
    reference = study.user_attrs.get("reference_score") or {}
    command = f"asym-biped search --algo {algo}"
    if residual:
        command += f" --residual-scale {budget['residual_scale']:g}"
    return (f"# rl-baselines3-zoo format, keyed by env id. One timestep is one walking step.\n"
            f"# Found by `{command}` (optuna TPE, study {study.study_name!r}): "
            f"{n_complete} complete trials of {budget.get('timesteps_per_trial')} walking steps each, trained with "
            f"{budget.get('training_env_kwargs')}.\n"
            f"# Objective: mean share of {OBJECTIVE_STEPS} steps walked over {budget.get('objective_episodes')} "
            f"seeded episodes at each of {list(OBJECTIVE_SCALES)} x the paper's perturbation. Best: {best.value:.3f} "
            f"(trial {best.number}; {best.user_attrs.get('figures', {}).get('per_scale')}).\n"
            f"# The reference policy scores {reference.get('score', float('nan')):.3f} on the same episodes "
            f"({reference.get('per_scale')}).\n")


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
