"""Study: would a reference that knew the robot walk it? (issue 24, a bound for part 2)

A robot whose legs or torso differ a little from the gait's has its own periodic orbits under
the gait's constraints, with a constant beta_v per phase: the fixed points of its return map
``P(z_2) = P_2(P_1(z_2, beta_1), beta_2)`` (Eq. 20 / 27, the zero dynamics of that robot). This
study finds, for each robot, the fixed point nearest to the nominal one and the periodic LQR
around it (``asym_biped_env.own_orbit``), and walks the robot from the paper's box with
``beta_v = beta_v* - K_v (z_{v-1} - z_{v-1}*)``.

That controller knows the plant, which no deployed controller does: its success is what an
identification of the robot (say from the impact's joint rates) followed by a design scheduled
on the identified robot could reach at best.

    python experiments/own_orbit.py [--robots NAME ...] [--episodes N] [--json OUT]
    python experiments/own_orbit.py --param-noise 0.01 --episodes 100 [--gait GAIT] [--json OUT]

``--param-noise S``: the evaluation's param_noise episodes instead (seeds 0..N-1, each its own
robot and start in the paper's box): each robot's own orbit, and that episode walked with the
reference around it, by how far the robot's leg-length difference moved.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env import load_gait
from asym_biped_env.constraints.gait import Gait
from asym_biped_env.envs.config import EnvConfig, action_of_beta
from asym_biped_env.event_design import lqr_weights, periodic_lqr
from asym_biped_env.hybrid.step import StepOptions
from asym_biped_env.model import Stance
from asym_biped_env.own_orbit import OwnOrbit, own_orbit, own_orbit_law
from asym_biped_env.poincare import phase_jacobians
from asym_biped_env.published import PAPER_PERTURBATION
from training.robots import MODEL_ERRORS, robot_params

Z_UNIT = np.asarray(PAPER_PERTURBATION, dtype=float)  # rad, rad/s, rad/s
LQR_BETA_WEIGHT = 0.01


class OwnOrbitReference:
    """beta_v = beta_v* - K_v (z_{v-1} - z_{v-1}*) around a robot's own orbit (knows the robot),
    as an env action."""

    def __init__(self, gait: Gait, orbit: OwnOrbit, beta_scale: float) -> None:
        self.law = own_orbit_law(gait, orbit, LQR_BETA_WEIGHT)
        self.beta_scale = beta_scale
        self.rho_open, self.rho_closed = self.law.rho_open, self.law.rho_closed

    def action(self, stance: Stance, z_prev: NDArray) -> NDArray:
        beta = self.law.beta(stance, z_prev, np.inf)
        return np.clip(action_of_beta(beta, self.beta_scale), -1.0, 1.0).astype(np.float32)


def nominal_gains_rho(nominal: Gait, gait: Gait) -> float:
    """The closed-loop spectral radius of the reference's gains (its periodic LQR on the gait's
    robot) on the robot ``gait``, both linearised at the gait's operating point (z*, beta = 0).
    The validity checks are off: only the map's derivatives count here."""
    options = StepOptions(friction_coefficient=1e3, min_normal_force=-1e9)
    jac = {name: [phase_jacobians(g, s, options=options) for s in (Stance.LEFT, Stance.RIGHT)]
           for name, g in (("nominal", nominal), ("robot", gait))}
    n1, n2 = jac["nominal"]
    K1, K2 = periodic_lqr((n1.A, n2.A), (n1.F, n2.F), *lqr_weights(LQR_BETA_WEIGHT))
    r1, r2 = jac["robot"]
    return float(max(abs(np.linalg.eigvals((r2.A - r2.F @ K2) @ (r1.A - r1.F @ K1)))))


def walk_episodes(env: gym.Env, act: Callable[[Stance, NDArray, NDArray], NDArray], episodes: int,
                  max_steps: int = 50, reset: Callable[[], None] | None = None,
                  first_seed: int = 0) -> dict[str, Any]:
    """Episodes seeded first_seed.. of ``env`` (``episodes`` of them), each starting in left
    support, with ``act(stance, z_prev, observation)`` (``reset()`` first, if given): the share
    that walks ``max_steps`` steps, the mean steps walked, and the failures by reason."""
    steps: list[int] = []
    failures: dict[str, int] = {}
    for seed in range(first_seed, first_seed + episodes):
        obs, info = env.reset(seed=seed)
        if reset is not None:
            reset()
        stance, z_prev, walked = Stance.LEFT, info["z"], 0
        while walked < max_steps:
            obs, _, term, _, info = env.step(act(stance, z_prev, obs))
            if term:
                failures[info["failure"]] = failures.get(info["failure"], 0) + 1
                break
            walked += 1
            stance, z_prev = stance.other, info["z"]
        steps.append(walked)
    return {"success_rate": float(np.mean(np.array(steps) >= max_steps)), "mean_steps": float(np.mean(steps)),
            "failures": failures}


