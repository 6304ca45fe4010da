"""``asym-biped gait design``: the deterministic pipelines that produce the shipped gaits.

``design_default_gait`` (the gait ``"default"``):

1. The start is :data:`MARGINS_SEED`, an orbit with the nominal margins met, with x1^- free.
   It is closed under the tight integrator (RK4, 0.5 ms).
2. Continuation over growing boxes of the paper's perturbation. At each stage SLSQP raises
   the smallest margin of the closed loop (periodic LQR) walked from the box's corners
   (:mod:`asym_biped_env.gait.robust`), keeping periodicity and :data:`DEFAULT_LIMITS`.
3. The orbit is closed again; ``q2*(theta)`` is taken from the orbit, and the output
   selections are ranked. The gait's heuristic selection is the usable one whose closed loop
   walks most often from the paper's box.

A checkpoint after every stage lets ``--resume`` continue.

``design_paper_outputs_gait`` (for a gait ``"paper-outputs"``): from the default gait, SLSQP
rounds constrain the paper's C1/C2 decoupling along both steps, with the default gait's nominal
margins; the closed orbit is then checked on the dense output. On this model that check fails
(:class:`NoGaitFound`, with the evidence), so no such gait ships.

``design_paper_x1_gait`` (the gait ``"paper-x1"``):

1. ``x1^-`` is the paper's published pre-impact state, projected onto the ground (its
   3-decimal rounding leaves the foot 2e-6 m up).
2. The free variables (``x2^-`` and ``alpha_{1,2}``, ``alpha_{1,3}``) start from ``SEED``.
3. In each of the ``ROUNDS``, SLSQP minimises effort per distance under periodicity and
   every validity margin. Then the orbit is closed under the tight integrator by least
   squares.
"""

from __future__ import annotations

import json
import pathlib
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.outputs import resolve_selection
from asym_biped_env.gait.design import DesignLimits, GaitDesignProblem, design_gait, gait_from_vector, project_to_ground
from asym_biped_env.gait.io import gait_to_dict
from asym_biped_env.gait.orbit import orbit_roll_profiles
from asym_biped_env.gait.selection import CANDIDATE_SELECTIONS
from asym_biped_env.hybrid.step import StepOptions
from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.params import BipedParams
from asym_biped_env.published import ALPHA_LEFT_MIDDLE, PRE_IMPACT

if TYPE_CHECKING:
    from asym_biped_env.constraints.gait import Gait
    from asym_biped_env.gait.robust import RobustLimits

__all__ = ["PUBLISHED_X1_MINUS", "PUBLISHED_GUESS", "SEED", "MARGINS_SEED", "TIGHT", "FAST", "ROBUST_STAGES",
           "design_default_gait", "design_paper_x1_gait", "design_paper_outputs_gait", "PIPELINES", "NoGaitFound",
           "continue_default_gait"]

# Paper Sect. 4: x1^- (end of left support), the design's fixed boundary state, and the
# published values of the free variables (x2^-, alpha_{1,2}, alpha_{1,3}).
PUBLISHED_X1_MINUS = PRE_IMPACT[Stance.LEFT]
PUBLISHED_GUESS = {
    "x2_minus_q": PRE_IMPACT[Stance.RIGHT][0].tolist(),
    "x2_minus_dq": PRE_IMPACT[Stance.RIGHT][1].tolist(),
    "alpha_1_2": ALPHA_LEFT_MIDDLE[0].tolist(),
    "alpha_1_3": ALPHA_LEFT_MIDDLE[1].tolist(),
}

