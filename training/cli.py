"""The ``asym-biped`` command line: :func:`main` is the console script.

``asym_biped_env.cli`` registers the model's own subcommands (``demo``, ``gait``); this module
adds those that run a policy or train one (``reproduce``, ``evaluate``, ``animate``, ``train``,
``search``), since only ``training`` may import both ``controllers`` and the plant. Nothing
heavy is imported until a handler runs, and ``evaluate`` without ``--agent`` needs neither
stable-baselines3 nor pyyaml.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from collections.abc import Sequence

from asym_biped_env.cli import add_model_commands
from asym_biped_env.published import PAPER_WALK_STEPS

__all__ = ["add_train_parser", "add_evaluate_parser", "add_search_parser", "add_animate_parser",
           "add_reproduce_parser", "animate", "build_parser", "main"]


def _timesteps(text: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of timesteps, found {text!r}") from None
    if not value >= 1 or value != int(value):
        raise argparse.ArgumentTypeError(f"expected a positive whole number of timesteps, found {text!r}")
    return int(value)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, found {text!r}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, found {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive number, found {text!r}")
    return value


def _non_negative_int(text: str) -> int:
    return 0 if text.strip() == "0" else _timesteps(text)


# ---------------------------------------------------------------------- train
def _reported(command: str, run) -> int:
    """``run()``'s exit status, with a missing extra (status 1) or a bad input (status 2) reported
    as one line on stderr that names the command."""
    try:
        return run()
    except ImportError as exc:  # MissingExtraError is one
        print(f"asym-biped {command}: error: {exc}", file=sys.stderr)
        return 1
    except (ValueError, FileNotFoundError) as exc:
        print(f"asym-biped {command}: error: {exc}", file=sys.stderr)
        return 2


def _cmd_train(args: argparse.Namespace) -> int:
    def run() -> int:
        from training.train import config_from_args, train

        result = train(config_from_args(args))
        return 130 if result.interrupted else 0

    return _reported("train", run)


def add_train_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``asym-biped train``."""
    p = subparsers.add_parser(
        "train", help="train an SB3 agent (PPO, SAC, TD3, A2C) on AsymBiped-v0",
        description="Train a stable-baselines3 agent on AsymBiped-v0 through the native vector env. "
        "Hyper-parameters: training/hyperparams/<algo>.yml (rl-baselines3-zoo format, keyed by env id). "
        "Ctrl-C saves the model before exiting. Needs the train extra: pip install \"asym-biped[train]\".")
    p.add_argument("--algo", choices=("ppo", "sac", "td3", "a2c"), default="ppo", help="algorithm (default ppo)")
    p.add_argument("--total-timesteps", type=_timesteps, default=None,
                   help="walking steps to train in all, counting a resumed checkpoint's (default: the YAML's "
                   "n_timesteps)")
    p.add_argument("--seed", type=int, default=0, help="seed of the agent and the envs (default 0)")
    p.add_argument("--out", default=None, help="run directory (default runs/<algo>)")
    p.add_argument("--n-envs", type=_positive_int, default=None, help="robots batched in the vector env "
                   "(default: the YAML's n_envs)")
    p.add_argument("--config", default=None, help="hyper-parameter YAML file (default training/hyperparams/<algo>.yml)")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="K=V",
                   help="AsymBiped-v0 kwargs, values as Python literals (e.g. outputs=actuated beta_scale=0.3)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar (default: on when stdout is a terminal)")
    p.add_argument("--tensorboard", action="store_true", help="log to <out>/tensorboard")
    p.add_argument("--resume", default=None, metavar="PATH",
                   help="checkpoint .zip (or run directory) to continue from; the step count continues")
    p.add_argument("--eval-freq", type=_non_negative_int, default=10_000,
                   help="walking steps between EvalCallback evaluations, 0 for none (default 10000)")
    p.add_argument("--n-eval-episodes", type=_positive_int, default=16, help="episodes per evaluation (default 16)")
    p.add_argument("--checkpoint-freq", type=_non_negative_int, default=20_000,
                   help="walking steps between checkpoints, 0 for none (default 20000)")
    p.add_argument("--residual-scale", type=_positive_float, default=None, metavar="RAD",
                   help="train a residual agent: beta = beta_ref(z) + RAD * action, beta_ref the reference "
                   "policy (controllers.residual; its DEFAULT_RESIDUAL_SCALE is 0.02)")
    p.add_argument("--verbose", type=int, default=0, help="SB3 verbosity (default 0)")
    p.set_defaults(func=_cmd_train)
    return p


