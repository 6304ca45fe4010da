"""``asym-biped gait design``: the deterministic pipeline that produces the shipped gait.

1. ``x1^-`` is the paper's published pre-impact state, projected onto the ground (its
   3-decimal rounding leaves the foot 2e-6 m up).
2. The free variables (``x2^-`` and ``alpha_{1,2}``, ``alpha_{1,3}``) start from ``SEED``.
3. In each of the ``ROUNDS``, SLSQP minimises effort per distance under periodicity and
   every validity margin, then the orbit is closed under the tight integrator (RK4, 0.5 ms)
   by least squares. ``--resume`` continues from a file written after some of the rounds.
4. ``q2*(theta)`` is taken from the orbit itself; the output selections are ranked and the
   best heuristic one becomes the gait's default.
"""

from __future__ import annotations

import time
from dataclasses import asdict, replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.outputs import resolve_selection
from asym_biped_env.gait.design import (DesignLimits, GaitDesignProblem, design_gait, gait_from_vector,
                                        project_to_ground)
from asym_biped_env.gait.gait import orbit_roll_profiles
from asym_biped_env.gait.io import gait_to_dict
from asym_biped_env.hybrid.step import StepOptions
from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.params import BipedParams
from asym_biped_env.published import ALPHA_LEFT_MIDDLE, PRE_IMPACT

__all__ = ["PUBLISHED_X1_MINUS", "PUBLISHED_GUESS", "SEED", "TIGHT", "FAST", "design_default_gait"]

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
# an independent implementation of this model (reference_orbit.json of the design notes):
# x2^- and the Bezier rows alpha_{1,2}, alpha_{1,3}. The paper's own x2^-, alpha_{1,2},
# alpha_{1,3} are not periodic here; least squares from them reaches an orbit of the family
# with a negative normal force, which SLSQP does not leave within a practical budget.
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


def _start_vector(problem: GaitDesignProblem, data: dict) -> NDArray:
    """The decision vector of a gait file (x2^- and the middle Bezier rows), bit-exact."""
    right = data["x_minus"]["right"]
    middle = np.array(data["phases"]["left"]["alpha"])[2:problem.degrees[0] - 1]
    return problem.pack(np.r_[right["q"], right["dq"]], (middle,))


def design_default_gait(params: BipedParams | None = None, rounds=ROUNDS, start: dict | None = None,
                        verbose: bool = False) -> dict:
    """Run the pipeline; returns the gait file's content (see :mod:`asym_biped_env.gait.io`).

    ``rounds``: (SLSQP iterations, DesignLimits) per round. ``start``: the content of a gait
    file this pipeline wrote after its first k rounds; the run continues with the remaining
    rounds (the result is the same as a run from the start).
    """
    from asym_biped_env.gait.selection import CANDIDATE_SELECTIONS, rank_output_selections
    from asym_biped_env.poincare import fixed_point_residual

    t0 = time.perf_counter()
    params = params or BipedParams()
    model = BipedModel(params)
    q1 = project_to_ground(model, PUBLISHED_X1_MINUS[0], Stance.LEFT)
    x1 = np.concatenate([q1, PUBLISHED_X1_MINUS[1]])
    problem = GaitDesignProblem(params, x1, limits=rounds[0][1])
    stages, done, runtime = [], 0, 0.0
    if start is None:
        vector = problem.pack(np.r_[SEED["x2_minus_q"], SEED["x2_minus_dq"]],
                              (np.array([SEED["alpha_1_2"], SEED["alpha_1_3"]]),))
    else:
        if BipedParams.from_dict(start["params"]) != params:
            raise ValueError("the start gait was designed for other parameters")
        vector = _start_vector(problem, start)
        stages = list(start["design"]["stages"])
        done = sum(1 for st in stages if st["stage"] == "optimal")
        runtime = float(start["design"].get("runtime_s", 0.0))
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
    gait = gait_from_vector(tight, vector)
    rolls = orbit_roll_profiles(gait, TIGHT)
    gait = gait.with_outputs("actuated", rolls)
    gait = replace(gait, phases={s: replace(p, roll=rolls[s]) for s, p in gait.phases.items()})

    ranking = rank_output_selections(gait, CANDIDATE_SELECTIONS, options=FAST)
    usable = [r for r in ranking if r["name"] != "actuated" and np.isfinite(r["rho"])
              and min(r["sigma_left"], r["sigma_right"]) >= limits.min_decoupling_sigma]
    best = usable[0] if usable else next(r for r in ranking if r["name"] == "actuated")
    heuristic = resolve_selection((best["left"], best["right"]))

    evaluation = tight.evaluate(vector[None])
    margins = dict(zip(tight.inequality_names(), evaluation["inequality"][0].tolist()))
    sim = evaluation["simulation"]
    steps = {s: sim["steps"][s] for s in (Stance.LEFT, Stance.RIGHT)}
    period = float(sum(steps[s].step_time[0] for s in steps))
    lengths = {s.name.lower(): float(steps[s].step_length[0]) for s in steps}
    design = {
        "pipeline": __name__,
        "free_variables": ["x2_minus (q, dq)"] + [f"alpha_{{1,{k}}}" for k in range(2, tight.degrees[0] - 1)],
        "rounds": [[n, asdict(lim)] for n, lim in rounds],
        "fixed": "x1_minus: the published value projected onto the ground",
        "degrees": list(problem.degrees),
        "objective": "integral |u|^2 dt over both steps / sum of step lengths (N^2 m s)",
        "objective_value": float(evaluation["objective"][0]),
        "limits": asdict(limits),
        "margins": margins,
        "stages": stages,
        "residual_tight": float(np.linalg.norm(evaluation["residual"][0])),
        "step_time_s": {s.name.lower(): float(steps[s].step_time[0]) for s in steps},
        "step_length_m": lengths,
        "period_s": period,
        "speed_m_per_s": sum(lengths.values()) / period,
        "peak_torque_Nm": {s.name.lower(): float(steps[s].peak_torque[0]) for s in steps},
        "ranking": [{k: (v if k != "eigenvalues" else [[e.real, e.imag] for e in v]) for k, v in r.items()}
                    for r in ranking],
        "default_heuristic": best["name"],
        "runtime_s": runtime + time.perf_counter() - t0,
    }
    data = gait_to_dict(gait, rolls, heuristic, design)
    data["design"]["fixed_point_residual_fast"] = _residuals(data, fixed_point_residual)
    return data


def _residuals(data: dict, fixed_point_residual) -> dict:
    """||P(z*) - z*|| of the saved gait under the tight and the fast integrators."""
    import json
    import pathlib
    import tempfile

    from asym_biped_env.gait.io import load_gait

    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "gait.json"
        path.write_text(json.dumps(data))
        gait = load_gait(path, outputs="actuated")
        return {name: float(np.linalg.norm(fixed_point_residual(gait, opts)["return"]))
                for name, opts in (("tight", TIGHT), ("fast", FAST))}