# Starting point of the free variables: a periodic orbit near the published guess, found by
# an independent implementation of this model (tests/data/reference_orbit.json; see
# docs/conventions.md, "Orbits in the repository"): x2^- and the Bezier rows alpha_{1,2},
# alpha_{1,3}. The paper's own x2^-, alpha_{1,2}, alpha_{1,3} are not periodic here; least
# squares from them reaches an orbit of the family with a negative normal force, which SLSQP
# does not leave within a practical budget.
SEED = {
    "x2_minus_q": [-0.342726, 0.045049, 0.322218, -0.455513, -0.059478, 0.016027, -0.819277, 0.270173],
    "x2_minus_dq": [-0.27965, 0.598777, -1.882974, -1.138102, 0.846882, 0.419675, -2.458942, -1.667538],
    "alpha_1_2": [0.979252, -1.939325, -0.193263, 0.444801, -0.534986, 0.238233],
    "alpha_1_3": [1.025843, -0.831544, 0.073878, 0.286573, -0.958324, 1.565126],
}

TIGHT = StepOptions(dt=5e-4)  # the tight integrator that closes the orbit
FAST = StepOptions()  # the default (env) integrator: adaptive DOP853, rtol = atol = 1e-8


# The design rounds: SLSQP iterations and the limits of each round; every round ends with the
# orbit closed under the tight integrator. The first round from SEED meets every limit but
# the friction margin; the next two tighten the friction ratio to 0.45 (mu = 0.6), so that
# perturbed and beta-shifted steps keep some margin.
ROUNDS = ((150, DesignLimits()), (100, replace(DesignLimits(), max_friction_ratio=0.45)),
          (100, replace(DesignLimits(), max_friction_ratio=0.45)))


# The default gait: x1^- free, nominal margins of 0.4 m g and a friction ratio of 0.35
# (0.25 below mu = 0.6), and the closed loop's margins from the corners of the paper's box.
DEFAULT_LIMITS = replace(DesignLimits(), min_normal_force=35.0, max_friction_ratio=0.35)
# Its start: a period-2 orbit with those nominal margins met, found by an independent search on
# a separate implementation of this model (docs/conventions.md, "Orbits in the repository"):
# x2^-, the Bezier rows alpha_{1,2}, alpha_{1,3} of left support, and x1^-.
MARGINS_SEED = {
    "x1_minus": [-0.36611529994132297, 0.004573790392781721, 0.3160398942308384, -0.24708884915064566,
                 0.04728253448562902, 0.06538269307448968, -0.547525430360703, 0.1858051110247737,
                 -1.2018498759946648, -0.5226594650490722, 0.11357276364440931, 0.24147428386415773,
                 -0.14549277614238423, 0.05314707042901058, 1.4277772985930037, -0.04568420731159333],
    "x2_minus": [-0.34025967543904306, 0.031489445514416875, 0.32610105141094464, -0.42812061488022396,
                 -0.008976744878231642, 0.015663801877544212, -0.825856497844579, 0.2894333652581036,
                 -0.22551609036132955, 0.6331845968009144, -1.8319507861943307, -1.1824914881164341,
                 0.8930207303858232, 0.4335589549302833, -2.413793860661586, -1.6776960001699925],
    "alpha_1_2": [1.0267167612970898, -1.910822668164281, -0.1617469557740443, 0.4156438693895565,
                  -0.5621561595594916, 0.21813822623562387],
    "alpha_1_3": [0.9907748921220902, -0.8573133841506391, 0.05777876911609852, 0.300809674803742,
                  -0.9342251374249125, 1.5883710927820178],
}
# Continuation of the closed-loop robustness: the corner boxes (x the paper's), SLSQP
# iterations per stage, and the trust box of each stage.
# A stage whose box has a corner walk that fails outright from the stage's start is replaced by
# one halfway from the last box reached (at least MIN_SCALE_STEP larger), at most
# MAX_ROBUST_STAGES stages in all.
ROBUST_STAGES = ((0.3, 40), (0.5, 40), (0.6, 40), (0.7, 40), (0.8, 40), (0.9, 40), (1.0, 40))
ROBUST_TRUST = 0.03
MIN_SCALE_STEP = 0.02
MAX_ROBUST_STAGES = 14


def _resumed(start: dict, params: BipedParams) -> tuple[list, float]:
    """The design log and runtime of a gait file or checkpoint a pipeline wrote; refused when it
    was designed for other parameters."""
    if BipedParams.from_dict(start["params"]) != params:
        raise ValueError("the start gait was designed for other parameters")
    return list(start["design"]["stages"]), float(start["design"].get("runtime_s", 0.0))


