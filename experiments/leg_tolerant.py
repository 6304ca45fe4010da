"""Study: can the gait design hold the robot's leg-length errors as margins? (issue 24, part 3)

Under param_noise 0.01 the identifying reference walks 42 % of the paper's box: robots whose
leg-length difference moved by 1 % or more fail in their first steps, even knowing the robot.
This study continues the default gait's robust design (``gait.robust.maximise_robust_margin``)
with a second set of walks inside the same epigraph: robots with each leg segment
(``robust.MODEL_ERROR_FIELDS``) changed by +-e, each regulated by the periodic LQR to its own
fixed point (linearised, what the identifying reference aims at once it knows the robot), from
the gait's z_2* or from the corners of a box. The 1x corner walks on the gait's robot stay in.
The walks use the gait's heuristic outputs (torso roll), as the env does.

Each stage (``STAGES``: e, the box of the model-error starts, SLSQP iterations) writes a
checkpoint into ``--out`` (``checkpoint.json``, and ``stage_k.json``); a run resumes from it.
Then the orbit is closed under the tight integrator and written as ``leg_tolerant.json``, for
``asym-biped evaluate --suite model_error --env-kwargs gait=FILE``.

    python experiments/leg_tolerant.py [--out runs/leg-tolerant] [--stages 5] [--one-step]
"""

from __future__ import annotations

import argparse
import pathlib
from collections.abc import Sequence

import numpy as np

from asym_biped_env.gait import pipeline
from asym_biped_env.gait.design import GaitDesignProblem
from asym_biped_env.gait.robust import (
    FAILED,
    RobustLimits,
    closed_loop_gains,
    corner_margins,
    model_error_margins,
    model_error_sensitivity,
    walked_gait,
)

STAGES = ((0.005, 0.0, 30), (0.0075, 0.0, 30), (0.01, 0.0, 30), (0.01, 0.3, 30), (0.01, 0.6, 30), (0.01, 1.0, 30))
# --one-step: each robot's walk is one step from its own fixed point (linearised), so that up to
# 2 % a walk ends with finite (if negative) margins instead of failing outright; each stage keeps
# its best iterate (maximise_robust_margin's keep_best).
ONE_STEP_STAGES = ((0.01, 0.0, 30), (0.0125, 0.0, 30), (0.015, 0.0, 30), (0.0175, 0.0, 30), (0.02, 0.0, 30))


def margins_line(problem: GaitDesignProblem, vector: np.ndarray, limits: RobustLimits) -> str:
    """The smallest corner and model-error margins of ``vector`` (walked with the study's outputs)."""
    gait = walked_gait(problem, vector, pipeline.STUDY_SELECTION)
    gains = closed_loop_gains(gait, limits.beta_weight)
    corners = corner_margins(gait, gains, limits)
    errors = model_error_margins(gait, gains, model_error_sensitivity(gait), limits)
    return (f"corners {corners.min():.3f}, model errors {errors.min():.3f} "
            f"(failed {int(np.sum(errors.min(axis=1) <= FAILED))} of {len(errors)})")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/leg-tolerant")
    parser.add_argument("--stages", type=int, default=None, help="how many of the stages to run (default all)")
    parser.add_argument("--one-step", action="store_true", help="ONE_STEP_STAGES: one-step model-error walks")
    args = parser.parse_args(argv)
    chosen = (ONE_STEP_STAGES if args.one_step else STAGES)[:args.stages]
    steps = 1 if args.one_step else 0
    stages = [({"stage": "leg-tolerant", "model_error": error, "model_error_scale": box},
               RobustLimits(scale=1.0, model_error=error, model_error_scale=box, model_error_steps=steps), iterations)
              for error, box, iterations in chosen]
    out = pathlib.Path(args.out)
    problem, vector, log, runtime = pipeline.run_study_stages(out, stages, keep_best=args.one_step,
                                                              describe=margins_line)
    record = {"pipeline": "experiments/leg_tolerant.py: the default gait with leg-length model-error walks",
              "leg_tolerant_stages": [list(st) for st in chosen],
              "model_error_steps": steps or RobustLimits().steps}
    data = pipeline.close_study_gait(out / "leg_tolerant.json", problem, vector, log, runtime, record)
    print(f"wrote {out / 'leg_tolerant.json'}: success 1x {data['design']['closed_loop_success_1x']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
