"""Study: can the reference find the robot's own orbit from the impact, before the first step?

``experiments/own_orbit.py`` found that a reference regulating to the robot's own orbit (instead
of the gait's z*) walks small model errors, and that the reference's own gains stay stable there:
what fails is the target. This study identifies that target from what the env shows:

* at each impact the env reports the joint rates just after it (``observe_impact``); the
  controller's model predicts them from the section state z (the pre-impact state on the gait's
  manifold, then its impact map). Their difference, the *impact residual* r, is linear in a small
  parameter error: r ≈ G δp (G, 8 × 11, by central differences);
* the robot's own orbit (z_1*, z_2*, β_1*, β_2*: the fixed point nearest the gait's, as in
  own_orbit.py) is linear in it too: S δp (S, 18 × 11);
* so δp̂ = G⁺ r (ridge-regularised) and the target S δp̂, and the reference
  β_v = β_v*(δp̂) - K_v (z_{v-1} - z_{v-1}*(δp̂)) with the reference's own gains K_v.

It prints how well S G⁺ r recovers S δp over random robots of param_noise 0.01 (the observability
of the orbit from one impact), then walks each model-error robot from the paper's box.

    python experiments/identified_target.py [--robots NAME ...] [--episodes N] [--json OUT]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
from collections.abc import Sequence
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
from asym_biped_env.identification import FIELDS, impact_rates, scaled_params
from asym_biped_env.model import Stance
from asym_biped_env.own_orbit import own_orbit
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import phase_jacobians
from training.robots import MODEL_ERRORS, robot_params

STEP = 0.005  # relative step of the central differences
# The prior spread of each relative error (lengths 1 %, masses 5 %): the identification's weights
PRIOR = np.array([0.01] * 6 + [0.05] * 5)
NOISE = 1e-3  # rad/s: the impact residual's part that no parameter explains (state, linearisation)
LQR_BETA_WEIGHT = 0.01


def _own_orbit_study() -> Any:
    path = pathlib.Path(__file__).with_name("own_orbit.py")
    spec = importlib.util.spec_from_file_location("own_orbit", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


OWN_ORBIT = _own_orbit_study()


def _orbit_vector(nominal: Gait, params: BipedParams) -> NDArray:
    """[z_1*, z_2*, beta_1*, beta_2*] (18,) of the robot's own orbit nearest the gait's."""
    orbit = own_orbit(nominal, params, stages=2)
    if not orbit.converged:
        raise RuntimeError(f"no own orbit: {orbit.reason}")
    return np.concatenate([orbit.z1, orbit.z2, orbit.beta1, orbit.beta2])


def sensitivities(nominal: Gait) -> dict[str, NDArray]:
    """S (18 x 11): the own orbit's, and G_v (8 x 11): the impact residual's after phase v, per
    relative parameter error."""
    S = np.empty((18, len(FIELDS)))
    G = {s: np.empty((8, len(FIELDS))) for s in (Stance.LEFT, Stance.RIGHT)}
    for i in range(len(FIELDS)):
        e = np.zeros(len(FIELDS))
        e[i] = STEP
        plus, minus = scaled_params(nominal.params, e), scaled_params(nominal.params, -e)
        S[:, i] = (_orbit_vector(nominal, plus) - _orbit_vector(nominal, minus)) / (2 * STEP)
        for s in G:  # the robot's own impact at the gait's z*, against the model's prediction there
            rates = [impact_rates(nominal, s, nominal.z_star(s), sign * e)[0] for sign in (1, -1)]
            G[s][:, i] = (rates[0] - rates[1]) / (2 * STEP)
    return {"S": S, "G_left": G[Stance.LEFT], "G_right": G[Stance.RIGHT]}


def identify(G: NDArray, residual: NDArray) -> NDArray:
    """The relative parameter error that explains an impact residual: the posterior mean under
    the prior spread PRIOR and the residual noise NOISE (a weighted ridge)."""
    prior = np.diag(PRIOR**2)
    return prior @ G.T @ np.linalg.solve(G @ prior @ G.T + NOISE**2 * np.eye(G.shape[0]), residual)


class IdentifiedReference:
    """The reference's gains around the orbit identified from each impact's residual."""

    def __init__(self, nominal: Gait, sens: dict[str, NDArray], beta_scale: float, average: bool = True) -> None:
        options = StepOptions()
        j1, j2 = (phase_jacobians(nominal, s, options=options) for s in (Stance.LEFT, Stance.RIGHT))
        K1, K2 = periodic_lqr((j1.A, j2.A), (j1.F, j2.F), *lqr_weights(LQR_BETA_WEIGHT))
        self.K = {Stance.LEFT: K1, Stance.RIGHT: K2}
        self.nominal = nominal
        self.orbit = np.concatenate([nominal.z_star(Stance.LEFT), nominal.z_star(Stance.RIGHT), np.zeros(12)])
        self.S, self.G = sens["S"], {Stance.LEFT: sens["G_left"], Stance.RIGHT: sens["G_right"]}
        self.beta_scale, self.average = beta_scale, average
        self.reset()

    def reset(self) -> None:
        """A new episode: a new robot, nothing identified yet."""
        self.estimates: list[NDArray] = []

    def action(self, stance: Stance, z_prev: NDArray, rates: NDArray) -> NDArray:
        """beta for phase ``stance`` from the section state and the impact's joint rates (dq+);
        the parameter error is the mean of this episode's impacts' estimates."""
        prev = stance.other
        residual = rates - impact_rates(self.nominal, prev, z_prev)[0]
        if not self.average:  # this impact's estimate alone
            self.estimates = []
        self.estimates.append(identify(self.G[prev], residual))
        target = self.orbit + self.S @ np.mean(self.estimates, axis=0)
        z_star_prev = target[:3] if prev == Stance.LEFT else target[3:6]
        beta_star = target[6:12] if stance == Stance.LEFT else target[12:]
        beta = beta_star - self.K[stance] @ (z_prev - z_star_prev)
        return np.clip(action_of_beta(beta, self.beta_scale), -1.0, 1.0).astype(np.float32)


def observability(nominal: Gait, sens: dict[str, NDArray], robots: int, spread: float = 0.01,
                  seed: int = 0) -> dict[str, float]:
    """Over random robots (each field uniform within +-spread): how much of the orbit's shift S dp
    the identification recovers from one impact at the gait's z* (1 - |error| / |shift|, median)."""
    rng = np.random.default_rng(seed)
    recovered = []
    scale = np.concatenate([np.tile(np.array([0.01, 0.05, 0.05]), 2), np.full(12, 0.05)])
    for _ in range(robots):
        dp = rng.uniform(-spread, spread, len(FIELDS))
        z = nominal.z_star(Stance.RIGHT)
        residual = impact_rates(nominal, Stance.RIGHT, z, dp)[0] - impact_rates(nominal, Stance.RIGHT, z)[0]
        shift = sens["S"] @ dp / scale
        error = sens["S"] @ identify(sens["G_right"], residual) / scale - shift
        recovered.append(1.0 - np.linalg.norm(error) / np.linalg.norm(shift))
    return {"median_recovered": float(np.median(recovered)), "worst_recovered": float(np.min(recovered))}


