"""The phase systems of a walking step, as compiled kernels of one robot (paper Eq. 3, 16-28).

Two systems share one guard and one set of validity witnesses:

* **zero dynamics** (``HZD``): state ``xi = (theta, q2, dtheta, dq2)``, exact on the manifold.
  With ``q = Psi [theta, q2, phi(theta) - N q2]`` (Eq. 11) and ``ddq = Lambda ddxi + kappa``,
  the two unactuated rows of Eq. 3 give a 2 x 2 linear system for ``(ddtheta, ddq2)``, formed
  from the model's mass rows ``R = [sqrt(m) J | sqrt(m) (Jdot dq + g e_z)]``:
  ``(R[:, :2]^T R Y) [ddxi; 1] = 0`` with ``Y = [Lambda | kappa]``.
* **full order** (``FULL``): state ``[q, dq]`` (16,) under the inner loop of Eq. (25).

The guard ``S_v^{v+1}``: the swing-foot height crosses zero downward once
``s = (theta - theta_ini) / (theta_f - theta_ini)`` has passed ``guard_fraction``.

At every accepted point the witnesses of the step's validity are evaluated (torques, ground
reaction, decoupling margin, swing-foot geometry, theta rate) and the running figures of
:data:`STATS` are updated; the first violated check, in the order of ``FAILURE_REASONS``,
stops the step. A failure is a status code, never an exception.

Each of these kernels (either right-hand side, the guard, the accepted-point checks, the
witnesses, the configuration, and the integrator built on them) is a native entry kernel,
compiled once on its own; they take a robot's :class:`PhaseParams` by reference and call one
another through the addresses in ``PhaseParams.functions`` (:func:`native_functions`), so one
integrator and one step kernel serve both systems.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, TypeAlias

import numpy as np
from numpy.typing import NDArray

from asym_biped_env._jit import (
    BOOL,
    F8,
    I8,
    borrow,
    copy_into,
    dereference,
    f8,
    i8,
    jit,
    named_tuple,
    native_address,
    native_caller,
    reference,
    signature,
    tuple_of,
    view,
)
from asym_biped_env.constraints.compiled import BETA, HC_SPAN, THETA_F, THETA_INI, THETA_PLUS, phi_rows
from asym_biped_env.constraints.virtual import HS_ZERO_FRACTION
from asym_biped_env.coordinates import N_Q, N_U, phase_variable
from asym_biped_env.hybrid.integrate import FIRST_SYSTEM_STATUS, H_MIN, hermite_value, make_event_integrator
from asym_biped_env.model import _generated as kin
from asym_biped_env.model.kernels import impact_one
from asym_biped_env.motion import (
    accelerations,
    control_law,
    decoupling_exceeds,
    decoupling_sigma,
    mass_matrix_solve,
    output_jacobian_times,
)

__all__ = ["HZD", "FULL", "PhaseParams", "FAILURE_REASONS", "LIMITS", "STATS", "WITNESS", "FUNCTIONS",
           "zero_dynamics_rhs", "full_order_rhs", "guard", "accept_point", "evaluated_witnesses", "configuration",
           "rhs", "event", "accept", "limit_step", "witnesses_at", "configuration_at", "integrate_at", "integrate_step",
           "initial_stats", "phase_params", "native_functions", "N_WORK", "PARAMS"]

HZD, FULL = 0, 1
N_ROWS, N_COLS = 15, N_Q + 1  # mass rows: (xyz, mass) x [J | bias]
FOOT = 5  # the swing foot among the points of points_jacobians (after the five masses)
N_POINTS = 6

_Array: TypeAlias = NDArray[np.float64]  # the kernels' arrays, read and written in place

FAILURE_REASONS = ("no impact before t_max", "theta reversal", "negative normal force", "slip", "scuffing",
                   "fall", "torque limit", "singular decoupling matrix", "solver failure",
                   "non-positive impact impulse", "impact impulse outside the friction cone",
                   "trailing foot does not lift off")
(NO_IMPACT, THETA_REVERSAL, NEGATIVE_NORMAL_FORCE, SLIP, SCUFFING, FALL, TORQUE_LIMIT, SINGULAR_DECOUPLING,
 SOLVER_FAILURE, IMPACT_IMPULSE, IMPACT_SLIP, NO_LIFT_OFF) = range(FIRST_SYSTEM_STATUS,
                                                                   FIRST_SYSTEM_STATUS + len(FAILURE_REASONS))

# Validity limits and gains of a step, one float array; the names index it.
LIMITS = ("mu", "min_normal_force", "fall_height", "guard_fraction", "torque_limit", "decoupling_tolerance",
          "check_decoupling", "measure_decoupling", "scuff_tolerance", "kp_over_eps2", "kd_over_eps", "side")
(MU, MIN_NORMAL_FORCE, FALL_HEIGHT, GUARD_FRACTION, TORQUE_LIMIT_, DECOUPLING_TOLERANCE, CHECK_DECOUPLING,
 MEASURE_DECOUPLING, SCUFF_TOLERANCE, KP_EPS2, KD_EPS, SIDE) = range(len(LIMITS))

# Running figures of one robot's step (and the previous point's swing foot, for the samples
# in between).
STATS = ("max_friction_ratio", "min_normal_force", "min_clearance", "mid_clearance", "min_lateral_gap",
         "min_dtheta", "peak_torque", "min_decoupling_sigma", "monitor_decoupling_sigma", "peak_output_error",
         "peak_output_rate_error", "prev_z_sw", "prev_dz_sw", "prev_s")
(S_RATIO, S_NORMAL, S_CLEARANCE, S_MID, S_GAP, S_DTHETA, S_TORQUE, S_SIGMA, S_MONITOR, S_Y, S_DY,
 S_PREV_Z, S_PREV_DZ, S_PREV_S) = range(len(STATS))
REPORTED_STATS = STATS[:S_PREV_Z]  # the step's figures (StepResult); the rest is the previous point's
_STATS_START = np.array([0.0, np.inf, np.inf, np.nan, np.inf, np.inf, 0.0, np.inf, np.inf, 0.0, 0.0, 0.0, 0.0, 0.0])

# The witnesses of one point.
WITNESS = (tuple(f"q{i + 1}" for i in range(N_Q)) + tuple(f"dq{i + 1}" for i in range(N_Q))
           + tuple(f"ddq{i + 1}" for i in range(N_Q)) + tuple(f"u{i + 3}" for i in range(N_U))
           + ("grf_x", "grf_y", "grf_z", "z_sw", "dz_sw", "foot_y", "hip_z", "sigma", "monitor_sigma",
              "dtheta", "s", "output_error", "output_rate_error"))
W_Q, W_DQ, W_DDQ, W_U, W_GRF = 0, 8, 16, 24, 30
W_Z, W_DZ, W_FOOT_Y, W_HIP_Z, W_SIGMA, W_MONITOR, W_DTHETA, W_S, W_Y, W_DY = range(33, 43)


class PhaseParams(NamedTuple):
    """What the kernels of one robot's step read, and their work memory (flat in this tuple:
    every nested tuple taken apart costs reference counts). The kernels take it by reference
    (``_jit.by_reference``, the type :data:`PARAMS`): ``p`` of the integrator is that pointer."""

    mode: int  # HZD or FULL
    robot: NDArray  # (N_ROBOT,) constraints.compiled.ROBOT
    bezier: NDArray  # (K, 18)
    hc: NDArray  # (6, 18)
    N: NDArray  # (6,)
    M13: NDArray  # (6, 6)
    roll_breaks: NDArray
    roll_coeffs: NDArray
    roll_ends: NDArray
    uses_roll: bool
    monitor_N: NDArray  # (6,) a second selection whose decoupling is watched
    monitor_M13: NDArray  # (6, 6)
    has_monitor: bool
    mass_k: NDArray  # constants of _generated.mass_rows
    points_k: NDArray  # constants of _generated.points_jacobians
    sqrt_m: NDArray  # (5,)
    limits: NDArray  # (len(LIMITS),)
    stats: NDArray  # (len(STATS),) written
    functions: NDArray  # (len(FUNCTIONS),) int64: the addresses of the system's native kernels
    controller_k: NDArray  # constants of _generated.mass_rows of the inner loop's model (full order)
    own_model: bool  # the inner loop's model is the plant's (controller_k unused): Eq. 16 exactly
    # work memory (contents do not outlive a call), so that the kernels allocate nothing:
    R: NDArray  # (15, 9) mass rows [sqrt(m) J | sqrt(m) (Jdot dq + g e_z)]
    R_flat: NDArray  # (135,) the same memory, as the generated kernels write it
    Y: NDArray  # (8, 3) [Lambda | kappa] of the zero dynamics
    RY: NDArray  # (15, 3)
    M: NDArray  # (2, 3) the unactuated rows of Eq. 3 on the manifold
    phi3: NDArray  # (3, 6) phi, phi', phi''
    q: NDArray  # (8,)
    dq: NDArray  # (8,)
    X: NDArray  # (8, 7) D^-1 [B | H]
    JX: NDArray  # (6, 7) J D^-1 [B | H]
    u: NDArray  # (6,)
    ddq: NDArray  # (8,)
    acc: NDArray  # (15,) rows sqrt(m) (a + g e_z)
    points: NDArray  # (162,) points_jacobians output
    dphi: NDArray  # (6,)
    w: NDArray  # (len(WITNESS),) the witnesses of a point
    x: NDArray  # (16,) an interpolated state, or a right-hand side's value
    work: NDArray  # (8, 8) linear-algebra scratch
    square: NDArray  # (6, 6) the decoupling matrix's scratch
    R_controller: NDArray  # (15, 9) the inner loop's model's mass rows (full order, not own_model)
    R_controller_flat: NDArray  # (135,) the same memory, flat
    X_plant: NDArray  # (8, 7) the plant's D^-1 [B | H] (full order, not own_model)


# The work memory of one robot, in the order of PhaseParams: one row of a batch array, cut
# into the views below (R and R_flat share their memory).
WORK_SHAPES = ((N_ROWS, N_COLS), (N_Q, 3), (N_ROWS, 3), (2, 3), (3, N_U), (N_Q,), (N_Q,), (N_Q, N_U + 1),
               (N_U, N_U + 1), (N_U,), (N_Q,), (N_ROWS,), (3 * N_POINTS * (1 + N_Q),), (N_U,), (len(WITNESS),),
               (2 * N_Q,), (N_Q, N_Q), (N_U, N_U), (N_ROWS, N_COLS), (N_Q, N_U + 1))
N_WORK = sum(int(np.prod(shape)) for shape in WORK_SHAPES)

# The numba type of a PhaseParams, and of the pointer the kernels take (``p``).
PHASE_PARAMS = named_tuple(PhaseParams, I8, f8(1), f8(2), f8(2), f8(1), f8(2), f8(1), f8(2), f8(1), BOOL, f8(1),
                           f8(2), BOOL, f8(1), f8(1), f8(1), f8(1), f8(1), i8(1), f8(1), BOOL,
                           *(f8(len(shape)) for shape in WORK_SHAPES[:1]), f8(1),
                           *(f8(len(shape)) for shape in WORK_SHAPES[1:-2]), f8(2), f8(1), f8(2))
PARAMS = reference(PHASE_PARAMS)

# The system's native kernels (compiled once each, called through PhaseParams.functions).
FUNCTIONS = ("rhs", "guard", "accept", "witnesses", "configuration", "integrate", "impact")
F_RHS, F_GUARD, F_ACCEPT, F_WITNESSES, F_CONFIGURATION, F_INTEGRATE, F_IMPACT = range(len(FUNCTIONS))
RHS_SIGNATURE = signature(f8(1), PARAMS, f8(1), returns=tuple_of(I8, F8))  # (x, p, f) -> (status, integrand)
GUARD_SIGNATURE = signature(f8(1), PARAMS, returns=tuple_of(F8, BOOL))  # (x, p) -> (height, armed)
ACCEPT_SIGNATURE = signature(F8, f8(1), f8(1), f8(1), f8(1), F8, PARAMS, returns=I8)  # (t, x_prev, ..., p)
WITNESSES_SIGNATURE = signature(f8(1), PARAMS, f8(1), returns=BOOL)  # (f, p, w) -> ok
CONFIGURATION_SIGNATURE = signature(f8(1), PARAMS, f8(2), f8(1), f8(1), f8(2))  # (x, p, phi3, q, dq, Y)
_call_rhs = native_caller("rhs", RHS_SIGNATURE)
_call_guard = native_caller("guard", GUARD_SIGNATURE)
_call_accept = native_caller("accept", ACCEPT_SIGNATURE)
_call_witnesses = native_caller("witnesses", WITNESSES_SIGNATURE)
_call_configuration = native_caller("configuration", CONFIGURATION_SIGNATURE)
# (x0, p, settings, memory, x_event, record_t, record_x) -> (status, t_end, n_rhs, integral, n_record)
INTEGRATE_SIGNATURE = signature(f8(1), PARAMS, f8(1), f8(1), f8(1), f8(1), f8(2), returns=tuple_of(I8, F8, I8, F8, I8))
_call_integrate = native_caller("integrate", INTEGRATE_SIGNATURE)


_OFFSETS = tuple(int(o) for o in np.cumsum([0] + [int(np.prod(shape)) for shape in WORK_SHAPES])[:-1])


@jit
def phase_params(mode: int, robot: _Array, bezier: _Array, hc: _Array, N: _Array, M13: _Array, roll_breaks: _Array,
                 roll_coeffs: _Array, roll_ends: _Array, uses_roll: bool, monitor_N: _Array, monitor_M13: _Array,
                 has_monitor: bool, mass_k: _Array, points_k: _Array, sqrt_m: _Array, limits: _Array, stats: _Array,
                 functions: NDArray[np.int64], controller_k: _Array, own_model: bool, work: _Array) -> PhaseParams:
    """PhaseParams of one robot, its work memory cut from ``work`` (at least N_WORK, C-contiguous)
    in the order of WORK_SHAPES. The arguments are borrowed (see ``_jit.borrow``): they must
    outlive the PhaseParams, as the rows of a kernel's batch arguments do; the kernels take it
    by reference, which borrows every array."""
    o, shape = _OFFSETS, WORK_SHAPES
    return PhaseParams(mode, borrow(robot), borrow(bezier), borrow(hc), borrow(N), borrow(M13), borrow(roll_breaks),
                       borrow(roll_coeffs), borrow(roll_ends), uses_roll, borrow(monitor_N), borrow(monitor_M13),
                       has_monitor, borrow(mass_k), borrow(points_k), borrow(sqrt_m), borrow(limits), borrow(stats),
                       borrow(functions), borrow(controller_k), own_model,
                       view(work, o[0], shape[0]), view(work, 0, (N_ROWS * N_COLS,)),
                       view(work, o[1], shape[1]), view(work, o[2], shape[2]), view(work, o[3], shape[3]),
                       view(work, o[4], shape[4]), view(work, o[5], shape[5]), view(work, o[6], shape[6]),
                       view(work, o[7], shape[7]), view(work, o[8], shape[8]), view(work, o[9], shape[9]),
                       view(work, o[10], shape[10]), view(work, o[11], shape[11]), view(work, o[12], shape[12]),
                       view(work, o[13], shape[13]), view(work, o[14], shape[14]), view(work, o[15], shape[15]),
                       view(work, o[16], shape[16]), view(work, o[17], shape[17]), view(work, o[18], shape[18]),
                       view(work, o[18], (N_ROWS * N_COLS,)), view(work, o[19], shape[19]))


def initial_stats(n: int) -> NDArray:
    return np.tile(_STATS_START, (n, 1))


# ------------------------------------------------------------------------ configuration
# The kernels read a robot's arrays from its dereferenced PhaseParams, whose arrays are all
# borrowed: a field read costs no reference count (see _jit.dereference).
@jit(inline=True)
def _phi(theta: float, p: PhaseParams, phi3: _Array) -> None:
    phi_rows(theta, p.robot, p.bezier, p.hc, p.N, p.roll_breaks, p.roll_coeffs, p.roll_ends, p.uses_roll, phi3)


@jit(inline=True)
def _split_state(x: _Array, q: _Array, dq: _Array) -> None:
    """q, dq (8,) of a full-order state x = [q, dq] (16,)."""
    for i in range(N_Q):
        q[i] = x[i]
        dq[i] = x[N_Q + i]


@jit(inline=True)
def _manifold(xi: _Array, N: _Array, phi3: _Array, q: _Array, dq: _Array, Y: _Array) -> None:
    """Eq. (11) on the manifold: q, dq (8,) and Y = [Lambda | kappa] (8, 3) at xi, from
    phi3 = (phi, phi', phi'') at theta = xi[0]."""
    theta, q2, dtheta, dq2 = xi[0], xi[1], xi[2], xi[3]
    for j in range(N_U):
        q[2 + j] = phi3[0, j] - N[j] * q2
        Y[2 + j, 0] = phi3[1, j]
        Y[2 + j, 1] = -N[j]
        Y[2 + j, 2] = phi3[2, j] * dtheta * dtheta
    q[1] = q2
    q[0] = -theta - 0.5 * q[2]
    Y[0, 0], Y[0, 1], Y[0, 2] = -1.0 - 0.5 * phi3[1, 0], 0.5 * N[0], -0.5 * Y[2, 2]
    Y[1, 0], Y[1, 1], Y[1, 2] = 0.0, 1.0, 0.0
    for i in range(N_Q):
        dq[i] = Y[i, 0] * dtheta + Y[i, 1] * dq2


@jit(signature=CONFIGURATION_SIGNATURE, native=True, cost=0.9)
def configuration(x: _Array, params: Any, phi3: _Array, q: _Array, dq: _Array, Y: _Array) -> None:
    """(q, dq) of a state of either system; phi3 at theta; Y only in the zero dynamics."""
    p = dereference(params)
    if p.mode == HZD:
        _phi(x[0], p, phi3)
        _manifold(x, p.N, phi3, q, dq, Y)
    else:
        _split_state(x, q, dq)
        _phi(phase_variable(q), p, phi3)


# ------------------------------------------------------------------------ right-hand sides
@jit(inline=True)
def _unactuated_rows(q: _Array, dq: _Array, Y: _Array, mass_k: _Array, R: _Array, R_flat: _Array, RY: _Array,
                     m: _Array) -> tuple[bool, float, float]:
    """Eq. (3)'s unactuated rows on the manifold, ``D[:2] (Lambda ddxi + kappa) + H[:2] = 0``,
    solved for ddxi = (ddtheta, ddq2); R and RY = R [Y | e_bias] are left in place."""
    kin.mass_rows(q, dq, mass_k, R_flat)
    for i in range(N_ROWS):
        for c in range(3):
            s = 0.0
            for j in range(N_Q):
                s += R[i, j] * Y[j, c]
            RY[i, c] = s
        RY[i, 2] += R[i, N_Q]
    for a in range(2):
        for c in range(3):
            s = 0.0
            for i in range(N_ROWS):
                s += R[i, a] * RY[i, c]
            m[a, c] = s
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    dd0 = (m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]) / det
    dd1 = (m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]) / det
    return np.isfinite(dd0) and np.isfinite(dd1), dd0, dd1


