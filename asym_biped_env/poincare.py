"""Restricted Poincare maps of the hybrid zero dynamics (paper Eq. 20-22, 27-29, 39).

Chart of ``S_v^{v+1} ∩ Z_v``: ``z = (q2, dtheta, dq2)`` at the pre-impact state that ends
phase v. On the guard theta follows from q2 (the swing foot is on the ground), and the
joints follow from the phase's constraints (h_c and h_s have vanished by then), so z
determines the whole pre-impact state; :func:`~asym_biped_env.hybrid.section.pre_impact_state`
rebuilds it.

``P_v(z_{v-1}, beta_v)`` (Eq. 27-28): rebuild x_{v-1}^-, apply the impact map, fit h_c to
the post-impact state, run phase v with parameter beta_v to its guard, return z_v.
``P = P_2 o P_1`` maps z_2 (end of right support) to itself; ``A = A_2 A_1`` (Eq. 22).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.hybrid.section import post_impact_state, pre_impact_state
from asym_biped_env.hybrid.step import StepOptions, StepResult, simulate_steps
from asym_biped_env.model.biped import N_U, Stance

__all__ = ["pre_impact_state", "phase_map", "return_map", "fixed_point_residual",
           "PhaseJacobians", "phase_jacobians", "poincare_jacobian", "spectral_radius", "SENSITIVITY_FIELDS",
           "ParameterSensitivity", "parameter_sensitivity", "first_step_sensitivity"]


def phase_map(gait: Gait, stance: Stance | int, z_prev: NDArray, beta: NDArray | None = None, mode: str = "hzd",
              options: StepOptions | None = None) -> StepResult[list[str | None]]:
    """``P_v(z_{v-1}, beta_v)`` for phase ``stance``, batched over z_prev (n, 3).

    Returns the batched :class:`StepResult` of phase v; its ``z`` is ``P_v``.
    """
    stance = Stance(stance)
    z_prev = np.atleast_2d(np.asarray(z_prev, dtype=float))
    if z_prev.ndim != 2 or z_prev.shape[1] != 3:
        raise ValueError(f"z_prev must have shape (3,) or (n, 3), found {np.shape(z_prev)}")
    if not np.all(np.isfinite(z_prev)):
        raise ValueError("z_prev must be finite (did the previous step fail?)")
    impact = post_impact_state(gait.model, gait.phase(stance.other), z_prev)
    return simulate_steps(gait.model, gait.phase(stance), impact.q_plus, impact.dq_plus, beta, mode, options)


def _successful(result: StepResult[list[str | None]], what: str) -> NDArray:
    failed = [f for f in result.failure if f is not None]
    if failed:
        raise RuntimeError(f"{what}: {len(failed)} of {len(result.failure)} steps failed ({failed[0]})")
    return result.z


def return_map(gait: Gait, z2: NDArray, beta1: NDArray | None = None, beta2: NDArray | None = None,
               options: StepOptions | None = None) -> NDArray:
    """``P(z_2) = P_2(P_1(z_2, beta_1), beta_2)`` (Eq. 20 / 27) in the zero dynamics.

    Raises RuntimeError naming the failure if a step fails (the map is undefined there).
    """
    z1 = _successful(phase_map(gait, Stance.LEFT, z2, beta1, options=options), "P_1")
    return _successful(phase_map(gait, Stance.RIGHT, z1, beta2, options=options), "P_2")


def fixed_point_residual(gait: Gait, options: StepOptions | None = None) -> dict:
    """``P_v(z*_{v-1}) - z*_v`` for both phases, and ``P(z*_2) - z*_2``."""
    z2 = gait.z_star(Stance.RIGHT)[None]
    z1 = _successful(phase_map(gait, Stance.LEFT, z2, options=options), "P_1")
    z2_next = _successful(phase_map(gait, Stance.RIGHT, gait.z_star(Stance.LEFT)[None], options=options), "P_2")
    z2_ret = _successful(phase_map(gait, Stance.RIGHT, z1, options=options), "P_2")
    return {Stance.LEFT: z1[0] - gait.z_star(Stance.LEFT), Stance.RIGHT: z2_next[0] - gait.z_star(Stance.RIGHT),
            "return": z2_ret[0] - z2[0]}


@dataclass(frozen=True)
class PhaseJacobians:
    """``A_v = dP_v/dz_{v-1}`` (3, 3) and ``F_v = dP_v/dbeta_v`` (3, 6) at the fixed point (Eq. 29, 39)."""

    stance: Stance
    A: NDArray
    F: NDArray
    step_halving_change: float  # max |J(h) - J(h/2)|: the central differences' convergence


def _central_jacobian(fun: Callable[[NDArray], NDArray], x0: NDArray, h: NDArray) -> NDArray:
    """Central differences of a batched function R^k -> R^3, all 2k evaluations in one batch."""
    k = x0.size
    pts = np.concatenate([x0 + np.diag(h), x0 - np.diag(h)])
    vals = fun(pts)
    return ((vals[:k] - vals[k:]) / (2 * h[:, None])).T


def _perturbation(row: int, step_z: float, step_beta: float) -> str:
    """Which perturbation row ``row`` of phase_jacobians' batch is: per scale (1, 1/2) of the
    steps, +z, -z (3 each), then +beta, -beta (6 each)."""
    scale, j = (1.0, 0.5)[row // (6 + 2 * N_U)], row % (6 + 2 * N_U)
    if j < 6:
        return f"with z_prev {'+-'[j // 3]}{step_z * scale:g} in {('q2', 'dtheta', 'dq2')[j % 3]}"
    j -= 6
    return f"with beta {'+-'[j // N_U]}{step_beta * scale:g} in component {j % N_U + 1}"


def phase_jacobians(gait: Gait, stance: Stance | int, step_z: float = 1e-4, step_beta: float = 1e-4,
                    options: StepOptions | None = None) -> PhaseJacobians:
    """A_v and F_v by central differences, with a step-halving convergence figure.

    All 2 x (2 x 3 + 2 x 6) perturbed steps run as one parallel batch. Each robot has its own
    adaptive step sizes, which move continuously with the state between rejections: the
    differences converge under step halving (``step_halving_change``, about 2e-5 on the
    shipped gait). Raises RuntimeError naming the first perturbation whose step failed.
    """
    stance = Stance(stance)
    z_prev = gait.z_star(stance.other)
    scales = (1.0, 0.5)
    z_pts, b_pts = [], []
    for scale in scales:
        hz, hb = step_z * scale, step_beta * scale
        z_pts += [z_prev + np.diag(np.full(3, hz)), z_prev - np.diag(np.full(3, hz)),
                  np.repeat(z_prev[None], 2 * N_U, 0)]
        b_pts += [np.zeros((6, N_U)), np.concatenate([np.diag(np.full(N_U, hb)), -np.diag(np.full(N_U, hb))])]
    z_all = np.concatenate(z_pts)
    b_all = np.concatenate(b_pts)
    steps = phase_map(gait, stance, z_all, b_all, options=options)
    failed = [i for i, f in enumerate(steps.failure) if f is not None]
    if failed:
        raise RuntimeError(f"A_{int(stance)}, F_{int(stance)}: {len(failed)} of {len(z_all)} perturbed steps failed, "
                           f"the first {_perturbation(failed[0], step_z, step_beta)} ({steps.failure[failed[0]]}): "
                           "the phase map is not differentiable with these steps here; try smaller step_z and "
                           "step_beta")
    vals = steps.z
    result = []
    per_scale = 6 + 2 * N_U
    for i, scale in enumerate(scales):
        v = vals[i * per_scale:(i + 1) * per_scale]
        hz, hb = step_z * scale, step_beta * scale
        A = ((v[:3] - v[3:6]) / (2 * hz)).T
        F = ((v[6:6 + N_U] - v[6 + N_U:]) / (2 * hb)).T
        result.append((A, F))
    (A1, F1), (A2, F2) = result
    change = float(max(np.max(np.abs(A1 - A2)), np.max(np.abs(F1 - F2))))
    return PhaseJacobians(stance, A2, F2, change)


def poincare_jacobian(gait: Gait, **kwargs: Any) -> tuple[NDArray, PhaseJacobians, PhaseJacobians]:
    """``A = A_2 A_1`` (Eq. 22) and the phase Jacobians."""
    j1 = phase_jacobians(gait, Stance.LEFT, **kwargs)
    j2 = phase_jacobians(gait, Stance.RIGHT, **kwargs)
    return j2.A @ j1.A, j1, j2


def spectral_radius(matrix: NDArray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


# ------------------------------------------------------------------ parameter sensitivity
# The robot's parameters whose error the sensitivities report (BipedParams fields; not g).
SENSITIVITY_FIELDS = ("L1", "L2", "L3", "L4", "L5", "W", "m1", "m2", "m3", "m4", "m5")


@dataclass(frozen=True)
class ParameterSensitivity:
    """How the gait's steps move with the robot's parameters, per relative change of each field
    (d/d(p/p0)), with beta = 0: the first step from the gait's start and the fixed point."""

    fields: tuple[str, ...]
    first_step: NDArray  # (3, k): d P_1(z_2*) / dp, the end of the first step (left support)
    fixed_point: NDArray  # (3, k): d z_2* / dp = (I - A)^-1 dP/dp, the robot's own fixed point
    left_fixed_point: NDArray  # (3, k): d z_1* / dp = A_1 dz_2*/dp + dP_1/dp, its end of left support

    def orbit_shift(self, relative_error: NDArray) -> dict[Stance, NDArray]:
        """Linearised, the robot's own fixed point (beta = 0) minus the gait's, at the end of each
        phase, for relative errors (..., k) of the fields."""
        dp = np.asarray(relative_error, dtype=float)
        return {Stance.LEFT: dp @ self.left_fixed_point.T, Stance.RIGHT: dp @ self.fixed_point.T}