PARAM_NOISE = "param_noise0.01"  # each episode's robot drawn by the env (every field within +-1 %)


def walk(robot: str, ref: IdentifiedReference, episodes: int, max_steps: int = 50) -> dict[str, Any]:
    """Episodes of the robot ``robot`` (a training.robots name, or PARAM_NOISE) from the paper's box."""
    robot_kwargs = ({"param_noise": 0.01} if robot == PARAM_NOISE
                    else {"plant_params": robot_params(robot, ref.nominal.params)})
    env = gym.make("AsymBiped-v0", observe_impact=True, **robot_kwargs)
    layout = env.unwrapped.observation_layout  # type: ignore[attr-defined]
    rate_scale = EnvConfig().observation_scale[1]
    fixed_rates = {s: impact_rates(ref.nominal, s, ref.nominal.z_star(s))[0]
                   for s in (Stance.LEFT, Stance.RIGHT)}

    def act(stance: Stance, z_prev: NDArray, obs: NDArray) -> NDArray:
        rates = obs[layout.impact_rates] * rate_scale + fixed_rates[stance.other]
        return ref.action(stance, z_prev, rates)

    return {"robot": robot, **OWN_ORBIT.walk_episodes(env, act, episodes, max_steps, reset=ref.reset)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", nargs="*", default=[PARAM_NOISE, *MODEL_ERRORS],
                        help=f"robots of training.robots, or {PARAM_NOISE} (a robot drawn per episode)")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per robot from the paper's box")
    parser.add_argument("--single-impact", action="store_true",
                        help="estimate from each impact alone (no average over the episode)")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args(argv)
    nominal = load_gait()
    sens = sensitivities(nominal)
    obs = observability(nominal, sens, robots=50)
    print(f"orbit shift recovered from one impact (param_noise 0.01 robots): median "
          f"{100 * obs['median_recovered']:.0f} %, worst {100 * obs['worst_recovered']:.0f} %", flush=True)
    ref = IdentifiedReference(nominal, sens, EnvConfig().beta_scale, average=not args.single_impact)
    print("| robot | success | mean steps | failures |\n|---|---|---|---|", flush=True)
    rows = []
    for robot in args.robots:
        r = walk(robot, ref, args.episodes)
        rows.append(r)
        fails = ", ".join(f"{k}: {v}" for k, v in r["failures"].items()) or "-"
        print(f"| {robot} | {100 * r['success_rate']:.0f} % | {r['mean_steps']:.1f} | {fails} |", flush=True)
    if args.json:
        with open(args.json, "w") as file:
            json.dump({"observability": obs, "rows": rows, "S": sens["S"].tolist()}, file, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