@jit(inline=True)
def _zero_dynamics_torques(R: _Array, RY: _Array, dd0: float, dd1: float, u: _Array, acc: _Array) -> None:
    """u = (D ddq + H)[2:] (6,) and the rows sqrt(m) (a + g e_z) (15,) of the zero dynamics."""
    for i in range(N_ROWS):
        acc[i] = RY[i, 0] * dd0 + RY[i, 1] * dd1 + RY[i, 2]
    for j in range(N_U):
        s = 0.0
        for i in range(N_ROWS):
            s += R[i, 2 + j] * acc[i]
        u[j] = s


@jit(inline=True)
def _squared_norm(v: _Array) -> float:
    s = 0.0
    for i in range(v.size):
        s += v[i] * v[i]
    return s


@jit(inline=True)
def _zero_dynamics(x: _Array, f: _Array, robot: _Array, bezier: _Array, hc: _Array, N: _Array, roll_breaks: _Array,
                   roll_coeffs: _Array, roll_ends: _Array, uses_roll: bool, mass_k: _Array, R: _Array, R_flat: _Array,
                   Y: _Array, RY: _Array, M: _Array, phi3: _Array, q: _Array, dq: _Array, u: _Array,
                   acc: _Array) -> bool:
    """f = d/dt (theta, q2, dtheta, dq2), u and the acceleration rows; False if singular."""
    phi_rows(x[0], robot, bezier, hc, N, roll_breaks, roll_coeffs, roll_ends, uses_roll, phi3)
    _manifold(x, N, phi3, q, dq, Y)
    ok, dd0, dd1 = _unactuated_rows(q, dq, Y, mass_k, R, R_flat, RY, M)
    f[0], f[1], f[2], f[3] = x[2], x[3], dd0, dd1
    _zero_dynamics_torques(R, RY, dd0, dd1, u, acc)
    return ok