def walk(robot: str, episodes: int, max_steps: int = 50) -> dict[str, Any]:
    nominal = load_gait()
    plant = robot_params(robot, nominal.params)
    gait = replace(nominal, params=plant)  # the gait's constraints on this robot
    orbit = own_orbit(nominal, plant)
    if not orbit.converged:
        return {"robot": robot, "orbit": orbit.to_dict()}
    env = gym.make("AsymBiped-v0", plant_params=plant)
    ref = OwnOrbitReference(gait, orbit, EnvConfig().beta_scale)
    walked = walk_episodes(env, lambda stance, z_prev, _: ref.action(stance, z_prev), episodes, max_steps)
    return {"robot": robot, "orbit": orbit.to_dict(),
            **orbit_figures(orbit, nominal), "rho_open": ref.rho_open, "rho_closed": ref.rho_closed,
            "nominal_gains_rho": nominal_gains_rho(nominal, gait), "episodes": episodes, **walked}


def orbit_figures(orbit: OwnOrbit, nominal: Gait) -> dict[str, float]:
    """The largest |beta*| of a found orbit (rad) and how far its z_2* is from the gait's (boxes)."""
    return {"max_abs_beta_star": float(max(np.max(np.abs(orbit.beta1)), np.max(np.abs(orbit.beta2)))),
            "orbit_offset_boxes": float(np.max(np.abs(orbit.z2 - nominal.z_star(Stance.RIGHT)) / Z_UNIT))}


def walk_param_noise(env: gym.Env, seed: int, max_steps: int = 50) -> dict[str, Any]:
    """The episode ``seed`` of a param_noise env: its robot's own orbit, and the episode walked
    with the reference around that orbit (from the episode's own start)."""
    from training.robots import leg_difference_moved

    env.reset(seed=seed)
    config = env.unwrapped.config  # type: ignore[attr-defined]
    nominal = config.loaded_gait
    plant = env.unwrapped._walkers.models[0].params  # type: ignore[attr-defined]  # the episode's robot
    row: dict[str, Any] = {"seed": seed, "leg_difference_moved": leg_difference_moved(plant, nominal.params)}
    orbit = own_orbit(nominal, plant)
    row["orbit_found"] = orbit.converged
    if not orbit.converged:
        return {**row, "reason": orbit.reason, "walked": False}
    ref = OwnOrbitReference(replace(nominal, params=plant), orbit, config.beta_scale)
    walked = walk_episodes(env, lambda stance, z_prev, _: ref.action(stance, z_prev), 1, max_steps, first_seed=seed)
    return {**row, **orbit_figures(orbit, nominal), "walked": walked["success_rate"] == 1.0,
            "failures": walked["failures"]}


BINS = ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, np.inf))  # % of a segment: the leg-length difference moved


def param_noise_table(rows: list[dict[str, Any]]) -> list[str]:
    """By the leg-length difference moved: the robots, those with an own orbit, those walked."""
    header = ("| leg-length difference moved | robots | own orbit found (beta* constant, the env's limits) | "
              "the reference around it walks 50 steps |")
    lines = [header, "|---|---|---|---|"]
    for lo, hi in (*BINS, (0.0, np.inf)):
        b = [r for r in rows if lo <= abs(r["leg_difference_moved"]) < hi]
        name = "all" if (lo, hi) == (0.0, np.inf) else (f"> {lo:g} %" if hi == np.inf else f"{lo:g}-{hi:g} %")
        lines.append(f"| {name} | {len(b)} | {sum(r['orbit_found'] for r in b)} | {sum(r['walked'] for r in b)} |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="*", default=list(MODEL_ERRORS), help="robots of training.robots")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per robot from the paper's box")
    parser.add_argument("--param-noise", type=float, default=None, metavar="S",
                        help="the evaluation's param_noise episodes instead of --robots")
    parser.add_argument("--gait", default=None, help="--param-noise: this gait file or name instead of the default")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.param_noise is not None:
        env = gym.make("AsymBiped-v0", param_noise=args.param_noise, gait=args.gait)
        rows = []
        for seed in range(args.episodes):
            rows.append(walk_param_noise(env, seed))
            print(json.dumps(rows[-1]), flush=True)
        print("\n".join(param_noise_table(rows)))
        if args.json:
            with open(args.json, "w") as file:
                json.dump({"param_noise": args.param_noise, "gait": args.gait or "default", "rows": rows}, file,
                          indent=1)
        return 0
    print("| robot | fixed point found | its z_2* off the nominal (boxes) | max |beta*| (rad) | rho(A) / rho(A_e) | "
          "the reference's gains: rho(A_e) at z* | success | mean steps | failures |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    for robot in args.robots:
        r = walk(robot, args.episodes)
        rows.append(r)
        if "success_rate" not in r:
            print(f"| {robot} | no ({r['orbit']['reason']}) | - | - | - | - | - | - | - |", flush=True)
            continue
        fails = ", ".join(f"{k}: {v}" for k, v in r["failures"].items()) or "-"
        print(f"| {robot} | yes | {r['orbit_offset_boxes']:.1f} | {r['max_abs_beta_star']:.3f} | "
              f"{r['rho_open']:.3g} / {r['rho_closed']:.2g} | {r['nominal_gains_rho']:.2g} | "
              f"{100 * r['success_rate']:.0f} % | {r['mean_steps']:.1f} | {fails} |", flush=True)
    if args.json:
        with open(args.json, "w") as file:
            json.dump(rows, file, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