def _start_vector(problem: GaitDesignProblem, data: dict) -> NDArray:
    """The decision vector of a gait file or checkpoint, bit-exact: x2^-, the middle Bezier
    rows, and x1^- when the problem leaves it free."""
    left, right = data["x_minus"]["left"], data["x_minus"]["right"]
    middle = np.array(data["phases"]["left"]["alpha"])[2:problem.degrees[0] - 1]
    return problem.pack(np.r_[right["q"], right["dq"]], (middle,), np.r_[left["q"], left["dq"]])


def design_paper_x1_gait(params: BipedParams | None = None, rounds: Sequence[tuple[int, DesignLimits]] = ROUNDS,
                         start: dict | None = None, verbose: bool = False) -> dict:
    """The pipeline of the gait ``"paper-x1"`` (x1^- fixed at the published value); returns the
    gait file's content (see :mod:`asym_biped_env.gait.io`).

    ``rounds``: (SLSQP iterations, DesignLimits) per round. ``start``: the content of a gait
    file this pipeline wrote after its first k rounds; the run continues with the remaining
    rounds (the result is the same as a run from the start).
    """
    t0 = time.perf_counter()
    params = params or BipedParams()
    model = BipedModel(params)
    q1 = project_to_ground(model, PUBLISHED_X1_MINUS[0], Stance.LEFT)
    x1 = np.concatenate([q1, PUBLISHED_X1_MINUS[1]])
    problem = GaitDesignProblem(params, x1, limits=rounds[0][1])
    stages: list[dict] = []
    done, runtime = 0, 0.0
    if start is None:
        vector = problem.pack(np.r_[SEED["x2_minus_q"], SEED["x2_minus_dq"]],
                              (np.array([SEED["alpha_1_2"], SEED["alpha_1_3"]]),))
    else:
        stages, runtime = _resumed(start, params)
        vector = _start_vector(problem, start)
        done = sum(1 for st in stages if st["stage"] == "optimal")
    for iterations, limits in rounds[done:]:
        problem = GaitDesignProblem(params, x1, limits=limits)
        result = design_gait(problem, vector, max_iterations=iterations, stages=("optimal",), verbose=verbose)
        # Close the orbit under the tight integrator.
        tight = GaitDesignProblem(params, x1, limits=limits, options=replace(problem.options, dt=TIGHT.dt))
        closed = design_gait(tight, result.vector, max_iterations=20, stages=("periodic",), verbose=verbose)
        vector = closed.vector
        stages += [{**st, "limits": asdict(limits)} if st["stage"] == "optimal" else st
                   for st in result.stages + closed.stages]
    limits = rounds[-1][1]
    tight = GaitDesignProblem(params, x1, limits=limits, options=replace(problem.options, dt=TIGHT.dt))
    record = {
        "pipeline": f"{__name__}.design_paper_x1_gait",
        "free_variables": ["x2_minus (q, dq)"] + [f"alpha_{{1,{k}}}" for k in range(2, tight.degrees[0] - 1)],
        "rounds": [[n, asdict(lim)] for n, lim in rounds],
        "fixed": "x1_minus: the published value projected onto the ground",
        "stages": stages,
    }
    return _finish(tight, vector, record, runtime + time.perf_counter() - t0)


def _close(params: BipedParams, vector: NDArray, limits: DesignLimits, verbose: bool) -> tuple:
    """The orbit closed under the tight integrator (x1^- free); (vector, its stages)."""
    x1 = vector[-16:]
    tight = GaitDesignProblem(params, x1, free_x1=True, limits=limits,
                              options=replace(GaitDesignProblem(params, x1).options, dt=TIGHT.dt))
    closed = design_gait(tight, vector, max_iterations=20, stages=("periodic",), verbose=verbose)
    return closed.vector, closed.stages


