"""Train PPO and SAC within a fixed wall-clock budget each, then evaluate them with the suite.

    python benchmarks/bench_training.py                       # 15 min each, then --suite full
    python benchmarks/bench_training.py --budget 60 --episodes 2 --suite quick --max-steps 5  # smoke run

Writes into ``--out`` (default ``benchmarks/results/training``): one run directory per
algorithm (``<algo>/model.zip``, ``config.yml``, ``evaluations.npz``, ...), the evaluation
(``results.json``, ``results.md``, ``success_vs_scale.png``, ``training_curve.png``, ...) and
``training.json`` / ``training.md``: timesteps reached, wall time and training steps/s per
algorithm, with the command that made them.

Training stops at the budget through a callback (the model is saved as usual), so the
learning-rate schedules see the nominal ``--total-timesteps`` horizon, not the budget.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _budget_callback(seconds: float):
    from stable_baselines3.common.callbacks import BaseCallback

    class StopAtWallClock(BaseCallback):
        """Stop training once ``seconds`` of wall time have passed since the first step."""

        def __init__(self):
            super().__init__()
            self.t0 = None

        def _on_training_start(self) -> None:
            self.t0 = time.perf_counter()

        def _on_step(self) -> bool:
            return time.perf_counter() - self.t0 < seconds

    return StopAtWallClock()


def main(argv=None) -> int:
    from asym_biped_env.evaluation import evaluate_main, parse_env_kwargs, suite_conditions
    from training.train import TrainConfig, train

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algos", nargs="+", default=["ppo", "sac"], choices=("ppo", "sac", "td3", "a2c"))
    ap.add_argument("--budget", type=float, default=15 * 60, help="wall-clock seconds of training per algorithm "
                    "(default 900)")
    ap.add_argument("--total-timesteps", type=int, default=1_000_000,
                    help="nominal horizon for the schedules (training stops at the budget first)")
    ap.add_argument("--n-envs", type=int, default=None, help="default: the YAML's n_envs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--env-kwargs", nargs="*", default=[], metavar="K=V", help="AsymBiped-v0 kwargs for training "
                    "and evaluation")
    ap.add_argument("--eval-freq", type=int, default=5_000, help="EvalCallback period in walking steps")
    ap.add_argument("--n-eval-episodes", type=int, default=16)
    ap.add_argument("--checkpoint-freq", type=int, default=20_000, help="walking steps between checkpoints (0: none)")
    ap.add_argument("--suite", choices=("paper", "quick", "full"), default="full")
    ap.add_argument("--episodes", type=int, default=20, help="evaluation episodes per condition")
    ap.add_argument("--max-steps", type=int, default=50, help="evaluation episode length (50 = the registered limit)")
    ap.add_argument("--use-best", action="store_true", help="evaluate EvalCallback's best_model.zip, not model.zip")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "training"))
    args = ap.parse_args(argv)

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    record = {"command": " ".join([os.path.relpath(__file__, ROOT), *(argv if argv is not None else sys.argv[1:])]),
              "machine": {"platform": platform.platform(), "processor": platform.processor(),
                          "cpus": os.cpu_count()},
              "budget_s": args.budget, "env_kwargs": env_kwargs, "runs": {}}
    agents = []
    for algo in args.algos:
        cfg = TrainConfig(algo=algo, total_timesteps=args.total_timesteps, seed=args.seed, out=str(out / algo),
                          n_envs=args.n_envs, env_kwargs=env_kwargs, progress=False, eval_freq=args.eval_freq,
                          n_eval_episodes=args.n_eval_episodes, checkpoint_freq=args.checkpoint_freq)
        print(f"training {algo} for {args.budget:.0f} s ...", flush=True)
        result = train(cfg, callbacks=[_budget_callback(args.budget)])
        record["runs"][algo] = {"timesteps": result.num_timesteps, "wall_time_s": result.wall_time,
                                "steps_per_s": result.steps_per_second, "interrupted": result.interrupted,
                                "n_envs": cfg.n_envs or "yaml"}
        best = out / algo / "best_model.zip"
        agents.append(f"{algo}:{best if args.use_best and best.exists() else out / algo / 'model.zip'}")
    (out / "training.json").write_text(json.dumps(record, indent=1) + "\n")
    lines = ["| algorithm | timesteps (walking steps) | wall time (s) | steps/s |", "|---|---|---|---|"]
    for algo, r in record["runs"].items():
        lines.append(f"| {algo} | {r['timesteps']} | {r['wall_time_s']:.0f} | {r['steps_per_s']:.1f} |")
    (out / "training.md").write_text(f"`{record['command']}`\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines))
    conditions = suite_conditions(args.suite)
    evaluate_main(agents, suite=args.suite, out=str(out), episodes=args.episodes, seed=args.seed,
                  env_kwargs=env_kwargs, max_steps=args.max_steps, conditions=conditions)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
