"""One walking step of the closed-loop hybrid system (paper Eq. 7), for one robot or many.

A step starts from the post-impact state ``x+`` of phase v, with ``h_c`` fitted to it, and
ends at the guard ``S_v^{v+1}``: the swing foot height ``z_sw`` crosses zero downward once
``s = (theta - theta_ini) / (theta_f - theta_ini)`` has passed ``guard_fraction`` (so the
foot leaving the ground at lift-off does not count). Two modes:

* ``"hzd"``: the 2-DOF zero dynamics, state ``xi = (theta, q2, dtheta, dq2)``; exact on the
  manifold. The unactuated rows of Eq. 3 with ``q = Psi [theta, q2, phi(theta) - N q2]``
  give a 2x2 linear system for ``(ddtheta, ddq2)``.
* ``"full"``: the 16-dim closed loop ``[q, dq]`` under the inner loop of Eq. 25.

Both use fixed-step RK4; the guard is located on the cubic Hermite interpolant of the last
step. A physical failure is a result (``StepResult.failure``), never an exception.

The section coordinate is ``z = (q2, dtheta, dq2)`` at the pre-impact state: on the guard,
theta follows from q2, so these three numbers chart ``S ∩ Z``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.virtual import PhaseSpec, StepConstraint, theta_of
from asym_biped_env.model.biped import N_Q, N_U, BipedModel, ImpactResult, Stance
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

    dt: float | None = None  # s, RK4 step; default 2.5 ms (hzd) or 1 ms (full)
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

    def __post_init__(self):
        positive = ("t_max", "friction_coefficient", "fall_height", "guard_fraction",
                    "decoupling_tolerance", "hc_fraction")
        for name in positive:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"StepOptions.{name} must be finite and positive, found {value}")
        if self.dt is not None and not (np.isfinite(self.dt) and 0 < self.dt < 0.1):
            raise ValueError(f"StepOptions.dt must be in (0, 0.1) s, found {self.dt}")
        if self.torque_limit is not None and not (np.isfinite(self.torque_limit) and self.torque_limit > 0):
            raise ValueError(f"StepOptions.torque_limit must be None or positive, found {self.torque_limit}")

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


class _Evaluation:
    """Everything computed at one state of a batch: derivative and the validity figures."""

    __slots__ = ("dx", "q", "dq", "ddq", "u", "grf", "z_sw", "dz_sw", "foot_y", "hip_z", "sigma",
                 "monitor_sigma")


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


def _evaluate(model: BipedModel, stance: Stance, constraint: StepConstraint, x: NDArray,
              mode: str, options: StepOptions, with_checks: bool,
              monitor: MonitoredOutputs | None = None) -> _Evaluation:
    ev = _Evaluation()
    if mode == "hzd":
        q, dq, lam, kappa = constraint.manifold_state(x)
        D, H = model.dynamics(q, dq, stance)
        # Unactuated rows of Eq. (3): D[:2] (Lambda ddxi + kappa) + H[:2] = 0.
        d_u = D[:, :2, :]
        a = d_u @ lam
        b = -(np.einsum("nij,nj->ni", d_u, kappa) + H[:, :2])
        ddxi = np.linalg.solve(a, b[..., None])[..., 0]
        ddq = np.einsum("nij,nj->ni", lam, ddxi) + kappa
        ev.dx = np.concatenate([x[:, 2:], ddxi], axis=1)
        if with_checks:
            ev.u = (np.einsum("nij,nj->ni", D, ddq) + H)[:, 2:]
            ev.sigma = np.full(len(x), np.inf)
            if options.check_decoupling or monitor is not None:
                dinv_b = np.linalg.solve(D, np.broadcast_to(model.actuation_matrix, (len(x), N_Q, N_U)))
            if options.check_decoupling:
                _, _, jac, _ = constraint.outputs(q, dq)
                ev.sigma = decoupling_sigma_min(constraint, jac @ dinv_b)
    else:
        q, dq = x[:, :N_Q], x[:, N_Q:]
        D, H = model.dynamics(q, dq, stance)
        ctrl = motion_control(model, constraint, q, dq, options.gains, D, H)
        ddq = ctrl["ddq"]
        ev.dx = np.concatenate([dq, ddq], axis=1)
        if with_checks:
            ev.u = ctrl["u"]
            ev.sigma = ctrl["decoupling_sigma_min"]
            if monitor is not None:
                dinv_b = np.linalg.solve(D, np.broadcast_to(model.actuation_matrix, (len(x), N_Q, N_U)))
    ev.q, ev.dq, ev.ddq = q, dq, ddq
    if with_checks:
        ev.monitor_sigma = (np.full(len(x), np.nan) if monitor is None
                            else _monitor_sigma(monitor, constraint, q, dq, dinv_b))
        ev.grf = model.ground_reaction_force(q, dq, ddq, stance)
        skeleton = model.skeleton(q, stance)
        ev.hip_z = skeleton[:, 2, 2]
        ev.z_sw = skeleton[:, 5, 2]
        ev.foot_y = skeleton[:, 5, 1]
        ev.dz_sw = model.swing_foot_velocity(q, dq, stance)[:, 2]
    return ev


def _swing_height(model, stance, constraint, x, mode):
    if mode == "hzd":
        q, _, _, _ = constraint.manifold_state(x)
    else:
        q = x[:, :N_Q]
    return model.swing_foot_position(q, stance)[:, 2]


def _hermite(x0, f0, x1, f1, h, tau):
    tau = tau[:, None]
    t2, t3 = tau * tau, tau * tau * tau
    return ((2 * t3 - 3 * t2 + 1) * x0 + (t3 - 2 * t2 + tau) * h * f0
            + (-2 * t3 + 3 * t2) * x1 + (t3 - t2) * h * f1)


def _locate_guard(model, stance, constraint, mode, x0, f0, x1, f1, h, z0, z1, iterations=40):
    """tau in [0, 1] where the swing height on the Hermite interpolant is zero (Illinois)."""
    lo, hi = np.zeros(len(x0)), np.ones(len(x0))
    zlo, zhi = z0.copy(), z1.copy()
    side = np.zeros(len(x0))
    tau = hi.copy()
    for _ in range(iterations):
        tau = np.clip((lo * zhi - hi * zlo) / (zhi - zlo), lo, hi)
        z = _swing_height(model, stance, constraint, _hermite(x0, f0, x1, f1, h, tau), mode)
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

    def update(self, idx, ev, live, s, fn, ratio, dtheta, side, h):
        i = idx[live]
        self.min_normal_force[i] = np.minimum(self.min_normal_force[i], fn[live])
        self.max_friction_ratio[i] = np.fmax(self.max_friction_ratio[i], ratio[live])
        self.peak_torque[i] = np.maximum(self.peak_torque[i], np.max(np.abs(ev.u[live]), axis=1))
        self.effort[i] += h * np.sum(ev.u[live] ** 2, axis=1)
        self.min_decoupling_sigma[i] = np.minimum(self.min_decoupling_sigma[i], ev.sigma[live])
        self.monitor_decoupling_sigma[i] = np.fmin(self.monitor_decoupling_sigma[i], ev.monitor_sigma[live])
        self.min_dtheta[i] = np.minimum(self.min_dtheta[i], dtheta[live])
        self.min_lateral_gap[i] = np.minimum(self.min_lateral_gap[i], side * ev.foot_y[live])
        interior = live & (s >= 0.1) & (s <= 0.9)
        j = idx[interior]
        self.min_clearance[j] = np.minimum(self.min_clearance[j], ev.z_sw[interior])
        first_mid = live & (s >= 0.5) & np.isnan(self.mid_clearance[idx])
        self.mid_clearance[idx[first_mid]] = ev.z_sw[first_mid]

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
    h = options.step_size(mode)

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
    prev = None  # (x, f, z_sw) at the previous grid point of the active robots
    t = 0.0
    mu = options.friction_coefficient

    def fail(idx, reason):
        for i in idx:
            if failure[i] is None and not done[i]:
                failure[i] = reason
                done[i] = True
                t_end[i] = t

    def evaluate(x_, constraint_, mon_, checks):
        return _evaluate(model, stance, constraint_, x_, mode, options, checks, mon_)

    while active.size:
        try:
            with np.errstate(all="ignore"):
                ev = evaluate(x, constraint, mon, True)
        except np.linalg.LinAlgError:
            ev = None
        if ev is None or not np.all(np.isfinite(ev.dx)):
            # Find the robots whose evaluation failed, one by one: a singular linear system is
            # the decoupling matrix in full mode (D is positive definite), else the solver.
            bad = []
            for k in range(active.size):
                try:
                    with np.errstate(all="ignore"):
                        e1 = evaluate(x[k:k + 1], constraint.take([k]), None if mon is None else mon.take([k]), True)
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
            prev = None if prev is None else tuple(p[keep] for p in prev)
            continue

        ph = constraint.phase
        theta = x[:, 0] if mode == "hzd" else theta_of(x[:, :N_Q])
        s = (theta - ph.theta_ini) / (ph.theta_f - ph.theta_ini)
        armed = s >= options.guard_fraction

        # Guard crossing between the previous grid point and this one.
        crossed = np.zeros(active.size, dtype=bool)
        if prev is not None:
            x_prev, f_prev, z_prev = prev
            crossed = (z_prev > 0) & (ev.z_sw <= 0) & armed & (ev.dz_sw < 0)
            if np.any(crossed):
                c = np.flatnonzero(crossed)
                tau = _locate_guard(model, stance, constraint.take(c), mode, x_prev[c], f_prev[c], x[c],
                                    ev.dx[c], h, z_prev[c], ev.z_sw[c])
                x_minus[active[c]] = _hermite(x_prev[c], f_prev[c], x[c], ev.dx[c], h, tau)
                t_end[active[c]] = t - h + tau * h
                done[active[c]] = True

        # Validity checks at this grid point (robots still stepping).
        live = ~crossed
        fn = ev.grf[:, 2]
        with np.errstate(all="ignore"):
            ratio = np.hypot(ev.grf[:, 0], ev.grf[:, 1]) / np.where(fn > 0, fn, np.nan)
        dtheta = x[:, 2] if mode == "hzd" else -x[:, N_Q] - 0.5 * x[:, N_Q + 2]
        stats.update(active, ev, live, s, fn, ratio, dtheta, side, h)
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
        if t + h > options.t_max + 1e-12:
            fail(active[live], NO_IMPACT)

        keep = np.flatnonzero(~done[active])
        if keep.size < active.size:
            active, x, constraint = active[keep], x[keep], constraint.take(keep)
            mon = None if mon is None else mon.take(keep)
            ev_dx, ev_z = ev.dx[keep], ev.z_sw[keep]
        else:
            ev_dx, ev_z = ev.dx, ev.z_sw
        if not active.size:
            break

        # One RK4 step (stage 1 is the evaluation above).
        with np.errstate(all="ignore"):
            try:
                k1 = ev_dx
                k2 = evaluate(x + 0.5 * h * k1, constraint, None, False).dx
                k3 = evaluate(x + 0.5 * h * k2, constraint, None, False).dx
                k4 = evaluate(x + h * k3, constraint, None, False).dx
                x_new = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
            except np.linalg.LinAlgError:
                x_new = np.full_like(x, np.nan)
        prev = (x, k1, ev_z)
        x = x_new
        t += h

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
    return StepResult(stance, failure, q_minus, dq_minus, z, t_end, stats.max_friction_ratio,
                      stats.min_normal_force, stats.min_clearance, stats.mid_clearance, stats.min_lateral_gap,
                      stats.min_dtheta, stats.peak_torque, stats.effort, stats.min_decoupling_sigma,
                      stats.monitor_decoupling_sigma, step_length, impact, traj)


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
