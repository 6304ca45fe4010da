"""Study: a gait whose first step hardly moves with the robot's leg lengths (issue 24, part 3)

Under param_noise 0.01 the identifying reference walks 42 % of the paper's box; the robots it
loses have leg-length differences of 1-2 %, and on ten of them no beta makes the first step hold.
The first step's end moves 8-11 boxes of the paper's perturbation in q2 per 1 % of a leg segment
(``gait.robust.leg_sensitivity``), while the robot's own fixed point moves 1-2: a leg-length error
moves the touchdown theta (by about 0.009 rad per 1 %), and the joints' slope there carries into
the next step's roll. The leg-error walks of ``leg_tolerant.py`` fail outright at 1 % and give the
optimiser nothing to follow; this sensitivity is smooth.

Each stage continues the default gait's robust design (``gait.robust.maximise_robust_margin``,
SLSQP on the smallest of the 1x corner walks' margins) with the margins
``max_leg_sensitivity - |leg_sensitivity|`` (boxes) in the same epigraph, a smaller bound each
stage (``STAGES``: bound, SLSQP iterations), keeping periodicity and the default nominal margins.
The walks and the sensitivity use the gait's torso-roll outputs, as the env does. A checkpoint
after each stage (``checkpoint.json``, ``stage_k.json`` in ``--out``) lets a run resume; then the
orbit is closed under the tight integrator and written as ``leg_insensitive.json``, for
``experiments/mismatch_reach.py`` and ``asym-biped evaluate --suite model_error``.

    python experiments/leg_insensitive.py [--out runs/leg-insensitive] [--stages 5]
    python experiments/leg_insensitive.py --evaluate GAIT [GAIT ...] [--episodes 100]

``--evaluate`` measures each gait file instead: the leg sensitivity of its first step and of its
fixed point, rho(A), beta's authority, how often the first step holds with beta = 0 under
param_noise (0.005, 0.01, 0.02), and the walks (50 steps) of the event-based designs at 1x and
param_noise 0.01, on the evaluation's seeds.
"""

from __future__ import annotations

import argparse
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from asym_biped_env.gait import pipeline
from asym_biped_env.gait.design import GaitDesignProblem
from asym_biped_env.gait.robust import (
    RobustLimits,
    closed_loop_gains,
    corner_margins,
    leg_sensitivity,
    walked_gait,
)

STAGES = ((8.0, 30), (6.0, 30), (4.0, 30), (3.0, 30), (2.0, 30))


def margins_line(problem: GaitDesignProblem, vector: np.ndarray, limits: RobustLimits) -> str:
    """The smallest corner margin and the largest leg sensitivity of ``vector`` (walked with the study's outputs)."""
    gait = walked_gait(problem, vector, pipeline.STUDY_SELECTION)
    corners = corner_margins(gait, closed_loop_gains(gait, limits.beta_weight), limits)
    return f"corners {corners.min():.3f}, leg sensitivity {np.abs(leg_sensitivity(gait)).max():.2f} boxes per 1 %"


REFERENCE_VARIANTS: dict[str, dict[str, Any]] = {
    "lqr": {"design": "lqr"}, "identified": {"design": "identified"},
    "identified, beta weight 0.1": {"design": "identified", "lqr_beta_weight": 0.1}}


def evaluate(path: str, episodes: int) -> None:
    """The ``--evaluate`` lines of one gait file."""
    from asym_biped_env.envs.config import EnvConfig
    from asym_biped_env.gait.io import load_gait
    from asym_biped_env.gait.robust import beta_authority
    from asym_biped_env.poincare import parameter_sensitivity, poincare_jacobian, spectral_radius
    from asym_biped_env.published import PAPER_PERTURBATION
    from controllers import EventBasedController, ZeroAction
    from training.evaluation import Condition
    from training.rollout import run_condition

    gait = load_gait(path)
    own = parameter_sensitivity(gait, fields=("L1", "L2", "L4", "L5")).fixed_point[0] * 0.01 / PAPER_PERTURBATION[0]
    print(f"{path}: first step's q2 per 1 % of L1 L2 L4 L5 {np.round(leg_sensitivity(gait)[0], 2).tolist()} boxes, "
          f"own fixed point's {np.round(own, 2).tolist()}; rho(A) {spectral_radius(poincare_jacobian(gait)[0]):.2f}; "
          f"sigma_min(F_v) {np.round(beta_authority(gait), 4).tolist()}", flush=True)
    for noise in (0.005, 0.01, 0.02):
        held = run_condition(Condition("model_error", param_noise=noise), {"beta0": ZeroAction()}, episodes, 0,
                             {"gait": path}, max_steps=1)["beta0"]["success_rate"]
        print(f"  param_noise {noise}: the first step holds with beta = 0 in {100 * held:.0f} %", flush=True)
    config = EnvConfig.from_kwargs(gait=path, mode="hzd", observe_impact=True)
    policies = {name: EventBasedController(config.loaded_gait, beta_scale=config.beta_scale,
                                           observation_scale=config.observation_scale,
                                           options=config.step_options(), **kw)
                for name, kw in REFERENCE_VARIANTS.items()}
    for condition in (Condition("paper"), Condition("model_error", param_noise=0.01)):
        walks = run_condition(condition, policies, episodes, 0, {"gait": path})
        rates = ", ".join(f"{name} {100 * r['success_rate']:.0f} %" for name, r in walks.items())
        print(f"  {condition.name}: {rates}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/leg-insensitive")
    parser.add_argument("--stages", type=int, default=len(STAGES), help="how many of STAGES to run")
    parser.add_argument("--evaluate", nargs="+", metavar="GAIT", help="measure these gait files instead")
    parser.add_argument("--episodes", type=int, default=100, help="--evaluate: episodes per condition")
    args = parser.parse_args(argv)
    if args.evaluate:
        for path in args.evaluate:
            evaluate(path, args.episodes)
        return 0
    stages = [({"stage": "leg-insensitive", "max_leg_sensitivity": bound},
               RobustLimits(scale=1.0, max_leg_sensitivity=bound), iterations)
              for bound, iterations in STAGES[:args.stages]]
    out = pathlib.Path(args.out)
    problem, vector, log, runtime = pipeline.run_study_stages(out, stages, keep_best=True,
                                                              describe=margins_line)
    record = {"pipeline": "experiments/leg_insensitive.py: the default gait, its first step's leg sensitivity bounded",
              "leg_insensitive_stages": [list(st) for st in STAGES[:args.stages]]}
    data = pipeline.close_study_gait(out / "leg_insensitive.json", problem, vector, log, runtime, record)
    print(f"wrote {out / 'leg_insensitive.json'}: success 1x {data['design']['closed_loop_success_1x']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