@jit(signature=RHS_SIGNATURE, native=True, cost=2.0, group="mass_rows")
def zero_dynamics_rhs(x: _Array, params: Any, f: _Array) -> tuple[int, float]:
    """d/dt (theta, q2, dtheta, dq2); the integrand is |u|^2."""
    p = dereference(params)
    ok = _zero_dynamics(x, f, p.robot, p.bezier, p.hc, p.N, p.roll_breaks, p.roll_coeffs, p.roll_ends, p.uses_roll,
                        p.mass_k, p.R, p.R_flat, p.Y, p.RY, p.M, p.phi3, p.q, p.dq, p.u, p.acc)
    if not ok:
        return SOLVER_FAILURE, 0.0
    return 0, _squared_norm(p.u)


@jit(inline=True)
def _plant_accelerations(R: _Array, u: _Array, X_plant: _Array, ddq: _Array, work: _Array) -> bool:
    """ddq = D^-1 (B u - H) of Eq. (3) from the plant's mass rows R; False if D is singular."""
    if not mass_matrix_solve(R, X_plant, work):
        return False
    accelerations(X_plant, u, ddq)
    return True


@jit(inline=True)
def _full_order_terms(x: _Array, p: PhaseParams, f: _Array) -> bool:
    """f = d/dt [q, dq] under Eq. (25): u from the inner loop's model (X = D^-1 [B | H] and JX
    of that model), ddq from the plant's own (Eq. 3); False if singular."""
    q, dq, phi3 = p.q, p.dq, p.phi3
    _split_state(x, q, dq)
    _phi(phase_variable(q), p, phi3)
    kin.mass_rows(q, dq, p.mass_k, p.R_flat)  # the plant's
    kp_eps2, kd_eps = p.limits[KP_EPS2], p.limits[KD_EPS]
    if p.own_model:  # the plant's model in the inner loop: its ddq is the plant's
        if not control_law(p.R, q, dq, phi3, p.N, kp_eps2, kd_eps, p.X, p.JX, p.u, p.ddq, p.work):
            return False
    else:
        kin.mass_rows(q, dq, p.controller_k, p.R_controller_flat)
        if not control_law(p.R_controller, q, dq, phi3, p.N, kp_eps2, kd_eps, p.X, p.JX, p.u, p.ddq, p.work):
            return False
        if not _plant_accelerations(p.R, p.u, p.X_plant, p.ddq, p.work):
            return False
    for i in range(N_Q):
        f[i] = dq[i]
        f[N_Q + i] = p.ddq[i]
    return True


