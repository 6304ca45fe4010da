"""The heuristic motion controller: input-output linearisation of the outputs (Eq. 16 / 25).

With ``y = M13 ytil`` and ``ytil = q_a + N q2 - phi(theta)`` (see ``constraints.virtual``),

    d^2 ytil / dt^2 = J D^-1 (B u - H) - phi''(theta) dtheta^2,   J = d ytil / dq,

so ``u = (J D^-1 B)^-1 (J D^-1 H + phi'' dtheta^2 - K_P / eps^2 ytil - K_D / eps dytil)``, which
is Eq. (25) multiplied through by M13 (the closed loop, Eq. 17, is the same). The paper's
decoupling matrix is ``(dy/dq) D^-1 B = M13 J D^-1 B``.

The kernels below work on one robot, from the model's mass rows
``R = [sqrt(m) J_p | sqrt(m) (Jdot_p dq + g e_z)]`` (15, 9) of its five point masses, which give
``D = R8^T R8`` and ``H = R8^T r`` (Eq. 3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

from asym_biped_env._jit import jit
from asym_biped_env._linalg import cholesky_solve, lu_solve, singular_values_exceed, smallest_singular_value
from asym_biped_env.coordinates import N_Q, N_U, phase_variable

__all__ = ["MotionGains", "mass_matrix_solve", "output_jacobian_times", "control_law", "accelerations",
           "decoupling_sigma", "decoupling_exceeds"]

_Array: TypeAlias = NDArray[np.float64]  # the kernels' arrays, read and written in place


@dataclass(frozen=True)
class MotionGains:
    """Gains of Eq. (16): ``ddy + K_P / eps^2 y + K_D / eps dy = 0`` (Eq. 17)."""

    kp: float = 1.0
    kd: float = 2.0
    # s; the outputs converge at about 1 / epsilon rad/s. With the inner loop on the gait's model
    # and a 5 % torso-mass error, 0.05 s leaves a tracking error of 0.05 rad and the walk slips;
    # 0.02 s walks it as the zero dynamics do.
    epsilon: float = 0.02

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "epsilon"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"MotionGains.{name} must be finite and positive, found {value}")


@jit
def mass_matrix_solve(R: _Array, X: _Array, D: _Array) -> bool:
    """X (8, 7) = D^-1 [B | H] with D = R8^T R8, H = R8^T r (Eq. 3); B selects q3..q8.
    ``D`` (8, 8) is scratch. Returns False if D is not positive definite (a non-finite state)."""
    for i in range(N_Q):
        for j in range(i + 1):
            s = 0.0
            for r in range(R.shape[0]):
                s += R[r, i] * R[r, j]
            D[i, j] = s
            D[j, i] = s
        h = 0.0
        for r in range(R.shape[0]):
            h += R[r, i] * R[r, N_Q]
        for c in range(N_U):
            X[i, c] = 1.0 if i == c + 2 else 0.0
        X[i, N_U] = h
    return cholesky_solve(D, X)


@jit
def output_jacobian_times(X: _Array, N: _Array, dphi: _Array, out: _Array) -> None:
    """out = J X for J = d ytil / dq (6, 8): the rows of q_a + N q2 - phi(theta) with
    theta = -q1 - q3 / 2, so J X = X[2:] + N X[1] + phi' (X[0] + X[2] / 2)."""
    for i in range(N_U):
        for c in range(X.shape[1]):
            out[i, c] = X[2 + i, c] + N[i] * X[1, c] + dphi[i] * (X[0, c] + 0.5 * X[2, c])


@jit
def control_law(R: _Array, q: _Array, dq: _Array, phi3: _Array, N: _Array, kp_eps2: float, kd_eps: float, X: _Array,
                JX: _Array, u: _Array, ddq: _Array, work: _Array) -> bool:
    """Eq. (25) and Eq. (3): the torques u (6,) and accelerations ddq (8,) of one robot.

    ``phi3`` (3, 6) holds phi, phi', phi'' at theta(q); X (8, 7) and JX (6, 7) are filled with
    D^-1 [B | H] and J D^-1 [B | H] (the decoupling matrix is JX[:, :6]); ``work`` (8, 8) is
    scratch. Returns False if D or the decoupling matrix is singular.
    """
    if not mass_matrix_solve(R, X, work):
        return False
    output_jacobian_times(X, N, phi3[1], JX)
    dtheta = phase_variable(dq)
    decoupling = work[:N_U, :N_U]
    for i in range(N_U):
        y = q[2 + i] + N[i] * q[1] - phi3[0, i]
        dy = dq[2 + i] + N[i] * dq[1] - phi3[1, i] * dtheta
        u[i] = JX[i, N_U] + phi3[2, i] * dtheta * dtheta - kp_eps2 * y - kd_eps * dy
        for c in range(N_U):
            decoupling[i, c] = JX[i, c]
    if not lu_solve(decoupling, u):
        return False
    accelerations(X, u, ddq)
    return True


@jit(inline=True)
def accelerations(X: _Array, u: _Array, ddq: _Array) -> None:
    """ddq (8,) = D^-1 (B u - H) of Eq. (3), from X (8, 7) = D^-1 [B | H] and the torques u (6,)."""
    for i in range(N_Q):
        s = -X[i, N_U]
        for c in range(N_U):
            s += X[i, c] * u[c]
        ddq[i] = s


@jit(inline=True)
def _decoupling_matrix(M13: _Array, JX: _Array, A: _Array) -> None:
    """The paper's decoupling matrix ``M13 J D^-1 B`` (JX[:, :6]) into A (6, 6)."""
    for i in range(N_U):
        for c in range(N_U):
            s = 0.0
            for k in range(N_U):
                s += M13[i, k] * JX[k, c]
            A[i, c] = s


@jit
def decoupling_sigma(M13: _Array, JX: _Array, A: _Array) -> float:
    """Smallest singular value of the decoupling matrix; ``A`` (6, 6) is scratch."""
    _decoupling_matrix(M13, JX, A)
    return smallest_singular_value(A)


@jit
def decoupling_exceeds(M13: _Array, JX: _Array, bound: float, A: _Array, G: _Array) -> bool:
    """True when the decoupling matrix's smallest singular value exceeds ``bound``: the exact
    test without the value (one Cholesky factorisation, 0.14 us here, instead of the Jacobi
    sweeps, 2.2 us). ``A`` (6, 6) and ``G`` (at least 6 x 6) are scratch."""
    _decoupling_matrix(M13, JX, A)
    return singular_values_exceed(A, bound, G)
