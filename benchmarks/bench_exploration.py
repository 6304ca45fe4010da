"""How much noise on beta the reference policy tolerates: the scale of exploration for RL.

Walks the reference (the periodic LQR) in the native vector env with uniform noise of +-c rad
added to its beta on every joint at every step (``controllers.residual.ResidualVectorWrapper``
with random actions), from resets within the paper's box, and reports the share of episodes
that walk 50 steps. A residual agent explores this way; its scale follows from the result.

    python benchmarks/bench_exploration.py [--episodes 100] [--noise 0.003 0.01 0.03 0.1]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from controllers import ResidualVectorWrapper


def tolerated(noise: float, episodes: int, steps: int = 50) -> tuple[float, float]:
    """(share of episodes that walk ``steps`` steps, mean steps walked) with noise +-``noise`` rad."""
    vec = ResidualVectorWrapper(gym.make_vec("AsymBiped-v0", num_envs=episodes), residual_scale=noise)
    rng = np.random.default_rng(0)
    vec.reset(seed=list(range(episodes)))
    alive, walked = np.ones(episodes, dtype=bool), np.zeros(episodes)
    for _ in range(steps):
        _, _, terminated, _, _ = vec.step(rng.uniform(-1.0, 1.0, (episodes, 6)))
        walked += alive & ~terminated
        alive &= ~terminated
    return float(alive.mean()), float(walked.mean())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--noise", type=float, nargs="+", default=[0.003, 0.01, 0.03, 0.1])
    args = parser.parse_args(argv)
    print("| noise on every joint's beta (rad) | walk 50 steps | mean steps |\n|---|---|---|")
    for c in args.noise:
        share, walked = tolerated(c, args.episodes)
        print(f"| ±{c:g} | {share:.0%} | {walked:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