# --------------------------------------------------------------------- search
def _cmd_search(args: argparse.Namespace) -> int:
    def run() -> int:
        from training._deps import require_optuna

        require_optuna()
        from training.search import open_study, run_search, write_best_described

        if args.create:
            study = open_study(args.algo, args.storage, args.residual_scale, args.study_name, args.seed)
            reference = study.user_attrs["reference_score"]["score"]
            print(f"study {study.study_name!r} is ready in {args.storage} ({len(study.trials)} trials so far; the "
                  f"reference policy scores {reference:.3f}): start the workers")
            return 0
        study = run_search(args.algo, args.storage, args.trials, args.timesteps, args.out, args.residual_scale,
                           args.study_name, args.seed)
        best = study.best_trial
        print(f"best of {len(study.trials)} trials: trial {best.number}, objective {best.value:.3f}, {best.params}")
        if args.write:
            print(write_best_described(study, args.write, args.force))
        return 0

    return _reported("search", run)


def add_search_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``asym-biped search``."""
    p = subparsers.add_parser(
        "search", help="optuna hyper-parameter search for PPO or SAC (resumable, distributable)",
        description="Sample hyper-parameters with optuna's TPE, train each trial through asym-biped train's code "
        "path, score it on seeded episodes at 1x, 3x and 5x the paper's perturbation. The study lives in "
        "--storage: run the same command again to resume it, or on several machines sharing the database "
        "to spread it. Before starting several workers on a fresh database, create its tables and the study "
        "once with --create (workers that find none create them too, retrying while another does). Needs the "
        "train extra; a postgresql:// storage also needs the postgres extra (pip install \"asym-biped[postgres]\").")
    p.add_argument("--algo", choices=("ppo", "sac"), default="ppo", help="algorithm (default ppo)")
    p.add_argument("--trials", type=_positive_int, default=10, help="trials this process runs (default 10)")
    p.add_argument("--timesteps", type=_timesteps, default=100_000,
                   help="walking steps each trial trains (default 100000)")
    p.add_argument("--storage", default="sqlite:///search.db", help="optuna storage URL (default sqlite:///search.db)")
    p.add_argument("--study-name", default=None, help="study name (default: the algorithm, residual_<algo> "
                   "with --residual-scale)")
    p.add_argument("--out", default="runs/search", help="directory of the trials' runs (default runs/search)")
    p.add_argument("--residual-scale", type=_positive_float, default=None, metavar="RAD",
                   help="search for a residual agent with this scale (see asym-biped train)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampler; trial k trains with seed + k")
    step = p.add_mutually_exclusive_group()
    step.add_argument("--create", action="store_true",
                      help="only create the storage's tables and the study (recording the reference policy's "
                      "score), then exit: run it once before starting several workers on a fresh database")
    step.add_argument("--write", default=None, metavar="PATH",
                      help="write the best trial to PATH as a zoo YAML file (e.g. training/hyperparams/ppo.yml "
                      "to replace the shipped one); refused if PATH records a better best objective")
    p.add_argument("--force", action="store_true", help="with --write: replace PATH even if it records a better "
                   "best objective")
    p.set_defaults(func=_cmd_search)
    return p


# -------------------------------------------------------------------- distill
def _pairs(items, what: str, convert=str) -> dict:
    """``NAME=VALUE`` items as a dict (a clear error for a malformed one)."""
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise ValueError(f"{what} must be ROBOT=VALUE, found {item!r}")
        try:
            out[name] = convert(value)
        except ValueError:
            raise ValueError(f"{what} {item!r}: {value!r} is not a number") from None
    return out


def _cmd_distill(args: argparse.Namespace) -> int:
    def run() -> int:
        from training.distill import DistillConfig, distill
        from training.evaluation import parse_env_kwargs

        cfg = DistillConfig(teachers=_pairs(args.teacher, "--teacher"), out=args.out,
                            weights=_pairs(args.weight, "--weight", float), history_steps=args.history_steps,
                            iterations=args.iterations, episodes=args.episodes,
                            teacher_share=args.teacher_share, epochs=args.epochs, seed=args.seed,
                            eval_episodes=args.eval_episodes, env_kwargs=parse_env_kwargs(args.env_kwargs))
        print(f"wrote {distill(cfg)}")
        return 0

    return _reported("distill", run)


def add_distill_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``asym-biped distill``."""
    p = subparsers.add_parser(
        "distill", help="distil robot-specific teachers into one SAC policy with history (DAgger)",
        description="Teacher-student distillation (training.distill): each teacher walks one robot (the gait's "
        "own, 'gait', or an evaluation mismatch such as torso_mass-20%%); the student sees only its observations "
        "with earlier steps, never the robot, and learns by DAgger. Resumable: run the same command again. "
        "Needs the train extra.")
    p.add_argument("--teacher", nargs="+", required=True, metavar="ROBOT=AGENT",
                   help="a robot and the agent that walks it ([algo:]PATH or pretrained:NAME)")
    p.add_argument("--out", default="runs/distill", help="run directory (default runs/distill)")
    p.add_argument("--weight", nargs="*", default=[], metavar="ROBOT=W", help="share of the episodes (default 1 each)")
    p.add_argument("--history-steps", type=_non_negative_int, default=2, help="earlier steps the student sees "
                   "(default 2)")
    p.add_argument("--iterations", type=_positive_int, default=12, help="DAgger iterations (default 12)")
    p.add_argument("--episodes", type=_positive_int, default=512, help="episodes per iteration (default 512)")
    p.add_argument("--teacher-share", type=float, default=0.5,
                   help="iteration i acts with the teacher with probability SHARE**i (default 0.5)")
    p.add_argument("--epochs", type=_positive_int, default=20, help="passes over the data per iteration (default 20)")
    p.add_argument("--eval-episodes", type=_positive_int, default=64,
                   help="episodes per robot of each iteration's evaluation at 1x (default 64)")
    p.add_argument("--seed", type=int, default=0, help="seed of the student and the episodes (default 0)")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="K=V",
                   help="AsymBiped-v0 kwargs of the training distribution, values as Python literals")
    p.set_defaults(func=_cmd_distill)
    return p


