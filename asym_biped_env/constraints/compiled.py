"""The constraint surface phi(theta) of one step as compiled kernels, and its packing into arrays.

``phi = q_a*(theta) + h_c(theta) + h_s(theta, beta) + N q2*(theta)`` (see ``virtual.py``):

* the Bezier ``q_a*`` (Eq. 45-46) and the correction ``h_c`` (Eq. 18) are evaluated from
  power-basis tables (value | d/dtheta | d^2/dtheta^2 in 18 columns): the phase's own
  (``PhaseSpec.power_table``), and h_c's, which :func:`fit_hc` builds inside the step's kernel
  from each robot's post-impact state;
* ``h_s`` is the cubic of Eq. (24);
* ``q2*`` is the roll profile's quintic spline as a piecewise polynomial, continued linearly
  beyond its smooth margin (``RollProfile``).

:func:`pack_phase` gives the arrays these kernels take (one row of :data:`ROBOT` floats per
robot, the tables, and the phase's shared arrays); :func:`pack_constraint` does the same for a
StepConstraint fitted in numpy (the Bezier rule).
"""

from __future__ import annotations

from typing import NamedTuple, TypeAlias

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import PPoly

from asym_biped_env._jit import jit, kernel_array
from asym_biped_env.constraints.virtual import (
    FADE_SLOPE,
    FADE_VALUE,
    HS_ZERO_FRACTION,
    PhaseSpec,
    RollProfile,
    StepConstraint,
)
from asym_biped_env.coordinates import N_U, phase_variable

__all__ = ["ROBOT", "N_ROBOT", "PackedConstraint", "pack_constraint", "pack_phase", "pack_roll", "phi_rows",
           "fit_hc", "N_U"]

# One robot's scalars of a step, in one float row; the names index it.
ROBOT = ("theta0", "inv_span", "theta_plus", "hc_span", "theta_ini", "theta_f", *(f"beta{i}" for i in range(N_U)))
THETA0, INV_SPAN, THETA_PLUS, HC_SPAN, THETA_INI, THETA_F, BETA = range(7)
N_ROBOT = len(ROBOT)
HS_B = 657.0 / 80.0  # Eq. (24): the cubic's mid-point coefficient (see virtual.hs_profile)

_Array: TypeAlias = NDArray[np.float64]  # the kernels' arrays, read and written in place
_Scalars: TypeAlias = float | NDArray[np.float64]  # one value for every robot, or one per robot (n,)


class PackedConstraint(NamedTuple):
    """A batch of step constraints as arrays (robots first where marked n)."""

    robot: NDArray  # (n, N_ROBOT)
    bezier: NDArray  # (n, K, 18) power-basis table of q_a* in s = (theta - theta0) inv_span
    hc: NDArray  # (n, 6, 18) power-basis table of h_c in tau = (theta - theta_plus) / hc_span
    N: NDArray  # (6,) M13^-1 M12 of the phase's outputs
    M13: NDArray  # (6, 6)
    roll_breaks: NDArray  # (m + 1,) the roll spline's breakpoints
    roll_coeffs: NDArray  # (6, m) its local power coefficients, highest first
    roll_ends: NDArray  # (6,) lo, hi, q2*(lo), q2*(hi), slope at lo, slope at hi
    uses_roll: bool


def pack_roll(roll: RollProfile | None) -> tuple[_Array, _Array, _Array]:
    """(breaks, coeffs, ends) of a roll profile; a flat zero profile when there is none."""
    if roll is None:
        return np.array([0.0, 1.0]), np.zeros((6, 1)), np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    packed = roll.__dict__.get("_packed")
    if packed is None:  # built once per profile (the profile is immutable)
        pp = PPoly.from_spline(roll._spline)
        keep = np.flatnonzero(np.diff(pp.x) > 0)  # drop the zero-length end intervals
        breaks = np.append(pp.x[keep], pp.x[keep[-1] + 1])
        packed = (np.ascontiguousarray(breaks), np.ascontiguousarray(pp.c[:, keep]), np.array(roll._ends, dtype=float))
        object.__setattr__(roll, "_packed", packed)
    return packed


def _pack(phase: PhaseSpec, theta0: _Scalars, inv_span: _Scalars, theta_plus: _Scalars, hc_span: _Scalars,
          beta: NDArray, bezier: NDArray, hc: NDArray) -> PackedConstraint:
    """The robot rows (:data:`ROBOT`) and the phase's shared arrays around the given tables."""
    n = beta.shape[0]
    robot = np.empty((n, N_ROBOT))
    robot[:, THETA0], robot[:, INV_SPAN] = theta0, inv_span
    robot[:, THETA_PLUS], robot[:, HC_SPAN] = theta_plus, hc_span
    robot[:, THETA_INI], robot[:, THETA_F] = phase.theta_ini, phase.theta_f
    robot[:, BETA:] = beta
    breaks, coeffs, ends = pack_roll(phase.roll if phase.outputs.uses_roll else None)
    return PackedConstraint(robot, kernel_array(bezier), kernel_array(hc), kernel_array(phase.outputs.N),
                            kernel_array(phase.outputs.M13), breaks, coeffs, ends, bool(phase.outputs.uses_roll))


def pack_constraint(constraint: StepConstraint) -> PackedConstraint:
    """The arrays of a batch of fitted step constraints (the Bezier rule, fitted in numpy)."""
    tab = constraint._tables()
    n = constraint.theta_plus.shape[0]
    bezier = np.broadcast_to(tab["bezier"], (n, *tab["bezier"].shape[-2:]))
    return _pack(constraint.phase, tab["theta0"], tab["inv_span"], constraint.theta_plus, constraint.hc_span,
                 constraint.beta, bezier, tab["hc"])


