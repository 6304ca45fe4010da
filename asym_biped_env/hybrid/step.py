"""One walking step of the closed-loop hybrid system (paper Eq. 7), for one robot or many.

A step starts from the post-impact state ``x+`` of phase v, with ``h_c`` fitted to it, and
ends at the guard ``S_v^{v+1}``: the swing foot height ``z_sw`` crosses zero downward once
``s = (theta - theta_ini) / (theta_f - theta_ini)`` has passed ``guard_fraction`` (so the
foot leaving the ground at lift-off does not count). Two modes:

* ``"hzd"``: the 2-DOF zero dynamics, state ``xi = (theta, q2, dtheta, dq2)``; exact on the
  manifold. The unactuated rows of Eq. 3 with ``q = Psi [theta, q2, phi(theta) - N q2]``
  give a 2x2 linear system for ``(ddtheta, ddq2)``.
* ``"full"``: the 16-dim closed loop ``[q, dq]`` under the inner loop of Eq. 25.

Integration: by default (``StepOptions.dt`` None, no recording) an adaptive DOP853 with one
step size shared by the batch (error per robot, the worst decides), about 25-30 steps of
12 right-hand sides per walking step; the validity figures are taken at the accepted points
(at most ``max_step`` apart). With ``dt`` set, or ``record=True`` (plots want a fixed grid),
fixed-step RK4 with the figures at every grid point. In both the guard is bracketed on the
cubic Hermite interpolant of the last step, then the state is re-stepped to that time with
the integrator itself and corrected by Newton on the swing height along the flow.

The zero dynamics forms only the two unactuated rows of Eq. 3 from the model's mass rows
``[sqrt(m) J | sqrt(m) (Jdot dq + g e_z)]``; the torques, the ground reaction and the
decoupling matrix are computed only at accepted points. A physical failure is a result
(``StepResult.failure``), never an exception.

The section coordinate is ``z = (q2, dtheta, dq2)`` at the pre-impact state: on the guard,
theta follows from q2, so these three numbers chart ``S ∩ Z``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from scipy.integrate._ivp import dop853_coefficients as _dop

from asym_biped_env.constraints.virtual import HS_ZERO_FRACTION, PhaseSpec, StepConstraint, theta_of
from asym_biped_env.model.biped import N_Q, N_U, BipedModel, ImpactResult, Stance
from asym_biped_env.model.kinematics import FOOT, batch
from asym_biped_env.motion import MotionGains, decoupling_sigma_min, motion_control

__all__ = ["FAILURE_REASONS", "StepOptions", "StepResult", "MonitoredOutputs", "simulate_step",
           "simulate_steps", "section_coordinates", "MODES"]

MODES = ("hzd", "full")

NO_IMPACT = "no impact before t_max"
THETA_REVERSAL = "theta reversal"
NEGATIVE_NORMAL_FORCE = "negative normal force"
SLIP = "slip"
SCUFFING = "scuffing"
FALL = "fall"
TORQUE_LIMIT = "torque limit"
SINGULAR_DECOUPLING = "singular decoupling matrix"
SOLVER_FAILURE = "solver failure"
IMPACT_IMPULSE = "non-positive impact impulse"
IMPACT_SLIP = "impact impulse outside the friction cone"
NO_LIFT_OFF = "trailing foot does not lift off"
FAILURE_REASONS = (NO_IMPACT, THETA_REVERSAL, NEGATIVE_NORMAL_FORCE, SLIP, SCUFFING, FALL,
                   TORQUE_LIMIT, SINGULAR_DECOUPLING, SOLVER_FAILURE, IMPACT_IMPULSE, IMPACT_SLIP,
                   NO_LIFT_OFF)


@dataclass(frozen=True)
class StepOptions:
    """Integration settings and validity limits of a step."""

    dt: float | None = None  # s, fixed RK4 step; None: adaptive DOP853 (RK4 at 2.5 ms / 1 ms when recording)
    t_max: float = 1.5  # s, a step longer than this has missed its impact
    friction_coefficient: float = 0.6  # mu: slip when |F_t| / F_n exceeds it
    min_normal_force: float = 0.0  # N, below this the stance foot would leave the ground
    fall_height: float = 0.3  # m, stance hip below this height is a fall
    guard_fraction: float = 0.5  # the guard is armed once s passes this
    torque_limit: float | None = None  # N m, full mode: |u| above this fails the step
    decoupling_tolerance: float = 1e-3  # smallest singular value of (dy/dq) D^-1 B
    check_decoupling: bool = True
    scuff_tolerance: float = 1e-6  # m, swing foot below -this before the guard is armed
    gains: MotionGains = field(default_factory=MotionGains)
    record: bool = False  # keep trajectories (t, q, dq, u, grf) for plots
    rule: str = "hc"  # off-orbit rule after impact: "hc" (Eq. 18) or "bezier"
    hc_fraction: float = 0.5  # h_c vanishes this far from theta+ to theta_f
    rtol: float = 1e-8  # adaptive DOP853: relative tolerance of the local error
    atol: float = 1e-8  # adaptive DOP853: absolute tolerance (rad, rad/s)
    max_step: float = 0.015  # s, adaptive DOP853: largest step (larger steps fool the error estimate; figures sampled per step)

    def __post_init__(self):
        positive = ("t_max", "friction_coefficient", "fall_height", "guard_fraction",
                    "decoupling_tolerance", "hc_fraction", "rtol", "atol", "max_step")
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"StepOptions.{name} must be finite and positive, found {value}")
        if self.dt is not None and not (np.isfinite(self.dt) and 0 < self.dt < 0.1):
            raise ValueError(f"StepOptions.dt must be in (0, 0.1) s, found {self.dt}")
        if self.torque_limit is not None and not (np.isfinite(self.torque_limit) and self.torque_limit > 0):
            raise ValueError(f"StepOptions.torque_limit must be None or positive, found {self.torque_limit}")

    @property
    def adaptive(self) -> bool:
        """True when the step runs the adaptive DOP853 (no fixed dt, no recording)."""
        return self.dt is None and not self.record

    def initial_step(self, mode: str) -> float:
        return min(self.max_step, 1e-2 if mode == "hzd" else 2e-3)

    def step_size(self, mode: str) -> float:
        if self.dt is not None:
            return self.dt
        return 2.5e-3 if mode == "hzd" else 1e-3


@dataclass
class StepResult:
    """Outcome of one walking step (batched: every array has a leading robot axis)."""

    stance: Stance
    failure: str | None | list  # None, or the reason; a list for a batch
    q_minus: NDArray  # (8,) pre-impact configuration
    dq_minus: NDArray  # (8,) pre-impact velocities
    z: NDArray  # (3,) section coordinate (q2, dtheta, dq2) at x^-
    step_time: NDArray  # s, simulated duration of the step
    max_friction_ratio: NDArray  # max |F_t| / F_n over the step
    min_normal_force: NDArray  # N
    min_clearance: NDArray  # m, lowest swing-foot height for s in [0.1, 0.9]
    mid_clearance: NDArray  # m, swing-foot height at mid-step (first sample with s >= 0.5)
    min_lateral_gap: NDArray  # m, smallest lateral distance swing foot - stance foot (legs cross if < 0)
    min_dtheta: NDArray  # rad/s, smallest theta rate over the step
    peak_torque: NDArray  # N m, max |u| over the step
    effort: NDArray  # N^2 m^2 s, integral of |u|^2 dt
    min_decoupling_sigma: NDArray  # smallest singular value of (dy/dq) D^-1 B seen
    monitor_decoupling_sigma: NDArray  # the same for the monitored outputs (nan if none)
    step_length: NDArray  # m, distance between the feet at impact along the walking axis
    impact: ImpactResult | None  # impact map at x^- (the next step's x+), None if failed earlier
    trajectory: dict | None = None  # t, q, dq, ddq, u, grf when recorded

    @property
    def ok(self):
        if isinstance(self.failure, list):
            return np.array([f is None for f in self.failure])
        return self.failure is None


def section_coordinates(q: NDArray, dq: NDArray) -> NDArray:
    """z = (q2, dtheta, dq2) of states (..., 8)."""
    return np.stack([q[..., 1], -dq[..., 0] - 0.5 * dq[..., 2], dq[..., 1]], axis=-1)


@dataclass(frozen=True)
class MonitoredOutputs:
    """A second output selection whose decoupling matrix is watched along the step.

    On the nominal orbit every selection yields the same motion, so a gait designed with the
    actuated outputs can be checked for another selection's decoupling: its ``q2*'(theta)``
    is the step's own ``dq2 / dtheta``. ``M13`` (6, 6) or (n, 6, 6), ``N`` (6,) or (n, 6).
    """

    M13: NDArray
    N: NDArray

    def take(self, index):
        pick = lambda a, nd: a[index] if a.ndim == nd else a  # noqa: E731
        return MonitoredOutputs(pick(self.M13, 3), pick(self.N, 2))


# ------------------------------------------------------------------------------ integrators
# Dormand-Prince 8(5,3) (the tableau of scipy's DOP853): 12 stages, the last one at the new
# point (first same as last), so an accepted step costs 12 right-hand sides.
_DOP_STAGES = _dop.N_STAGES
_DOP_A = _dop.A[:_DOP_STAGES, :_DOP_STAGES]
_DOP_B = _dop.B
_DOP_C = _dop.C[:_DOP_STAGES]
_DOP_E3 = _dop.E3
_DOP_E5 = _dop.E5
_H_MIN = 1e-9  # s, below this a step that keeps failing is accepted (and then fails its checks)


def _rk4(rhs, x, k1, h):
    """One classical RK4 step; ``h`` a scalar or (n, 1)."""
    k2 = rhs(x + 0.5 * h * k1)
    k3 = rhs(x + 0.5 * h * k2)
    k4 = rhs(x + h * k3)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def _dop853(rhs, x, k1, h):
    """One DOP853 step without the last stage: returns x_new and the stages (12, n, d)."""
    K = np.empty((_DOP_STAGES, *x.shape))
    flat = K.reshape(_DOP_STAGES, -1)
    K[0] = k1
    hx = h * np.ones((x.shape[0], 1)) if np.ndim(h) else h
    for s in range(1, _DOP_STAGES):
        K[s] = rhs(x + hx * (_DOP_A[s, :s] @ flat[:s]).reshape(x.shape))
    return x + hx * (_DOP_B @ flat).reshape(x.shape), K


def _kinks(constraint: StepConstraint) -> list:
    """theta (n,) where the derivatives of phi jump: the end of the h_c fade (third
    derivative) and the 90 % point of h_s (second derivative)."""
    out = []
    if np.any(constraint.hc_value != 0) or np.any(constraint.hc_slope != 0):
        out.append(constraint.theta_plus + constraint.hc_span)
    if np.any(constraint.beta != 0):
        ph = constraint.phase
        out.append(np.broadcast_to(ph.theta_ini + HS_ZERO_FRACTION * (np.asarray(ph.theta_f) - ph.theta_ini),
                                   constraint.theta_plus.shape))
    return out


def _cut_at_kink(constraint, mode, x, f, h):
    """One robot: shorten the step to end at the next kink of phi (predicted from theta and
    its two rates), so that no step straddles it (the error estimate would reject it)."""
    if mode == "hzd":
        theta, dtheta, ddtheta = x[0], x[2], f[2]
    else:
        theta, dtheta, ddtheta = -x[0] - 0.5 * x[2], -x[N_Q] - 0.5 * x[N_Q + 2], -f[N_Q] - 0.5 * f[N_Q + 2]
    for kink in _kinks(constraint):
        gap = float(kink[0] - theta)
        if not (gap > 1e-9 and dtheta > 0):
            continue
        disc = dtheta * dtheta + 2.0 * ddtheta * gap
        if disc <= 0:
            continue
        tau = 2.0 * gap / (dtheta + np.sqrt(disc))  # the smaller root, stable
        if 10 * _H_MIN < tau < h:
            h = float(tau)
    return h


def _dop853_dense(rhs, x0, K, x1, f1, h):
    """Coefficients (7, n, d) of DOP853's dense output over a step (scipy's construction):
    the 12 stages K (n, 12, d), the end point's derivative, and 3 extra stages."""
    n, d = x0.shape
    Kx = np.empty((_dop.N_STAGES_EXTENDED, n, d))
    Kx[:_DOP_STAGES] = K.transpose(1, 0, 2)
    Kx[_DOP_STAGES] = f1
    for s in range(_DOP_STAGES + 1, _dop.N_STAGES_EXTENDED):
        a = _dop.A[s, :s]
        Kx[s] = rhs(x0 + h * (a @ Kx[:s].reshape(s, -1)).reshape(n, d))
    delta = x1 - x0
    F = np.empty((_dop.INTERPOLATOR_POWER, n, d))
    F[0] = delta
    F[1] = h * Kx[0] - delta
    F[2] = 2 * delta - h * (f1 + Kx[0])
    F[3:] = h * (_dop.D @ Kx.reshape(_dop.N_STAGES_EXTENDED, -1)).reshape(-1, n, d)
    return F