def design_default_gait(params: BipedParams | None = None, stages: Sequence[tuple[float, int]] = ROBUST_STAGES,
                        start: dict | None = None, verbose: bool = False,
                        checkpoint: Callable[[dict], None] | None = None) -> dict:
    """The pipeline of the default gait; returns the gait file's content.

    1. Start from :data:`MARGINS_SEED`, x1^- free, and close it under the tight integrator.
    2. For each (scale, iterations) of ``stages``, raise the smallest margin of the closed
       loop (periodic LQR) walked from the corners of scale x the paper's box, keeping
       periodicity and :data:`DEFAULT_LIMITS` (:func:`~asym_biped_env.gait.robust.maximise_robust_margin`);
       a box with a corner walk that fails outright at the stage's start is approached in
       smaller steps (:func:`_reachable_scale`).
    3. Close the orbit under the tight integrator; q2* profiles, output ranking, record.

    ``start``: a gait file, or a checkpoint, this pipeline wrote after some of the stages; the
    run continues with the others. ``checkpoint(data)``, if given, is called after every stage
    with a checkpoint (the decision vector's states and Bezier rows, and the log so far).
    """
    from asym_biped_env.gait.robust import RobustLimits, closed_loop_gains, corner_margins, maximise_robust_margin

    t0 = time.perf_counter()
    params = params or BipedParams()
    seed = MARGINS_SEED
    x1 = np.array(seed["x1_minus"])
    problem = GaitDesignProblem(params, x1, free_x1=True, limits=DEFAULT_LIMITS)
    log, runtime = [], 0.0
    if start is None:
        vector = problem.pack(np.array(seed["x2_minus"]), (np.array([seed["alpha_1_2"], seed["alpha_1_3"]]),), x1)
        vector, closing = _close(params, vector, DEFAULT_LIMITS, verbose)
        log += closing
    else:
        log, runtime = _resumed(start, params)
        vector = _start_vector(problem, start)
    reached = max([st["scale"] for st in log if st["stage"] == "robust"], default=0.0)
    for _ in range(MAX_ROBUST_STAGES - sum(st["stage"] == "robust" for st in log)):
        targets = [(scale, n) for scale, n in stages if scale > reached + 1e-12]
        if not targets:
            break
        scale = _reachable_scale(problem, vector, reached, targets[0][0])
        vector, trace = maximise_robust_margin(problem, vector, RobustLimits(scale=scale), targets[0][1],
                                               ROBUST_TRUST, verbose)
        log.append({"stage": "robust", "scale": scale, "iterations": len(trace), "final": trace[-1]})
        reached = scale
        if checkpoint is not None:
            checkpoint(_checkpoint(problem, vector, params, log, runtime + time.perf_counter() - t0))
    vector, closing = _close(params, vector, DEFAULT_LIMITS, verbose)
    log += closing
    tight = GaitDesignProblem(params, vector[-16:], free_x1=True, limits=DEFAULT_LIMITS,
                              options=replace(problem.options, dt=TIGHT.dt))
    gait = gait_from_vector(tight, vector)
    robust_limits = RobustLimits(scale=stages[-1][0])
    corner = corner_margins(gait, closed_loop_gains(gait, robust_limits.beta_weight), robust_limits)
    record = {
        "pipeline": f"{__name__}.design_default_gait",
        "free_variables": ["x2_minus (q, dq)", "alpha_{1,2}", "alpha_{1,3}", "x1_minus (q, dq)"],
        "start": "MARGINS_SEED (an independent search's orbit with the nominal margins met)",
        "robust_stages": [list(st) for st in stages],
        "robust_limits": asdict(robust_limits),
        "corner_margins": corner.tolist(),
        "stages": log,
    }
    return _finish(tight, vector, record, runtime + time.perf_counter() - t0)


