"""Study: can the gait design make Eq. 42 as printed walk the paper's box? (issue 25, part 1)

Eq. 42 (``K_v = (1 - 1/m) F_v^+ A_v``, m = 4, no clipping) walks the default gait's box corners at
0.1x with its margins kept and fails outright from 0.3x: its gains reach 31 rad per unit of z,
because F_v's smallest singular value is 0.003-0.004 (the authority of beta along F's weak
direction). This study continues the default gait's robust design
(``gait.robust.maximise_robust_margin``) with the corner walks of Eq. 42's closed loop
(``RobustLimits(design="paper")``) on the torso-roll outputs the env uses, over growing boxes;
a box with a corner walk that fails outright at a stage's start is approached halfway from the
last box reached (a failed walk gives the optimiser no gradient).

Each stage writes ``stage_k.json`` into ``--out``, and ``checkpoint.json`` when its box is walked
with every margin kept (a run resumes from it); the first stage that keeps no margin ends the
continuation. It prints, per stage, the smallest corner margin, F_v's smallest singular values
and Eq. 42's closed-loop success from 40 seeded walks of the 1x box.

    python experiments/eq42_gait.py [--out runs/eq42-gait] [--stages N]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from collections.abc import Sequence

import numpy as np

from asym_biped_env.gait import pipeline
from asym_biped_env.gait.design import GaitDesignProblem
from asym_biped_env.gait.robust import (
    FAILED,
    RobustLimits,
    beta_authority,
    closed_loop_gains,
    closed_loop_success,
    corner_margins,
    maximise_robust_margin,
    walked_gait,
)

SELECTION = pipeline.STUDY_SELECTION  # the default gait's heuristic outputs
SCALES = (0.1, 0.125, 0.15, 0.175, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0)  # x the paper's box
ITERATIONS, TRUST, MIN_SCALE_STEP = 30, 0.03, 0.01


def describe(problem: GaitDesignProblem, vector: np.ndarray, scale: float) -> dict:
    """Eq. 42's smallest corner margin at ``scale``, sigma_min(F_v) and its 1x success (40 walks)."""
    gait = walked_gait(problem, vector, SELECTION)
    gains = closed_loop_gains(gait, 0.01, design="paper")
    sigma = beta_authority(gait).tolist()
    return {"corner_margin": float(corner_margins(gait, gains, RobustLimits(scale=scale, design="paper")).min()),
            "sigma_min_F": sigma, "max_abs_gain": float(max(np.abs(k).max() for k in gains)),
            "success_1x": closed_loop_success(gait, gains, 1.0, walks=40)}


def reachable(problem: GaitDesignProblem, vector: np.ndarray, reached: float, target: float) -> float:
    """``target``, or halfway from ``reached`` while a corner walk fails outright there."""
    gait = walked_gait(problem, vector, SELECTION)
    gains = closed_loop_gains(gait, 0.01, design="paper")
    scale = target
    while scale - reached > MIN_SCALE_STEP:
        if np.all(corner_margins(gait, gains, RobustLimits(scale=scale, design="paper")) > FAILED):
            return scale
        scale = 0.5 * (reached + scale)
    return scale


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/eq42-gait")
    parser.add_argument("--stages", type=int, default=20, help="robust stages at most")
    parser.add_argument("--min-authority", type=float, default=0.0,
                        help="sigma_min(F_v) each phase keeps, rad per rad (RobustLimits.min_authority; 0: free)")
    args = parser.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.json"
    problem, vector, log, runtime = pipeline.continue_default_gait(checkpoint)
    params = problem.params
    reached = max([st["scale"] for st in log], default=0.0)
    print(f"start: {describe(problem, vector, SCALES[0])}", flush=True)
    while len(log) < args.stages:
        targets = [s for s in SCALES if s > reached + 1e-12]
        if not targets:
            break
        t0 = time.perf_counter()
        scale = reachable(problem, vector, reached, targets[0])
        limits = RobustLimits(scale=scale, design="paper", min_authority=args.min_authority)
        candidate, trace = maximise_robust_margin(problem, vector, limits, ITERATIONS, TRUST, selection=SELECTION,
                                                   keep_best=True)
        runtime += time.perf_counter() - t0
        figures = describe(problem, candidate, scale)
        stage = {"stage": "eq42-robust", "scale": scale, "min_authority": args.min_authority, "iterations": len(trace),
                 "final": trace[-1], **figures}
        print(f"stage {len(log) + 1}: scale {scale:g}: {figures} ({time.perf_counter() - t0:.0f} s)", flush=True)
        saved = json.dumps(pipeline._checkpoint(problem, candidate, params, [*log, stage], runtime))
        (out / f"stage_{len(log) + 1}.json").write_text(saved)
        if figures["corner_margin"] < 0:  # the box is not walked with its margins: the continuation ends here
            print(f"stopped: at {scale:g}x Eq. 42's corner walks keep no margin; the checkpoint stays at {reached:g}x")
            break
        log.append(stage)
        vector, reached = candidate, scale
        checkpoint.write_text(saved)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