def _dense_value(F, x0, tau):
    """The dense output at tau (n,) in [0, 1] of the step (scipy's Dop853DenseOutput)."""
    tau = tau[:, None]
    y = np.zeros_like(x0)
    for i, f in enumerate(F[::-1]):
        y += f
        y *= tau if i % 2 == 0 else 1 - tau
    return y + x0


def _dop853_error(K, f_new, x, x_new, h, rtol, atol):
    """Per-robot error norm of a DOP853 step (scipy's estimate; < 1 is accepted)."""
    scale = atol + np.maximum(np.abs(x), np.abs(x_new)) * rtol
    flat = K.reshape(K.shape[0], -1)
    e5 = ((_DOP_E5[:-1] @ flat).reshape(x.shape) + _DOP_E5[-1] * f_new) / scale
    e3 = ((_DOP_E3[:-1] @ flat).reshape(x.shape) + _DOP_E3[-1] * f_new) / scale
    n5 = np.sum(e5 * e5, axis=1)
    n3 = np.sum(e3 * e3, axis=1)
    denom = n5 + 0.01 * n3
    with np.errstate(all="ignore"):
        norm = np.where(denom > 0, np.abs(h) * n5 / np.sqrt(denom * x.shape[1]), 0.0)
    return np.where(np.isfinite(norm), norm, np.inf)


