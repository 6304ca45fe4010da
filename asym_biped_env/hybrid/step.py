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

__all__ = ["FAILURE_REASONS", "StepOptions", "StepResult", "simulate_step", "simulate_steps",
           "section_coordinates", "MODES"]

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
    min_clearance: NDArray  # m, lowest swing-foot height for s in [0.2, 0.8]
    peak_torque: NDArray  # N m, max |u| over the step
    min_decoupling_sigma: NDArray  # smallest singular value of (dy/dq) D^-1 B seen
    impact: ImpactResult | None  # impact map at x^- (the next step's x+), None if failed earlier
    trajectory: dict | None = None  # t, q, dq, u, grf when recorded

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

    __slots__ = ("dx", "q", "dq", "u", "grf", "z_sw", "dz_sw", "hip_z", "sigma")


def _evaluate(model: BipedModel, stance: Stance, constraint: StepConstraint, x: NDArray,
              mode: str, options: StepOptions, with_checks: bool) -> _Evaluation:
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
            if options.check_decoupling:
                _, _, jac, _ = constraint.outputs(q, dq)
                dinv_b = np.linalg.solve(D, np.broadcast_to(model.actuation_matrix, (len(x), N_Q, N_U)))
                ev.sigma = decoupling_sigma_min(constraint, jac @ dinv_b)
            else:
                ev.sigma = np.full(len(x), np.inf)
    else:
        q, dq = x[:, :N_Q], x[:, N_Q:]
        D, H = model.dynamics(q, dq, stance)
        ctrl = motion_control(model, constraint, q, dq, options.gains, D, H)
        ddq = ctrl["ddq"]
        ev.dx = np.concatenate([dq, ddq], axis=1)
        if with_checks:
            ev.u = ctrl["u"]
            ev.sigma = ctrl["decoupling_sigma_min"]
    ev.q, ev.dq = q, dq
    if with_checks:
        ev.grf = model.ground_reaction_force(q, dq, ddq, stance)
        skeleton = model.skeleton(q, stance)
        ev.hip_z = skeleton[:, 2, 2]
        ev.z_sw = skeleton[:, 5, 2]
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


def simulate_steps(model: BipedModel, phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                   beta: NDArray | None = None, mode: str = "hzd",
                   options: StepOptions | None = None) -> StepResult:
    """Simulate one step for a batch of robots from post-impact states (n, 8) of ``phase``.

    ``beta`` (n, 6) or (6,) is the event-based parameter of Eq. 23 (default zero).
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
    max_ratio = np.zeros(n)
    min_fn = np.full(n, np.inf)
    min_clear = np.full(n, np.inf)
    peak_u = np.zeros(n)
    min_sigma = np.full(n, np.inf)
    traj = {"t": [], "q": [], "dq": [], "u": [], "grf": []} if options.record else None

    active = np.arange(n)
    constraint = full
    prev = None  # (x, f, z_sw) at the previous grid point of the active robots
    t = 0.0
    mu = options.friction_coefficient

    def fail(idx, reason):
        for i in idx:
            if failure[i] is None and not done[i]:
                failure[i] = reason
                done[i] = True
                t_end[i] = t

    while active.size:
        try:
            with np.errstate(all="ignore"):
                ev = _evaluate(model, stance, constraint, x, mode, options, with_checks=True)
        except np.linalg.LinAlgError:
            ev = None
        if ev is None or not np.all(np.isfinite(ev.dx)):
            # Find the robots whose evaluation failed, one by one.
            bad = []
            for k in range(active.size):
                try:
                    e1 = _evaluate(model, stance, constraint.take([k]), x[k:k + 1], mode, options, True)
                    if not np.all(np.isfinite(e1.dx)):
                        bad.append(k)
                except np.linalg.LinAlgError:
                    bad.append(k)
            reason = SINGULAR_DECOUPLING if mode == "full" else SOLVER_FAILURE
            fail(active[bad], reason)
            keep = np.setdiff1d(np.arange(active.size), bad)
            active, x, constraint = active[keep], x[keep], constraint.take(keep)
            prev = None if prev is None else tuple(p[keep] for p in prev)
            continue

        theta = x[:, 0] if mode == "hzd" else theta_of(x[:, :N_Q])
        ph = constraint.phase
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
        ratio = np.hypot(ev.grf[:, 0], ev.grf[:, 1]) / np.where(fn > 0, fn, np.nan)
        umax = np.max(np.abs(ev.u), axis=1)
        idx = active[live]
        min_fn[idx] = np.minimum(min_fn[idx], fn[live])
        max_ratio[idx] = np.fmax(max_ratio[idx], ratio[live])
        peak_u[idx] = np.maximum(peak_u[idx], umax[live])
        min_sigma[idx] = np.minimum(min_sigma[idx], ev.sigma[live])
        interior = live & (s >= 0.2) & (s <= 0.8)
        min_clear[active[interior]] = np.minimum(min_clear[active[interior]], ev.z_sw[interior])
        if traj is not None and live[0]:
            for key, val in (("t", t), ("q", ev.q[0]), ("dq", ev.dq[0]), ("u", ev.u[0]), ("grf", ev.grf[0])):
                traj[key].append(np.copy(val))

        dtheta = x[:, 2] if mode == "hzd" else -x[:, N_Q] - 0.5 * x[:, N_Q + 2]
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
            checks.append((umax > options.torque_limit, TORQUE_LIMIT))
        for mask, reason in checks:
            fail(active[mask & live], reason)
        if t + h > options.t_max + 1e-12:
            fail(active[live], NO_IMPACT)

        keep = np.flatnonzero(~done[active])
        if keep.size < active.size:
            active, x, constraint = active[keep], x[keep], constraint.take(keep)
            ev_dx, ev_z = ev.dx[keep], ev.z_sw[keep]
        else:
            ev_dx, ev_z = ev.dx, ev.z_sw
        if not active.size:
            break

        # One RK4 step (stage 1 is the evaluation above).
        with np.errstate(all="ignore"):
            try:
                k1 = ev_dx
                k2 = _evaluate(model, stance, constraint, x + 0.5 * h * k1, mode, options, False).dx
                k3 = _evaluate(model, stance, constraint, x + 0.5 * h * k2, mode, options, False).dx
                k4 = _evaluate(model, stance, constraint, x + h * k3, mode, options, False).dx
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
    impact = None
    if np.any(ok):
        k = np.flatnonzero(ok)
        if mode == "hzd":
            qm, dqm, _, _ = full.take(k).manifold_state(x_minus[k])
        else:
            qm, dqm = x_minus[k, :N_Q], x_minus[k, N_Q:]
        q_minus[k], dq_minus[k] = qm, dqm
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
    min_clear = np.where(np.isfinite(min_clear), min_clear, np.nan)
    if traj is not None:
        traj = {key: np.array(val) for key, val in traj.items()}
    return StepResult(stance, failure, q_minus, dq_minus, z, t_end, max_ratio, min_fn, min_clear,
                      peak_u, min_sigma, impact, traj)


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
    impact = None
    if r.impact is not None:
        impact = ImpactResult(*(v if name == "stance_plus" else v[0] for name, v in zip(r.impact._fields, r.impact)))
    return StepResult(r.stance, r.failure[0], r.q_minus[0], r.dq_minus[0], r.z[0], float(r.step_time[0]),
                      float(r.max_friction_ratio[0]), float(r.min_normal_force[0]), float(r.min_clearance[0]),
                      float(r.peak_torque[0]), float(r.min_decoupling_sigma[0]), impact, r.trajectory)
