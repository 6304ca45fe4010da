"""How far can ANY beta sequence walk a mismatched robot? The ceiling for a policy under mismatch.

The evaluation's mismatch conditions (``training.robots.MISMATCHES``) simulate a robot that
differs from the gait's, while the gait's constraints stay nominal. Every method fails there
within two steps. This benchmark asks whether a policy could do better at all: it searches over
open-loop beta sequences, knowing the plant, with a beam search over walking steps.

From the nominal start of each mismatch (``z_2*`` mapped through the plant's impact), every stage
expands each kept state by ``--branch`` betas: beta = 0, a tenth-scale draw, and uniform draws in
the action box (+- ``beta_scale`` rad on every joint). It simulates one step of the mismatched
plant, keeps the valid ones (the impact's checks included), and keeps the ``--beam`` states with
the largest margin: the smaller of the friction margin (mu - |F_t|/F_n) and the normal force over
100 N. The steps reached are what a search that knows the plant finds: a lower bound on the best
that any beta sequence, and so any policy, could walk from that start. A learnt policy sees only
z, not the plant. Where no candidate survives a stage, none of the betas tried there is valid:
evidence, not proof, that the step cannot be walked. The evaluation starts within 1x the paper's
box, which is harder than this nominal start.

``--first-step N`` also asks whether one beta can serve the gait's robot and the mismatched one
in their first step (:func:`first_step_overlap`), before a policy could tell them apart.

``--param-noise S`` asks it of the evaluation's param_noise episodes instead (seeds 0..N-1, each
its drawn robot and its start in the paper's box): the identifying reference walks the episode,
and the search starts where it started. Half of each state's betas are then drawn around the
periodic LQR's beta toward the robot's own fixed point (linearised, knowing the robot), and half
of the beam is kept nearest that orbit, half by margin.

``--floor-steps K`` asks the other side where the search does not walk: the smallest violation
of the env's limits that a cross-entropy search finds over beta sequences of 1..K steps
(:func:`deepest_floor`). A floor above 0 at some K: no K-step sequence it could find holds.

    python experiments/mismatch_reach.py [--beam 64] [--branch 64] [--steps 12] [--first-step N] [--json OUT]
    python experiments/mismatch_reach.py --param-noise 0.01 --episodes 100 [--beam 32] [--gait GAIT]
        [--floor-steps K] [--json OUT]
"""

from __future__ import annotations

import argparse
import collections
import itertools
import json
from collections.abc import Callable, Iterable, Sequence

import gymnasium as gym
import numpy as np
from scipy import optimize

import asym_biped_env  # noqa: F401  (registers AsymBiped-v0)
from asym_biped_env.coordinates import Stance
from asym_biped_env.envs.config import EnvConfig
from asym_biped_env.gait import Gait
from asym_biped_env.gait.robust import RELAXED, RobustLimits, closed_loop_gains
from asym_biped_env.hybrid.section import post_impact_state
from asym_biped_env.hybrid.step import StepOptions, simulate_steps
from asym_biped_env.hybrid.walk import step_violations, walk_sequences
from asym_biped_env.identification import relative_error
from asym_biped_env.model.biped import BipedModel
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import ParameterSensitivity
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS
from controllers import EventBasedController
from controllers.predictive import cross_entropy_draws, cross_entropy_update
from training.robots import MISMATCHES, SUITE_MISMATCHES, leg_difference_moved

LEG_DIFFERENCE_BINS = (0.0, 0.5, 1.0, 2.0, np.inf)  # % of a segment, as experiments/identification_bound.py


def _candidate_betas(rng: np.random.Generator, n_states: int, branch: int, beta_max: float) -> np.ndarray:
    betas = rng.uniform(-beta_max, beta_max, (n_states, branch, 6))
    betas[:, 0] = 0.0
    if branch > 1:
        betas[:, 1] *= 0.1
    return betas.reshape(-1, 6)