@jit(signature=RHS_SIGNATURE, native=True, cost=3.9, group="mass_rows")
def full_order_rhs(x: _Array, params: Any, f: _Array) -> tuple[int, float]:
    """d/dt [q, dq] under the inner loop; the integrand is |u|^2."""
    p = dereference(params)
    if not _full_order_terms(x, p, f):
        return (SINGULAR_DECOUPLING if np.all(np.isfinite(x)) else SOLVER_FAILURE), 0.0
    return 0, _squared_norm(p.u)


# --------------------------------------------------------------------------------- guard
@jit
def _swing_foot(q: _Array, dq: _Array, points_k: _Array, out: _Array) -> tuple[float, float, float, float]:
    """Swing-foot height, its rate, its lateral position, and the stance hip height, from
    points_jacobians' output: positions (6, 3), then Jacobians (6, 3, 8), flat."""
    kin.points_jacobians(q, points_k, out)
    dz = 0.0
    rate_row = 3 * N_POINTS + (3 * FOOT + 2) * N_Q  # d z_foot / dq
    for j in range(N_Q):
        dz += out[rate_row + j] * dq[j]
    # The stance hip from the masses at the link midpoints: hip = 2 m_thigh - 2 m_shin.
    return out[3 * FOOT + 2], dz, out[3 * FOOT + 1], 2.0 * (out[3 + 2] - out[2])


