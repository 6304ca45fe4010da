"""Study: on param_noise robots, is it the identification or the control that fails? (issue 24)

The reference (``EventBasedController(design="identified")``) identifies each robot at the
episode's first impact. This study walks the same param_noise episodes twice: once as shipped,
once with the identification replaced by the robot's true parameter error (the env's own draw),
and reports the success by how far the robot's leg-length difference ``(L1 + L2) - (L4 + L5)``
moved from the gait's robot's, in % of a segment, and how far the identified orbit lies from the
true one (in boxes of the paper's perturbation).

    python experiments/identification_bound.py [--episodes N] [--param-noise 0.01] [--json OUT]
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.identification import FIELDS, relative_error
from asym_biped_env.model import Stance
from asym_biped_env.published import PAPER_PERTURBATION
from controllers import EventBasedController
from training.robots import leg_difference_moved

BINS = (0.0, 0.5, 1.0, 2.0, np.inf)  # |leg-length difference moved|, % of a segment
BOX = np.asarray(PAPER_PERTURBATION, dtype=float)


class _Identification:
    """The law's identification, recording each estimate, and returning it or the truth."""

    def __init__(self, shipped: Any, oracle: bool) -> None:
        self.shipped, self.oracle = shipped, oracle
        self.truth = self.estimate = np.zeros(len(FIELDS))

    def __call__(self, ended: Stance, z: NDArray, rates: NDArray, valid: NDArray) -> NDArray:
        self.estimate = self.shipped(ended, z, rates, valid)
        return self.truth if self.oracle else self.estimate


def walk(episodes: int, param_noise: float, oracle: bool) -> list[dict[str, Any]]:
    """Each seeded episode's robot, whether it walked 50 steps, and the identified orbit's error."""
    env = gym.make("AsymBiped-v0", observe_impact=True, param_noise=param_noise)
    policy = EventBasedController.from_env(env, design="identified")
    law = policy.identifying
    assert law is not None
    identification = _Identification(law.identify, oracle)
    law.identify = identification  # type: ignore[method-assign]
    gait_robot = law.gait.params
    rows = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        robot = env.unwrapped._walkers.models[0].params  # type: ignore[attr-defined]  # the episode's draw
        identification.truth = relative_error(robot, gait_robot)
        state, walked = None, 0
        while walked < 50:
            action, state = policy.predict(obs, state)
            obs, _, terminated, _, _ = env.step(action)
            if terminated:
                break
            walked += 1
        shift = law.sensitivity.orbit_shift(identification.estimate - identification.truth)
        rows.append({"seed": seed, "walked": walked, "leg_difference_moved": leg_difference_moved(robot, gait_robot),
                     "orbit_error_boxes": float(max(np.max(np.abs(v) / BOX) for v in shift.values()))})
    return rows


def by_bin(rows: list[dict[str, Any]]) -> list[str]:
    cells = []
    for lo, hi in itertools.pairwise(BINS):
        inside = [r for r in rows if lo <= r["leg_difference_moved"] < hi]
        cells.append(f"{sum(r['walked'] >= 50 for r in inside)} / {len(inside)}")
    return cells


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--param-noise", type=float, default=0.01)
    parser.add_argument("--json", help="write every episode's row to this JSON file")
    args = parser.parse_args(argv)
    heads = [f"{lo:g}-{hi:g} %" for lo, hi in itertools.pairwise(BINS)]
    print(f"| identification | success | {' | '.join(heads)} | identified orbit off the true (boxes): median, 90 % |")
    print("|---" * (len(heads) + 3) + "|")
    out = {}
    for name, oracle in (("from the first impact (shipped)", False), ("the true error", True)):
        rows = walk(args.episodes, args.param_noise, oracle)
        out[name] = rows
        error = np.array([r["orbit_error_boxes"] for r in rows])
        success = np.mean([r["walked"] >= 50 for r in rows])
        print(f"| {name} | {100 * success:.0f} % | {' | '.join(by_bin(rows))} | "
              f"{np.median(error):.2f}, {np.quantile(error, 0.9):.2f} |", flush=True)
    if args.json:
        with open(args.json, "w") as file:
            json.dump(out, file, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