def _nominal_start(plant: BipedModel, gait: Gait) -> tuple[np.ndarray, np.ndarray]:
    """The plant's post-impact state (q+, dq+) from the gait's z_2*, through its own impact."""
    impact = post_impact_state(plant, gait.phase(Stance.RIGHT), gait.z_star(Stance.RIGHT)[None])
    return impact.q_plus, impact.dq_plus


def first_step_overlap(mismatches: Iterable[str], n: int, seed: int = 0) -> dict[str, dict]:
    """Of n betas drawn in the action box (a log-uniform scale in 1e-3..1 of the box times a
    uniform direction), how many make a valid first step for the gait's robot, for each
    mismatched one, and for both, each from its nominal start. A beta valid for both lets a
    policy that cannot yet tell the robots apart survive their first step."""
    config = EnvConfig.from_kwargs()
    gait, options = config.loaded_gait, config.step_options()
    rng = np.random.default_rng(seed)
    betas = config.beta(rng.uniform(-1.0, 1.0, (n, 6)) * np.exp(rng.uniform(np.log(1e-3), 0.0, (n, 1))))

    def valid(params: BipedParams) -> np.ndarray:
        plant = BipedModel(params)
        q_plus, dq_plus = _nominal_start(plant, gait)
        r = simulate_steps(plant, gait.phase(Stance.LEFT), np.repeat(q_plus, n, axis=0),
                           np.repeat(dq_plus, n, axis=0), betas, "hzd", options)
        return np.array([f is None for f in r.failure])

    on_gait = valid(gait.params)  # the same for every mismatch
    out = {}
    for name in mismatches:
        on_mismatch = valid(MISMATCHES[name](gait.params))
        out[name] = {"tried": n, "valid_gait": int(on_gait.sum()), "valid_mismatch": int(on_mismatch.sum()),
                     "valid_both": int((on_gait & on_mismatch).sum())}
    return out


# A guide for the search: (section states (n, 3) at the end of ``stance``'s predecessor, the
# stance about to be walked) -> (beta centres (n, 6), the targets (n, 3) of the steps' ends).
Guide = Callable[[np.ndarray, Stance], tuple[np.ndarray, np.ndarray]]


def _guided_betas(rng: np.random.Generator, centres: np.ndarray, branch: int, beta_max: float) -> np.ndarray:
    """Per state: its centre, then the centre plus uniform directions at log-uniform scales in
    1e-3..1 of the action box, clipped to it."""
    n = centres.shape[0]
    spread = rng.uniform(-1.0, 1.0, (n, branch, 6)) * np.exp(rng.uniform(np.log(1e-3), 0.0, (n, branch, 1)))
    spread[:, 0] = 0.0
    return np.clip(centres[:, None, :] + beta_max * spread, -beta_max, beta_max).reshape(-1, 6)