@jit
def _progress(q: _Array, robot: _Array) -> float:
    theta = phase_variable(q)
    return (theta - robot[THETA_INI]) / (robot[THETA_F] - robot[THETA_INI])


@jit(signature=GUARD_SIGNATURE, native=True, cost=0.8, group="points_jacobians")
def guard(x: _Array, params: Any) -> tuple[float, bool]:
    """(swing-foot height, armed): armed once s >= guard_fraction. The integrator's event is the
    height going from > 0 to <= 0 between two accepted points, so the foot descends through the
    ground there; its rate at the later point may have turned already (a long step past the
    touchdown), and asking for a descending foot there missed that impact."""
    p = dereference(params)
    q, dq = p.q, p.dq
    if p.mode == HZD:
        _phi(x[0], p, p.phi3)
        _manifold(x, p.N, p.phi3, q, dq, p.Y)
    else:
        _split_state(x, q, dq)
    z, _, _, _ = _swing_foot(q, dq, p.points_k, p.points)
    return z, _progress(q, p.robot) >= p.limits[GUARD_FRACTION]


# ----------------------------------------------------------------------------- witnesses
# The witnesses of a point are derived from the terms its right-hand side left in the work
# memory (u, the acceleration rows, R, X, JX, q, dq): the integrator accepts a point right after
# evaluating it, so nothing is computed twice. The small helpers are inlined into
# accept_point (measured: 7.0 -> 5.2 us per accepted point with the reuse and the inlining).
@jit(inline=True)
def _grf(sqrt_m: _Array, acc: _Array, w: _Array) -> None:
    """Ground reaction sum_i m_i (a_i + g e_z) from the rows sqrt(m_i) (a_i + g e_z)."""
    for k in range(3):
        s = 0.0
        for i in range(5):
            s += sqrt_m[i] * acc[5 * k + i]
        w[W_GRF + k] = s