# ------------------------------------------------------------------------ right-hand sides
class _Point:
    """One state of a batch: the derivative and, for accepted points, the validity figures."""

    __slots__ = ("dx", "q", "dq", "ddq", "u", "grf", "z_sw", "dz_sw", "foot_y", "hip_z", "sigma",
                 "monitor_sigma", "rows", "ddxi", "ctrl")


class _Dynamics:
    """The right-hand side of one phase for a batch of robots.

    The model's mass rows ``R = [sqrt(m) J | sqrt(m) (Jdot dq + g e_z)]`` (15, 9) give
    everything: ``D = R8^T R8``, ``H = R8^T r``, the ground reaction ``sum_i m_i (a_i + g e_z)``.
    In the zero dynamics only the two unactuated rows of Eq. 3 are formed. One robot runs the
    model's straight-line float code; a batch its vectorised code.
    """

    def __init__(self, model: BipedModel, stance: Stance, mode: str, options: StepOptions):
        geom = model._geometry[stance]
        self._geom = geom
        self.model, self.stance, self.mode, self.options = model, stance, mode, options
        self._single = geom.kin["mass_rows"]
        self._K = self._single.K
        self.sqrt_m = np.sqrt(geom.masses)
        self.B = model.actuation_matrix
        self.evaluations = 0  # right-hand sides evaluated (robot-batches, not robots)
        self.quadrature = None  # a list: collect |u|^2 of the stages (effort integral)

    def rows(self, q, dq):
        if q.shape[0] == 1:
            return self._single(q[0].tolist(), dq[0].tolist()).reshape(1, 15, N_Q + 1)
        return batch("mass_rows", q, dq, self._K)[0]

    def __call__(self, constraint: StepConstraint, x: NDArray, keep: bool = False):
        """dx/dt (n, d); with ``keep`` also the intermediate terms (a :class:`_Point`)."""
        self.evaluations += 1
        if self.mode == "hzd":
            if x.shape[0] == 1 and not keep:
                one = constraint.manifold_one(x[0])
                if one is not None:
                    return self._zero_dynamics_one(x, *one)
            q, dq, Y, dphi = constraint.manifold_terms(x)
            R = self.rows(q, dq)
            RY = R[:, :, :N_Q] @ Y  # (n, 15, 3): sqrt(m) J [Lambda | kappa]
            RY[:, :, 2] += R[:, :, N_Q]  # + sqrt(m) (Jdot dq + g e_z)
            # Unactuated rows of Eq. (3): D[:2] (Lambda ddxi + kappa) + H[:2] = 0, i.e.
            # M[:, :, :2] ddxi + M[:, :, 2] = 0 with M = (sqrt(m) J[:, :2])^T RY.
            M = np.swapaxes(R[:, :, :2], 1, 2) @ RY
            m00, m01, m02 = M[:, 0, 0], M[:, 0, 1], M[:, 0, 2]
            m10, m11, m12 = M[:, 1, 0], M[:, 1, 1], M[:, 1, 2]
            det = m00 * m11 - m01 * m10
            dx = np.empty_like(x)
            dx[:, :2] = x[:, 2:]
            dx[:, 2] = (m01 * m12 - m02 * m11) / det
            dx[:, 3] = (m02 * m10 - m00 * m12) / det
            if not keep:
                if self.quadrature is not None:  # |u|^2 at this stage, for the effort integral
                    acc = np.einsum("nij,nj->ni", RY[:, :, :2], dx[:, 2:]) + RY[:, :, 2]
                    u = np.einsum("nki,nk->ni", R[:, :, 2:N_Q], acc)
                    self.quadrature.append(np.einsum("ni,ni->n", u, u))
                return dx
            p = _Point()
            p.dx, p.q, p.dq, p.rows = dx, q, dq, R
            p.ddxi = dx[:, 2:]
            p.ddq = np.einsum("nij,nj->ni", Y[:, :, :2], p.ddxi) + Y[:, :, 2]
            p.ctrl = (RY, dphi)
            return p
        if x.shape[0] == 1 and not keep:
            dx = self._closed_loop_one(constraint, x[0])
            if dx is not None:
                return dx
        q, dq = x[:, :N_Q], x[:, N_Q:]
        R = self.rows(q, dq)
        R8 = R[:, :, :N_Q]
        D = np.swapaxes(R8, 1, 2) @ R
        ctrl = motion_control(self.model, constraint, q, dq, self.options.gains, np.ascontiguousarray(D[:, :, :N_Q]),
                              np.ascontiguousarray(D[:, :, N_Q]), with_sigma=keep)
        dx = np.concatenate([dq, ctrl["ddq"]], axis=1)
        if not keep:
            if self.quadrature is not None:
                self.quadrature.append(np.einsum("ni,ni->n", ctrl["u"], ctrl["u"]))
            return dx
        p = _Point()
        p.dx, p.q, p.dq, p.rows, p.ddq, p.ctrl = dx, q, dq, R, ctrl["ddq"], ctrl
        return p

    def _zero_dynamics_one(self, x, q, dq, Yt):
        """The zero dynamics of one robot: the same algebra on 2-D arrays and floats."""
        R = self._single(q.tolist(), dq.tolist()).reshape(15, N_Q + 1)
        RY = R[:, :N_Q] @ Yt.T
        RY[:, 2] += R[:, N_Q]
        (m00, m01, m02), (m10, m11, m12) = (R[:, :2].T @ RY).tolist()
        det = m00 * m11 - m01 * m10
        dd0, dd1 = (m01 * m12 - m02 * m11) / det, (m02 * m10 - m00 * m12) / det
        if self.quadrature is not None:
            u = R[:, 2:N_Q].T @ (RY[:, 0] * dd0 + RY[:, 1] * dd1 + RY[:, 2])
            self.quadrature.append(np.array([u @ u]))
        xi = x[0]
        return np.array([[xi[2], xi[3], dd0, dd1]])

    def _closed_loop_one(self, constraint, x):
        """Eq. (25) and Eq. (3) for one robot on 1-D and 2-D arrays (see ``motion_control``);
        None when the constraint has no one-robot tables."""
        q, dq = x[:N_Q], x[N_Q:]
        theta = -q[0] - 0.5 * q[2]
        out = constraint.phi_one(float(theta))
        if out is None:
            return None
        phi, dphi, ddphi = out[:N_U], out[N_U:2 * N_U], out[2 * N_U:]
        dtheta = -dq[0] - 0.5 * dq[2]
        N = constraint.phase.outputs.N
        R = self._single(q.tolist(), dq.tolist()).reshape(15, N_Q + 1)
        DH = R[:, :N_Q].T @ R  # [D | H]
        rhs = np.empty((N_Q, N_U + 1))
        rhs[:, :N_U] = self.B
        rhs[:, N_U] = DH[:, N_Q]
        sol = np.linalg.solve(DH[:, :N_Q], rhs)  # D^-1 [B, H]
        # J X for J = d ytil / dq: rows q_a + N q2 - phi(theta), theta = -q1 - q3 / 2.
        jsol = sol[2:] + np.outer(N, sol[1]) + np.outer(dphi, sol[0] + 0.5 * sol[2])
        g = self.options.gains
        y = q[2:] + N * q[1] - phi
        dy = dq[2:] + N * dq[1] - dphi * dtheta
        target = jsol[:, N_U] + ddphi * (dtheta * dtheta) - (g.kp / g.epsilon**2) * y - (g.kd / g.epsilon) * dy
        u = np.linalg.solve(jsol[:, :N_U], target)
        ddq = sol[:, :N_U] @ u - sol[:, N_U]
        if self.quadrature is not None:
            self.quadrature.append(np.array([u @ u]))
        dx = np.empty((1, 2 * N_Q))
        dx[0, :N_Q] = dq
        dx[0, N_Q:] = ddq
        return dx

    def checks(self, p: _Point, constraint: StepConstraint, monitor: MonitoredOutputs | None):
        """Fill in the validity figures of an accepted point (torques, GRF, decoupling, geometry)."""
        model, n = self.model, p.q.shape[0]
        R = p.rows
        R8 = R[:, :, :N_Q]
        if self.mode == "hzd":
            RY, dphi = p.ctrl
            acc = np.einsum("nij,nj->ni", RY[:, :, :2], p.ddxi) + RY[:, :, 2]  # sqrt(m) (a_i + g e_z)
            p.u = np.einsum("nki,nk->ni", R8[:, :, 2:], acc)  # (D ddq + H)[2:]
            p.sigma = np.full(n, np.inf)
            need_dinv_b = self.options.check_decoupling or monitor is not None
            if need_dinv_b:
                D = np.swapaxes(R8, 1, 2) @ R8
                dinv_b = np.linalg.solve(D, np.broadcast_to(self.B, (n, N_Q, N_U)))
            if self.options.check_decoupling:
                # (d ytil / dq) D^-1 B without forming d ytil / dq: rows q_a + N q2 - phi(theta).
                N = constraint.phase.outputs.N
                jdb = (dinv_b[:, 2:, :] + N[None, :, None] * dinv_b[:, 1:2, :]
                       + dphi[:, :, None] * (dinv_b[:, 0:1, :] + 0.5 * dinv_b[:, 2:3, :]))
                p.sigma = decoupling_sigma_min(constraint, jdb)
        else:
            acc = np.einsum("nij,nj->ni", R8, p.ddq) + R[:, :, N_Q]
            p.u = p.ctrl["u"]
            p.sigma = p.ctrl["decoupling_sigma_min"]
            if monitor is not None:
                D = np.swapaxes(R8, 1, 2) @ R8
                dinv_b = np.linalg.solve(D, np.broadcast_to(self.B, (n, N_Q, N_U)))
        p.grf = acc.reshape(n, 3, 5) @ self.sqrt_m
        p.monitor_sigma = (np.full(n, np.nan) if monitor is None
                           else _monitor_sigma(monitor, constraint, p.q, p.dq, dinv_b))
        # One kinematics call: the points (five masses, then the swing foot) and their Jacobians.
        if n == 1:
            points, jac = model._points_jacobians(p.q[0], self._geom)
            points, jac = points[None], jac[None]
        else:
            points, jac = model._points_jacobians(p.q, self._geom)
        p.dz_sw = np.einsum("nj,nj->n", jac[:, FOOT, 2, :], p.dq)
        # The stance hip from the masses at the link midpoints: hip = 2 m_thigh - 2 m_shin.
        p.hip_z = 2.0 * (points[:, 1, 2] - points[:, 0, 2])
        p.z_sw = points[:, FOOT, 2]
        p.foot_y = points[:, FOOT, 1]
        return p

    def configuration(self, constraint, x):
        if self.mode == "hzd":
            q, dq, _, _ = constraint.manifold_state(x)
            return q, dq
        return x[:, :N_Q], x[:, N_Q:]

    def swing_height(self, constraint, x, rate=False):
        """Swing-foot height (n,) and, with ``rate``, its time derivative."""
        q, dq = self.configuration(constraint, x)
        if q.shape[0] == 1:
            if not rate:
                return self.model.swing_foot_position(q[0], self.stance)[None, 2]
            jac = self.model.swing_foot_jacobian(q[0], self.stance)
            pos = self.model.swing_foot_position(q[0], self.stance)
            return pos[None, 2], (jac[2] @ dq[0])[None]
        if not rate:
            return self.model.swing_foot_position(q, self.stance)[:, 2]
        pos = self.model.swing_foot_position(q, self.stance)[:, 2]
        return pos, np.einsum("nj,nj->n", self.model.swing_foot_jacobian(q, self.stance)[:, 2, :], dq)


