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

    python experiments/mismatch_reach.py [--beam 64] [--branch 64] [--steps 12] [--first-step N] [--json OUT]
"""

from __future__ import annotations

import argparse
import collections
import json
from collections.abc import Iterable, Sequence

import numpy as np

from asym_biped_env.coordinates import Stance
from asym_biped_env.envs.config import EnvConfig
from asym_biped_env.gait import Gait
from asym_biped_env.hybrid.section import pre_impact_state
from asym_biped_env.hybrid.step import simulate_steps
from asym_biped_env.model.biped import BipedModel
from asym_biped_env.params import BipedParams
from training.robots import MISMATCHES, SUITE_MISMATCHES


def _candidate_betas(rng: np.random.Generator, n_states: int, branch: int, beta_max: float) -> np.ndarray:
    betas = rng.uniform(-beta_max, beta_max, (n_states, branch, 6))
    betas[:, 0] = 0.0
    if branch > 1:
        betas[:, 1] *= 0.1
    return betas.reshape(-1, 6)


def _nominal_start(plant: BipedModel, gait: Gait) -> tuple[np.ndarray, np.ndarray]:
    """The plant's post-impact state (q+, dq+) from the gait's z_2*, through its own impact."""
    q, dq, _ = pre_impact_state(plant, gait.phase(Stance.RIGHT), gait.z_star(Stance.RIGHT)[None])
    impact = plant.impact(q, dq, Stance.RIGHT)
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


def reach(mismatch: str, beam: int, branch: int, steps: int, seed: int = 0) -> dict:
    """The most steps any searched beta sequence walks on ``mismatch``, and each stage's outcomes."""
    config = EnvConfig.from_kwargs()
    gait, options = config.loaded_gait, config.step_options()
    plant = BipedModel(MISMATCHES[mismatch](gait.params))
    rng = np.random.default_rng(seed)
    q_plus, dq_plus = _nominal_start(plant, gait)
    stance = Stance.LEFT
    stages, reached = [], 0
    for k in range(steps):
        betas = _candidate_betas(rng, q_plus.shape[0], branch, config.beta_scale)
        r = simulate_steps(plant, gait.phase(stance), np.repeat(q_plus, branch, axis=0),
                           np.repeat(dq_plus, branch, axis=0), betas, "hzd", options)
        valid = np.flatnonzero([f is None for f in r.failure])
        reasons = collections.Counter(f for f in r.failure if f is not None)
        stages.append({"step": k + 1, "tried": len(r.failure), "valid": int(valid.size),
                       "failures": dict(reasons.most_common())})
        if valid.size == 0:
            break
        reached = k + 1
        margin = np.minimum(options.friction_coefficient - r.max_friction_ratio[valid],
                            r.min_normal_force[valid] / 100.0)
        keep = valid[np.argsort(-margin)[:beam]]
        assert r.impact is not None  # valid steps have an impact
        q_plus, dq_plus, stance = r.impact.q_plus[keep], r.impact.dq_plus[keep], stance.other
    return {"mismatch": mismatch, "steps_reached": reached, "stages": stages}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--beam", type=int, default=64, help="states kept per stage (default 64)")
    parser.add_argument("--branch", type=int, default=64, help="betas tried per kept state (default 64)")
    parser.add_argument("--steps", type=int, default=12, help="walking steps searched (default 12)")
    parser.add_argument("--mismatch", nargs="*", default=list(SUITE_MISMATCHES), choices=list(MISMATCHES))
    parser.add_argument("--first-step", type=int, default=0, metavar="N",
                        help="also draw N betas and count those valid for the first step of the gait's robot, "
                             "of the mismatched one, and of both (default 0: not done)")
    parser.add_argument("--json", help="write the results to this JSON file")
    args = parser.parse_args(argv)
    print(f"beam {args.beam} x branch {args.branch}, {args.steps} steps, betas in the action box\n")
    print("| mismatch | steps some beta sequence walks | valid / tried per stage |")
    print("|---|---|---|")
    rows = []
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
            json.dump({"beam": args.beam, "branch": args.branch, "steps": args.steps, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
