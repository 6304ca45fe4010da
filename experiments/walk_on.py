"""From which first steps can each robot walk on? Whether one first step serves two robots.

    python experiments/walk_on.py [--runs runs/rl] [--seed 0] [--starts 32] [--candidates 256]
                                  [--depth 6] [--beam] [--width 3] [--branch 16] [--json FILE]

A policy sees the same observation at an episode's start whichever robot it walks: the section
deviation, and no history yet. It therefore takes one first step for the gait's robot and for a
mismatched one (``training.robots.MISMATCHES``), and both must walk on from there.

For each of ``--starts`` deviations drawn uniformly in the paper's box (1x), this draws
``--candidates`` first-step actions: the teachers' own (SAC for the gait's robot, the
specialists of ``experiments/rl_pipeline.py`` for the lighter mismatches), blends of SAC's and the
lighter-torso specialist's, beta = 0, Gaussian draws around SAC's and the specialist's, draws
along the segment between them, and uniform draws in the action box at log-uniform scales. Each
robot takes every candidate from the same start. From every valid first step it then tries to
walk ``--depth`` further steps, on copies of the robots (:func:`branch_walkers`):

- by its teacher (SAC guides the heavier torso and the longer legs, which have no teacher);
- with ``--beam``, also by a search that knows the plant: a beam of ``--width`` states per
  first step, each expanded by ``--branch`` actions (the teacher's own, the teacher's plus
  Gaussian noise of log-uniform size in 0.01-0.5, and a quarter uniform in the box), keeping
  those with the largest friction and normal-force margin.

A first step *walks on* for a robot when either finds ``--depth`` further valid steps. A first step
that walks on for the gait's robot and for a mismatched one lets a policy that cannot yet tell
them apart walk both. Where no candidate does, from a start, any policy walks at most one of the
two from it: per start, success on the gait's robot plus success on the mismatched one is at most
one. The search is a lower bound on what any policy could walk, so the shared first steps it finds
are a lower bound too; none found is evidence, not proof.

The JSON also holds ``impact_rate_differences``: how each mismatched robot's joint rates just
after the reset's impact differ from the gait's robot's from the same starts. They are what
``observe_impact=True`` shows a policy before its first step.
"""

from __future__ import annotations

import argparse
import copy
import json
import pathlib
import time
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from asym_biped_env.envs.core import Walkers
from asym_biped_env.published import PAPER_PERTURBATION
from training.robots import GAIT_ROBOT as GAIT
from training.robots import HEAVIER, LIGHTER, LIGHTER_TORSO, SHORTER_LEGS

ROOT = pathlib.Path(__file__).resolve().parents[1]
TEACHERS = {GAIT: "sac", LIGHTER_TORSO: "sac-lighter-torso", SHORTER_LEGS: "sac-shorter-legs"}


class Guide(Protocol):
    """A policy that guides a robot's walks (an agent of ``training.evaluation.load_agent``, the reference)."""

    def predict(self, observation: np.ndarray) -> tuple[np.ndarray, Any]: ...


def branch_walkers(walkers: Walkers, rows: ArrayLike) -> Walkers:
    """A new set of ``len(rows)`` robots, robot k a copy of robot ``rows[k]`` of ``walkers``: its
    model and its state (``Walkers.ROBOT_STATE``: pre-impact state, stance, history, ...), a
    search's children of one state. Stepping the copies leaves ``walkers`` alone."""
    rows = np.asarray(rows, dtype=int)
    child = copy.copy(walkers)
    child.n = len(rows)
    child.models = [walkers.models[i] for i in rows]
    for name in walkers.ROBOT_STATE:
        setattr(child, name, getattr(walkers, name)[rows].copy())
    return child


