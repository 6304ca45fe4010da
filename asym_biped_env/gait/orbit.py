"""Simulations of a gait's nominal orbit: the q2*(theta) profiles of its phases.

:class:`~asym_biped_env.constraints.gait.Gait` is data; what needs the hybrid model runs here.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.constraints.virtual import RollProfile, theta_of
from asym_biped_env.hybrid.step import StepOptions, simulate_step
from asym_biped_env.model.biped import Stance

__all__ = ["ROLL_KNOT_SPACING", "orbit_roll_profiles"]

ROLL_KNOT_SPACING = 0.002  # rad of theta between the knots of q2*(theta) (~170 per step)


def orbit_roll_profiles(gait: Gait, options: StepOptions | None = None) -> dict:
    """q2*(theta) of each phase from the gait's own nominal steps (exact to the integrator).

    Each phase is run from the impact of the previous phase's nominal pre-impact state with
    the actuated outputs (on the orbit every selection gives the same motion).
    """
    base = gait.with_outputs("actuated")
    options = replace(options or StepOptions(), record=True)
    model = gait.model
    rolls = {}
    for stance in (Stance.LEFT, Stance.RIGHT):
        prev = stance.other
        imp = model.impact(base.q_minus[prev], base.dq_minus[prev], prev)
        result = simulate_step(model, base.phase(stance), imp.q_plus, imp.dq_plus, options=options)
        if result.failure is not None:
            raise ValueError(f"the gait's nominal {stance.name.lower()} step fails ({result.failure}): no q2*(theta)")
        assert result.trajectory is not None  # recorded
        q = result.trajectory["q"]
        theta = np.append(theta_of(q), theta_of(result.q_minus))
        q2 = np.append(q[:, 1], result.q_minus[1])
        keep = np.concatenate([np.diff(theta) > 1e-9, [True]])
        theta, q2 = theta[keep], q2[keep]
        # Knots about every ROLL_KNOT_SPACING in theta, always the first and the last sample.
        idx = np.unique(np.searchsorted(theta, np.arange(theta[0], theta[-1], ROLL_KNOT_SPACING)))
        idx = idx[theta[-1] - theta[idx] > 0.5 * ROLL_KNOT_SPACING]  # no knot crowding the last
        idx = np.append(idx, len(theta) - 1)
        rolls[stance] = RollProfile(theta[idx], q2[idx])
    return rolls