def _reachable_scale(problem: GaitDesignProblem, vector: NDArray, reached: float, target: float) -> float:
    """The target box, or a smaller one halfway from the box already reached while some corner's
    walk fails outright there (a failed walk gives the optimiser no gradient)."""
    from asym_biped_env.gait.robust import FAILED, RobustLimits, closed_loop_gains, corner_margins

    gait = gait_from_vector(problem, vector)
    gains = closed_loop_gains(gait, RobustLimits().beta_weight)
    scale = target
    while scale - reached > MIN_SCALE_STEP:
        if np.all(corner_margins(gait, gains, RobustLimits(scale=scale)) > FAILED):
            return scale
        scale = 0.5 * (reached + scale)
    return scale


def continue_default_gait(checkpoint: pathlib.Path) -> tuple[GaitDesignProblem, NDArray, list, float]:
    """For a study that continues the default gait's design: its design problem (x1^- free,
    :data:`DEFAULT_LIMITS`), and the decision vector, design log and runtime of ``checkpoint``
    when it exists (a :func:`_checkpoint` file), else of the shipped default gait with an empty
    log."""
    from asym_biped_env.gait.io import gait_path

    resumed = checkpoint.exists()
    start = json.loads((checkpoint if resumed else gait_path("default")).read_text())
    log = list(start["design"]["stages"]) if resumed else []
    runtime = float(start["design"].get("runtime_s", 0.0)) if resumed else 0.0
    x1 = np.r_[start["x_minus"]["left"]["q"], start["x_minus"]["left"]["dq"]]
    problem = GaitDesignProblem(BipedParams.from_dict(start["params"]), x1, free_x1=True, limits=DEFAULT_LIMITS)
    return problem, _start_vector(problem, start), log, runtime


# The shipped default gait's heuristic outputs (a name of gait.selection.CANDIDATE_SELECTIONS):
# a study that continues the default gait's design walks with them, as the env does.
DEFAULT_GAIT_HEURISTIC = "torso roll (q5 -> q_Tor_F)"
STUDY_SELECTION = CANDIDATE_SELECTIONS[DEFAULT_GAIT_HEURISTIC]

# A stage of a study that continues the default gait's robust design: what its log records of
# it (a dict with the key "stage", the study's name), its limits and its SLSQP iterations.
StudyStage = tuple[dict, "RobustLimits", int]


def run_study_stages(out: pathlib.Path, stages: Sequence[StudyStage], keep_best: bool = False,
                     describe: Callable[[GaitDesignProblem, NDArray, RobustLimits], str] | None = None,
                     ) -> tuple[GaitDesignProblem, NDArray, list, float]:
    """Continue the default gait's design (or ``out/checkpoint.json``) with the stages the
    checkpoint has not run yet: each ``gait.robust.maximise_robust_margin`` with its limits
    (trust :data:`ROBUST_TRUST`), the walks with :data:`STUDY_SELECTION`; a checkpoint
    (``checkpoint.json`` and ``stage_k.json`` in ``out``) after each. ``describe(problem,
    vector, limits)`` is printed before and after each stage. Returns the problem, the vector,
    the log and the runtime."""
    from asym_biped_env.gait.robust import maximise_robust_margin

    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.json"
    problem, vector, log, runtime = continue_default_gait(checkpoint)
    names = {entry["stage"] for entry, _, _ in stages}
    done = sum(st["stage"] in names for st in log)
    for entry, limits, iterations in stages[done:]:
        t0 = time.perf_counter()
        if describe is not None:
            print(f"stage {entry}: from {describe(problem, vector, limits)}", flush=True)
        vector, trace = maximise_robust_margin(problem, vector, limits, iterations, ROBUST_TRUST, verbose=True,
                                               selection=STUDY_SELECTION, keep_best=keep_best)
        if describe is not None:
            print(f"  to {describe(problem, vector, limits)}", flush=True)
        runtime += time.perf_counter() - t0
        log.append({**entry, "iterations": len(trace), "final": trace[-1]})
        saved = json.dumps(_checkpoint(problem, vector, problem.params, log, runtime))
        checkpoint.write_text(saved)
        (out / f"stage_{len(log)}.json").write_text(saved)  # to finish at this stage: as checkpoint.json
    return problem, vector, log, runtime


