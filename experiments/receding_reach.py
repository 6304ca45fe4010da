"""How many param_noise robots can a step-level policy walk? A search that re-plans every step.

``mismatch_reach.py`` searches beta sequences open loop from the episode's start: a beam over
steps, and a cross-entropy floor of the least violation. A policy chooses each beta after seeing
where the last step ended. This search does the same: at every step of the episode it plans
``--horizon`` H steps ahead on its model of the robot, from the state the step starts in, and
takes the plan's first beta. The env walks the episode and judges each step by its own limits.

Its model of the robot (``--knows``):

* ``robot``: the episode's own robot and post-impact state. What it walks, some sequence of
  betas chosen step by step walks: a lower bound on the ceiling of any step-level policy.
* ``identified``: the robot the reference identifies from the joint rates after the first
  impact (``controllers.identified``), the post-impact state rebuilt from the observed z on that
  robot. What a policy that sees only the observation could ship.
* ``impacts``: the same, identified again from all the impacts seen so far at each of the first
  three impacts (``controllers.predictive.IDENTIFIED_IMPACTS``, ``identification.identify_from_impacts``).

Each step, on the model, the search of ``controllers.predictive`` (module docstring there):
the own-orbit LQR's beta if its H-step walk keeps the limits with a margin, else the last
plan's tail, else a cross-entropy search over H-step sequences. ``impacts`` is
``EventBasedController(design="predictive")`` itself, walked through ``predict``.

    python experiments/receding_reach.py --param-noise 0.01 --episodes 100 [--knows robot|identified]
        [--horizon 3] [--gait GAIT] [--observation-clip C] [--seeds S ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.coordinates import Stance
from asym_biped_env.envs.config import action_of_beta
from asym_biped_env.identification import Impact, identify_from_impacts, scaled_params
from asym_biped_env.published import PAPER_WALK_STEPS
from controllers import EventBasedController
from controllers.predictive import HORIZON, PlanningModel, choose_beta
from training.robots import leg_difference_moved

KNOWS = ("robot", "identified", "impacts")


def walk_episode(env: gym.Env, policy: EventBasedController, seed: int, knows: str, horizon: int,
                 steps: int = PAPER_WALK_STEPS) -> dict:
    """The param_noise episode ``seed`` walked by the receding-horizon search (module docstring),
    at most ``steps`` steps."""
    if knows == "impacts":
        return _walk_predictive(env, policy, seed, steps)
    config = env.unwrapped.config  # type: ignore[attr-defined]
    nominal, options, scale = config.loaded_gait, config.step_options(), config.beta_scale
    law = policy.identifying
    assert law is not None
    obs, info = env.reset(seed=seed)
    walkers = env.unwrapped._walkers  # type: ignore[attr-defined]  # the episode's robot and state
    plant = walkers.models[0].params
    if knows == "robot":
        robot = PlanningModel.of(nominal, plant, law.sensitivity)
    else:
        ended, z_seen, rates, valid = policy.observed_impacts(obs)
        dp = identify_from_impacts(nominal, [Impact(ended[0], z_seen[0], rates[0], valid[0])])
        robot = PlanningModel.of(nominal, scaled_params(nominal.params, dp), law.sensitivity)
    rng = np.random.default_rng(seed)
    stance, z, plan, failure = Stance.LEFT, np.asarray(info["z"]), None, None
    chosen: list[str] = []
    while len(chosen) < steps:
        if knows == "robot":
            q_plus, dq_plus = walkers.q_plus[:1].copy(), walkers.dq_plus[:1].copy()
        else:
            q_plus, dq_plus = robot.post_impact(stance.other, z)
        beta, plan, how = choose_beta(robot, options, q_plus, dq_plus, stance, z, plan, horizon, scale, rng)
        obs, _, terminated, _, info = env.step(np.clip(action_of_beta(beta, scale), -1.0, 1.0).astype(np.float32))
        if terminated:
            failure = info["failure"]
            break
        chosen.append(how)
        stance, z = stance.other, np.asarray(info["z"])
    return {"seed": seed, "leg_difference_moved": leg_difference_moved(plant, nominal.params),
            "own_orbit": robot.own_orbit, "walked": len(chosen), "failure": failure,
            "searched_steps": chosen.count("search"), "first_searches": "".join(h[0] for h in chosen[:12])}


def _walk_predictive(env: gym.Env, policy: EventBasedController, seed: int, steps: int) -> dict:
    """The episode ``seed`` walked by ``design="predictive"`` through its ``predict``."""
    obs, _ = env.reset(seed=seed)
    plant = env.unwrapped._walkers.models[0].params  # type: ignore[attr-defined]
    nominal = env.unwrapped.config.loaded_gait  # type: ignore[attr-defined]
    state, walked, failure = None, 0, None
    while walked < steps:
        action, state = policy.predict(obs, state)
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            failure = info["failure"]
            break
        walked += 1
    return {"seed": seed, "leg_difference_moved": leg_difference_moved(plant, nominal.params),
            "walked": walked, "failure": failure}


def receding_reach(param_noise: float, seeds: Iterable[int], knows: str, horizon: int,
                   gait: str | None = None, observation_clip: float | None = None) -> list[dict]:
    """:func:`walk_episode` for each seeded param_noise episode of the evaluation (hzd, 1x box), on
    ``gait`` (None: the default gait), with the env's ``observation_clip`` (None: its default)."""
    kwargs: dict[str, Any] = {"observe_impact": True, "param_noise": param_noise, "gait": gait}
    if observation_clip is not None:
        kwargs["observation_clip"] = observation_clip
    env = gym.make("AsymBiped-v0", **kwargs)
    policy = EventBasedController.from_env(env, design="predictive" if knows == "impacts" else "identified")
    rows = []
    for seed in seeds:
        start = time.perf_counter()
        rows.append({**walk_episode(env, policy, seed, knows, horizon), "seconds": time.perf_counter() - start})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def table(rows: list[dict]) -> list[str]:
    """By the leg-length difference moved: the robots, those with an own orbit, those walked."""
    lines = ["| leg-length difference moved | robots | own orbit within the limits | walks 50 steps |",
             "|---|---|---|---|"]
    for lo, hi in ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, np.inf), (0.0, np.inf)):
        b = [r for r in rows if lo <= abs(r["leg_difference_moved"]) < hi]
        name = "all" if (lo, hi) == (0.0, np.inf) else (f"> {lo:g} %" if hi == np.inf else f"{lo:g}-{hi:g} %")
        walked = sum(r["walked"] >= PAPER_WALK_STEPS for r in b)
        own = sum(r["own_orbit"] for r in b) if all("own_orbit" in r for r in b) else "-"
        lines.append(f"| {name} | {len(b)} | {own} | {walked} |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--param-noise", type=float, default=0.01, metavar="S", help="the env's param_noise")
    parser.add_argument("--episodes", type=int, default=100, help="episodes, seeds 0..N-1 (default 100)")
    parser.add_argument("--seeds", type=int, nargs="*", help="these episodes instead")
    parser.add_argument("--knows", choices=KNOWS, default="robot", help="the search's model of the robot")
    parser.add_argument("--horizon", type=int, default=3, help="steps planned ahead (default 3)")
    parser.add_argument("--gait", help="a gait file or shipped gait's name (default: the default gait)")
    parser.add_argument("--observation-clip", type=float, metavar="C",
                        help="the env's observation_clip (default: the env's, 10); large: no impact rate clipped")
    parser.add_argument("--json", help="write the rows to this JSON file")
    args = parser.parse_args(argv)
    if args.knows == "impacts" and args.horizon != HORIZON:
        parser.error(f"--knows impacts is design='predictive', whose horizon is {HORIZON}; found {args.horizon}")
    if args.horizon < 1 or args.episodes < 1 or not args.param_noise > 0:
        parser.error(f"--horizon and --episodes must be >= 1 and --param-noise > 0; found {args.horizon}, "
                     f"{args.episodes}, {args.param_noise}")
    if args.observation_clip is not None and not args.observation_clip > 0:
        parser.error(f"--observation-clip must be > 0, found {args.observation_clip}")
    seeds = args.seeds if args.seeds else range(args.episodes)
    rows = receding_reach(args.param_noise, seeds, args.knows, args.horizon, args.gait, args.observation_clip)
    print("\n".join(table(rows)))
    if args.json:
        with open(args.json, "w") as file:
            json.dump({"param_noise": args.param_noise, "knows": args.knows, "horizon": args.horizon, "gait": args.gait,
                       "rows": rows}, file, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