@jit
def _monitor_sigma(X: _Array, JX: _Array, dphi: _Array, dq: _Array, N: _Array, monitor_N: _Array, monitor_M13: _Array,
                   dphi_m: _Array, square: _Array) -> float:
    """Decoupling margin of the monitored selection: its N times q2*' = dq2 / dtheta."""
    dtheta = phase_variable(dq)
    slope = dq[1] / dtheta
    for j in range(N_U):
        dphi_m[j] = dphi[j] + (monitor_N[j] - N[j]) * slope
    output_jacobian_times(X, monitor_N, dphi_m, JX)
    return decoupling_sigma(monitor_M13, JX, square)


@jit(inline=True)
def _monitor(p: PhaseParams, w: _Array) -> None:
    w[W_MONITOR] = np.nan
    if p.has_monitor:
        w[W_MONITOR] = _monitor_sigma(p.X, p.JX, p.phi3[1], p.dq, p.N, p.monitor_N, p.monitor_M13, p.dphi, p.square)


@jit(inline=True)
def _decoupling_witness(p: PhaseParams) -> float:
    """The decoupling check's witness: sigma_min of the decoupling matrix, or, with
    measure_decoupling off, the exact test sigma_min > tolerance alone (+inf: passed, 0:
    failed), so that the step's min_decoupling_sigma reads NaN, not measured."""
    if p.limits[MEASURE_DECOUPLING] > 0.0:
        return decoupling_sigma(p.M13, p.JX, p.square)
    passed = decoupling_exceeds(p.M13, p.JX, p.limits[DECOUPLING_TOLERANCE], p.square, p.work)
    return np.inf if passed else 0.0


@jit(inline=True)
def _zero_dynamics_witnesses(f: _Array, p: PhaseParams, w: _Array) -> bool:
    """From the zero dynamics' last evaluation (f at the point): ddq = Y [ddxi; 1], D^-1 [B | H]
    only when a decoupling matrix is watched."""
    Y = p.Y
    w[W_Y], w[W_DY] = 0.0, 0.0  # on the manifold
    copy_into(w[W_U:W_U + N_U], p.u)
    for i in range(N_Q):
        w[W_DDQ + i] = Y[i, 0] * f[2] + Y[i, 1] * f[3] + Y[i, 2]
    _grf(p.sqrt_m, p.acc, w)
    w[W_SIGMA], w[W_MONITOR] = np.inf, np.nan
    if p.limits[CHECK_DECOUPLING] > 0.0 or p.has_monitor:
        if not mass_matrix_solve(p.R, p.X, p.work):
            return False
        if p.limits[CHECK_DECOUPLING] > 0.0:
            output_jacobian_times(p.X, p.N, p.phi3[1], p.JX)
            w[W_SIGMA] = _decoupling_witness(p)
        _monitor(p, w)
    return True


@jit(inline=True)
def _output_errors(p: PhaseParams, w: _Array) -> None:
    """The largest |y| and |dy/dt| of the outputs y = M13 (q_a + N q2 - phi(theta)) (Eq. 12):
    zero on the zero dynamics' manifold, the inner loop's tracking error in full order."""
    q, dq, phi3, N, M13 = p.q, p.dq, p.phi3, p.N, p.M13
    dtheta = phase_variable(dq)
    y_peak, dy_peak = 0.0, 0.0
    for i in range(N_U):
        y, dy = 0.0, 0.0
        for k in range(N_U):
            y += M13[i, k] * (q[2 + k] + N[k] * q[1] - phi3[0, k])
            dy += M13[i, k] * (dq[2 + k] + N[k] * dq[1] - phi3[1, k] * dtheta)
        y_peak, dy_peak = max(y_peak, abs(y)), max(dy_peak, abs(dy))
    w[W_Y], w[W_DY] = y_peak, dy_peak


@jit(inline=True)
def _full_order_witnesses(p: PhaseParams, w: _Array) -> bool:
    """From the full order's last evaluation: the inner loop left u, ddq, X and JX."""
    R, ddq, acc = p.R, p.ddq, p.acc
    copy_into(w[W_U:W_U + N_U], p.u)
    copy_into(w[W_DDQ:W_DDQ + N_Q], ddq)
    for i in range(N_ROWS):
        a = R[i, N_Q]
        for j in range(N_Q):
            a += R[i, j] * ddq[j]
        acc[i] = a
    _grf(p.sqrt_m, acc, w)
    w[W_SIGMA] = _decoupling_witness(p)
    _monitor(p, w)
    _output_errors(p, w)
    return True


@jit(signature=WITNESSES_SIGNATURE, native=True, cost=6.5, group="points_jacobians")
def evaluated_witnesses(f: _Array, params: Any, w: _Array) -> bool:
    """All witnesses of the point whose right-hand side f was evaluated last; False if its
    decoupling system is singular."""
    p = dereference(params)
    ok = _zero_dynamics_witnesses(f, p, w) if p.mode == HZD else _full_order_witnesses(p, w)
    q, dq = p.q, p.dq
    copy_into(w[W_Q:W_Q + N_Q], q)
    copy_into(w[W_DQ:W_DQ + N_Q], dq)
    w[W_Z], w[W_DZ], w[W_FOOT_Y], w[W_HIP_Z] = _swing_foot(q, dq, p.points_k, p.points)
    w[W_DTHETA] = phase_variable(dq)
    w[W_S] = _progress(q, p.robot)
    return ok


