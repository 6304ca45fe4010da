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
  REIDENTIFIED impacts (``identification.identify_from_impacts``).

Each step, on the model, toward the model's own orbit (``own_orbit.py``; where it has none
within the limits, toward its linearised one with beta* = 0):

1. the own-orbit LQR's beta, then beta*, walked H steps: taken if every step keeps the env's
   limits with MARGIN (``mismatch_reach.step_violations``);
2. else the last plan's tail, if it holds so and ends nearer the orbit than its first step;
3. else a cross-entropy search over H-step sequences in the action box (from those two and, if
   no sequence holds, from the best and from 0): the violations beyond -MARGIN weighed
   100 x 10^(H-1-k) for step k (the first step's limits count most), plus the distance to the
   orbit (boxes of the paper's perturbation) at the horizon and 0.3 x its mean over the steps.

    python experiments/receding_reach.py --param-noise 0.01 --episodes 100 [--knows robot|identified]
        [--horizon 3] [--seeds S ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.coordinates import Stance
from asym_biped_env.envs.config import action_of_beta
from asym_biped_env.gait import Gait
from asym_biped_env.hybrid.section import pre_impact_state
from asym_biped_env.hybrid.step import StepOptions
from asym_biped_env.identification import Impact, identify_from_impacts, relative_error, scaled_params
from asym_biped_env.model.biped import BipedModel
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import ParameterSensitivity
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS
from controllers import EventBasedController
from training.robots import leg_difference_moved


def _sibling(name: str) -> Any:
    spec = importlib.util.spec_from_file_location(name, pathlib.Path(__file__).with_name(f"{name}.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


REACH, OWN_ORBIT = _sibling("mismatch_reach"), _sibling("own_orbit")
MARGIN = 0.03  # of the limits' units (0.03 of mu, 3 N, 0.3 mm): what a planned step keeps
KNOWS = ("robot", "identified", "impacts")
REIDENTIFIED = 3  # knows="impacts": the impacts after which the robot is identified again


@dataclass
class RobotModel:
    """What the search knows of a robot: its model and gait, its own orbit's targets (the section
    state at the end of each phase) and, per stance, the law (beta*, K, z* of the phase before)."""

    model: BipedModel
    gait: Gait
    target: dict[Stance, NDArray]
    law: dict[Stance, tuple[NDArray, NDArray, NDArray]]
    own_orbit: bool

    @classmethod
    def of(cls, nominal: Gait, params: BipedParams, sensitivity: ParameterSensitivity,
           beta_scale: float) -> RobotModel:
        gait = replace(nominal, params=params)
        orbit = OWN_ORBIT.own_orbit(nominal, params)
        if orbit["converged"]:
            law = OWN_ORBIT.OwnOrbitReference(gait, nominal, orbit, beta_scale).law
            return cls(gait.model, gait, {Stance.LEFT: orbit["z1"], Stance.RIGHT: orbit["z2"]}, law, True)
        shift = sensitivity.orbit_shift(relative_error(params, nominal.params, sensitivity.fields))
        target = {s: nominal.z_star(s) + shift[s] for s in shift}
        idle = (np.zeros(6), np.zeros((6, 3)), np.zeros(3))
        return cls(gait.model, gait, target, {Stance.LEFT: idle, Stance.RIGHT: idle}, False)

    def law_plan(self, stance: Stance, z_prev: NDArray, horizon: int, beta_scale: float) -> NDArray:
        """(H, 6): the own-orbit LQR's beta for ``stance`` from z_prev, then each phase's beta*."""
        beta_star, gain, z_star = self.law[stance]
        first = np.clip(beta_star - gain @ (z_prev - z_star), -beta_scale, beta_scale)
        return np.vstack([first] + [self.law[stance if k % 2 == 0 else stance.other][0] for k in range(1, horizon)])

    def score(self, options: StepOptions, q_plus: NDArray, dq_plus: NDArray, stance: Stance,
              plans: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Each plan's (n, H, 6) cost, its worst violation and its distance to the orbit after each
        step (n, H; boxes)."""
        violation, z = REACH.step_violations(self.model, self.gait, options, q_plus, dq_plus, plans, stance)
        targets = np.array([self.target[stance if k % 2 == 0 else stance.other] for k in range(plans.shape[1])])
        distance = np.max(np.abs(z - targets) / PAPER_PERTURBATION, axis=2)
        distance = np.where(np.isfinite(distance), distance, 50.0)
        weights = 100.0 * 10.0 ** np.arange(plans.shape[1] - 1, -1, -1)
        cost = np.maximum(violation + MARGIN, 0.0) @ weights + distance[:, -1] + 0.3 * distance.mean(axis=1)
        return cost, violation.max(axis=1), distance


def cross_entropy_plan(robot: RobotModel, options: StepOptions, q_plus: NDArray, dq_plus: NDArray, stance: Stance,
                       starts: Sequence[NDArray], beta_scale: float, rng: np.random.Generator,
                       population: int = 128, generations: int = 30) -> tuple[NDArray, float, float]:
    """The best H-step plan (H, 6) found from ``starts``, its worst violation and final distance:
    ``generations`` of ``population``; if no plan holds with MARGIN, as many again from the best
    and then from 0 at a wider spread."""
    cost, worst, distance = robot.score(options, q_plus, dq_plus, stance, np.array(starts))
    i = int(np.argmin(cost))
    best = (cost[i], np.array(starts[i]), worst[i], distance[i, -1])
    mean, spread = best[1].copy(), np.full_like(best[1], 0.3 * beta_scale)
    for generation in range(3 * generations):
        if generation in (generations, 2 * generations):
            if best[2] < -MARGIN:
                break
            mean = best[1].copy() if generation == generations else np.zeros_like(mean)
            spread = np.full_like(mean, 0.5 * beta_scale)
        plans = REACH.cross_entropy_draws(mean, spread, population, beta_scale, rng)
        plans[0] = best[1]
        cost, worst, distance = robot.score(options, q_plus, dq_plus, stance, plans)
        order = np.argsort(cost)
        if cost[order[0]] < best[0]:
            best = (cost[order[0]], plans[order[0]].copy(), worst[order[0]], distance[order[0], -1])
        mean, spread = REACH.cross_entropy_update(mean, spread, plans[order[:population // 8]], beta_scale)
    return best[1], float(best[2]), float(best[3])


def choose_beta(robot: RobotModel, options: StepOptions, q_plus: NDArray, dq_plus: NDArray, stance: Stance,
                z_prev: NDArray, last_plan: NDArray | None, horizon: int, beta_scale: float,
                rng: np.random.Generator) -> tuple[NDArray, NDArray | None, str]:
    """This step's beta, the plan it came from (None: the law's) and how it was chosen
    (module docstring: "law", "tail" or "search")."""
    law = robot.law_plan(stance, z_prev, horizon, beta_scale)
    starts = [law] if last_plan is None else [law, np.vstack([last_plan[1:], law[-1:]])]
    _, worst, distance = robot.score(options, q_plus, dq_plus, stance, np.array(starts))
    if worst[0] < -MARGIN:
        return law[0], None, "law"
    if len(starts) > 1 and worst[1] < -MARGIN and distance[1, -1] < distance[1, 0]:
        return starts[1][0], starts[1], "tail"
    plan, _, _ = cross_entropy_plan(robot, options, q_plus, dq_plus, stance, starts, beta_scale, rng)
    return plan[0], plan, "search"


def _post_impact(robot: RobotModel, ended: Stance, z: NDArray) -> tuple[NDArray, NDArray]:
    """The post-impact state (1, 8) x2 of the model's pre-impact state at section state z."""
    q, dq, _ = pre_impact_state(robot.model, robot.gait.phase(ended), np.asarray(z, dtype=float)[None])
    impact = robot.model.impact(q, dq, ended)
    return impact.q_plus, impact.dq_plus


def walk_episode(env: gym.Env, policy: EventBasedController, seed: int, knows: str, horizon: int,
                 steps: int = PAPER_WALK_STEPS) -> dict:
    """The param_noise episode ``seed`` walked by the receding-horizon search (module docstring),
    at most ``steps`` steps."""
    config = env.unwrapped.config  # type: ignore[attr-defined]
    nominal, options, scale = config.loaded_gait, config.step_options(), config.beta_scale
    law = policy.identifying
    assert law is not None
    obs, info = env.reset(seed=seed)
    walkers = env.unwrapped._walkers  # type: ignore[attr-defined]  # the episode's robot and state
    plant = walkers.models[0].params
    impacts: list[Impact] = []

    def model_of_the_robot() -> RobotModel:
        if knows == "robot":
            return RobotModel.of(nominal, plant, law.sensitivity, scale)
        ended, z_seen, rates, valid = policy.observed_impacts(obs)
        impacts.append(Impact(ended[0], z_seen[0], rates[0], valid[0]))
        params = scaled_params(nominal.params, identify_from_impacts(nominal, impacts))
        return RobotModel.of(nominal, params, law.sensitivity, scale)

    robot = model_of_the_robot()
    rng = np.random.default_rng(seed)
    stance, z, plan, failure = Stance.LEFT, np.asarray(info["z"]), None, None
    chosen: list[str] = []
    while len(chosen) < steps:
        if knows == "robot":
            q_plus, dq_plus = walkers.q_plus[:1].copy(), walkers.dq_plus[:1].copy()
        else:
            q_plus, dq_plus = _post_impact(robot, stance.other, z)
        beta, plan, how = choose_beta(robot, options, q_plus, dq_plus, stance, z, plan, horizon, scale, rng)
        obs, _, terminated, _, info = env.step(np.clip(action_of_beta(beta, scale), -1.0, 1.0).astype(np.float32))
        if terminated:
            failure = info["failure"]
            break
        chosen.append(how)
        stance, z = stance.other, np.asarray(info["z"])
        if knows == "impacts" and len(impacts) < REIDENTIFIED:
            robot = model_of_the_robot()
    return {"seed": seed, "leg_difference_moved": leg_difference_moved(plant, nominal.params),
            "own_orbit": robot.own_orbit, "walked": len(chosen), "failure": failure,
            "searched_steps": chosen.count("search"), "first_searches": "".join(h[0] for h in chosen[:12])}


def receding_reach(param_noise: float, seeds: Iterable[int], knows: str, horizon: int) -> list[dict]:
    """:func:`walk_episode` for each seeded param_noise episode of the evaluation (hzd, 1x box)."""
    env = gym.make("AsymBiped-v0", observe_impact=True, param_noise=param_noise)
    policy = EventBasedController.from_env(env, design="identified")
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
        lines.append(f"| {name} | {len(b)} | {sum(r['own_orbit'] for r in b)} | {walked} |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--param-noise", type=float, default=0.01, metavar="S", help="the env's param_noise")
    parser.add_argument("--episodes", type=int, default=100, help="episodes, seeds 0..N-1 (default 100)")
    parser.add_argument("--seeds", type=int, nargs="*", help="these episodes instead")
    parser.add_argument("--knows", choices=KNOWS, default="robot", help="the search's model of the robot")
    parser.add_argument("--horizon", type=int, default=3, help="steps planned ahead (default 3)")
    parser.add_argument("--json", help="write the rows to this JSON file")
    args = parser.parse_args(argv)
    if args.horizon < 1 or args.episodes < 1 or not args.param_noise > 0:
        parser.error(f"--horizon and --episodes must be >= 1 and --param-noise > 0; found {args.horizon}, "
                     f"{args.episodes}, {args.param_noise}")
    seeds = args.seeds if args.seeds else range(args.episodes)
    rows = receding_reach(args.param_noise, seeds, args.knows, args.horizon)
    print("\n".join(table(rows)))
    if args.json:
        with open(args.json, "w") as file:
            json.dump({"param_noise": args.param_noise, "knows": args.knows, "horizon": args.horizon,
                       "rows": rows}, file, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
