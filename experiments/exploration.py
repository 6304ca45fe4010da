"""The scales of beta for RL: what the reference uses, and how much noise on it the gait tolerates.

1. The reference's own |beta| per joint (the periodic LQR, clipped to its max_beta 0.3 rad),
   over the steps of 200 episodes from s x the paper's box (s = 1, 3, 5): the 90th and 99th
   percentiles over every step, and the 90th percentile of the first step. The env's
   ``beta_scale`` (the action's range) follows from it.
2. The reference walked with uniform noise of +-c rad added to its beta on every joint at every
   step (``controllers.residual.ResidualVectorWrapper`` with random actions), from resets within
   the paper's box: the share of episodes that walk 50 steps. A residual agent explores this
   way; its scale follows from the result.

    python experiments/exploration.py [--episodes 100] [--noise 0.003 0.01 0.03 0.1]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import gymnasium as gym
import numpy as np

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS
from controllers import EventBasedController, ResidualVectorWrapper


def tolerated(noise: float, episodes: int, steps: int = PAPER_WALK_STEPS) -> tuple[float, float]:
    """(share of episodes that walk ``steps`` steps, mean steps walked) with noise +-``noise`` rad."""
    vec = ResidualVectorWrapper(gym.make_vec("AsymBiped-v0", num_envs=episodes), residual_scale=noise)
    rng = np.random.default_rng(0)
    vec.reset(seed=0)  # robot i: seed i
    alive, walked = np.ones(episodes, dtype=bool), np.zeros(episodes)
    for _ in range(steps):
        _, _, terminated, _, _ = vec.step(rng.uniform(-1.0, 1.0, (episodes, 6)))
        walked += alive & ~terminated
        alive &= ~terminated
    return float(alive.mean()), float(walked.mean())


def reference_beta(scale: float, episodes: int = 200, steps: int = PAPER_WALK_STEPS) -> dict:
    """Percentiles of the reference's |beta| (rad) per joint from ``scale`` x the paper's box."""
    vec = gym.make_vec("AsymBiped-v0", num_envs=episodes, reset_noise=tuple(scale * PAPER_PERTURBATION))
    policy = EventBasedController.from_env(vec)
    obs, _ = vec.reset(seed=0)  # robot i: seed i
    alive, betas = np.ones(episodes, dtype=bool), []
    for _ in range(steps):
        action = policy.predict(obs)[0]
        betas.append(np.abs(action[alive]) * policy.beta_scale)
        obs, _, terminated, _, _ = vec.step(action)
        alive &= ~terminated
    every = np.concatenate(betas)
    return {"p90": np.percentile(every, 90, axis=0), "p99": np.percentile(every, 99, axis=0),
            "first_p90": np.percentile(betas[0], 90, axis=0), "walked": float(alive.mean())}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--noise", type=float, nargs="+", default=[0.003, 0.01, 0.03, 0.1])
    args = parser.parse_args(argv)
    print("| scale | walk 50 steps | p90 of |beta| per joint q3..q8 (rad) | p99 | first step p90 |\n"
          "|---|---|---|---|---|")
    for scale in (1.0, 3.0, 5.0):
        b = reference_beta(scale)
        row = " | ".join(" ".join(f"{v:.3f}" for v in b[k]) for k in ("p90", "p99", "first_p90"))
        print(f"| x{scale:g} | {b['walked']:.0%} | {row} |")
    print()
    print("| noise on every joint's beta (rad) | walk 50 steps | mean steps |\n|---|---|---|")
    for c in args.noise:
        share, walked = tolerated(c, args.episodes)
        print(f"| ±{c:g} | {share:.0%} | {walked:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