# ------------------------------------------------------------------------ accepted points
@jit
def _cubic_minimum(z0: float, dz0: float, z1: float, dz1: float, h: float, lo: float, hi: float) -> float:
    """Minimum over tau in [lo, hi] of the cubic Hermite through (z0, dz0), (z1, dz1) on [0, h]."""
    c = h * dz0
    b = 3 * (z1 - z0) - h * (2 * dz0 + dz1)
    a = 2 * (z0 - z1) + h * (dz0 + dz1)
    low = np.inf
    disc = np.sqrt(max(b * b - 3 * a * c, 0.0))
    for tau in (lo, hi, (-b + disc) / (3 * a), (-b - disc) / (3 * a), -c / (2 * b)):
        if np.isfinite(tau) and lo <= tau <= hi:
            low = min(low, ((a * tau + b) * tau + c) * tau + z0)
    return low


@jit(inline=True)
def _between_samples(x_prev: _Array, f_prev: _Array, x: _Array, f: _Array, h: float, params: Any, p: PhaseParams,
                     w: _Array) -> None:
    """Mid-step clearance at s = 0.5 and the lowest swing foot between two accepted points,
    on cubic interpolants (the accepted points are sparse)."""
    st = p.stats
    s0, s1 = st[S_PREV_S], w[W_S]
    if s0 < 0.5 <= s1 and np.isnan(st[S_MID]):
        xs = view(p.x, 0, (x.size,))
        hermite_value(x_prev, f_prev, x, f, h, (0.5 - s0) / (s1 - s0), xs)
        _call_configuration(p.functions[F_CONFIGURATION], xs, params, p.phi3, p.q, p.dq, p.Y)
        st[S_MID] = _swing_foot(p.q, p.dq, p.points_k, p.points)[0]
    if s0 < 0.9 and s1 > 0.1:
        ds = s1 - s0 if s1 > s0 else np.inf  # theta did not advance: the sample itself
        lo = min(max((0.1 - s0) / ds, 0.0), 1.0)
        hi = min(max((0.9 - s0) / ds, 0.0), 1.0)
        low = _cubic_minimum(st[S_PREV_Z], st[S_PREV_DZ], w[W_Z], w[W_DZ], h, lo, hi)
        st[S_CLEARANCE] = min(st[S_CLEARANCE], low)


@jit(inline=True)
def _max_abs(a: _Array) -> float:
    m = 0.0
    for v in a:
        m = max(m, abs(v))
    return m


@jit(inline=True)
def _all_finite(a: _Array) -> bool:
    for v in a:  # noqa: SIM110 - a compiled kernel's body stays as written (no all() of a generator in numba)
        if not np.isfinite(v):
            return False
    return True


@jit(inline=True)
def _update_stats(p: PhaseParams, w: _Array, fn: float, ratio: float) -> None:
    st = p.stats
    st[S_NORMAL] = min(st[S_NORMAL], fn)
    if ratio > st[S_RATIO]:  # NaN (no normal force) leaves it
        st[S_RATIO] = ratio
    st[S_TORQUE] = max(st[S_TORQUE], _max_abs(w[W_U:W_U + N_U]))
    st[S_SIGMA] = min(st[S_SIGMA], w[W_SIGMA])
    if w[W_MONITOR] < st[S_MONITOR]:
        st[S_MONITOR] = w[W_MONITOR]
    st[S_DTHETA] = min(st[S_DTHETA], w[W_DTHETA])
    st[S_Y], st[S_DY] = max(st[S_Y], w[W_Y]), max(st[S_DY], w[W_DY])
    st[S_GAP] = min(st[S_GAP], p.limits[SIDE] * w[W_FOOT_Y])
    if 0.1 <= w[W_S] <= 0.9:
        st[S_CLEARANCE] = min(st[S_CLEARANCE], w[W_Z])
    if w[W_S] >= 0.5 and np.isnan(st[S_MID]):
        st[S_MID] = w[W_Z]
    st[S_PREV_Z], st[S_PREV_DZ], st[S_PREV_S] = w[W_Z], w[W_DZ], w[W_S]


@jit(inline=True)
def _first_violation(x: _Array, p: PhaseParams, w: _Array, fn: float, ratio: float) -> int:
    """The first failed check of a point, in the order of FAILURE_REASONS, or 0."""
    lim = p.limits
    if not _all_finite(x):
        return SOLVER_FAILURE
    if w[W_DTHETA] <= 0.0:
        return THETA_REVERSAL
    if w[W_HIP_Z] < lim[FALL_HEIGHT]:
        return FALL
    if fn < lim[MIN_NORMAL_FORCE]:
        return NEGATIVE_NORMAL_FORCE
    if ratio > lim[MU]:
        return SLIP
    if w[W_Z] < -lim[SCUFF_TOLERANCE] and w[W_S] < lim[GUARD_FRACTION]:
        return SCUFFING
    if w[W_SIGMA] < lim[DECOUPLING_TOLERANCE]:
        return SINGULAR_DECOUPLING
    if p.mode == FULL and _max_abs(w[W_U:W_U + N_U]) > lim[TORQUE_LIMIT_]:
        return TORQUE_LIMIT
    return 0