class Robot:
    """One robot of the comparison: its env config and the policy that guides its walks."""

    def __init__(self, name: str, guide: Guide, history_steps: int, env_kwargs: dict | None = None):
        from asym_biped_env.envs.config import EnvConfig
        from training.robots import robot_fields

        self.name, self.guide = name, guide
        kwargs = {**(env_kwargs or {}), "history_steps": history_steps}
        self.config = EnvConfig.from_kwargs(**kwargs, plant_params=robot_fields(name, kwargs) or None)
        self.friction = self.config.step_options().friction_coefficient
        if hasattr(guide, "bind"):  # the units are every robot's alike: only the plant differs
            self.guide = guide.bind(self.config)

    def act(self, walkers: Walkers, rows: Sequence[int] | np.ndarray) -> np.ndarray:
        """The guide's actions for robots ``rows`` of ``walkers``, in action units."""
        return np.asarray(self.guide.predict(walkers.observation()[rows])[0], dtype=float)

    def step(self, walkers: Walkers, actions: np.ndarray, rows: Sequence[int] | np.ndarray) -> dict:
        """One walking step of robots ``rows`` with ``actions`` (clipped to the box)."""
        return walkers.step(self.config.beta(np.clip(actions, -1.0, 1.0)), np.asarray(rows))


def _valid(result: dict) -> np.ndarray:
    return np.array([f is None for f in result["failure"]], dtype=bool)


def candidate_first_steps(rng: np.random.Generator, own: dict[str, np.ndarray], k: int) -> np.ndarray:
    """``k`` first-step actions (k, 6) in the box: ``own`` (robot -> its teacher's action), the
    blends 0.25/0.5/0.75 of SAC's and the lighter-torso specialist's, zero, then draws."""
    sac, specialist = own[GAIT], own[LIGHTER_TORSO]
    fixed = [*own.values(), np.zeros(6), *(w * sac + (1 - w) * specialist for w in (0.25, 0.5, 0.75))]
    if k < len(fixed):
        raise ValueError(f"candidates must be at least {len(fixed)} (the teachers' own, zero and 3 blends), found {k}")
    drawn = np.empty((k - len(fixed), 6))
    for row, kind in enumerate(rng.integers(0, 4, len(drawn))):
        size = np.exp(rng.uniform(np.log(0.02), np.log(0.5)))
        if kind == 0:
            drawn[row] = sac + rng.normal(0.0, size, 6)
        elif kind == 1:
            drawn[row] = specialist + rng.normal(0.0, size, 6)
        elif kind == 2:
            w = rng.uniform()
            drawn[row] = w * sac + (1 - w) * specialist + rng.normal(0.0, 0.1, 6)
        else:
            drawn[row] = rng.uniform(-1.0, 1.0, 6) * np.exp(rng.uniform(np.log(0.01), 0.0))
    return np.clip(np.vstack([np.array(fixed), drawn]), -1.0, 1.0)


def teacher_reach(robot: Robot, walkers: Walkers, roots: np.ndarray, depth: int) -> np.ndarray:
    """The further steps (up to ``depth``) that the robot's guide walks from each root state."""
    walk = branch_walkers(walkers, roots)
    alive, steps = np.ones(len(roots), dtype=bool), np.zeros(len(roots), dtype=int)
    for _ in range(depth):
        rows = np.flatnonzero(alive)
        if not rows.size:
            break
        ok = _valid(robot.step(walk, robot.act(walk, rows), rows))
        alive[rows[~ok]] = False
        steps[rows[ok]] += 1
    return steps