def _monitor_sigma(monitor: MonitoredOutputs, constraint: StepConstraint, q, dq, dinv_b):
    theta_rate = -dq[:, 0] - 0.5 * dq[:, 2]
    roll_slope = dq[:, 1] / theta_rate
    _, dphi, _ = constraint.phi(-q[:, 0] - 0.5 * q[:, 2])
    N0 = constraint.phase.outputs.N
    N = np.broadcast_to(monitor.N, (len(q), N_U))
    # dphi of the monitored selection: its own N times q2*' replaces the step's.
    dphi = dphi - N0 * roll_slope[:, None] + N * roll_slope[:, None]
    jac = np.zeros((len(q), N_U, N_Q))
    jac[:, :, 2:] = np.eye(N_U)
    jac[:, :, 1] = N
    jac[:, :, 0] += dphi
    jac[:, :, 2] += 0.5 * dphi
    return np.linalg.svd(monitor.M13 @ (jac @ dinv_b), compute_uv=False)[..., -1]


def _hermite(x0, f0, x1, f1, h, tau):
    tau = tau[:, None]
    h = np.reshape(h, (-1, 1)) if np.ndim(h) else h
    t2, t3 = tau * tau, tau * tau * tau
    return ((2 * t3 - 3 * t2 + 1) * x0 + (t3 - 2 * t2 + tau) * h * f0
            + (-2 * t3 + 3 * t2) * x1 + (t3 - t2) * h * f1)