# -------------------------------------------------------------------- animate
def animate(out: str, steps: int = 10, seed: int = 0, agent: str | None = None, env_kwargs: dict | None = None,
            fps: float | None = None, log=print) -> dict:
    """A walk of the reference policy (or ``agent``) as a GIF or MP4 at real time: the frames that
    the env's ``render_mode="rgb_array_list"`` samples inside each step, every k-th of them for a
    lower ``fps``. Returns what was written."""
    import gymnasium as gym

    from asym_biped_env.envs.rendering import write_animation
    from controllers import EventBasedController
    from training.evaluation import load_agent

    if pathlib.Path(out).suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"the animation file must end in .gif or .mp4, found {out!r}")
    loaded = load_agent(agent) if agent else None
    kwargs = dict(env_kwargs or {})
    if loaded is not None:  # its observations, with the earlier steps it trained with
        kwargs["history_steps"] = max(kwargs.get("history_steps", 0), loaded.history_steps)
    env = gym.make("AsymBiped-v0", render_mode="rgb_array_list", max_episode_steps=steps, **kwargs)
    config = env.unwrapped.config  # type: ignore[attr-defined]
    policy = loaded.bind(config) if loaded is not None else EventBasedController.from_env(env)
    obs, _ = env.reset(seed=seed)

    def rendered() -> list:
        frames = env.render()
        assert isinstance(frames, list)  # render_mode "rgb_array_list"
        return frames

    frames, failure, taken = rendered(), None, 0
    for _ in range(steps):
        action, _ = policy.predict(obs[None], deterministic=True)
        obs, _, terminated, truncated, info = env.step(action[0])
        frames += rendered()
        taken += not terminated
        if terminated or truncated:
            failure = info.get("failure")
            break
    every = max(1, round(env.metadata["render_fps"] / fps)) if fps else 1
    frames, fps = frames[::every], env.metadata["render_fps"] / every
    path = write_animation(frames, out, fps)
    log(f"wrote {path}: {taken} walking steps, {len(frames)} frames at {fps:g} fps"
        + (f"; the walk ended: {failure}" if failure else ""))
    return {"path": path, "steps": taken, "frames": len(frames), "failure": failure}