def beam_search(plant: BipedModel, gait: Gait, options: StepOptions, q_plus: np.ndarray, dq_plus: np.ndarray,
                beam: int, branch: int, steps: int, beta_scale: float, seed: int = 0,
                guide: tuple[Guide, np.ndarray] | None = None, first_branch: int | None = None) -> dict:
    """The most steps any searched beta sequence walks ``plant`` from the post-impact state
    (q_plus, dq_plus) (1, 8) at the start of left support, and each stage's outcomes.

    Unguided, the betas are draws in the action box and the beam keeps the largest margins.
    ``guide`` (the guide, the start's section state (1, 3)): half of each state's betas are
    around the guide's centre, half draws in the box; the beam keeps half by margin and half by
    the nearest to the guide's target (in boxes of the paper's perturbation). ``first_branch``:
    the betas tried from the start (default ``branch``)."""
    rng = np.random.default_rng(seed)
    stance = Stance.LEFT
    z = guide[1] if guide is not None else np.zeros((1, 3))  # the section state of each kept state
    stages, reached = [], 0
    for k in range(steps):
        width = (first_branch or branch) if k == 0 else branch  # betas tried per state
        betas = _candidate_betas(rng, q_plus.shape[0], width, beta_scale)
        target = np.zeros((len(betas), 3))  # where the guide aims each step's end
        if guide is not None:
            centres, target = guide[0](z, stance)
            half = width // 2
            betas = np.concatenate([_guided_betas(rng, centres, half, beta_scale).reshape(-1, half, 6),
                                    betas.reshape(-1, width, 6)[:, half:]], axis=1).reshape(-1, 6)
            target = np.repeat(target, width, axis=0)
        r = simulate_steps(plant, gait.phase(stance), np.repeat(q_plus, width, axis=0),
                           np.repeat(dq_plus, width, axis=0), betas, "hzd", options)
        valid = np.flatnonzero([f is None for f in r.failure])
        reasons = collections.Counter(f for f in r.failure if f is not None)
        stages.append({"step": k + 1, "tried": len(r.failure), "valid": int(valid.size),
                       "failures": dict(reasons.most_common())})
        if valid.size == 0:
            break
        reached = k + 1
        margin = np.minimum(options.friction_coefficient - r.max_friction_ratio[valid],
                            r.min_normal_force[valid] / 100.0)
        if guide is None:
            keep = valid[np.argsort(-margin)[:beam]]
        else:
            off = np.max(np.abs(r.z[valid] - target[valid]) / PAPER_PERTURBATION, axis=1)
            by_margin = valid[np.argsort(-margin)[:beam - beam // 2]]
            nearest = [i for i in valid[np.argsort(off)] if i not in set(by_margin)]
            keep = np.r_[by_margin, nearest[:beam // 2]].astype(int)
        assert r.impact is not None  # valid steps have an impact
        q_plus, dq_plus, stance = r.impact.q_plus[keep], r.impact.dq_plus[keep], stance.other
        z = r.z[keep]
    return {"steps_reached": reached, "stages": stages}


def own_orbit_guide(gait: Gait, plant: BipedModel, sensitivity: ParameterSensitivity) -> Guide:
    """The periodic LQR of the gait toward the plant's own fixed point, linearised (what the
    identifying reference aims at, knowing the robot)."""
    gains = dict(zip((Stance.LEFT, Stance.RIGHT), closed_loop_gains(gait, RobustLimits().beta_weight)))
    shift = sensitivity.orbit_shift(relative_error(plant.params, gait.params, sensitivity.fields))
    target = {s: gait.z_star(s) + shift[s] for s in shift}

    def guide(z: np.ndarray, stance: Stance) -> tuple[np.ndarray, np.ndarray]:
        beta = -(z - target[stance.other]) @ gains[stance].T  # Eq. 30
        return beta, np.repeat(target[stance][None], len(z), axis=0)

    return guide


def first_step_friction_floor(plant: BipedModel, gait: Gait, q_plus: np.ndarray, dq_plus: np.ndarray,
                              beta_scale: float, seed: int = 0, draws: int = 4096) -> dict:
    """The smallest peak friction ratio |F_t| / F_n of the first step over beta in the action box:
    ``draws`` uniform betas with every limit off but the step's own end (gait.robust.RELAXED; a
    step with a non-positive normal force counts as 10), then Nelder-Mead from the best four. A
    floor above the env's mu: no beta of the box makes that first step hold."""
    def ratios(betas: np.ndarray) -> np.ndarray:
        r = simulate_steps(plant, gait.phase(Stance.LEFT), np.repeat(q_plus, len(betas), axis=0),
                           np.repeat(dq_plus, len(betas), axis=0), betas, "hzd", RELAXED)
        whole = np.array([f is None for f in r.failure]) & (r.min_normal_force > 0)
        return np.where(whole, r.max_friction_ratio, 10.0)

    def clipped(beta: np.ndarray) -> float:  # outside the box: a penalty, so the search comes back
        return float(ratios(np.clip(beta, -beta_scale, beta_scale)[None])[0]
                     + 10.0 * np.sum(np.maximum(np.abs(beta) - beta_scale, 0.0)))

    betas = np.random.default_rng(seed).uniform(-beta_scale, beta_scale, (draws, 6))
    betas[0] = 0.0
    sampled = ratios(betas)
    found = [optimize.minimize(clipped, betas[i], method="Nelder-Mead", options={"maxfev": 600, "xatol": 1e-5})
             for i in np.argsort(sampled)[:4]]
    best = min(found, key=lambda res: res.fun)
    return {"sampled": float(sampled.min()), "optimised": float(best.fun),
            "beta": np.clip(best.x, -beta_scale, beta_scale).tolist()}


def sequence_violation(plant: BipedModel, gait: Gait, options: StepOptions, q_plus: np.ndarray,
                       dq_plus: np.ndarray, betas: np.ndarray) -> np.ndarray:
    """The worst of :func:`step_violations` over each beta sequence of ``betas`` (n, K, 6) from
    the start of left support (n,). A floor above 0 over every sequence means no K steps hold."""
    return step_violations(plant, gait, options, q_plus, dq_plus, betas)[0].max(axis=1)


def steps_walked(plant: BipedModel, gait: Gait, options: StepOptions, q_plus: np.ndarray, dq_plus: np.ndarray,
                 betas: np.ndarray) -> np.ndarray:
    """The steps each beta sequence of ``betas`` (n, K, 6) walks from (q_plus, dq_plus) (1, 8)
    under ``options`` (n,)."""
    walked = np.zeros(len(betas), dtype=int)
    for k, rows, _, held in walk_sequences(plant, gait, options, q_plus, dq_plus, betas):
        walked[rows[held]] = k + 1
    return walked


FLOOR_MARGIN = 0.03  # the violation at which violation_floor stops: 0.03 of mu, 3 N, 0.3 mm


def violation_floor(plant: BipedModel, gait: Gait, options: StepOptions, q_plus: np.ndarray, dq_plus: np.ndarray,
                    k_steps: int, beta_scale: float, seed: int = 0, start: np.ndarray | None = None,
                    population: int = 192, generations: int | None = None, restarts: int = 2) -> dict:
    """The smallest :func:`sequence_violation` of any K-step beta sequence in the action box that
    a cross-entropy search finds (``restarts`` runs of ``generations`` (default 40 + 20 K) x
    ``population``; the first from ``start`` (K, 6) when given, else from 0), and whether its
    best sequence walks K steps under the env's own limits. It stops at the first sequence with
    a violation below -FLOOR_MARGIN (a margin, so that the next K starts inside the limits). A
    floor above 0 is evidence, not proof, that no sequence of K steps holds."""
    generations = generations or 40 + 20 * k_steps
    rng = np.random.default_rng(seed)
    best_v, best = np.inf, np.zeros((k_steps, 6))
    for restart in range(restarts):
        mean = start.copy() if (start is not None and restart == 0) else np.zeros((k_steps, 6))
        spread = np.full((k_steps, 6), 0.5 * beta_scale)
        for _ in range(generations):
            betas = cross_entropy_draws(mean, spread, population, beta_scale, rng)
            betas[0] = np.clip(mean, -beta_scale, beta_scale)
            v = sequence_violation(plant, gait, options, q_plus, dq_plus, betas)
            order = np.argsort(v)
            if v[order[0]] < best_v:
                best_v, best = float(v[order[0]]), betas[order[0]].copy()
            if best_v < -FLOOR_MARGIN:
                break
            mean, spread = cross_entropy_update(mean, spread, betas[order[:population // 10]], beta_scale)
        if best_v < -FLOOR_MARGIN:
            break
    return {"steps": k_steps, "floor": best_v, "betas": best.tolist(),
            "walked_with_env_limits": int(steps_walked(plant, gait, options, q_plus, dq_plus, best[None])[0])}


def deepest_floor(plant: BipedModel, gait: Gait, options: StepOptions, q_plus: np.ndarray, dq_plus: np.ndarray,
                  max_steps: int, beta_scale: float, seed: int = 0) -> dict:
    """:func:`violation_floor` for K = 1, 2, ... ``max_steps``, each from the last K's sequence
    (one more step of beta = 0), until no K-step sequence is found: the K where it ends and the
    floor there, and the last K whose sequence walked under the env's limits."""
    start, rows = None, []
    for k in range(1, max_steps + 1):
        row = violation_floor(plant, gait, options, q_plus, dq_plus, k, beta_scale, seed,
                              None if start is None else np.vstack([start, np.zeros((1, 6))]))
        rows.append({key: row[key] for key in ("steps", "floor", "walked_with_env_limits")})
        if row["floor"] > 0:
            break
        start = np.array(row["betas"])
    found = [r["steps"] for r in rows if r["walked_with_env_limits"] == r["steps"]]
    return {"floors": rows, "no_sequence_at": rows[-1]["steps"] if rows[-1]["floor"] > 0 else None,
            "walked_steps": max(found, default=0)}


def reach(mismatch: str, beam: int, branch: int, steps: int, seed: int = 0) -> dict:
    """:func:`beam_search` on ``mismatch`` from its nominal start."""
    config = EnvConfig.from_kwargs()
    gait = config.loaded_gait
    plant = BipedModel(MISMATCHES[mismatch](gait.params))
    q_plus, dq_plus = _nominal_start(plant, gait)
    found = beam_search(plant, gait, config.step_options(), q_plus, dq_plus, beam, branch, steps, config.beta_scale,
                        seed)
    return {"mismatch": mismatch, **found}


def param_noise_reach(param_noise: float, seeds: Iterable[int], beam: int, branch: int, steps: int,
                      first_branch: int | None = None, gait_name: str | None = None,
                      floor_steps: int = 0) -> list[dict]:
    """Each seeded param_noise episode of the evaluation (its robot, its start in the paper's
    box): the steps the reference walks (of PAPER_WALK_STEPS) and the beam search's from the same
    start, with the robot's leg-length difference moved; on the env's default gait or ``gait_name``
    (a gait file or name). ``floor_steps``: where the search does not walk ``steps``, also the
    :func:`deepest_floor` up to that many steps."""
    env = gym.make("AsymBiped-v0", observe_impact=True, param_noise=param_noise, gait=gait_name)
    policy = EventBasedController.from_env(env, design="identified")
    config = env.unwrapped.config  # type: ignore[attr-defined]
    gait, options = config.loaded_gait, config.step_options()
    rows = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        walkers = env.unwrapped._walkers  # type: ignore[attr-defined]  # the episode's robot and start
        plant, q_plus, dq_plus = walkers.models[0], walkers.q_plus[:1].copy(), walkers.dq_plus[:1].copy()
        z_start = walkers.z_prev[:1].copy()
        state, walked, terminated = None, 0, False
        while walked < PAPER_WALK_STEPS and not terminated:
            action, state = policy.predict(obs, state)
            obs, _, terminated, _, _ = env.step(action)
            walked += 0 if terminated else 1
        guide = own_orbit_guide(gait, plant, policy.identifying.sensitivity)  # type: ignore[union-attr]
        found = beam_search(plant, gait, options, q_plus, dq_plus, beam, branch, steps, config.beta_scale, seed,
                            (guide, z_start), first_branch)
        if found["steps_reached"] == 0:
            found["first_step_friction_floor"] = first_step_friction_floor(plant, gait, q_plus, dq_plus,
                                                                           config.beta_scale, seed)
        if floor_steps > 0 and found["steps_reached"] < steps:
            found["violation_floor"] = deepest_floor(plant, gait, options, q_plus, dq_plus, floor_steps,
                                                     config.beta_scale, seed)
            print(f"seed {seed}: search {found['steps_reached']} steps; {found['violation_floor']}", flush=True)
        rows.append({"seed": seed, "leg_difference_moved": leg_difference_moved(plant.params, gait.params),
                     "reference_walked": walked, **found})
    return rows


def _param_noise_table(rows: list[dict], steps: int) -> list[str]:
    """By the leg-length difference moved: the reference's walks, and the beam search's."""
    lines = [("| leg-length difference moved | robots | the reference walks 50 steps | the search walks "
             f"{steps} steps | the search's steps reached (median) |"), "|---|---|---|---|---|"]
    for lo, hi in itertools.pairwise(LEG_DIFFERENCE_BINS):
        inside = [r for r in rows if lo <= r["leg_difference_moved"] < hi]
        if inside:
            lines.append(f"| {lo:g}-{hi:g} % | {len(inside)} | "
                         f"{sum(r['reference_walked'] >= PAPER_WALK_STEPS for r in inside)} | "
                         f"{sum(r['steps_reached'] >= steps for r in inside)} | "
                         f"{np.median([r['steps_reached'] for r in inside]):g} |")
    floors = [(r["seed"], r["first_step_friction_floor"]["optimised"])
              for r in rows if "first_step_friction_floor" in r]
    if floors:
        lines.append("\nNo valid first step; the smallest peak friction ratio of any first step found (seed: ratio): "
                     + ", ".join(f"{seed}: {ratio:.3g}" for seed, ratio in floors))
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--beam", type=int, default=64, help="states kept per stage (default 64)")
    parser.add_argument("--branch", type=int, default=64, help="betas tried per kept state (default 64)")
    parser.add_argument("--steps", type=int, default=12, help="walking steps searched (default 12)")
    parser.add_argument("--mismatch", nargs="*", default=list(SUITE_MISMATCHES), choices=list(MISMATCHES))
    parser.add_argument("--first-step", type=int, default=0, metavar="N",
                        help="also draw N betas and count those valid for the first step of the gait's robot, "
                             "of the mismatched one, and of both (default 0: not done)")
    parser.add_argument("--param-noise", type=float, default=None, metavar="S",
                        help="instead of --mismatch: the evaluation's param_noise S episodes (--episodes of them), "
                             "each from its own start, beside the reference's walk")
    parser.add_argument("--episodes", type=int, default=40, help="param_noise episodes (default 40)")
    parser.add_argument("--seeds", type=int, nargs="*", help="these param_noise episodes instead of 0..episodes-1")
    parser.add_argument("--first-branch", type=int, default=None,
                        help="betas tried from the start (default --branch)")
    parser.add_argument("--gait", default=None, help="--param-noise: this gait file or name instead of the default")
    parser.add_argument("--floor-steps", type=int, default=0, metavar="K",
                        help="--param-noise: where the search does not walk --steps, the smallest violation of the "
                             "env's limits of any beta sequence of 1..K steps (a cross-entropy search; default 0: "
                             "not done)")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.beam < 1 or args.branch < (2 if args.param_noise is not None else 1) or args.floor_steps < 0:
        parser.error(f"--beam must be >= 1, --branch >= 1 (>= 2 with --param-noise: half of them are guided) and "
                     f"--floor-steps >= 0; found {args.beam}, {args.branch}, {args.floor_steps}")
    print(f"beam {args.beam} x branch {args.branch}, {args.steps} steps, betas in the action box\n")
    rows: list[dict] = []
    if args.param_noise is not None:
        seeds = args.seeds if args.seeds else range(args.episodes)
        rows = param_noise_reach(args.param_noise, seeds, args.beam, args.branch, args.steps, args.first_branch,
                                 args.gait, args.floor_steps)
        print("\n".join(_param_noise_table(rows, args.steps)))
        args.mismatch = []
    else:
        print("| mismatch | steps some beta sequence walks | valid / tried per stage |")
        print("|---|---|---|")
    for name in args.mismatch:
        row = reach(name, args.beam, args.branch, args.steps)
        rows.append(row)
        per_stage = ", ".join(f"{s['valid']}/{s['tried']}" for s in row["stages"])
        print(f"| {name} | {row['steps_reached']} of {args.steps} | {per_stage} |", flush=True)
    if args.first_step > 0:
        print(f"\nFirst step from the nominal start, {args.first_step} betas:\n")
        print("| mismatch | valid for the gait's robot | for the mismatched one | for both |")
        print("|---|---|---|---|")
        overlaps = first_step_overlap([row["mismatch"] for row in rows], args.first_step)
        for row in rows:
            overlap = row["first_step"] = overlaps[row["mismatch"]]
            print(f"| {row['mismatch']} | {overlap['valid_gait']} | {overlap['valid_mismatch']} | "
                  f"{overlap['valid_both']} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"beam": args.beam, "branch": args.branch, "first_branch": args.first_branch, "steps": args.steps,
                       "gait": args.gait or "default", "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
