"""The RL pipeline: PPO, SAC, residual PPO, SAC on mismatched robots and a distilled student against the reference.

    python experiments/rl_pipeline.py [--out runs/rl] [--jobs 2] [--episodes 50] [--stage all]
                                      [--steps-scale 1.0] [--suite full]

Stages (``--stage``, default ``all`` runs them in order):

1. ``train``: every (method, seed) of :data:`METHODS` through ``asym-biped train`` in a fresh
   process (the users' code path), with the shipped hyper-parameters
   (``training/hyperparams/<algo>.yml``, ``residual_<algo>.yml``) and each episode's
   perturbation drawn log-uniform in 0.1-10x the paper's box; ``sac-mismatch`` also draws each
   episode's robot among the gait's own and four of the evaluation's mismatches
   (:data:`MISMATCH_TRAINING`); the ``-tuned`` methods continue another method's runs, each
   seed from the same seed's final model (``Method.start_from``); two specialists train on one
   mismatched robot each, as teachers only (not evaluated); ``sac-mismatch-h2-impact-distilled``
   learns from the same seed's teachers through ``asym-biped distill`` (``Method.distill``:
   DAgger into one policy with history, :mod:`training.distill`). A run that finished is
   skipped; one that stopped resumes from its last checkpoint (a distillation from its last
   iteration), so the command resumes as a whole. A run starts once the runs it needs have finished.
   ``--jobs 2`` trains two runs at once, each with one numba thread.
2. ``curves``: success rate (episodes that walk all 50 steps) and return of the runs'
   EvalCallback evaluations against walking steps, mean and std over seeds:
   ``docs/figures/learning_curves.png``.
3. ``ship``: the best seed of each method of :data:`SHIPPED` (by the search objective of
   :func:`training.search.objective_score`, on seeds the evaluation does not use) is copied
   into ``training/agents/<method>/`` (model, VecNormalize statistics, config).
4. ``evaluate``: ``asym-biped evaluate --suite full`` with every seed of every method on the same
   seeded episodes, with rliable's aggregates; the results in ``docs/results/rl/``.

The budget is printed at the start; ``--steps-scale`` multiplies every run's walking steps
(for a quick look on a laptop).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from typing import IO, NamedTuple

import numpy as np

from asym_biped_env.published import PAPER_WALK_STEPS
from controllers.residual import DEFAULT_RESIDUAL_SCALE
from training.agents import SHIPPED  # the methods whose best seed ships as package data
from training.robots import GAIT_ROBOT, HEAVIER_TORSO, LIGHTER_TORSO, LONGER_LEGS, SHORTER_LEGS, robot_fields
from training.search import TRAINING_DISTRIBUTION

ROOT = pathlib.Path(__file__).resolve().parents[1]
EVAL_FREQ = 20_000  # walking steps between the runs' evaluations
EVAL_EPISODES = 32
CHECKPOINT_FREQ = 50_000
# The robots that sac-mismatch trains against, each episode one: the gait's own and the
# evaluation's mismatches but the swapped legs, where no beta in the action box walks the first
# step (experiments/mismatch_reach.py).
MISMATCH_TRAINING = (HEAVIER_TORSO, LIGHTER_TORSO, LONGER_LEGS, SHORTER_LEGS)


def mismatch_plants(names: Iterable[str] = MISMATCH_TRAINING) -> list[dict]:
    """plant_params for training: ``{}`` (the gait's robot), then each mismatch's changed fields."""
    return [robot_fields(name) for name in (GAIT_ROBOT, *names)]


class Distillation(NamedTuple):
    """A method trained by ``asym-biped distill`` (training.distill) instead of ``asym-biped train``."""

    teachers: dict[str, str]  # robot name -> the method whose run of the same seed teaches it
    iterations: int  # DAgger iterations
    episodes: int  # per iteration, over all robots
    options: tuple[str, ...] = ()  # more `asym-biped distill` arguments


class Method(NamedTuple):
    algo: str
    residual: float | None  # the residual scale in rad, or None for a plain agent
    seeds: tuple[int, ...]
    steps: int  # walking steps per seed (beyond those of start_from's run); 0 for a distilled method
    env_kwargs: dict  # beyond the training distribution
    start_from: str | None = None  # a method whose run of the same seed this one continues
    distill: Distillation | None = None
    train_options: tuple[str, ...] = ()  # more `asym-biped train` arguments
    evaluated: bool = True  # False for a teacher only


METHODS = {
    "ppo": Method("ppo", None, (0, 1, 2), 1_000_000, {}),
    "sac": Method("sac", None, (0, 1), 200_000, {}),
    "residual-ppo": Method("ppo", DEFAULT_RESIDUAL_SCALE, (0, 1, 2), 500_000, {}),
    "sac-mismatch": Method("sac", None, (0, 1), 200_000, {"plant_params": mismatch_plants()}),
    # The same with the last two steps' deviations and actions in the observation, from which a
    # policy can tell the robots apart.
    "sac-mismatch-h2": Method("sac", None, (0, 1), 200_000, {"plant_params": mismatch_plants(), "history_steps": 2}),
    # SAC's runs continued on the robots of sac-mismatch, with the gait's own robot in a third of
    # the episodes (its replay buffer too): it keeps what SAC learnt on the gait's robot.
    "sac-mismatch-tuned": Method("sac", None, (0, 1), 200_000, {"plant_params": [{}, *mismatch_plants()]},
                                 start_from="sac"),
    # sac-mismatch-h2's runs continued with the gait's own robot in three of seven episodes.
    "sac-mismatch-h2-tuned": Method("sac", None, (0, 1), 400_000,
                                    {"plant_params": [{}, {}, *mismatch_plants()], "history_steps": 2},
                                    start_from="sac-mismatch-h2"),
    # Specialists: SAC on one mismatched robot each, from perturbations of 0.1-1x (teachers of
    # sac-mismatch-h2-impact-distilled).
    "sac-lighter-torso": Method("sac", None, (0, 1), 100_000,
                                {"plant_params": robot_fields(LIGHTER_TORSO), "reset_scale_range": (0.1, 1.0)},
                                evaluated=False),
    "sac-shorter-legs": Method("sac", None, (0, 1), 100_000,
                               {"plant_params": robot_fields(SHORTER_LEGS), "reset_scale_range": (0.1, 1.0)},
                               evaluated=False),
    # One SAC policy with the last two steps and the impact's joint rates in its observation
    # (observe_impact), distilled by DAgger from the teachers of the gait's robot (half the episodes)
    # and of the two mismatches. The impact's rates tell the robots apart from the first step on, so
    # each robot's own teacher labels every step of it, the first included (SAC for the gait's
    # robot, at every perturbation).
    "sac-mismatch-h2-impact-distilled": Method(
        "sac", None, (0, 1), 0, {"observe_impact": True},
        distill=Distillation({GAIT_ROBOT: "sac", LIGHTER_TORSO: "sac-lighter-torso",
                              SHORTER_LEGS: "sac-shorter-legs"}, 12, 512,
                             ("--history-steps", "2", "--weight", f"{GAIT_ROBOT}=2"))),
}
STAGES = ("train", "curves", "ship", "evaluate")


def _hyperparams(algo: str, residual: float | None) -> pathlib.Path:
    from training.train import hyperparams_file

    return hyperparams_file(algo, residual is not None)


def run_dir(out: pathlib.Path, method: str, seed: int) -> pathlib.Path:
    return out / method / f"seed{seed}"


def _steps(method: str, scale: float) -> int:
    """The method's own walking steps per seed (none for a distilled method: it trains on its
    teachers' labels)."""
    return 0 if METHODS[method].distill else max(1, round(METHODS[method].steps * scale))


def _total_steps(method: str, scale: float) -> int:
    """Walking steps per seed counting those of the run it continues (``start_from``)."""
    start = METHODS[method].start_from
    return _steps(method, scale) + (_total_steps(start, scale) if start else 0)


def _start_checkpoint(out: pathlib.Path, method: str, seed: int) -> list[str]:
    """``--resume`` of the run's last checkpoint, else of the finished run it continues."""
    directory = run_dir(out, method, seed)
    checkpoints = sorted((directory / "checkpoints").glob("model_*_steps.zip"),
                         key=lambda p: int(p.stem.split("_")[1]))
    if checkpoints:
        return ["--resume", str(checkpoints[-1])]
    start = METHODS[method].start_from
    if start is None:
        return []
    source = run_dir(out, start, seed)
    if not (source / "done.json").exists():
        raise SystemExit(f"{method} seed {seed} continues {start} seed {seed}, which has not finished ({source})")
    return ["--resume", str(source / "model.zip")]


def _distill_budget(method: str, scale: float) -> tuple[int, int]:
    """(DAgger iterations, episodes per iteration) of a distilled method, scaled."""
    spec = METHODS[method].distill
    assert spec is not None
    return max(2, round(spec.iterations * scale)), max(6, round(spec.episodes * scale))


def _finished_run(out: pathlib.Path, method: str, seed: int, needed_by: str) -> str:
    """``algo:run directory`` of a finished run that another method's run of the same seed needs."""
    source = run_dir(out, method, seed)
    if not (source / "done.json").exists():
        raise SystemExit(f"{needed_by} seed {seed} needs {method} seed {seed}, which has not finished ({source})")
    return f"{METHODS[method].algo}:{source}"


def _distill_command(out: pathlib.Path, method: str, seed: int, scale: float, env_kwargs: list[str]) -> list[str]:
    spec = METHODS[method].distill
    assert spec is not None
    teachers = [f"{robot}={_finished_run(out, teacher, seed, method)}" for robot, teacher in spec.teachers.items()]
    iterations, episodes = _distill_budget(method, scale)
    return [sys.executable, "-m", "asym_biped_env", "distill", "--teacher", *teachers,
            "--out", str(run_dir(out, method, seed)), "--seed", str(seed), "--iterations", str(iterations),
            "--episodes", str(episodes), "--eval-episodes", str(max(2, round(64 * min(scale, 1.0)))),
            *spec.options, "--env-kwargs", *env_kwargs]


def _train_command(out: pathlib.Path, method: str, seed: int, scale: float) -> list[str]:
    spec = METHODS[method]
    steps = _total_steps(method, scale)
    directory = run_dir(out, method, seed)
    # the search's training distribution, and the method's own kwargs (which may override it)
    env_kwargs = [f"{key}={value!r}" for key, value in {**TRAINING_DISTRIBUTION, **spec.env_kwargs}.items()]
    if spec.distill is not None:
        return _distill_command(out, method, seed, scale, env_kwargs)
    command = [sys.executable, "-m", "asym_biped_env", "train", "--algo", spec.algo, "--seed", str(seed),
               "--out", str(directory), "--total-timesteps", str(steps),
               "--config", str(_hyperparams(spec.algo, spec.residual)),
               "--eval-freq", str(EVAL_FREQ), "--n-eval-episodes", str(EVAL_EPISODES),
               "--checkpoint-freq", str(CHECKPOINT_FREQ), "--no-progress", "--env-kwargs", *env_kwargs]
    if spec.residual is not None:
        command += ["--residual-scale", str(spec.residual)]
    return command + list(spec.train_options) + _start_checkpoint(out, method, seed)


def _budget(method: str, scale: float) -> str:
    spec = METHODS[method]
    seeds = f"{method} {len(spec.seeds)} seeds x "
    if spec.distill:
        iterations, episodes = _distill_budget(method, scale)
        teachers = ", ".join(f"{teacher} on {robot}" for robot, teacher in spec.distill.teachers.items())
        return seeds + f"{iterations} DAgger iterations of {episodes} episodes (teachers: {teachers})"
    return seeds + f"{_steps(method, scale):.2g} walking steps" + (
        f" (continuing {spec.start_from})" if spec.start_from else "")


def _needs(method: str) -> set[str]:
    """The methods whose run of the same seed this method's run needs first."""
    spec = METHODS[method]
    needed = {spec.start_from} if spec.start_from is not None else set()
    if spec.distill is not None:
        needed |= set(spec.distill.teachers.values())
    return needed


def _next_ready(out: pathlib.Path, pending: list[tuple[str, int]], running: list) -> tuple[str, int] | None:
    """The first pending run whose needed runs have finished (None if none is ready yet)."""
    for method, seed in pending:
        if all((run_dir(out, m, seed) / "done.json").exists() for m in _needs(method)):
            pending.remove((method, seed))
            return method, seed
    if not running:  # nothing will finish: a needed run is neither done nor pending
        method, seed = pending[0]
        missing = sorted(m for m in _needs(method) if not (run_dir(out, m, seed) / "done.json").exists())
        raise SystemExit(f"{method} seed {seed} needs {missing} seed {seed} first: add them to --methods")
    return None


def stage_train(out: pathlib.Path, jobs: int, methods: Sequence[str], scale: float) -> None:
    pending = [(m, s) for m in methods for s in METHODS[m].seeds if not (run_dir(out, m, s) / "done.json").exists()]
    running: list[tuple[subprocess.Popen, IO[str], str, int, float]] = []
    env = {**os.environ, "NUMBA_NUM_THREADS": "1"} if jobs > 1 else dict(os.environ)
    while pending or running:
        while pending and len(running) < jobs:
            ready = _next_ready(out, pending, running)
            if ready is None:
                break
            method, seed = ready
            directory = run_dir(out, method, seed)
            directory.mkdir(parents=True, exist_ok=True)
            log: IO[str] = open(directory / "train.log", "a")  # noqa: SIM115 - closed when the run ends
            command = _train_command(out, method, seed, scale)
            print(f"start {method} seed {seed}: {' '.join(command[1:])}", flush=True)
            running.append((subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env), log, method,
                            seed, time.perf_counter()))
        time.sleep(5)
        for item in list(running):
            proc, log, method, seed, t0 = item
            if proc.poll() is None:
                continue
            running.remove(item)
            log.close()
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise SystemExit(f"{method} seed {seed} failed (exit {proc.returncode}); see its train.log")
            record = {"wall_s": wall, "timesteps": _steps(method, scale),
                      "total_timesteps": _total_steps(method, scale)}
            (run_dir(out, method, seed) / "done.json").write_text(json.dumps(record))
            print(f"done {method} seed {seed} in {wall:.0f} s", flush=True)


