"""The heuristic motion controller: input-output linearisation of the outputs (Eq. 16 / 25).

With ``y = M13 ytil`` and ``ytil = q_a + N q2 - phi(theta)`` (see ``constraints.virtual``),

    d^2 ytil / dt^2 = J D^-1 (B u - H) - phi''(theta) dtheta^2,   J = d ytil / dq,

so ``u = (J D^-1 B)^-1 (J D^-1 H + phi'' dtheta^2 - K_P / eps^2 ytil - K_D / eps dytil)``, which
is Eq. (25) multiplied through by M13 (the closed loop, Eq. 17, is the same). The paper's
decoupling matrix is ``(dy/dq) D^-1 B = M13 J D^-1 B``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.virtual import StepConstraint
from asym_biped_env.model.biped import BipedModel

__all__ = ["MotionGains", "ControlResult", "motion_control", "decoupling_sigma_min"]


@dataclass(frozen=True)
class MotionGains:
    """Gains of Eq. (16): ``ddy + K_P / eps^2 y + K_D / eps dy = 0`` (Eq. 17)."""

    kp: float = 1.0
    kd: float = 2.0
    epsilon: float = 0.05  # s; the outputs converge at about 1 / epsilon rad/s

    def __post_init__(self):
        for name in ("kp", "kd", "epsilon"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"MotionGains.{name} must be finite and positive, found {value}")


class ControlResult(dict):
    """u (n, 6), ddq (n, 8), y and dy (n, 6), the decoupling matrix's smallest singular value."""


def motion_control(model: BipedModel, constraint: StepConstraint, q: NDArray, dq: NDArray,
                   gains: MotionGains, D: NDArray, H: NDArray, with_sigma: bool = True) -> ControlResult:
    """Eq. (25) for a batch of robots; ``D``, ``H`` from ``model.dynamics(q, dq, stance)``.

    ``with_sigma=False`` skips the decoupling matrix's SVD (``decoupling_sigma_min`` is None).
    """
    y, dy, jac, curvature = constraint.outputs(q, dq)
    B = model.actuation_matrix
    # D^-1 [B, H] in one solve.
    rhs = np.concatenate([np.broadcast_to(B, (q.shape[0], *B.shape)), H[..., None]], axis=-1)
    sol = np.linalg.solve(D, rhs)
    dinv_b, dinv_h = sol[..., :6], sol[..., 6]
    decoupling = jac @ dinv_b  # J D^-1 B
    v = (-gains.kp / gains.epsilon**2) * y - (gains.kd / gains.epsilon) * dy
    target = np.einsum("...ij,...j->...i", jac, dinv_h) + curvature + v
    u = np.linalg.solve(decoupling, target[..., None])[..., 0]
    ddq = np.einsum("...ij,...j->...i", dinv_b, u) - dinv_h
    sigma = decoupling_sigma_min(constraint, decoupling) if with_sigma else None
    return ControlResult(u=u, ddq=ddq, y=y, dy=dy, decoupling_sigma_min=sigma)


def decoupling_sigma_min(constraint: StepConstraint, jac_dinv_b: NDArray) -> NDArray:
    """Smallest singular value of the paper's decoupling matrix ``(dy/dq) D^-1 B = M13 J D^-1 B``."""
    return np.linalg.svd(constraint.phase.outputs.M13 @ jac_dinv_b, compute_uv=False)[..., -1]