def beam_reach(robot: Robot, walkers: Walkers, roots: np.ndarray, depth: int, width: int, branch: int,
               rng: np.random.Generator) -> np.ndarray:
    """The further steps (up to ``depth``) that a beam search knowing the plant finds from each
    root state: ``width`` states per root, each expanded by ``branch`` actions (the guide's, the
    guide's plus Gaussian noise, a quarter uniform in the box), the largest margins kept."""
    reach = np.zeros(len(roots), dtype=int)
    parents, rows, root_of = walkers, np.asarray(roots), np.arange(len(roots))
    for level in range(depth):
        if not rows.size:
            break
        n = rows.size * branch
        children, root = branch_walkers(parents, np.repeat(rows, branch)), np.repeat(root_of, branch)
        actions = np.repeat(robot.act(parents, rows), branch, axis=0)
        noise = np.exp(rng.uniform(np.log(0.01), np.log(0.5), (n, 1)))
        noise[::branch] = 0.0  # each state's first child follows the guide exactly
        actions += noise * rng.normal(size=(n, 6))
        uniform = rng.uniform(size=n) < 0.25
        uniform[::branch] = False
        actions[uniform] = rng.uniform(-1.0, 1.0, (int(uniform.sum()), 6))
        result = robot.step(children, actions, np.arange(n))
        ok = np.flatnonzero(_valid(result))
        if not ok.size:
            break
        margin = np.minimum(robot.friction - result["max_friction_ratio"][ok], result["min_normal_force"][ok] / 100.0)
        order = ok[np.lexsort((-margin, root[ok]))]  # by root, the largest margin first
        rank = np.arange(order.size) - np.searchsorted(root[order], root[order], side="left")
        keep = order[rank < width]
        reach[np.unique(root[keep])] = level + 1
        parents, rows, root_of = children, keep, root[keep]
    return reach


