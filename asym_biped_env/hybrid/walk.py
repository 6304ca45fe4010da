"""Multi-step walking: the hybrid system (Eq. 7) under a step-level policy for beta.

A walk starts at the end of right support, at ``z_2* + deviation`` on ``S_2^1 ∩ Z_2``
(the paper's initial condition for Figs. 6-7), and alternates left and right support. The
policy is called at each impact with the stance of the phase that starts and the section
coordinate of the phase that ended, and returns beta for Eq. 23.

:func:`walk_sequences` walks many given beta sequences from one post-impact state, a batch a
step, and :func:`step_violations` measures how far each of their steps is from the env's limits:
what a planner over beta sequences scores.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.coordinates import N_U, Stance, theta_of
from asym_biped_env.hybrid.section import pre_impact_state
from asym_biped_env.hybrid.step import (
    IMPACT_IMPULSE,
    NO_LIFT_OFF,
    RELAXED,
    StepOptions,
    StepResult,
    simulate_step,
    simulate_steps,
)
from asym_biped_env.model.biped import BipedModel
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS

__all__ = ["WalkResult", "walk", "walk_sequences", "step_violations", "FAILED_STEP"]

FAILED_STEP = 10.0  # step_violations: a step that fails even with the limits off is at least this

Policy = Callable[[Stance, NDArray], NDArray]


@dataclass
class WalkResult:
    z: list = field(default_factory=list)  # section coordinate after each completed step
    stance: list = field(default_factory=list)  # stance of each completed step
    beta: list = field(default_factory=list)  # beta used in each step
    deviation: list = field(default_factory=list)  # ||z - z*|| after each completed step
    failure: str | None = None  # reason of the step that failed, None if all steps completed
    steps_before_fall: int | None = None  # completed steps before the failure (None: no failure)
    trajectories: list = field(default_factory=list)  # per step (theta, dtheta, q2, dq2) when recorded
    initial_deviation: float = 0.0

    @property
    def completed(self) -> int:
        return len(self.z)

    @property
    def final_deviation(self) -> float:
        return float(self.deviation[-1]) if self.deviation else float("nan")

    @property
    def max_abs_beta(self) -> float:
        return float(np.max(np.abs(self.beta))) if self.beta else 0.0


def walk(gait: Gait, policy: Policy | None = None, deviation: NDArray = PAPER_PERTURBATION,
         n_steps: int = PAPER_WALK_STEPS, mode: str = "hzd", options: StepOptions | None = None,
         record: bool = False) -> WalkResult:
    """Walk ``n_steps`` steps from ``z_2* + deviation``; a failure ends the walk (a result, not an error)."""
    model = gait.model
    options = replace(options or StepOptions(), record=record)
    z_prev = gait.z_star(Stance.RIGHT) + np.asarray(deviation, dtype=float)
    q_m, dq_m, _ = pre_impact_state(model, gait.phase(Stance.RIGHT), z_prev)
    q_m, dq_m = q_m[0], dq_m[0]
    prev = Stance.RIGHT
    out = WalkResult(initial_deviation=float(np.linalg.norm(deviation)))
    for k in range(n_steps):
        stance = prev.other
        beta = np.zeros(N_U) if policy is None else np.asarray(policy(stance, z_prev), dtype=float)
        imp = model.impact(q_m, dq_m, prev)
        if imp.impulse[2] <= 0 or imp.trailing_foot_velocity[2] <= 0:
            out.failure = IMPACT_IMPULSE if imp.impulse[2] <= 0 else NO_LIFT_OFF
            out.steps_before_fall = k
            return out
        r = simulate_step(model, gait.phase(stance), imp.q_plus, imp.dq_plus, beta, mode, options)
        if record and r.trajectory is not None and len(r.trajectory["t"]):
            q, dq = r.trajectory["q"], r.trajectory["dq"]
            out.trajectories.append({"stance": int(stance),
                                     "theta": theta_of(q), "dtheta": theta_of(dq),
                                     "q2": q[:, 1], "dq2": dq[:, 1]})
        if r.failure is not None and r.impact is None:
            out.failure = r.failure
            out.steps_before_fall = k
            return out
        out.z.append(r.z)
        out.stance.append(int(stance))
        out.beta.append(beta)
        out.deviation.append(float(np.linalg.norm(r.z - gait.z_star(stance))))
        if r.failure is not None:  # the impact at the end of this step is not valid
            out.failure = r.failure
            out.steps_before_fall = k + 1
            return out
        z_prev, q_m, dq_m, prev = r.z, r.q_minus, r.dq_minus, stance
    return out


def walk_sequences(model: BipedModel, gait: Gait, options: StepOptions, q_plus: NDArray, dq_plus: NDArray,
                   betas: NDArray, stance: Stance = Stance.LEFT) -> Iterator[tuple[int, NDArray, StepResult, NDArray]]:
    """Walk the beta sequences ``betas`` (n, K, 6) of the robot ``model`` from (q_plus, dq_plus)
    (1, 8) at the start of ``stance`` under ``options``, one batch a step: yields (k, the rows of
    the sequences whose first k steps held, their step k, which of those held it)."""
    n, k_steps = betas.shape[:2]
    rows = np.arange(n)
    q, dq = np.repeat(q_plus, n, axis=0), np.repeat(dq_plus, n, axis=0)
    for k in range(k_steps):
        r = simulate_steps(model, gait.phase(stance), q, dq, betas[rows, k], "hzd", options)
        held = np.array([f is None for f in r.failure])
        yield k, rows, r, held
        if not held.any():
            return
        assert r.impact is not None  # some step of the batch reached its impact
        q, dq, rows, stance = r.impact.q_plus[held], r.impact.dq_plus[held], rows[held], stance.other


def step_violations(model: BipedModel, gait: Gait, options: StepOptions, q_plus: NDArray, dq_plus: NDArray,
                    betas: NDArray, stance: Stance = Stance.LEFT) -> tuple[NDArray, NDArray]:
    """The violation of the step limits ``options`` in each step of each beta sequence of ``betas``
    (n, K, 6) walked from (q_plus, dq_plus) (1, 8) at the start of ``stance``, in units of the
    limits (n, K): the friction ratio over mu (during the step and of the impact's impulse), the
    normal force under ``options.min_normal_force`` per 100 N, the swing foot below the scuff
    tolerance per cm, the trailing foot's lift-off speed under 0 per 0.1 m/s; FAILED_STEP + K - k for a
    step k that fails even with those limits off (RELAXED: theta reversal, a missed impact, a
    non-positive impulse), and the same for the steps after it. A step the env accepts has a
    violation <= 0. Also the section states at each step's end (n, K, 3; NaN after a failure)."""
    n, k_steps = betas.shape[:2]
    violation, z = np.full((n, k_steps), np.nan), np.full((n, k_steps, 3), np.nan)
    for k, rows, r, held in walk_sequences(model, gait, RELAXED, q_plus, dq_plus, betas, stance):
        impulse = r.impact.impulse if r.impact is not None else np.ones((len(held), 4))
        lift = r.impact.trailing_foot_velocity[:, 2] if r.impact is not None else np.ones(len(held))
        with np.errstate(divide="ignore", invalid="ignore"):
            cone = np.hypot(impulse[:, 0], impulse[:, 1]) / impulse[:, 2]
        v = np.max([r.max_friction_ratio - options.friction_coefficient,
                    (options.min_normal_force - r.min_normal_force) / 100.0,
                    -(r.min_clearance + options.scuff_tolerance) / 0.01,
                    cone - options.friction_coefficient, -lift / 0.1], axis=0)
        failed = ~held | ~np.isfinite(v)
        violation[rows, k] = np.where(failed, FAILED_STEP + k_steps - k, v)  # failing sooner counts worse
        violation[rows[failed], k:] = FAILED_STEP + k_steps - k
        z[rows[held], k] = r.z[held]
    return violation, z