def _cmd_animate(args: argparse.Namespace) -> int:
    def run() -> int:
        from training.evaluation import parse_env_kwargs

        animate(args.out, args.steps, args.seed, args.agent, parse_env_kwargs(args.env_kwargs), args.fps)
        return 0

    return _reported("animate", run)


def add_animate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``asym-biped animate``."""
    p = subparsers.add_parser(
        "animate", help="a walk as a GIF (or MP4) at real time: side, front and oblique views",
        description="Walk the reference policy (or --agent) and write the frames sampled inside each step "
        "(30 fps, real time) as a GIF, or an MP4 where ffmpeg is installed. Needs matplotlib (the plot extra).")
    p.add_argument("--out", default="walk.gif", help="output file, .gif or .mp4 (default walk.gif)")
    p.add_argument("--steps", type=_positive_int, default=10, help="walking steps (default 10)")
    p.add_argument("--seed", type=int, default=0, help="reset seed (default 0)")
    p.add_argument("--fps", type=_positive_float, default=None,
                   help="frames per second of the file, at most the env's 30 (default 30: every sample)")
    p.add_argument("--agent", default=None, metavar="PATH",
                   help="an SB3 agent instead of the reference (as for evaluate, e.g. pretrained:sac)")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="K=V",
                   help="AsymBiped-v0 kwargs (e.g. reset_noise=\"(0.03, 0.15, 0.15)\")")
    p.set_defaults(func=_cmd_animate)
    return p


# ------------------------------------------------------------------- evaluate
def _cmd_evaluate(args: argparse.Namespace) -> int:
    def run() -> int:
        from training.evaluation import evaluate_main, parse_env_kwargs

        evaluate_main(args.agent or (), suite=args.suite, out=args.out, episodes=args.episodes, seed=args.seed,
                      env_kwargs=parse_env_kwargs(args.env_kwargs), max_steps=args.max_steps,
                      plots=not args.no_plots)
        return 0

    return _reported("evaluate", run)


def add_evaluate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``asym-biped evaluate``."""
    from training.agents import SHIPPED
    from training.conditions import SUITES

    p = subparsers.add_parser(
        "evaluate", help="the reference policy vs beta = 0 (and SB3 agents) on the same seeds",
        description="Run the event-based reference policy, beta = 0 and each --agent on the same seeded "
        "episodes. Without --suite: the paper's perturbation. --suite quick: the basin sweep x1..x20; "
        "--suite model_error: param_noise 0.01/0.02/0.05, each leg segment +-1 % and +-0.5 %, torso mass +-5 % "
        "and +-20 %, "
        "in both modes; --suite full: also model mismatch, full-order mode and both output sets. Writes results.json, "
        "results.md and plots to --out.")
    p.add_argument("--agent", nargs="+", action="extend", default=[], metavar="PATH",
                   help="SB3 model.zip or run directory, optionally prefixed by the algorithm (ppo:PATH), or "
                   "a shipped agent: " + ", ".join(f"pretrained:{name}" for name in SHIPPED))
    p.add_argument("--suite", choices=SUITES, default=None,
                   help="paper (the default): the paper's perturbation only; quick: basin sweep; model_error: model "
                   "error in both modes; full: the whole suite")
    p.add_argument("--out", default="results", help="output directory (default ./results)")
    p.add_argument("--episodes", type=_positive_int, default=None, help="seeded episodes per condition (default 20)")
    p.add_argument("--seed", type=int, default=0, help="first seed; episode i uses seed + i (default 0)")
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="K=V",
                   help="AsymBiped-v0 kwargs for every condition (e.g. gait=my_gait.json)")
    p.add_argument("--max-steps", type=_positive_int, default=PAPER_WALK_STEPS,
                   help=f"walking steps per episode (default {PAPER_WALK_STEPS}, the registered limit; lower only for "
                   "smoke tests)")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    p.set_defaults(func=_cmd_evaluate)
    return p


