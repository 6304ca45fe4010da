"""Benchmark: AsymBiped-v0 through the Gymnasium API against MuJoCo's Walker2d-v5.

Simulated seconds per wall second, timed in this one run, for:

* the single env (mode "hzd" and mode "full"), reference policy;
* the native vector env of 64 and of 1024 robots (one process), and its resident memory;
* MuJoCo Walker2d-v5 with random actions, the speed peer, run just before and just after each
  configuration (the ratio is against the mean of the two).

Resets start inside the shipped gait's basin (a tenth of the paper's perturbation), so that
episodes are walks and not a stream of failures.

    python benchmarks/bench_env.py [--steps N] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import gymnasium as gym
import numpy as np

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.published import PAPER_PERTURBATION
from controllers import EventBasedController

BASIN_NOISE = tuple(float(v) for v in 0.1 * PAPER_PERTURBATION)


def walker2d(seconds: float = 3.0) -> float:
    from gymnasium.envs.mujoco import MujocoEnv

    env = gym.make("Walker2d-v5")
    env.reset(seed=0)
    mujoco_env = env.unwrapped
    assert isinstance(mujoco_env, MujocoEnv)
    dt = mujoco_env.dt
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        steps += 1
        if term or trunc:
            env.reset()
    return steps * dt / (time.perf_counter() - t0)


def single(mode: str, steps: int) -> dict:
    env = gym.make("AsymBiped-v0", mode=mode, reset_noise=BASIN_NOISE)
    policy = EventBasedController.from_env(env)
    obs, _ = env.reset(seed=0)
    env.step(policy.predict(obs)[0])  # warm-up: numba's cache is loaded on first use
    obs, _ = env.reset(seed=0)
    sim, t0 = 0.0, time.perf_counter()
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        sim += info["step_time"]
        if term or trunc:
            obs, _ = env.reset()
    wall = time.perf_counter() - t0
    return {"config": f"single env, {mode}", "walking_steps_per_s": steps / wall, "sim_s_per_wall_s": sim / wall}


def vector(n: int, steps: int) -> dict:
    vec = gym.make_vec("AsymBiped-v0", num_envs=n, reset_noise=BASIN_NOISE)
    policy = EventBasedController.from_env(vec)
    obs, _ = vec.reset(seed=0)
    vec.step(policy.predict(obs)[0])  # warm-up
    obs, _ = vec.reset(seed=0)
    sim, t0 = 0.0, time.perf_counter()
    for _ in range(steps):
        obs, _, _, _, info = vec.step(policy.predict(obs)[0])
        sim += float(np.nansum(info["step_time"]))
    wall = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"config": f"vector env, {n} robots", "walking_steps_per_s": n * steps / wall,
            "sim_s_per_wall_s": sim / wall, "max_rss_mb": rss_mb}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20, help="env steps per configuration (default 20)")
    parser.add_argument("--json", help="write the figures to this JSON file")
    args = parser.parse_args(argv)
    # This shared machine drifts by tens of percent within a minute: every configuration is
    # bracketed by two Walker2d-v5 runs, and its ratio is against their mean.
    # Both vector sizes run the same number of env steps, more than one 50-step episode when
    # --steps >= 200: the first steps after a reset cost up to twice a steady step, so a
    # configuration timed over its first few steps alone understates it.
    vector_steps = max(3, args.steps // 4)
    configs = [lambda: single("hzd", args.steps), lambda: single("full", max(5, args.steps // 2)),
               lambda: vector(64, vector_steps), lambda: vector(1024, vector_steps)]
    before, rows = walker2d(2.0), []
    for run in configs:
        row = run()
        after = walker2d(2.0)
        row["walker2d_sim_s_per_wall_s"] = 0.5 * (before + after)
        row["vs_walker2d"] = row["sim_s_per_wall_s"] / row["walker2d_sim_s_per_wall_s"]
        rows.append(row)
        before = after
    peers = [r["walker2d_sim_s_per_wall_s"] for r in rows]
    print(f"MuJoCo Walker2d-v5 (random actions): {min(peers):.1f}-{max(peers):.1f} simulated s per wall s "
          f"(the mean of the runs just before and after each configuration)\n")
    print("| configuration | walking steps / s | simulated s / wall s | Walker2d sim-s / wall s | vs Walker2d "
          "| max RSS (MB) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['config']} | {r['walking_steps_per_s']:.1f} | {r['sim_s_per_wall_s']:.1f} | "
              f"{r['walker2d_sim_s_per_wall_s']:.1f} | {r['vs_walker2d']:.2f}× | "
              f"{r.get('max_rss_mb', float('nan')):.0f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