def close_study_gait(path: pathlib.Path, problem: GaitDesignProblem, vector: NDArray, log: list, runtime: float,
                     record: dict) -> dict:
    """Close a study's orbit under the tight integrator and write its gait file to ``path``, with
    ``record`` (and the stages of ``log``) as its design record and the default gait's heuristic
    outputs; returns the file's content."""
    from asym_biped_env.gait.io import save_gait

    t0 = time.perf_counter()
    vector, closing = _close(problem.params, vector, DEFAULT_LIMITS, False)
    tight = GaitDesignProblem(problem.params, vector[-16:], free_x1=True, limits=DEFAULT_LIMITS,
                              options=replace(problem.options, dt=TIGHT.dt))
    data = _finish(tight, vector, {**record, "stages": log + closing}, runtime + time.perf_counter() - t0,
                   heuristic=DEFAULT_GAIT_HEURISTIC)
    save_gait(path, data)
    return data


def _checkpoint(problem: GaitDesignProblem, vector: NDArray, params: BipedParams, log: list, runtime: float) -> dict:
    """What ``start`` needs to resume: the states and the left Bezier rows of ``vector``."""
    x1m, x2m, middle = problem.unpack(vector[None])
    alpha = np.zeros((problem.degrees[0] + 1, 6))
    alpha[2:problem.degrees[0] - 1] = middle[0][0]
    return {"format": "asym-biped-gait-checkpoint/1", "params": params.to_dict(),
            "x_minus": {"left": {"q": x1m[0, :8].tolist(), "dq": x1m[0, 8:].tolist()},
                        "right": {"q": x2m[0, :8].tolist(), "dq": x2m[0, 8:].tolist()}},
            "phases": {"left": {"alpha": alpha.tolist()}}, "design": {"stages": log, "runtime_s": runtime}}


# The gait "paper-outputs": the paper's own C1/C2 as the heuristic outputs (Sect. 3.1). The
# design constrains their sigma_min >= 0.05 at accepted points at most PAPER_OUTPUTS_CHECK_STEP
# apart; the result is then checked on the 0.5 ms dense output. From the shipped gaits the
# determinant of C1's decoupling matrix changes sign in left support (default gait at s = 0.442,
# paper-x1 at 0.374) and SLSQP only moves the collapse between its check points, so the check
# refuses the candidate (NoGaitFound). From an orbit with one sign (experiments/c1c2_gait.py)
# the rounds reach a regular gait within the margins; none ships (docs/reproduction.md).
PAPER_OUTPUTS_LIMITS = replace(DEFAULT_LIMITS, min_decoupling_sigma=0.05)
PAPER_OUTPUTS_CHECK_STEP = 0.003  # s
PAPER_OUTPUTS_ROUNDS = (100, 100, 100, 100)  # SLSQP iterations per round; a checkpoint after each