def _evaluations(directory: pathlib.Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.load(directory / "evaluations.npz")
    lengths = np.asarray(d["ep_lengths"])
    return np.asarray(d["timesteps"]), (lengths >= PAPER_WALK_STEPS).mean(axis=1), np.asarray(d["results"]).mean(axis=1)


def reference_on_training_distribution(episodes: int = 320, seed: int = 10_000) -> dict:
    """The reference policy's walks from the training (and EvalCallback) distribution."""
    from training.evaluation import Condition, run_condition

    return run_condition(Condition("basin"), {"reference": "reference"}, episodes, seed,
                         dict(TRAINING_DISTRIBUTION))["reference"]


def stage_curves(out: pathlib.Path, methods: Sequence[str], figure: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evaluated = {m: [_evaluations(run_dir(out, m, s)) for s in METHODS[m].seeds
                     if (run_dir(out, m, s) / "evaluations.npz").exists()] for m in methods}
    if not any(evaluated.values()):
        print("no EvalCallback evaluations yet: no learning curves")
        return
    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(11, 3.8))
    for k, (method, runs) in enumerate(evaluated.items()):
        if not runs:
            continue
        n = min(len(r[0]) for r in runs)
        t = runs[0][0][:n]
        for ax, index, scale in ((ax_s, 1, 100.0), (ax_r, 2, 1.0)):
            values = np.stack([r[index][:n] for r in runs]) * scale
            mean, std = values.mean(axis=0), values.std(axis=0)
            robots = METHODS[method].env_kwargs.get("plant_params")
            on = f"; on its {len(robots)} robots" if robots else ""  # the evaluations' robots are its own
            ax.plot(t, mean, color=f"C{k}", label=f"{method} ({len(runs)} seeds{on})")
            ax.fill_between(t, mean - std, mean + std, color=f"C{k}", alpha=0.2)
    ref = reference_on_training_distribution()
    ax_s.axhline(100 * ref["success_rate"], color="k", ls="--", lw=1,
                 label=f"reference ({ref['seeds'][-1] - ref['seeds'][0] + 1} episodes, same distribution)")
    ax_s.axhspan(*(100 * np.array(ref["success_interval"])), color="k", alpha=0.08)
    ax_s.set_ylabel(f"success over {PAPER_WALK_STEPS} steps (%)")
    ax_r.set_ylabel("return")
    for ax in (ax_s, ax_r):
        ax.set_xlabel("walking steps")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"EvalCallback: {EVAL_EPISODES} episodes, perturbation log-uniform 0.1-10x (mean ± std over seeds)")
    fig.tight_layout()
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=120)
    print(f"wrote {figure}")


