"""Linear event-based feedback on the phase Jacobians: the periodic LQR of the two-phase map.

The linearised restricted Poincare maps (paper Eq. 29, 39) of the two phases,

    z_v = A_v z_{v-1} + F_v beta_v,    v = 1 (left support), 2 (right support),

form a 2-periodic linear system. Its LQR (Bittanti, Laub & Williams 1991) minimises
``sum_v z_v^T Q z_v + beta_v^T R beta_v`` by the backward Riccati recursion over the period,

    K_v = (R + F_v^T P_v F_v)^-1 F_v^T P_v A_v
    P_{v-1} = Q + A_v^T P_v (A_v - F_v K_v)

(``P_v`` the cost-to-go after phase v) run until it repeats; then ``beta_v = -K_v z_{v-1}``.
The weights are taken in units of the paper's perturbation for z and of ``LQR_BETA_UNIT`` for
beta (:func:`lqr_weights`). The controllers use it (``design="lqr"``), and so does the gait
design, whose robustness check walks the closed loop.

The paper's own design (Eq. 42) is :func:`eq42_gain`, for the controllers (``design="paper"``,
``"robust"``) and for a gait design that walks it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.published import PAPER_PERTURBATION

__all__ = ["LQR_Z_UNIT", "LQR_BETA_UNIT", "lqr_weights", "periodic_lqr", "integral_system", "integral_lqr",
           "eq42_gain"]

LQR_Z_UNIT = tuple(PAPER_PERTURBATION)  # rad, rad/s, rad/s: z is priced per unit of the paper's perturbation
LQR_BETA_UNIT = 0.01  # rad


def lqr_weights(beta_weight: float) -> tuple[NDArray, NDArray]:
    """(Q, R): z per unit of the paper's perturbation, beta per LQR_BETA_UNIT priced ``beta_weight``."""
    Q = np.diag(1.0 / np.asarray(LQR_Z_UNIT) ** 2)
    R = np.eye(6) * beta_weight / LQR_BETA_UNIT**2
    return Q, R


def periodic_lqr(A: tuple, F: tuple, Q: NDArray, R: NDArray, tol: float = 1e-13,
                 max_periods: int = 100_000) -> tuple:
    """Gains (K_1, K_2) of the periodic LQR of ``z_v = A_v z_{v-1} + F_v beta_v``, v = 1, 2,
    with stage cost ``z_v^T Q z_v + beta_v^T R beta_v``: the backward Riccati recursion over
    the period, run until the cost-to-go repeats (see the module docstring).

    Raises ValueError if it does not settle (the pair is not stabilisable)."""
    P2 = np.array(Q, dtype=float)  # cost-to-go after phase 2
    for _ in range(max_periods):
        K2 = np.linalg.solve(R + F[1].T @ P2 @ F[1], F[1].T @ P2 @ A[1])
        P1 = Q + A[1].T @ P2 @ (A[1] - F[1] @ K2)
        K1 = np.linalg.solve(R + F[0].T @ P1 @ F[0], F[0].T @ P1 @ A[0])
        P2_new = Q + A[0].T @ P1 @ (A[0] - F[0] @ K1)
        P2_new = 0.5 * (P2_new + P2_new.T)
        if not np.max(np.abs(P2_new)) < 1e12 * np.max(np.abs(Q)):  # growing without bound (or NaN)
            break
        if np.max(np.abs(P2_new - P2)) <= tol * np.max(np.abs(P2_new)):
            return K1, K2
        P2 = P2_new
    raise ValueError("the periodic Riccati recursion did not settle: the linearised pair (A_v, F_v) is not "
                     "stabilisable with these weights")


def integral_system(A: tuple, F: tuple) -> tuple[tuple, tuple]:
    """The two phases' maps of the augmented state ``[z_{v-1} - z*_{v-1}, iota_1, iota_2]``:
    ``iota_v`` is the running sum of the deviations at the end of phase v (``iota_v += z_v - z*_v``
    as phase v ends, the other sum unchanged). Returns (A_v, F_v), each (9, 9) and (9, 6)."""
    n = np.shape(A[0])[0]
    zero, eye = np.zeros((n, n)), np.eye(n)
    augmented_A, augmented_F = [], []
    for v, (a, f) in enumerate(zip(A, F)):
        sums = [[a, eye, zero], [zero, zero, eye]] if v == 0 else [[zero, eye, zero], [a, zero, eye]]
        augmented_A.append(np.block([[a, zero, zero], *sums]))
        augmented_F.append(np.vstack([f, f if v == 0 else np.zeros_like(f), f if v == 1 else np.zeros_like(f)]))
    return tuple(augmented_A), tuple(augmented_F)


def integral_lqr(A: tuple, F: tuple, Q: NDArray, R: NDArray, integral_weight: float) -> tuple:
    """Gains (K_1, K_2), each (6, 9), of the periodic LQR with integral action on the augmented
    state of :func:`integral_system`, the sums priced ``integral_weight * Q``; then
    ``beta_v = -K_v [z_{v-1} - z*_{v-1}, iota_1, iota_2]``. At a periodic orbit of the closed loop
    both sums stand still, so both phases end on target whatever constant error the step maps
    have (a wrong target's beta, another robot's orbit): offset-free. One sum for both phases would
    only force their two deviations to cancel."""
    if not (np.isfinite(integral_weight) and integral_weight > 0):
        raise ValueError(f"integral_weight must be positive, found {integral_weight}")
    n = np.shape(Q)[0]
    augmented_Q = np.zeros((3 * n, 3 * n))
    augmented_Q[:n, :n] = Q
    augmented_Q[n:, n:] = np.kron(np.eye(2), integral_weight * np.asarray(Q))
    return periodic_lqr(*integral_system(A, F), augmented_Q, R)


def eq42_gain(A: NDArray, F: NDArray, m: float, regularization: float = 0.0) -> NDArray:
    """Eq. (42): ``K_v = (1 - 1/m_v) F_v^+ A_v``, which leaves ``A_v / m_v`` in the direction F_v
    reaches. ``regularization`` (lambda as a fraction of sigma_max(F_v); 0: the paper's F^+)
    replaces F^+ by the damped ``F^T (F F^T + lambda^2 I)^-1``."""
    if regularization == 0.0:
        pinv = np.linalg.pinv(F)  # Eq. (42): F^+
    else:
        lam = regularization * np.linalg.norm(F, 2)
        pinv = F.T @ np.linalg.inv(F @ F.T + lam**2 * np.eye(F.shape[0]))
    return (1.0 - 1.0 / m) * pinv @ A  # Eq. (42)
