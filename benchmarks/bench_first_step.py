"""Which first step lets every robot walk on? The privileged composite that a distilled student imitates.

    python benchmarks/bench_first_step.py [--runs runs/rl] [--seed 0] [--episodes 64] [--json FILE]
                                          [--search 300 --refine 200]

A student with history (``training.distill``) cannot know the robot at an episode's first step:
it takes one first action for all robots, and only afterwards can tell them apart. Its best case
is a composite that takes a given *opening* (first step) and then hands each robot to its own
teacher, knowing the robot. This measures that composite at 1x the paper's perturbation, on the
gait's robot and the two lighter mismatches, for openings by each teacher and blends of them
(``w * SAC + (1 - w) * lighter-torso specialist``), with the teachers of ``bench_rl.py``'s runs
(``--runs``, seed ``--seed``): SAC for the gait's robot, the two specialists for the mismatches,
and ``sac-after-opening`` (SAC trained on the gait's robot after the specialist's opening).

``--search N --refine M`` then looks for a better opening among ``w * SAC + (1 - w) *
specialist + d``, with ``d`` a constant in the action box: N random draws of (w, d) (w uniform in
[0, 1], d in +-0.4 per joint), then M Gaussian steps from the best. Each candidate is scored on 32
episodes per robot by ``min(gait's robot, 5 * min(mismatches))``, and the best one is measured
again on ``--episodes`` other episodes.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from asym_biped_env.published import PAPER_WALK_STEPS

ROOT = pathlib.Path(__file__).resolve().parents[1]
ROBOTS = ("gait", "torso_mass-20%", "leg_lengths-5%")
TEACHERS = {"gait": "sac", "torso_mass-20%": "sac-lighter-torso", "leg_lengths-5%": "sac-shorter-legs"}
BLENDS = (0.75, 0.5, 0.25)  # the weight of SAC's first action against the lighter-torso specialist's


class Composite:
    """The first step by ``opening`` (a function of the observations), then ``rest``."""

    def __init__(self, opening, rest, policies):
        self.opening, self.rest, self.policies = opening, rest, policies

    def bind(self, config):
        for policy in self.policies:
            policy.bind(config)
        return self

    def predict(self, obs, deterministic=True, **_):
        actions = self.rest.predict(obs)[0]
        first = np.all(obs[:, 5:] == 0, axis=1)  # no step in the history yet: the episode's first step
        if first.any():
            actions[first] = self.opening(obs[first])
        return actions, None


def _batch(robot: str, episodes: int):
    """``episodes`` robots of one kind, with one earlier step in their observations (the first step's marker)."""
    from training.distill import robot_fields
    from training.evaluation import WalkerBatch

    return WalkerBatch(episodes, PAPER_WALK_STEPS, {"history_steps": 1, "plant_params": robot_fields(robot) or None})


def _blend(sac, specialist, w: float, d=0.0):
    """The opening ``w * SAC + (1 - w) * specialist + d``, in the action box."""
    return lambda o: np.clip(w * sac.predict(o)[0] + (1 - w) * specialist.predict(o)[0] + d, -1.0, 1.0)


def measure(runs: pathlib.Path, seed: int, episodes: int) -> dict:
    from training.evaluation import load_agent, run_policy

    agents = {m: load_agent(f"sac:{runs / m / f'seed{seed}'}") for m in (*TEACHERS.values(), "sac-after-opening")}
    sac, torso, legs = (agents[TEACHERS[r]] for r in ROBOTS)
    openings = {"SAC": lambda o: sac.predict(o)[0], "lighter-torso specialist": lambda o: torso.predict(o)[0],
                "shorter-legs specialist": lambda o: legs.predict(o)[0]}
    for w in BLENDS:
        openings[f"{w} SAC + {1 - w} specialist"] = _blend(sac, torso, w)
    rows: dict[str, dict] = {}
    for robot in ROBOTS:
        batch = _batch(robot, episodes)
        continuations = {"its teacher": agents[TEACHERS[robot]]}
        if robot == "gait":
            continuations["sac-after-opening"] = agents["sac-after-opening"]
        for opening_name, opening in openings.items():
            for rest_name, rest in continuations.items():
                if rest_name == "sac-after-opening" and opening_name != "lighter-torso specialist":
                    continue  # it was trained after that opening only
                policy = Composite(opening, rest, list(agents.values()))
                result = run_policy(policy, batch, list(range(episodes)), PAPER_WALK_STEPS)
                key = f"{opening_name} | {rest_name}"
                rows.setdefault(key, {})[robot] = {"success": result["success_rate"],
                                                   "interval": result["success_interval"],
                                                   "mean_steps": result["mean_steps"],
                                                   "failures": result["failures"]}
                print(f"{key:58s} {robot:16s} {100 * result['success_rate']:5.1f} %  "
                      f"({result['mean_steps']:.1f} steps)", flush=True)
    return rows


def _opening_success(agents: dict, w: float, d: np.ndarray, episodes: int, first_seed: int,
                     batches: dict) -> dict[str, float]:
    """Success per robot of the opening ``w * SAC + (1 - w) * specialist + d``, then each robot's teacher."""
    from training.evaluation import run_policy

    opening = _blend(agents[TEACHERS["gait"]], agents[TEACHERS["torso_mass-20%"]], w, d)
    out = {}
    for robot in ("torso_mass-20%", "leg_lengths-5%", "gait"):  # the mismatches fail most often: first
        policy = Composite(opening, agents[TEACHERS[robot]], list(agents.values()))
        seeds = list(range(first_seed, first_seed + episodes))
        out[robot] = run_policy(policy, batches[robot], seeds, PAPER_WALK_STEPS)["success_rate"]
        if robot == "leg_lengths-5%" and min(out.values()) == 0:
            break  # the score is 0 already
    return out


def _score(success: dict[str, float]) -> float:
    if len(success) < len(ROBOTS):
        return 0.0
    return min(success["gait"], 5 * min(success["torso_mass-20%"], success["leg_lengths-5%"]))


def search(runs: pathlib.Path, seed: int, draws: int, refine: int, episodes: int) -> dict:
    """The best opening ``w * SAC + (1 - w) * specialist + d`` found (see the module docstring)."""
    from training.evaluation import load_agent

    agents = {m: load_agent(f"sac:{runs / m / f'seed{seed}'}") for m in TEACHERS.values()}
    batches = {r: _batch(r, 32) for r in ROBOTS}
    rng = np.random.default_rng(seed)
    best = (-1.0, {}, 0.0, np.zeros(6))
    for k in range(draws + refine):
        if k < draws:
            w, d = rng.uniform(0, 1), rng.uniform(-0.4, 0.4, size=6)
        else:  # a Gaussian step from the best so far
            w, d = float(np.clip(best[2] + rng.normal(0, 0.05), 0, 1)), best[3] + rng.normal(0, 0.1, size=6)
        success = _opening_success(agents, w, d, 32, 0, batches)
        if _score(success) >= best[0] and (k >= draws or _score(success) > best[0]):
            best = (_score(success), success, w, d)
            print(f"{'draw' if k < draws else 'step'} {k}: score {best[0]:.3f} {success} w={w:.3f} d={d.round(3)}",
                  flush=True)
    score, success, w, d = best
    held_out = {r: _batch(r, episodes) for r in ROBOTS}
    again = _opening_success(agents, w, d, episodes, 10_000, held_out)
    print(f"the best opening on {episodes} other episodes: {again}", flush=True)
    return {"w": w, "d": d.tolist(), "score": score, "search_success": success, "held_out_success": again,
            "draws": draws, "refine": refine}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default=str(ROOT / "runs" / "rl"), help="bench_rl.py's run directories")
    parser.add_argument("--seed", type=int, default=0, help="the teachers' seed (default 0)")
    parser.add_argument("--episodes", type=int, default=64, help="episodes per robot and row (default 64)")
    parser.add_argument("--json", default=None, help="write the rows to this JSON file")
    parser.add_argument("--search", type=int, default=0, help="random openings to try (default 0: no search)")
    parser.add_argument("--refine", type=int, default=0, help="Gaussian steps from the best of them (default 0)")
    args = parser.parse_args(argv)
    record: dict = {"seed": args.seed, "episodes": args.episodes}
    if args.search:
        record["search"] = search(pathlib.Path(args.runs), args.seed, args.search, args.refine, args.episodes)
    else:
        record["rows"] = measure(pathlib.Path(args.runs), args.seed, args.episodes)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
