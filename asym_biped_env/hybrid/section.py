"""The Poincare section ``S_v^{v+1} ∩ Z_v`` in its chart ``z = (q2, dtheta, dq2)``.

On the guard, theta follows from q2 (the swing foot is on the ground), and the joints follow
from the phase's nominal constraints (h_c and h_s have vanished by then). So z determines the
whole pre-impact state, and :func:`pre_impact_state` rebuilds it: the env's resets, the walks
and the Poincare maps start from it. :func:`post_impact_state` takes that state through the
impact (Eq. 5): the start of the next phase.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.virtual import PhaseSpec, StepConstraint
from asym_biped_env.coordinates import N_U
from asym_biped_env.model.biped import BipedModel, ImpactResult

__all__ = ["pre_impact_state", "post_impact_state"]


def pre_impact_state(model: BipedModel, phase: PhaseSpec, z: NDArray,
                     iterations: int = 30) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """x^- on the nominal constraint surface of ``phase`` with section coordinate z (n, 3).

    Solves ``z_sw(q(theta, q2)) = 0`` for theta by Newton from theta_f. Returns (q, dq),
    each (n, 8), and the residual foot height.
    """
    z = np.atleast_2d(np.asarray(z, dtype=float))
    n = z.shape[0]
    nominal = StepConstraint(phase, np.zeros((n, N_U)), phase.alpha, np.asarray(phase.theta_ini),
                             np.full(n, -np.inf), np.zeros((n, N_U)), np.zeros((n, N_U)), np.ones(n))
    theta = np.full(n, phase.theta_f)
    for _ in range(iterations):
        xi = np.stack([theta, z[:, 0], np.ones(n), np.zeros(n)], axis=1)
        q, dq, _, _ = nominal.manifold_state(xi)  # dq = d q / d theta here
        height = model.swing_foot_position(q, phase.stance)[:, 2]
        slope = np.einsum("nj,nj->n", model.swing_foot_jacobian(q, phase.stance)[:, 2, :], dq)
        step = height / slope
        theta = theta - step
        if np.all(np.abs(step) < 1e-14):
            break
    xi = np.stack([theta, z[:, 0], z[:, 1], z[:, 2]], axis=1)
    q, dq, _, _ = nominal.manifold_state(xi)
    return q, dq, model.swing_foot_position(q, phase.stance)[:, 2]


def post_impact_state(model: BipedModel, phase: PhaseSpec, z: NDArray) -> ImpactResult:
    """The impact (Eq. 5, relabelled) at the pre-impact state of ``phase`` with section coordinate
    z (n, 3): its q_plus and dq_plus (n, 8) start the next phase."""
    q_minus, dq_minus, _ = pre_impact_state(model, phase, z)
    return model.impact(q_minus, dq_minus, phase.stance)