def pack_phase(phase: PhaseSpec, beta: NDArray) -> PackedConstraint:
    """The arrays of a batch of steps of ``phase`` (beta (n, 6)) before their post-impact
    states are known: the kernel fits h_c to each (:func:`fit_hc`, Eq. 18). Until then
    theta_plus = -inf: no h_c."""
    table = phase.power_table()
    bezier = table if table.ndim == 3 else table[None]  # one row: shared by every robot
    inv_span = 1.0 / (np.asarray(phase.theta_f) - phase.theta_ini)
    return _pack(phase, phase.theta_ini, inv_span, -np.inf, 1.0, beta, bezier,
                 np.zeros((beta.shape[0], N_U, 3 * N_U)))


@jit
def fit_hc(q_plus: _Array, dq_plus: _Array, robot: _Array, bezier: _Array, hc: _Array, N: _Array, roll_breaks: _Array,
           roll_coeffs: _Array, roll_ends: _Array, uses_roll: bool, hc_fraction: float, phi3: _Array) -> None:
    """Eq. (18): h_c that puts the post-impact state on the manifold (y = dy = 0, h_s
    included) and fades out, with zero slope and curvature, over ``hc_fraction`` of the way
    from theta+ to theta_f (the quintic of ``virtual._fade``). Fills ``robot``'s theta_plus
    and hc_span and the power table ``hc`` (6, 18). A non-positive theta rate leaves the slope
    at zero (the step then reports a theta reversal)."""
    theta_p, rate = phase_variable(q_plus), phase_variable(dq_plus)
    span = hc_fraction * (robot[THETA_F] - theta_p)
    robot[THETA_PLUS], robot[HC_SPAN] = theta_p, span
    hc[:, :] = 0.0
    phi_rows(theta_p, robot, bezier, hc, N, roll_breaks, roll_coeffs, roll_ends, uses_roll, phi3)  # h_c = 0 here
    for j in range(N_U):
        value = q_plus[2 + j] + N[j] * q_plus[1] - phi3[0, j]
        slope = (dq_plus[2 + j] + N[j] * dq_plus[1]) / rate - phi3[1, j] if rate > 1e-9 else 0.0
        for m in range(6):  # the fade in powers of tau, then its theta derivatives
            c = value * FADE_VALUE[m] + slope * span * FADE_SLOPE[m]
            hc[m, j] = c
            if m >= 1:
                hc[m - 1, N_U + j] = m * c / span
            if m >= 2:
                hc[m - 2, 2 * N_U + j] = (m - 1) * m * c / (span * span)


@jit(inline=True)
def roll_profile(theta: float, breaks: _Array, coeffs: _Array, ends: _Array) -> tuple[float, float, float]:
    """q2*(theta) and its two theta derivatives (``RollProfile.__call__``)."""
    lo, hi = ends[0], ends[1]
    if theta < lo:
        return ends[2] + ends[4] * (theta - lo), ends[4], 0.0
    if theta > hi:
        return ends[3] + ends[5] * (theta - hi), ends[5], 0.0
    m = coeffs.shape[1]
    i = np.searchsorted(breaks, theta, side="right") - 1
    i = min(max(i, 0), m - 1)
    dx = theta - breaks[i]
    value, first, second = 0.0, 0.0, 0.0
    degree = coeffs.shape[0] - 1
    for j in range(degree + 1):  # Horner on the value and its two derivatives
        c = coeffs[j, i]
        second = second * dx + 2.0 * first
        first = first * dx + value
        value = value * dx + c
    return value, first, second


@jit(inline=True)
def _add_power_table(table: _Array, u: float, out: _Array) -> None:
    """out (3, 6) += value, d/dtheta, d^2/dtheta^2 of a power-basis table (K, 18) at u."""
    power = 1.0
    for k in range(table.shape[0]):
        for r in range(3):
            for j in range(N_U):
                out[r, j] += power * table[k, r * N_U + j]
        power *= u


@jit(inline=True)
def _add_hs(theta: float, robot: _Array, out: _Array) -> None:
    """out += h_s(theta, beta) and its theta derivatives, Eq. (24)."""
    span = HS_ZERO_FRACTION * (robot[THETA_F] - robot[THETA_INI])
    tau = (theta - robot[THETA_INI]) / span
    if tau >= 1.0:
        return
    one = 1.0 - tau
    value = one * one * (0.5 + HS_B * tau)
    first = (-2.0 * one * (0.5 + HS_B * tau) + one * one * HS_B) / span
    second = (2.0 * (0.5 + HS_B * tau) - 4.0 * one * HS_B) / (span * span)
    for j in range(N_U):
        beta = robot[BETA + j]
        out[0, j] += beta * value
        out[1, j] += beta * first
        out[2, j] += beta * second


@jit
def phi_rows(theta: float, robot: _Array, bezier: _Array, hc: _Array, N: _Array, roll_breaks: _Array,
             roll_coeffs: _Array, roll_ends: _Array, uses_roll: bool, out: _Array) -> None:
    """phi(theta), phi'(theta), phi''(theta) of one robot into out (3, 6)."""
    out[:, :] = 0.0
    _add_power_table(bezier, (theta - robot[THETA0]) * robot[INV_SPAN], out)
    tau = (theta - robot[THETA_PLUS]) / robot[HC_SPAN]
    if 0.0 <= tau < 1.0:  # Eq. (18): h_c fades out over hc_span
        _add_power_table(hc, tau, out)
    _add_hs(theta, robot, out)
    if uses_roll:
        r, dr, ddr = roll_profile(theta, roll_breaks, roll_coeffs, roll_ends)
        for j in range(N_U):
            out[0, j] += N[j] * r
            out[1, j] += N[j] * dr
            out[2, j] += N[j] * ddr
