"""Study: does a gait with short steps tolerate leg-length errors better? (issue 24, part 3)

On the default gait the left step lasts 0.62 s, rho(A) = 20, and one leg segment 1 % off moves
the first step 9.5-11.4 boxes of q2. paper-x1's steps last 0.40 / 0.38 s, its rho(A) is 0.83
and the first step moves 3.6-4.1 boxes, but it runs its left support at a friction ratio of
0.55 and walks the paper's box 2-6 %. This study:

1. starts from paper-x1 and meets the default gait's margins (``pipeline.DEFAULT_LIMITS``:
   friction ratio <= 0.35, normal force >= 35 N, ...) by SLSQP on effort per distance
   (``design_gait``, x1^- free), then closes the orbit under the tight integrator: ``short.json``;
2. runs the default pipeline's robust stages on it (corner walks of the LQR closed loop,
   0.3x .. 1x the box; ``design_default_gait(start=...)``): ``short_robust.json``.

Each stage writes its gait file into ``--out`` and is skipped when that file exists; the robust
stage resumes from its checkpoint. Then it prints, per gait, the step times, rho(A) and the first
step's leg sensitivity, for ``asym-biped gait sensitivity --gait FILE`` and ``asym-biped
evaluate --suite model_error --env-kwargs gait=FILE`` to take further.

    python experiments/short_steps.py [--out runs/short-steps] [--iterations 300]
"""

from __future__ import annotations

import argparse
import json
import pathlib
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from asym_biped_env import load_gait
from asym_biped_env.gait import pipeline
from asym_biped_env.gait.design import GaitDesignProblem, design_gait
from asym_biped_env.gait.io import save_gait
from asym_biped_env.model import Stance
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import parameter_sensitivity, phase_map, poincare_jacobian, spectral_radius
from asym_biped_env.published import PAPER_PERTURBATION

PAPER_X1 = pathlib.Path(pipeline.__file__).with_name("data") / "paper_x1_gait.json"
LEGS = ("L1", "L2", "L4", "L5")


def short_gait(iterations: int) -> dict:
    """paper-x1 brought to the default gait's margins, its orbit closed (a gait file's content)."""
    source = json.loads(PAPER_X1.read_text())
    params = BipedParams()
    x1 = np.r_[source["x_minus"]["left"]["q"], source["x_minus"]["left"]["dq"]]
    problem = GaitDesignProblem(params, x1, free_x1=True, limits=pipeline.DEFAULT_LIMITS)
    result = design_gait(problem, pipeline._start_vector(problem, source), max_iterations=iterations,
                         stages=("optimal",))
    vector, closing = pipeline._close(params, result.vector, pipeline.DEFAULT_LIMITS, False)
    tight = GaitDesignProblem(params, vector[-16:], free_x1=True, limits=pipeline.DEFAULT_LIMITS,
                              options=replace(problem.options, dt=pipeline.TIGHT.dt))
    record = {"pipeline": "experiments/short_steps.py: paper-x1 at the default margins",
              "stages": result.stages + closing}
    return pipeline._finish(tight, vector, record, result.runtime_s)


def describe(path: pathlib.Path) -> str:
    gait = load_gait(str(path))
    times = [float(phase_map(gait, s, gait.z_star(s.other)[None]).step_time[0]) for s in (Stance.LEFT, Stance.RIGHT)]
    rho = spectral_radius(poincare_jacobian(gait)[0])
    sens = parameter_sensitivity(gait, fields=LEGS)
    first = np.abs(0.01 * sens.first_step[0]) / PAPER_PERTURBATION[0]  # boxes of q2 per 1 % of each segment
    return (f"| {path.name} | {times[0]:.2f} / {times[1]:.2f} | {rho:.3g} | {first.min():.1f}-{first.max():.1f} | "
            f"{gait.design.get('closed_loop_success_1x', {})} |")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/short-steps")
    parser.add_argument("--iterations", type=int, default=300, help="SLSQP iterations of the first stage")
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    short, robust, checkpoint = out / "short.json", out / "short_robust.json", out / "robust_checkpoint.json"
    if not short.exists():
        save_gait(short, short_gait(args.iterations))
    if not robust.exists():
        start = json.loads((checkpoint if checkpoint.exists() else short).read_text())
        def keep(data: dict) -> None:
            checkpoint.write_text(json.dumps(data))

        data = pipeline.design_default_gait(start=start, checkpoint=keep)
        save_gait(robust, data)
    print("| gait | step times left / right (s) | rho(A) | first step, q2 boxes per 1 % of a leg segment | "
          "LQR 1x success per output selection |")
    print("|---|---|---|---|---|")
    for path in (PAPER_X1, short, robust):
        print(describe(path), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