# ------------------------------------------------------------------ reproduce
def _cmd_reproduce(args: argparse.Namespace) -> int:
    import json

    from training.reproduce import reproduce

    try:
        results = reproduce(args.out, gait_path=args.gait, n_cycles=args.cycles, plots=not args.no_plots,
                            basins=not args.no_basins, verbose=not args.quiet)
    except RuntimeError as exc:  # a gait whose return map can't be differentiated: a result, not a crash
        print(f"asym-biped reproduce: error: {exc}", file=sys.stderr)
        return 1
    summary = {k: v for k, v in results.items() if not isinstance(v, list)}
    print(json.dumps(summary, indent=1))
    print(f"wrote {args.out}/paper_results.json and details.json")
    return 0


def add_reproduce_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``asym-biped reproduce``."""
    p = subparsers.add_parser(
        "reproduce", help="the paper's closed-loop results on this model (Figs. 6-7)",
        description=f"Spectral radii, event-based designs and {PAPER_WALK_STEPS // 2}-cycle walks from the paper's "
        "perturbation; writes DIR/paper_results.json, DIR/details.json and PNGs.")
    p.add_argument("--out", default="results/reproduce", help="output directory (default ./results/reproduce)")
    p.add_argument("--gait", help="a shipped gait's name (default, paper-x1) or a gait JSON file "
                                           "(default: the default gait)")
    p.add_argument("--cycles", type=_positive_int, default=PAPER_WALK_STEPS // 2,
                   help=f"cycles per walk (default {PAPER_WALK_STEPS // 2}, i.e. {PAPER_WALK_STEPS} steps)")
    p.add_argument("--no-plots", action="store_true", help="skip the phase-portrait PNGs")
    p.add_argument("--no-basins", action="store_true", help="skip the basin sweeps (the slowest part)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_reproduce)
    return p


# ------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="asym-biped",
        description="Underactuated asymmetric 3-D five-link biped: "
        "Gymnasium environment and event-based controller.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    add_model_commands(subparsers)
    add_reproduce_parser(subparsers)
    add_evaluate_parser(subparsers)
    add_train_parser(subparsers)
    add_search_parser(subparsers)
    add_distill_parser(subparsers)
    add_animate_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``asym-biped`` (also ``python -m training`` and ``python -m asym_biped_env``)."""
    parser = build_parser()
    args = parser.parse_args(argv)  # unknown subcommand: SystemExit(2)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_usage(sys.stderr)
        print(f"{parser.prog}: error: a subcommand is required", file=sys.stderr)
        return 2
    return func(args)


if __name__ == "__main__":
    raise SystemExit(main())