def design_paper_outputs_gait(params: BipedParams | None = None, rounds: Sequence[int] = PAPER_OUTPUTS_ROUNDS,
                              start: dict | None = None, verbose: bool = False,
                              checkpoint: Callable[[dict], None] | None = None,
                              check_step: float = PAPER_OUTPUTS_CHECK_STEP,
                              limits: DesignLimits = PAPER_OUTPUTS_LIMITS) -> dict:
    """The pipeline of the gait ``"paper-outputs"``; returns the gait file's content.

    1. Start from the shipped default gait, x1^- free.
    2. Each round: SLSQP minimises effort per distance under periodicity, :data:`PAPER_OUTPUTS_LIMITS`
       and the paper's C1/C2 decoupling (sigma_min >= 0.05 on both steps, checked densely).
    3. Close the orbit under the tight integrator; the gait's heuristic selection is C1/C2.

    ``start``: a checkpoint this pipeline wrote (or one in its format from another orbit); the
    run continues with the remaining rounds. ``check_step``: s, the largest spacing of the
    accepted points at which the decoupling is constrained. ``limits``: the margins and C1/C2's
    smallest sigma_min (``min_decoupling_sigma``), in the rounds and in the dense check.
    """
    from asym_biped_env.constraints.outputs import PAPER_C1, PAPER_C2
    from asym_biped_env.gait.io import gait_path

    t0 = time.perf_counter()
    params = params or BipedParams()
    begin = start or json.loads(gait_path("default").read_text())
    log, runtime = _resumed(begin, params)
    if start is None:  # the default gait's own record is not this pipeline's
        log, runtime = [], 0.0
    x1 = np.r_[begin["x_minus"]["left"]["q"], begin["x_minus"]["left"]["dq"]]
    problem = GaitDesignProblem(params, x1, free_x1=True, heuristic=(PAPER_C1, PAPER_C2), limits=limits)
    problem.options = replace(problem.options, max_step=check_step)
    vector = _start_vector(problem, begin)
    for iterations in rounds[sum(st["stage"] == "optimal" for st in log):]:
        result = design_gait(problem, vector, max_iterations=iterations, stages=("optimal",), verbose=verbose)
        vector = result.vector
        log += result.stages
        if checkpoint is not None:
            checkpoint(_checkpoint(problem, vector, params, log, runtime + time.perf_counter() - t0))
    vector, closing = _close(params, vector, limits, verbose)
    tight = GaitDesignProblem(params, vector[-16:], free_x1=True, heuristic=(PAPER_C1, PAPER_C2),
                              limits=limits, options=replace(problem.options, dt=TIGHT.dt))
    record = {
        "pipeline": f"{__name__}.design_paper_outputs_gait",
        "free_variables": ["x2_minus (q, dq)", "alpha_{1,2}", "alpha_{1,3}", "x1_minus (q, dq)"],
        "start": "the shipped default gait",
        "rounds": list(rounds),
        "decoupling_check_step_s": check_step,
        "stages": log + closing,
    }
    data = _finish(tight, vector, record, runtime + time.perf_counter() - t0, heuristic="paper (C1, C2)")
    _check_dense_decoupling(data, limits.min_decoupling_sigma)
    return data


class NoGaitFound(RuntimeError):
    """A pipeline's candidate fails a requirement; ``data`` is the candidate's file content with
    the evidence in its design record."""

    def __init__(self, message: str, data: dict):
        super().__init__(message)
        self.data = data


def _check_dense_decoupling(data: dict, min_sigma: float) -> None:
    """The heuristic decoupling of a gait file on the 0.5 ms dense output, into its record;
    NoGaitFound when sigma_min falls below ``min_sigma`` anywhere."""
    from asym_biped_env.gait.io import gait_from_dict
    from asym_biped_env.gait.selection import decoupling_collapse

    gait = gait_from_dict(data, outputs="heuristic")
    collapse = decoupling_collapse(gait, gait.selection)
    data["design"]["decoupling_dense"] = collapse
    worst = min(collapse, key=lambda phase: collapse[phase]["min_sigma"])
    c = collapse[worst]
    if c["min_sigma"] < min_sigma:
        raise NoGaitFound(
            f"the heuristic decoupling matrix's sigma_min is {c['min_sigma']:.2g} < {min_sigma} at s = "
            f"{c['at_s']:.3f} of {worst} support on the dense output (its determinant changes sign at s = "
            f"{c['det_sign_changes_at_s']}; the roll rate at s = {c['roll_rate_sign_changes_at_s']})", data)


PIPELINES: dict[str, Callable[..., dict]] = {"default": design_default_gait, "paper-x1": design_paper_x1_gait,
             "paper-outputs": design_paper_outputs_gait}