def walk_on_from(robots: dict[str, Robot], deviation: np.ndarray, candidates: int, depth: int,
                 rng: np.random.Generator, beam: tuple[int, int] | None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """From one start: the candidate first steps, and per robot the further steps found from
    each (-1 where the first step itself fails)."""
    first, reach = None, {}
    for name, robot in robots.items():
        walkers = Walkers(robot.config, candidates)
        walkers.reset(np.arange(candidates), np.random.default_rng(0), perturbation=deviation)
        if first is None:
            own = {r: robots[r].act(walkers, [0])[0] for r in TEACHERS}
            first = candidate_first_steps(rng, own, candidates)
        ok = _valid(robot.step(walkers, first, np.arange(candidates)))
        found = np.full(candidates, -1)
        roots = np.flatnonzero(ok)
        if roots.size:
            found[roots] = teacher_reach(robot, walkers, roots, depth)
            if beam is not None:
                found[roots] = np.maximum(found[roots], beam_reach(robot, walkers, roots, depth, *beam, rng))
        reach[name] = found
    assert first is not None
    return first, reach


def impact_rate_differences(robots: dict[str, Robot], deviations: np.ndarray) -> dict[str, dict]:
    """Per mismatched robot: its joint rates just after the impact at the reset, minus the gait's
    robot's from the same starts (rad/s; what ``observe_impact`` shows), per joint: the mean, the
    smallest and the largest over the starts."""
    rates = {}
    for name, robot in robots.items():
        walkers = Walkers(robot.config, len(deviations))
        walkers.reset(np.arange(len(deviations)), np.random.default_rng(0), perturbation=deviations)
        rates[name] = walkers.impact_rates() * robot.config.observation_scale[1]
    return {name: {stat: getattr(np, stat)(rates[name] - rates[GAIT], axis=0).round(4).tolist()
                   for stat in ("mean", "min", "max")} for name in robots if name != GAIT}


def summarise_start(deviation: np.ndarray, first: np.ndarray, reach: dict[str, np.ndarray], depth: int) -> dict:
    """Counts of one start: first steps that walk on per robot, and those shared with the gait's
    robot; and the range of each action entry over each robot's walk-on first steps."""
    on = {name: found >= depth for name, found in reach.items()}
    mismatches = [name for name in reach if name != GAIT]
    return {
        "deviation": deviation.tolist(),
        "walk_on": {name: int(v.sum()) for name, v in on.items()},
        "walk_on_action_range": {name: [first[v].min(axis=0).round(3).tolist(), first[v].max(axis=0).round(3).tolist()]
                                 for name, v in on.items() if v.any()},
        "shared_with_gait": {m: int((on[m] & on[GAIT]).sum()) for m in mismatches},
        # how far each robot gets after the other's walk-on first steps
        "reach_after_gait_walk_on": {m: int(reach[m][on[GAIT]].max(initial=-1)) for m in mismatches},
        "gait_reach_after_walk_on": {m: int(reach[GAIT][on[m]].max(initial=-1)) for m in mismatches},
    }


def summary(rows: list[dict]) -> dict:
    """Over the starts: per mismatch, the starts from which some first step walks on for it,
    and those from which one walks on for both it and the gait's robot (with a 95 % Wilson
    interval on that share)."""
    from training.statistics import wilson_interval

    out = {}
    for m in rows[0]["shared_with_gait"]:
        shared = sum(row["shared_with_gait"][m] > 0 for row in rows)
        out[m] = {"starts": len(rows), "walk_on": sum(row["walk_on"][m] > 0 for row in rows),
                  "walk_on_gait": sum(row["walk_on"][GAIT] > 0 for row in rows),
                  "shared": shared, "shared_interval": list(wilson_interval(shared, len(rows)))}
    return out


def main(argv: Sequence[str] | None = None) -> int:
    from training.evaluation import load_agent

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", default=str(ROOT / "runs" / "rl"), help="rl_pipeline.py's run directories")
    parser.add_argument("--seed", type=int, default=0, help="the teachers' seed and the draws' (default 0)")
    parser.add_argument("--starts", type=int, default=32, help="starts in the paper's box (default 32)")
    parser.add_argument("--candidates", type=int, default=256, help="first steps per start (default 256)")
    parser.add_argument("--depth", type=int, default=6, help="further steps that make a walk on (default 6)")
    parser.add_argument("--beam", action="store_true", help="also search the continuations, knowing the plant")
    parser.add_argument("--width", type=int, default=3, help="beam states kept per first step (default 3)")
    parser.add_argument("--branch", type=int, default=16, help="actions tried per beam state (default 16)")
    parser.add_argument("--json", default=None, help="write the per-start counts and the summary here")
    args = parser.parse_args(argv)
    for name in ("starts", "candidates", "depth", "width", "branch"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be a positive integer, found {getattr(args, name)}")
    runs = pathlib.Path(args.runs)
    teachers = {m: load_agent(f"sac:{runs / m / f'seed{args.seed}'}") for m in set(TEACHERS.values())}
    history = max(agent.history_steps for agent in teachers.values())
    robots = {name: Robot(name, teachers[TEACHERS.get(name, "sac")], history) for name in (GAIT, *LIGHTER, *HEAVIER)}
    rng = np.random.default_rng(args.seed)
    deviations = rng.uniform(-1.0, 1.0, (args.starts, 3)) * PAPER_PERTURBATION
    beam = (args.width, args.branch) if args.beam else None
    print(f"{args.starts} starts x {args.candidates} first steps, walk on = {args.depth} further steps, "
          f"{'teachers and a beam search ' + str(beam) if beam else 'teachers only'}", flush=True)
    rows, t0 = [], time.time()
    for k, deviation in enumerate(deviations):
        first, reach = walk_on_from(robots, deviation, args.candidates, args.depth, rng, beam)
        rows.append(summarise_start(deviation, first, reach, args.depth))
        print(f"start {k}: walk on {rows[-1]['walk_on']}, shared with the gait's robot "
              f"{rows[-1]['shared_with_gait']} ({time.time() - t0:.0f} s)", flush=True)
    record = {"seed": args.seed, "candidates": args.candidates, "depth": args.depth,
              "beam": None if beam is None else {"width": beam[0], "branch": beam[1]},
              "summary": summary(rows), "impact_rate_differences": impact_rate_differences(robots, deviations),
              "starts": rows}
    print(json.dumps(record["summary"], indent=1))
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