def _changed(gait: Gait, field: str, factor: float) -> Gait:
    """The gait's constraints on its robot with ``field`` times ``factor``."""
    params = gait.params
    return dataclasses.replace(gait, params=dataclasses.replace(params, **{field: factor * getattr(params, field)}))


def _changed_ends(gait: Gait, field: str, relative_step: float, options: StepOptions | None,
                  cycle: bool) -> dict[int, tuple[NDArray, NDArray | None]]:
    """For ``field`` times 1 +- relative_step (keys +1, -1): the end of the first step from z_2*,
    and with ``cycle`` the end of the second. RuntimeError naming the field when a step fails."""
    z2 = gait.z_star(Stance.RIGHT)[None]
    ends: dict[int, tuple[NDArray, NDArray | None]] = {}
    for sign in (1, -1):
        changed = _changed(gait, field, 1.0 + sign * relative_step)
        z1 = _successful(phase_map(changed, Stance.LEFT, z2, options=options), f"P_1 with {field}")
        ends[sign] = (z1[0], _successful(phase_map(changed, Stance.RIGHT, z1, options=options), "P_2")[0]
                      if cycle else None)
    return ends


def first_step_sensitivity(gait: Gait, fields: tuple[str, ...] = SENSITIVITY_FIELDS, relative_step: float = 1e-4,
                           options: StepOptions | None = None) -> NDArray:
    """(3, k): d P_1(z_2*) / d(p/p0), the end of the first step (beta = 0) per relative change of
    each field, by central differences; :attr:`ParameterSensitivity.first_step` alone."""
    columns = []
    for field in fields:
        ends = _changed_ends(gait, field, relative_step, options, cycle=False)
        columns.append((ends[1][0] - ends[-1][0]) / (2 * relative_step))
    return np.array(columns).T