def _locate_guard(dyn, constraint, interp, z0, z1, iterations=40):
    """tau in [0, 1] where the swing height on the interpolant ``interp(tau)`` of the last
    step is zero (Illinois)."""
    lo, hi = np.zeros(len(z0)), np.ones(len(z0))
    zlo, zhi = z0.copy(), z1.copy()
    side = np.zeros(len(z0))
    tau = hi.copy()
    for _ in range(iterations):
        tau = np.clip((lo * zhi - hi * zlo) / (zhi - zlo), lo, hi)
        z = dyn.swing_height(constraint, interp(tau))
        if np.all(np.abs(z) < 1e-13):
            break
        upper = z > 0
        # Illinois modification: halve the stale end's value when the same side repeats.
        lo = np.where(upper, tau, lo)
        hi = np.where(upper, hi, tau)
        zhi = np.where(upper, np.where(side > 0, 0.5 * zhi, zhi), z)
        zlo = np.where(upper, z, np.where(side < 0, 0.5 * zlo, zlo))
        side = np.where(upper, 1.0, -1.0)
    return tau


class _Statistics:
    """Per-robot running figures of a batch of steps."""

    def __init__(self, n: int):
        self.max_friction_ratio = np.zeros(n)
        self.min_normal_force = np.full(n, np.inf)
        self.min_clearance = np.full(n, np.inf)
        self.mid_clearance = np.full(n, np.nan)
        self.min_lateral_gap = np.full(n, np.inf)
        self.min_dtheta = np.full(n, np.inf)
        self.peak_torque = np.zeros(n)
        self.effort = np.zeros(n)
        self.min_decoupling_sigma = np.full(n, np.inf)
        self.monitor_decoupling_sigma = np.full(n, np.inf)

    def update(self, idx, ev, live, s, fn, ratio, dtheta, side):
        i = idx[live]
        self.min_normal_force[i] = np.minimum(self.min_normal_force[i], fn[live])
        self.max_friction_ratio[i] = np.fmax(self.max_friction_ratio[i], ratio[live])
        self.peak_torque[i] = np.maximum(self.peak_torque[i], np.max(np.abs(ev.u[live]), axis=1))
        self.min_decoupling_sigma[i] = np.minimum(self.min_decoupling_sigma[i], ev.sigma[live])
        self.monitor_decoupling_sigma[i] = np.fmin(self.monitor_decoupling_sigma[i], ev.monitor_sigma[live])
        self.min_dtheta[i] = np.minimum(self.min_dtheta[i], dtheta[live])
        self.min_lateral_gap[i] = np.minimum(self.min_lateral_gap[i], side * ev.foot_y[live])
        interior = live & (s >= 0.1) & (s <= 0.9)
        j = idx[interior]
        self.min_clearance[j] = np.minimum(self.min_clearance[j], ev.z_sw[interior])

    def finish(self):
        for name in ("min_normal_force", "min_clearance", "min_lateral_gap", "min_dtheta",
                     "min_decoupling_sigma", "monitor_decoupling_sigma"):
            value = getattr(self, name)
            setattr(self, name, np.where(np.isfinite(value), value, np.nan))


def simulate_steps(model: BipedModel, phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                   beta: NDArray | None = None, mode: str = "hzd",
                   options: StepOptions | None = None,
                   monitor: MonitoredOutputs | None = None) -> StepResult:
    """Simulate one step for a batch of robots from post-impact states (n, 8) of ``phase``.

    ``beta`` (n, 6) or (6,) is the event-based parameter of Eq. 23 (default zero).
    ``monitor`` watches a second output selection's decoupling matrix (gait design).
    Returns a batched :class:`StepResult` (``failure`` a list of reasons or None).
    """
    return _simulate(model, phase, q_plus, dq_plus, beta, mode, options, monitor)[0]


