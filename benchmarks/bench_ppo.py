"""Benchmark: PPO end to end through the command line, in walking steps per second.

Runs ``asym-biped train --algo ppo --n-envs N --total-timesteps T`` in a fresh process (the
zoo hyper-parameters of ``training/hyperparams/ppo.yml``, the native vector env through the
SB3 adapter) and divides the timesteps by the wall time of the whole command: start-up,
loading the compiled kernels, rollouts, gradient steps, evaluations and saving included.

    python benchmarks/bench_ppo.py [--n-envs 64] [--total-timesteps 65536] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-envs", type=int, default=64)
    parser.add_argument("--total-timesteps", type=int, default=65536)
    parser.add_argument("--json", help="write the figures to this JSON file")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "asym_biped_env", "train", "--algo", "ppo", "--n-envs", str(args.n_envs),
                   "--total-timesteps", str(args.total_timesteps), "--seed", "0", "--out", out]
        t0 = time.perf_counter()
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
    figures = {"command": " ".join(command[1:]), "n_envs": args.n_envs, "timesteps": args.total_timesteps,
               "wall_s": wall, "walking_steps_per_s": args.total_timesteps / wall}
    print(f"PPO, {args.n_envs} envs, {args.total_timesteps} walking steps: {wall:.1f} s wall, "
          f"{figures['walking_steps_per_s']:.0f} walking steps / s end to end")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