def _finish(tight: GaitDesignProblem, vector: NDArray, record: dict, runtime: float,
            heuristic: str | None = None) -> dict:
    """The gait file of a closed orbit: q2* profiles, the output ranking and the design record.
    ``heuristic``: the gait's heuristic selection (a name of the ranking); by default the
    usable selection whose closed loop walks most often."""
    from asym_biped_env.gait.selection import CANDIDATE_SELECTIONS, rank_output_selections
    from asym_biped_env.poincare import fixed_point_residual

    t0 = time.perf_counter()
    limits = tight.limits
    gait = gait_from_vector(tight, vector)
    rolls = orbit_roll_profiles(gait, TIGHT)
    gait = gait.with_outputs("actuated", rolls)
    gait = replace(gait, phases={s: replace(p, roll=rolls[s]) for s, p in gait.phases.items()})

    ranking = rank_output_selections(gait, CANDIDATE_SELECTIONS, options=FAST)
    usable = [r for r in ranking if r["name"] != "actuated" and np.isfinite(r["rho"])
              and min(r["sigma_left"], r["sigma_right"]) >= limits.min_decoupling_sigma]
    success = {r["name"]: _closed_loop_success(gait, r, rolls) for r in usable}
    # The gait's heuristic selection: the usable one whose closed loop walks most often from
    # the paper's box (ties: the healthier decoupling), not the smallest rho(A) alone.
    best = max(usable, key=lambda r: (success[r["name"]], min(r["sigma_left"], r["sigma_right"])), default=None)
    best = best or next(r for r in ranking if r["name"] == "actuated")
    if heuristic is not None:
        best = next(r for r in ranking if r["name"] == heuristic)
        success.setdefault(heuristic, _closed_loop_success(gait, best, rolls))
    selection = resolve_selection((best["left"], best["right"]))

    evaluation = tight.evaluate(vector[None])
    margins = dict(zip(tight.inequality_names(), evaluation["inequality"][0].tolist()))
    sim = evaluation["simulation"]
    steps = {s: sim["steps"][s] for s in (Stance.LEFT, Stance.RIGHT)}
    period = float(sum(steps[s].step_time[0] for s in steps))
    lengths = {s.name.lower(): float(steps[s].step_length[0]) for s in steps}
    design = {
        **record,
        "degrees": list(tight.degrees),
        "objective": "integral |u|^2 dt over both steps / sum of step lengths (N^2 m s)",
        "objective_value": float(evaluation["objective"][0]),
        "limits": asdict(limits),
        "margins": margins,
        "residual_tight": float(np.linalg.norm(evaluation["residual"][0])),
        "step_time_s": {s.name.lower(): float(steps[s].step_time[0]) for s in steps},
        "step_length_m": lengths,
        "period_s": period,
        "speed_m_per_s": sum(lengths.values()) / period,
        "peak_torque_Nm": {s.name.lower(): float(steps[s].peak_torque[0]) for s in steps},
        "ranking": [{k: (v if k != "eigenvalues" else [[e.real, e.imag] for e in v]) for k, v in r.items()}
                    for r in ranking],
        "default_heuristic": best["name"],
        "closed_loop_success_1x": success,
        "runtime_s": runtime + time.perf_counter() - t0,
    }
    data = gait_to_dict(gait, rolls, selection, design)
    data["design"]["fixed_point_residual_fast"] = _residuals(data, fixed_point_residual)
    return data


def _closed_loop_success(gait: Gait, ranked: dict, rolls: dict) -> float:
    """Success of the periodic LQR closed loop with one output selection: 100 seeded walks of
    50 steps from the paper's box (:func:`~asym_biped_env.gait.robust.closed_loop_success`)."""
    from asym_biped_env.gait.robust import RobustLimits, closed_loop_gains, closed_loop_success

    selected = gait.with_outputs((ranked["left"], ranked["right"]), rolls)
    try:
        gains = closed_loop_gains(selected, RobustLimits().beta_weight)
    except (RuntimeError, ValueError):  # no Jacobians (a perturbed step fails) or no LQR
        return 0.0
    return closed_loop_success(selected, gains, scale=1.0)


def _residuals(data: dict, fixed_point_residual: Callable[[Gait, StepOptions], dict]) -> dict:
    """||P(z*) - z*|| of the saved gait under the tight and the fast integrators."""
    from asym_biped_env.gait.io import gait_from_dict

    gait = gait_from_dict(data, outputs="actuated")
    return {name: float(np.linalg.norm(fixed_point_residual(gait, opts)["return"]))
            for name, opts in (("tight", TIGHT), ("fast", FAST))}