def _simulate(model, phase, q_plus, dq_plus, beta, mode, options, monitor):
    """simulate_steps, and the number of right-hand-side evaluations (for benchmarks)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, found {mode!r}")
    options = options or StepOptions()
    q_plus = np.atleast_2d(np.asarray(q_plus, dtype=float))
    dq_plus = np.atleast_2d(np.asarray(dq_plus, dtype=float))
    if q_plus.shape[-1] != N_Q or dq_plus.shape != q_plus.shape or q_plus.ndim != 2:
        raise ValueError(f"q_plus and dq_plus must both have shape (n, 8) or (8,), found "
                         f"{q_plus.shape} and {dq_plus.shape}")
    n = q_plus.shape[0]
    if beta is not None:
        beta = np.asarray(beta, dtype=float)
        if beta.shape not in ((N_U,), (n, N_U)):
            raise ValueError(f"beta must have shape (6,) or ({n}, 6), found {beta.shape}")
        if not np.all(np.isfinite(beta)):
            raise ValueError("beta must be finite")
    if options.record and n != 1:
        raise ValueError("StepOptions.record needs a single robot")
    stance = phase.stance
    side = 1.0 if stance == Stance.LEFT else -1.0  # the swing foot is at +y in left support
    full = StepConstraint.from_post_impact(phase, q_plus, dq_plus, beta, options.rule, options.hc_fraction)
    adaptive = options.adaptive
    h = options.initial_step(mode) if adaptive else options.step_size(mode)
    dyn = _Dynamics(model, stance, mode, options)

    if mode == "hzd":
        x = np.stack([theta_of(q_plus), q_plus[:, 1], -dq_plus[:, 0] - 0.5 * dq_plus[:, 2], dq_plus[:, 1]], axis=1)
    else:
        x = np.concatenate([q_plus, dq_plus], axis=1)

    failure: list = [None] * n
    done = np.zeros(n, dtype=bool)
    t_end = np.zeros(n)
    x_minus = np.full((n, x.shape[1]), np.nan)
    stats = _Statistics(n)
    traj = {"t": [], "q": [], "dq": [], "ddq": [], "u": [], "grf": []} if options.record else None

    active = np.arange(n)
    constraint = full
    mon = monitor
    prev = None  # (x, f, z_sw, s, h) at the previous accepted point of the active robots
    t = 0.0
    mu = options.friction_coefficient
    grow = True  # the step may grow (not right after a rejection)

    def fail(idx, reason):
        for i in idx:
            if failure[i] is None and not done[i]:
                failure[i] = reason
                done[i] = True
                t_end[i] = t

    def point(x_, constraint_, mon_):
        return dyn.checks(dyn(constraint_, x_, keep=True), constraint_, mon_)

    def stage(constraint_):
        def rhs(x_):
            try:
                return dyn(constraint_, x_)
            except np.linalg.LinAlgError:
                return np.full_like(x_, np.nan)
        return rhs

    def one_step(constraint_, x_, f_, h_):
        if adaptive:
            return _dop853(stage(constraint_), x_, f_, h_)[0]
        return _rk4(stage(constraint_), x_, f_, h_)

    ev = None
    while active.size:
        if ev is None:
            try:
                with np.errstate(all="ignore"):
                    ev = point(x, constraint, mon)
            except np.linalg.LinAlgError:
                ev = None
        if ev is None or not np.all(np.isfinite(ev.dx)):
            # Find the robots whose evaluation failed, one by one: a singular linear system is
            # the decoupling matrix in full mode (D is positive definite), else the solver.
            bad = []
            for k in range(active.size):
                try:
                    with np.errstate(all="ignore"):
                        e1 = point(x[k:k + 1], constraint.take([k]), None if mon is None else mon.take([k]))
                    if not np.all(np.isfinite(e1.dx)):
                        bad.append(k)
                        fail(active[[k]], SOLVER_FAILURE)
                except np.linalg.LinAlgError:
                    bad.append(k)
                    fail(active[[k]], SINGULAR_DECOUPLING if mode == "full" and np.all(np.isfinite(x[k]))
                         else SOLVER_FAILURE)
            keep = np.setdiff1d(np.arange(active.size), bad)
            active, x, constraint = active[keep], x[keep], constraint.take(keep)
            mon = None if mon is None else mon.take(keep)
            prev = None if prev is None else tuple(p[keep] if np.ndim(p) else p for p in prev)
            ev = None
            continue

        ph = constraint.phase
        theta = x[:, 0] if mode == "hzd" else theta_of(x[:, :N_Q])
        s = (theta - ph.theta_ini) / (ph.theta_f - ph.theta_ini)
        armed = s >= options.guard_fraction

        # Guard crossing between the previous accepted point and this one.
        crossed = np.zeros(active.size, dtype=bool)
        if prev is not None:
            x_prev, f_prev, z_prev, dz_prev, s_prev, h_prev, effort_prev, K_prev = prev
            c = np.flatnonzero((z_prev > 0) & (ev.z_sw <= 0) & armed & (ev.dz_sw < 0))
            crossed[c] = True
            if True:
                if c.size:
                    cc = constraint.take(c)
                    if K_prev is not None:
                        # DOP853's own 7th-order dense output over the last step (3 more stages).
                        F = _dop853_dense(stage(cc), x_prev[c], K_prev[c], x[c], ev.dx[c], h_prev)
                        interp = lambda tau_, F=F, x0=x_prev[c]: _dense_value(F, x0, tau_)  # noqa: E731
                        tau = _locate_guard(dyn, cc, interp, z_prev[c], ev.z_sw[c])
                        xm, dt_m = interp(tau), np.zeros(c.size)
                    else:
                        interp = lambda tau_, a=(x_prev[c], f_prev[c], x[c], ev.dx[c], h_prev): _hermite(*a, tau_)  # noqa: E731
                        tau = _locate_guard(dyn, cc, interp, z_prev[c], ev.z_sw[c])
                        xm, dt_m = _refine_guard(dyn, cc, x_prev[c], f_prev[c], x[c], ev.dx[c], h_prev, tau,
                                                 one_step)
                    x_minus[active[c]] = xm
                    t_end[active[c]] = t - h_prev + tau * h_prev + dt_m
                    if adaptive:  # the effort of the last step up to the impact only
                        stats.effort[active[c]] -= (1.0 - (tau + dt_m / h_prev)) * effort_prev[c]
                    done[active[c]] = True
            if adaptive:
                # Mid-step clearance at s = 0.5 on the interpolant (the samples are sparse).
                mid = np.flatnonzero((s_prev < 0.5) & (s >= 0.5) & np.isnan(stats.mid_clearance[active]))
                if mid.size:
                    frac = (0.5 - s_prev[mid]) / (s[mid] - s_prev[mid])
                    xs = _hermite(x_prev[mid], f_prev[mid], x[mid], ev.dx[mid], h_prev, frac)
                    stats.mid_clearance[active[mid]] = dyn.swing_height(constraint.take(mid), xs)
                # Lowest swing-foot height between the samples, on the cubic through z and dz/dt.
                inner = np.flatnonzero(~crossed & (s_prev < 0.9) & (s > 0.1))
                if inner.size:
                    ds = s[inner] - s_prev[inner]
                    ds = np.where(ds > 0.0, ds, np.inf)  # theta did not advance: the sample itself
                    lo = np.clip((0.1 - s_prev[inner]) / ds, 0.0, 1.0)
                    hi = np.clip((0.9 - s_prev[inner]) / ds, 0.0, 1.0)
                    low = _cubic_minimum(z_prev[inner], dz_prev[inner], ev.z_sw[inner], ev.dz_sw[inner], h_prev,
                                         lo, hi)
                    i = active[inner]
                    stats.min_clearance[i] = np.minimum(stats.min_clearance[i], low)

        # Validity checks at this point (robots still stepping).
        live = ~crossed
        fn = ev.grf[:, 2]
        with np.errstate(all="ignore"):
            ratio = np.hypot(ev.grf[:, 0], ev.grf[:, 1]) / np.where(fn > 0, fn, np.nan)
        dtheta = x[:, 2] if mode == "hzd" else -x[:, N_Q] - 0.5 * x[:, N_Q + 2]
        stats.update(active, ev, live, s, fn, ratio, dtheta, side)
        first_mid = live & (s >= 0.5) & np.isnan(stats.mid_clearance[active])
        stats.mid_clearance[active[first_mid]] = ev.z_sw[first_mid]
        if traj is not None and live[0]:
            for key, val in (("t", t), ("q", ev.q[0]), ("dq", ev.dq[0]), ("ddq", ev.ddq[0]),
                             ("u", ev.u[0]), ("grf", ev.grf[0])):
                traj[key].append(np.copy(val))

        checks = [
            (~np.all(np.isfinite(x), axis=1), SOLVER_FAILURE),
            (dtheta <= 0, THETA_REVERSAL),
            (ev.hip_z < options.fall_height, FALL),
            (fn < options.min_normal_force, NEGATIVE_NORMAL_FORCE),
            ((fn >= options.min_normal_force) & (ratio > mu), SLIP),
            ((ev.z_sw < -options.scuff_tolerance) & ~armed, SCUFFING),
            (ev.sigma < options.decoupling_tolerance, SINGULAR_DECOUPLING),
        ]
        if mode == "full" and options.torque_limit is not None:
            checks.append((np.max(np.abs(ev.u), axis=1) > options.torque_limit, TORQUE_LIMIT))
        for mask, reason in checks:
            fail(active[mask & live], reason)
        if adaptive:
            if t >= options.t_max - 1e-12:
                fail(active[live], NO_IMPACT)
        elif t + h > options.t_max + 1e-12:
            fail(active[live], NO_IMPACT)

        keep = np.flatnonzero(~done[active])
        if keep.size < active.size:
            active, x, constraint = active[keep], x[keep], constraint.take(keep)
            mon = None if mon is None else mon.take(keep)
            ev_dx, ev_z, ev_dz, s, usq = (ev.dx[keep], ev.z_sw[keep], ev.dz_sw[keep], s[keep],
                                          np.sum(ev.u[keep] ** 2, axis=1))
        else:
            ev_dx, ev_z, ev_dz, usq = ev.dx, ev.z_sw, ev.dz_sw, np.sum(ev.u ** 2, axis=1)
        if not active.size:
            break

        # One step: fixed RK4 (stage 1 is the evaluation above), or adaptive DOP853.
        with np.errstate(all="ignore"):
            if not adaptive:
                x_new = _rk4(stage(constraint), x, ev_dx, h)
                h_taken = h
                K_last = None
                ev = None
            else:
                h = min(h, options.max_step, options.t_max - t)
                if active.size == 1:
                    h = _cut_at_kink(constraint, mode, x[0], ev_dx[0], h)
                while True:
                    dyn.quadrature = [usq]
                    x_new, K = _dop853(stage(constraint), x, ev_dx, h)
                    K_last = K.transpose(1, 0, 2)  # robots first
                    stage_usq = dyn.quadrature
                    dyn.quadrature = None
                    try:
                        ev = dyn(constraint, x_new, keep=True)
                        f_new = ev.dx
                    except np.linalg.LinAlgError:
                        ev, f_new = None, np.full_like(x, np.nan)
                    err = _dop853_error(K, f_new, x, x_new, h, options.rtol, options.atol)
                    # A robot whose step is not finite fails its checks next; it sets no step size.
                    err = float(np.max(err[np.isfinite(err)], initial=0.0))
                    if err < 1.0 or h <= _H_MIN:
                        break
                    h = max(h * max(0.2, 0.9 * err ** (-1 / 8)), _H_MIN)
                    grow = False
                h_taken = h
                factor = 10.0 if err == 0 else 0.9 * err ** (-1 / 8)
                h = h * (min(10.0, factor) if grow else min(1.0, factor))
                grow = True
                if ev is not None:
                    try:
                        ev = dyn.checks(ev, constraint, mon)
                    except np.linalg.LinAlgError:
                        ev = None
                if ev is not None and not np.all(np.isfinite(x_new)):
                    ev = None
        if adaptive:
            # The effort integral by the step's own quadrature weights, as if it were a state
            # (the fixed grid keeps its left sums).
            if len(stage_usq) == _DOP_STAGES:
                step_effort = h_taken * (_DOP_B @ np.array(stage_usq))
            else:
                step_effort = h_taken * usq
        else:
            step_effort = h_taken * usq
        stats.effort[active] += step_effort
        prev = (x, ev_dx, ev_z, ev_dz, s, h_taken, step_effort, K_last)
        x = x_new
        t += h_taken

    # Pre-impact states, section coordinates and the impact map.
    ok = np.array([f is None for f in failure])
    q_minus = np.full((n, N_Q), np.nan)
    dq_minus = np.full((n, N_Q), np.nan)
    step_length = np.full(n, np.nan)
    impact = None
    if np.any(ok):
        k = np.flatnonzero(ok)
        if mode == "hzd":
            qm, dqm, _, _ = full.take(k).manifold_state(x_minus[k])
        else:
            qm, dqm = x_minus[k, :N_Q], x_minus[k, N_Q:]
        q_minus[k], dq_minus[k] = qm, dqm
        step_length[k] = -model.swing_foot_position(qm, stance)[:, 0]  # the robot walks toward -x
        imp = model.impact(qm, dqm, stance)
        impulse = imp.impulse
        tangential = np.hypot(impulse[:, 0], impulse[:, 1])
        for j, i in enumerate(k):
            if impulse[j, 2] <= 0:
                failure[i] = IMPACT_IMPULSE
            elif tangential[j] > mu * impulse[j, 2]:
                failure[i] = IMPACT_SLIP
            elif imp.trailing_foot_velocity[j, 2] <= 0:
                failure[i] = NO_LIFT_OFF
        impact = _scatter_impact(imp, k, n)
    z = section_coordinates(q_minus, dq_minus)
    stats.finish()
    if traj is not None:
        traj = {key: np.array(val) for key, val in traj.items()}
    result = StepResult(stance, failure, q_minus, dq_minus, z, t_end, stats.max_friction_ratio,
                        stats.min_normal_force, stats.min_clearance, stats.mid_clearance, stats.min_lateral_gap,
                        stats.min_dtheta, stats.peak_torque, stats.effort, stats.min_decoupling_sigma,
                        stats.monitor_decoupling_sigma, step_length, impact, traj)
    return result, dyn.evaluations


def _cubic_minimum(z0, dz0, z1, dz1, h, lo, hi):
    """Minimum over tau in [lo, hi] of the cubic Hermite through (z0, dz0), (z1, dz1) on [0, h]."""
    c = h * dz0
    b = 3 * (z1 - z0) - h * (2 * dz0 + dz1)
    a = 2 * (z0 - z1) + h * (dz0 + dz1)
    cubic = lambda tau: ((a * tau + b) * tau + c) * tau + z0  # noqa: E731
    low = np.minimum(cubic(lo), cubic(hi))
    with np.errstate(all="ignore"):
        disc = np.sqrt(np.maximum(b * b - 3 * a * c, 0.0))
        for root in ((-b + disc) / (3 * a), (-b - disc) / (3 * a), -c / (2 * b)):
            tau = np.where(np.isfinite(root) & (root > lo) & (root < hi), root, lo)
            low = np.minimum(low, cubic(tau))
    return low


def _refine_guard(dyn, constraint, x0, f0, x1, f1, h, tau, one_step, newton=1):
    """The pre-impact state: re-step from the last point to tau h (tau from the interpolant),
    Newton on the swing height by a second re-step, then a last first-order correction along
    the flow. Returns (x^-, time past tau h)."""
    n = len(x0)
    dt = np.zeros(n)
    with np.errstate(all="ignore"):
        for it in range(newton):
            xc = one_step(constraint, x0, f0, (tau * h + dt)[:, None])
            z, dz = dyn.swing_height(constraint, xc, rate=True)
            step = np.where(np.isfinite(z / dz) & (np.abs(dz) > 0), -z / dz, 0.0)
            if it < newton - 1:
                dt = dt + step
        fc = dyn(constraint, xc)
        xm = xc + step[:, None] * fc
        dt = dt + step
    ok = np.all(np.isfinite(xm), axis=1) & (np.abs(dt) < 0.5 * h)
    xm[~ok] = _hermite(x0[~ok], f0[~ok], x1[~ok], f1[~ok], h, tau[~ok])
    return xm, np.where(ok, dt, 0.0)


def _scatter_impact(imp: ImpactResult, k: NDArray, n: int) -> ImpactResult:
    fields_ = []
    for name, value in zip(imp._fields, imp):
        if name == "stance_plus":
            fields_.append(value)
            continue
        out = np.full((n, *np.shape(value)[1:]), np.nan)
        out[k] = value
        fields_.append(out)
    return ImpactResult(*fields_)


def simulate_step(model: BipedModel, phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                  beta: NDArray | None = None, mode: str = "hzd",
                  options: StepOptions | None = None) -> StepResult:
    """One step of one robot from its post-impact state (8,), (8,). See :func:`simulate_steps`."""
    q_plus = np.asarray(q_plus, dtype=float)
    dq_plus = np.asarray(dq_plus, dtype=float)
    if q_plus.shape != (N_Q,) or dq_plus.shape != (N_Q,):
        raise ValueError(f"q_plus and dq_plus must have shape (8,), found {q_plus.shape} and {dq_plus.shape}")
    if beta is not None and np.shape(beta) != (N_U,):
        raise ValueError(f"beta must have shape (6,), found {np.shape(beta)}")
    r = simulate_steps(model, phase, q_plus[None], dq_plus[None], None if beta is None else np.asarray(beta)[None],
                       mode, options)
    return _first(r)


def _first(r: StepResult) -> StepResult:
    """The single-robot view of a batched result."""
    impact = None
    if r.impact is not None:
        impact = ImpactResult(*(v if name == "stance_plus" else v[0] for name, v in zip(r.impact._fields, r.impact)))
    values = {}
    for name in StepResult.__dataclass_fields__:
        value = getattr(r, name)
        if name in ("stance", "trajectory"):
            values[name] = value
        elif name == "impact":
            values[name] = impact
        elif name == "failure":
            values[name] = value[0]
        elif np.ndim(value) == 1:
            values[name] = float(value[0])
        else:
            values[name] = value[0]
    return StepResult(**values)
