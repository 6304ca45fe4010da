"""Multi-step walking: the hybrid system (Eq. 7) under a step-level policy for beta.

A walk starts at the end of right support, at ``z_2* + deviation`` on ``S_2^1 ∩ Z_2``
(the paper's initial condition for Figs. 6-7), and alternates left and right support. The
policy is called at each impact with the stance of the phase that starts and the section
coordinate of the phase that ended, and returns beta for Eq. 23.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.coordinates import N_U, Stance, theta_of
from asym_biped_env.hybrid.section import pre_impact_state
from asym_biped_env.hybrid.step import IMPACT_IMPULSE, NO_LIFT_OFF, StepOptions, simulate_step
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS

__all__ = ["WalkResult", "walk"]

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