@jit(signature=ACCEPT_SIGNATURE, native=True, cost=2.8, group="points_jacobians")
def accept_point(t: float, x_prev: _Array, f_prev: _Array, x: _Array, f: _Array, h: float, params: Any) -> int:
    """The integrator's accepted point, whose right-hand side f was evaluated last:
    witnesses, running figures, checks."""
    p = dereference(params)
    w = p.w
    if not _call_witnesses(p.functions[F_WITNESSES], f, params, w):
        return SOLVER_FAILURE
    if h > 0.0:
        _between_samples(x_prev, f_prev, x, f, h, params, p, w)
    fn = w[W_GRF + 2]
    ratio = np.hypot(w[W_GRF], w[W_GRF + 1]) / fn if fn > 0.0 else np.nan
    _update_stats(p, w, fn, ratio)
    return _first_violation(x, p, w, fn, ratio)


# ------------------------------------------------------------------------------- kinks
@jit(inline=True)
def _theta_rates(x: _Array, f: _Array, mode: int) -> tuple[float, float, float]:
    if mode == HZD:
        return x[0], x[2], f[2]
    return phase_variable(x[:N_Q]), phase_variable(x[N_Q:]), phase_variable(f[N_Q:])


@jit(inline=True)
def limit_step(x: _Array, f: _Array, params: Any, h: float) -> float:
    """Shorten the step to end at the next kink of phi (the end of the h_c fade: its third
    derivative jumps; the 90 % point of h_s, Eq. 24: its second), predicted from theta and
    its two rates, so that no step straddles one."""
    p = dereference(params)
    theta, dtheta, ddtheta = _theta_rates(x, f, p.mode)
    robot = p.robot
    has_hc = False
    for row in p.hc:
        has_hc = has_hc or _max_abs(row) > 0.0
    has_hs = _max_abs(robot[BETA:BETA + N_U]) > 0.0
    for k in range(2):
        if k == 0 and not has_hc:
            continue
        if k == 1 and not has_hs:
            continue
        if k == 0:
            kink = robot[THETA_PLUS] + robot[HC_SPAN]
        else:
            kink = robot[THETA_INI] + HS_ZERO_FRACTION * (robot[THETA_F] - robot[THETA_INI])
        gap = kink - theta
        if not (gap > 1e-9 and dtheta > 0.0):
            continue
        disc = dtheta * dtheta + 2.0 * ddtheta * gap
        if disc <= 0.0:
            continue
        tau = 2.0 * gap / (dtheta + np.sqrt(disc))  # the smaller root, stable
        if 10 * H_MIN < tau < h:
            h = tau
    return h


# ------------------------------------------------------------------- the integrator's system
# The event integrator's four functions (``integrate.make_event_integrator``), and the step
# kernel's calls, through the addresses in PhaseParams.functions: one integrator serves both
# systems, and each kernel compiles once, on its own.
@jit(inline=True)
def rhs(x: _Array, params: Any, f: _Array) -> tuple[int, float]:
    return _call_rhs(dereference(params).functions[F_RHS], x, params, f)


@jit(inline=True)
def event(x: _Array, params: Any) -> tuple[float, bool]:
    return _call_guard(dereference(params).functions[F_GUARD], x, params)


@jit(inline=True)
def accept(t: float, x_prev: _Array, f_prev: _Array, x: _Array, f: _Array, h: float, params: Any) -> int:
    return _call_accept(dereference(params).functions[F_ACCEPT], t, x_prev, f_prev, x, f, h, params)


@jit(inline=True)
def witnesses_at(f: _Array, params: Any, w: _Array) -> bool:
    return _call_witnesses(dereference(params).functions[F_WITNESSES], f, params, w)


@jit(inline=True)
def configuration_at(x: _Array, params: Any, phi3: _Array, q: _Array, dq: _Array, Y: _Array) -> None:
    _call_configuration(dereference(params).functions[F_CONFIGURATION], x, params, phi3, q, dq, Y)


@jit(inline=True)
def integrate_at(x0: _Array, params: Any, settings: _Array, memory: _Array, x_event: _Array, record_t: _Array,
                 record_x: _Array) -> tuple[int, float, int, float, int]:
    return _call_integrate(dereference(params).functions[F_INTEGRATE], x0, params, settings, memory, x_event,
                           record_t, record_x)


# The event integrator of a walking step, for both systems (integrate.make_event_integrator).
integrate_step = make_event_integrator(rhs, event, accept, limit_step, "walking_step", signature=INTEGRATE_SIGNATURE,
                                       native=True, cost=12.9)


def native_functions(mode: int) -> NDArray[np.int64]:
    """PhaseParams.functions of a mode (HZD or FULL): its kernels' addresses, in FUNCTIONS' order."""
    kernels: dict[str, Callable[..., Any]] = {
        "rhs": zero_dynamics_rhs if mode == HZD else full_order_rhs, "guard": guard, "accept": accept_point,
        "witnesses": evaluated_witnesses, "configuration": configuration, "integrate": integrate_step,
        "impact": impact_one}
    return np.array([native_address(kernels[name]) for name in FUNCTIONS], dtype=np.int64)