def parameter_sensitivity(gait: Gait, fields: tuple[str, ...] = SENSITIVITY_FIELDS, relative_step: float = 1e-4,
                          options: StepOptions | None = None) -> ParameterSensitivity:
    """Central differences in each field of the robot that walks the gait's constraints: of the
    first step's end, and of the return map, whose fixed point moves by (I - A)^-1 dP/dp
    (the implicit function theorem on P(z) = z, A = dP/dz). The step is small because the map is
    strongly unstable: with 1e-3 a leg length's column of dP/dp is off by 85 % (the cycle's second
    step amplifies the first's deviation by about 5); 1e-4 and 1e-5 agree to 0.5 %."""
    first, cycle = [], []
    for field in fields:
        ends = _changed_ends(gait, field, relative_step, options, cycle=True)
        first.append((ends[1][0] - ends[-1][0]) / (2 * relative_step))
        (_, plus), (_, minus) = ends[1], ends[-1]
        assert plus is not None and minus is not None  # cycle=True
        cycle.append((plus - minus) / (2 * relative_step))
    A, left, _ = poincare_jacobian(gait, options=options)
    fixed_point = np.linalg.solve(np.eye(3) - A, np.array(cycle).T)
    first_step = np.array(first).T
    return ParameterSensitivity(tuple(fields), first_step, fixed_point, left.A @ fixed_point + first_step)