def stage_ship(out: pathlib.Path, methods: Sequence[str], agents_dir: pathlib.Path) -> None:
    from training.search import objective_score

    for method in (m for m in methods if m in SHIPPED):
        scores = {}
        for seed in METHODS[method].seeds:
            directory = run_dir(out, method, seed)
            if (directory / "done.json").exists():
                scores[seed] = objective_score(directory)
        if not scores:
            continue
        best = max(scores, key=lambda s: scores[s]["score"])
        target = agents_dir / method
        shutil.rmtree(target, ignore_errors=True)
        target.mkdir(parents=True)
        source = run_dir(out, method, best)
        for name in ("model.zip", "vecnormalize.pkl", "config.yml"):
            if (source / name).exists():
                shutil.copy2(source / name, target / name)
        (target / "selection.json").write_text(json.dumps({"best_seed": best, "scores": scores}, indent=1))
        print(f"{method}: shipped seed {best} ({scores[best]['score']:.3f}; "
              f"{ {s: round(v['score'], 3) for s, v in scores.items()} })")


def stage_evaluate(out: pathlib.Path, methods: Sequence[str], episodes: int, results: pathlib.Path, suite: str) -> None:
    agents = [f"{METHODS[m].algo}:{run_dir(out, m, s)}" for m in methods if METHODS[m].evaluated
              for s in METHODS[m].seeds if (run_dir(out, m, s) / "done.json").exists()]
    command = [sys.executable, "-m", "asym_biped_env", "evaluate", "--suite", suite, "--episodes", str(episodes),
               "--out", str(results), "--agent", *agents]
    print(" ".join(command[1:]), flush=True)
    subprocess.run(command, check=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "runs" / "rl"), help="run directories (default runs/rl)")
    parser.add_argument("--jobs", type=int, default=2, help="training runs at once (default 2)")
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes per condition (default 50)")
    parser.add_argument("--methods", nargs="+", choices=tuple(METHODS), default=list(METHODS))
    parser.add_argument("--stage", choices=("all", *STAGES), default="all")
    parser.add_argument("--steps-scale", type=float, default=1.0, help="multiply every run's walking steps")
    parser.add_argument("--suite", choices=("paper", "quick", "full"), default="full", help="evaluation suite")
    parser.add_argument("--agents-dir", default=str(ROOT / "training" / "agents"))
    parser.add_argument("--results", default=str(ROOT / "docs" / "results" / "rl"))
    parser.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "learning_curves.png"))
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    total = sum(len(METHODS[m].seeds) * _steps(m, args.steps_scale) for m in args.methods)
    print("Budget: " + "; ".join(_budget(m, args.steps_scale) for m in args.methods)
          + f"; {total:.2e} walking steps of RL in all, {args.jobs} at once. "
          f"Evaluation: --suite {args.suite}, {args.episodes} episodes per condition.", flush=True)
    stages = STAGES if args.stage == "all" else (args.stage,)
    if "train" in stages:
        stage_train(out, args.jobs, args.methods, args.steps_scale)
    if "curves" in stages:
        stage_curves(out, args.methods, pathlib.Path(args.figure))
    if "ship" in stages:
        stage_ship(out, args.methods, pathlib.Path(args.agents_dir))
    if "evaluate" in stages:
        stage_evaluate(out, args.methods, args.episodes, pathlib.Path(args.results), args.suite)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
