"""Design of a periodic asymmetric gait by constrained optimisation (paper Sect. 4, Eq. 45-46).

As in the paper, the virtual constraints are Bezier polynomials of degree 5 in left support
and 3 in right support (other degrees allowed), and the nominal pre-impact state of left
support ``x1^-`` is given (the published value). The free variables are ``x2^-`` (16
numbers) and the middle coefficients ``alpha_{1,2..M-2}``; ``x1^-`` can be relaxed too. The
boundary coefficients follow from the pre-impact states and their impact images:

    alpha_0 = q_a(x+),  alpha_1 = alpha_0 + (theta_f - theta_ini) / M * dq_a(x+) / dtheta(x+)
    alpha_M = q_a(x-),  alpha_{M-1} = alpha_M - (theta_f - theta_ini) / M * dq_a(x-) / dtheta(x-)

with ``x1+ = Delta(x2^-)``, ``x2+ = Delta(x1^-)``, ``theta_ini = theta(x+)``, ``theta_f = theta(x-)``.

Equality constraints: periodicity, i.e. the zero dynamics from ``x1+`` reaches ``x1^-`` and
from ``x2+`` reaches ``x2^-`` (z and theta at the step's first guard crossing: z alone
can match at the wrong root of the guard), and ``x2^-`` has its swing foot on the ground.
Inequalities, evaluated along both steps (see :class:`DesignLimits`): normal force, friction
ratio, clearance at mid-step and over the step, lateral gap of the feet, peak torque, theta
rate, the decoupling matrix of the actuated *and* of the heuristic outputs, impact impulse
inside the friction cone, lift-off of the trailing foot. Objective: effort per distance,
``(int |u|^2 dt over both steps) / (sum of step lengths)``.

On the nominal orbit every output selection gives the same motion (``q2 = q2*(theta)``), so
the orbit is designed with the actuated outputs and the heuristic selection enters through
its decoupling matrix. The closed loop's robustness is a later stage (gait.robust).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from asym_biped_env.constraints.outputs import WALKING_COM, M13ConditionError, output_matrices, resolve_selection
from asym_biped_env.constraints.virtual import PhaseSpec
from asym_biped_env.coordinates import N_Q, N_U, Stance, section_coordinates, theta_of
from asym_biped_env.hybrid.step import MonitoredOutputs, StepOptions, StepResult, simulate_steps
from asym_biped_env.model.biped import BipedModel
from asym_biped_env.params import BipedParams

if TYPE_CHECKING:
    from asym_biped_env.constraints.gait import Gait

__all__ = ["DesignLimits", "GaitDesignProblem", "DesignResult", "design_gait", "gait_from_vector", "project_to_ground"]


@dataclass(frozen=True)
class DesignLimits:
    """Margins the designed gait must keep on both steps."""

    min_normal_force: float = 10.0  # N
    max_friction_ratio: float = 0.55  # |F_t| / F_n, below mu = 0.6 with a margin
    mid_clearance: float = 0.02  # m, swing-foot height at mid-step
    min_clearance: float = 0.003  # m, swing-foot height for s in [0.1, 0.9]
    min_lateral_gap: float = 0.05  # m, swing foot to stance foot across the walking axis
    max_torque: float = 20.0  # N m, the documented actuator limit
    min_dtheta: float = 0.2  # rad/s, theta strictly increasing
    min_decoupling_sigma: float = 0.1  # smallest singular value of (dy/dq) D^-1 B, both selections
    min_lift_off_speed: float = 0.02  # m/s, upward speed of the trailing foot after impact
    min_touchdown_speed: float = 0.05  # m/s, downward speed of the swing foot at impact


# Scale of each inequality (its natural unit), so that SLSQP sees O(1) numbers.
_INEQUALITY_SCALE = np.array([10.0, 0.1, 0.01, 0.01, 0.05, 10.0, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1])
# z and theta at the end of each phase (z alone does not pin the state: for one q2 the
# guard can have two roots in theta, and the step must end at the first); foot height in cm.
_RESIDUAL_SCALE = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.01])

_INEQUALITY_NAMES = ("normal_force", "friction_ratio", "mid_clearance", "min_clearance", "lateral_gap",
                     "torque", "dtheta", "decoupling_actuated", "decoupling_heuristic", "impact_normal",
                     "impact_friction", "lift_off", "touchdown")


@dataclass
class GaitDesignProblem:
    """The decision vector, its decoding into a batch of gaits, and the constraint values."""

    params: BipedParams
    x1_minus: NDArray  # (16,) [q, dq] at the end of left support
    degrees: tuple[int, int] = (5, 3)
    free_x1: bool = False
    heuristic: tuple = WALKING_COM  # the watched selection: six names for both phases, or (left, right)
    limits: DesignLimits = field(default_factory=DesignLimits)
    options: StepOptions = field(default_factory=lambda: StepOptions(
        friction_coefficient=1e9, min_normal_force=-1e9, fall_height=1e-3, decoupling_tolerance=1e-12,
        scuff_tolerance=0.05))

    def __post_init__(self) -> None:
        self.model = BipedModel(self.params)
        self.x1_minus = np.asarray(self.x1_minus, dtype=float)
        for d in self.degrees:
            if d < 3:
                raise ValueError(f"Bezier degrees must be >= 3 (four boundary coefficients), found {self.degrees}")
        self.n_middle = tuple(d - 3 for d in self.degrees)
        self.n_vars = 16 + N_U * sum(self.n_middle) + (16 if self.free_x1 else 0)
        pair = len(self.heuristic) == 2 and not isinstance(self.heuristic[0], str)
        self.watched = dict(zip((Stance.LEFT, Stance.RIGHT), resolve_selection(self.heuristic) if pair
                                else (tuple(self.heuristic),) * 2))
        for stance, names in self.watched.items():  # a misspelt selection fails here, not as sigma = 0
            output_matrices(self.model, names, stance, self.x1_minus[:N_Q])

    # --------------------------------------------------------------- layout
    def pack(self, x2_minus: NDArray, middle: tuple, x1_minus: NDArray | None = None) -> NDArray:
        parts = [np.asarray(x2_minus, float).ravel()] + [np.asarray(m, float).ravel() for m in middle]
        if self.free_x1:
            parts.append(np.asarray(self.x1_minus if x1_minus is None else x1_minus, float).ravel())
        return np.concatenate(parts)

    def unpack(self, V: NDArray) -> tuple[NDArray, NDArray, list[NDArray]]:
        V = np.atleast_2d(V)
        n = V.shape[0]
        x2m = V[:, :16]
        k = 16
        middle = []
        for m in self.n_middle:
            middle.append(V[:, k:k + N_U * m].reshape(n, m, N_U))
            k += N_U * m
        x1m = V[:, k:k + 16] if self.free_x1 else np.broadcast_to(self.x1_minus, (n, 16))
        return x1m, x2m, middle

    # ------------------------------------------------------------- decoding
    def _phase(self, stance: Stance, degree: int, x_plus: NDArray, x_minus: NDArray, middle: NDArray) -> PhaseSpec:
        """Batched PhaseSpec whose Bezier joins x+ to x- (boundary coefficients)."""
        qp, dqp = x_plus[:, :N_Q], x_plus[:, N_Q:]
        qm, dqm = x_minus[:, :N_Q], x_minus[:, N_Q:]
        th_ini, th_f = theta_of(qp), theta_of(qm)
        rate_p, rate_m = theta_of(dqp), theta_of(dqm)
        span = (th_f - th_ini)[:, None]
        n = len(qp)
        alpha = np.empty((n, degree + 1, N_U))
        alpha[:, 0] = qp[:, 2:]
        alpha[:, 1] = qp[:, 2:] + span / degree * dqp[:, 2:] / rate_p[:, None]
        alpha[:, degree] = qm[:, 2:]
        alpha[:, degree - 1] = qm[:, 2:] - span / degree * dqm[:, 2:] / rate_m[:, None]
        if degree > 3:
            alpha[:, 2:degree - 1] = middle
        outputs = output_matrices(self.model, ("q3", "q4", "q5", "q6", "q7", "q8"), stance, qm[0])
        th_f = np.where(th_f > th_ini, th_f, th_ini + 1e-3)  # a degenerate candidate fails its step
        return PhaseSpec(stance, alpha, th_ini, th_f, outputs)

    def _monitor(self, stance: Stance, q_minus: NDArray) -> MonitoredOutputs:
        M13, N = [], []
        for q in q_minus:
            try:
                om = output_matrices(self.model, self.watched[stance], stance, q)
                M13.append(om.M13)
                N.append(om.N)
            except M13ConditionError:  # this candidate's selection does not determine q_a
                M13.append(np.zeros((N_U, N_U)))
                N.append(np.zeros(N_U))
        return MonitoredOutputs(np.array(M13), np.array(N))

    def simulate(self, V: NDArray) -> dict:
        """Both nominal steps of every candidate in V (n, n_vars)."""
        x1m, x2m, middle = self.unpack(V)
        model = self.model
        imp2 = model.impact(x2m[:, :N_Q], x2m[:, N_Q:], Stance.RIGHT)
        imp1 = model.impact(x1m[:, :N_Q], x1m[:, N_Q:], Stance.LEFT)
        x1p = np.concatenate([imp2.q_plus, imp2.dq_plus], axis=1)
        x2p = np.concatenate([imp1.q_plus, imp1.dq_plus], axis=1)
        phases = {
            Stance.LEFT: self._phase(Stance.LEFT, self.degrees[0], x1p, x1m, middle[0]),
            Stance.RIGHT: self._phase(Stance.RIGHT, self.degrees[1], x2p, x2m, middle[1]),
        }
        steps = {}
        for stance, xp, xm in ((Stance.LEFT, x1p, x1m), (Stance.RIGHT, x2p, x2m)):
            steps[stance] = simulate_steps(model, phases[stance], xp[:, :N_Q], xp[:, N_Q:], mode="hzd",
                                           options=self.options, monitor=self._monitor(stance, xm[:, :N_Q]))
        return {"x1_minus": x1m, "x2_minus": x2m, "phases": phases, "steps": steps,
                "impacts": {Stance.LEFT: imp1, Stance.RIGHT: imp2}}

    def evaluate(self, V: NDArray) -> dict:
        """Residuals (n, 9), inequalities (n, 26) >= 0, objective (n,) for candidates V."""
        sim = self.simulate(V)
        lim = self.limits
        steps: dict[Stance, StepResult] = sim["steps"]
        x_minus = {Stance.LEFT: sim["x1_minus"], Stance.RIGHT: sim["x2_minus"]}
        n = len(sim["x1_minus"])
        residual, ineq = [], []
        effort = np.zeros(n)
        length = np.zeros(n)
        for stance in (Stance.LEFT, Stance.RIGHT):
            r = steps[stance]
            target = x_minus[stance]
            z_target = section_coordinates(target[:, :N_Q], target[:, N_Q:])
            res = np.concatenate([r.z - z_target, (theta_of(r.q_minus) - theta_of(target[:, :N_Q]))[:, None]], axis=1)
            failed = ~np.all(np.isfinite(r.z), axis=1)  # impact-check failures still have a residual
            residual.append(np.where(failed[:, None] | ~np.isfinite(res), 1.0, res))
            imp = r.impact
            if imp is None:
                impulse = np.full((n, 4), np.nan)
                lift = np.full(n, np.nan)
            else:
                impulse, lift = imp.impulse, imp.trailing_foot_velocity[:, 2]
            foot_v = np.full(n, np.nan)
            ok_q = np.all(np.isfinite(r.q_minus), axis=1)
            if np.any(ok_q):
                foot_v[ok_q] = self.model.swing_foot_velocity(r.q_minus[ok_q], r.dq_minus[ok_q], stance)[:, 2]
            values = [
                r.min_normal_force - lim.min_normal_force,
                lim.max_friction_ratio - r.max_friction_ratio,
                r.mid_clearance - lim.mid_clearance,
                r.min_clearance - lim.min_clearance,
                r.min_lateral_gap - lim.min_lateral_gap,
                lim.max_torque - r.peak_torque,
                r.min_dtheta - lim.min_dtheta,
                r.min_decoupling_sigma - lim.min_decoupling_sigma,
                r.monitor_decoupling_sigma - lim.min_decoupling_sigma,
                impulse[:, 2] - 0.01,
                lim.max_friction_ratio * impulse[:, 2] - np.hypot(impulse[:, 0], impulse[:, 1]),
                lift - lim.min_lift_off_speed,
                -foot_v - lim.min_touchdown_speed,
            ]
            ineq.append(np.stack([np.where(np.isfinite(v) & ~failed, v, -1.0) for v in values], axis=1))
            effort += np.where(np.isfinite(r.effort), r.effort, 1e3)
            length += np.where(np.isfinite(r.step_length), r.step_length, 1e-3)
        foot = self.model.swing_foot_position(sim["x2_minus"][:, :N_Q], Stance.RIGHT)[:, 2]
        residual.append(foot[:, None])
        return {"residual": np.concatenate(residual, axis=1), "inequality": np.concatenate(ineq, axis=1),
                "objective": effort / np.maximum(length, 1e-3), "simulation": sim}

    def inequality_names(self) -> list[str]:
        return [f"{stance.name.lower()}_{name}" for stance in (Stance.LEFT, Stance.RIGHT)
                for name in _INEQUALITY_NAMES]


@dataclass
class DesignResult:
    vector: NDArray
    problem: GaitDesignProblem
    residual_norm: float
    objective: float
    inequality: dict
    runtime_s: float
    stages: list
    free_variables: list


class _Cache:
    """Values and forward-difference Jacobians of the problem, one batched evaluation each."""

    _values: dict[str, tuple[NDArray, NDArray]]  # of the last u (its bytes: _key)

    def __init__(self, problem: GaitDesignProblem, scale: NDArray, objective_scale: float, step: float = 1e-6):
        self.problem, self.scale, self.step = problem, scale, step
        self.objective_scale = objective_scale
        self._key: bytes | None = None

    def _compute(self, u: NDArray) -> dict[str, tuple[NDArray, NDArray]]:
        key = u.tobytes()
        if key == self._key:
            return self._values
        x = u * self.scale
        h = self.step * self.scale
        V = np.vstack([x, x + np.diag(h)])
        ev = self.problem.evaluate(V)
        out = {}
        scaled = {"residual": ev["residual"] / _RESIDUAL_SCALE,
                  "inequality": ev["inequality"] / np.tile(_INEQUALITY_SCALE, 2),
                  "objective": ev["objective"] / self.objective_scale}
        for name in ("residual", "inequality", "objective"):
            val = scaled[name][:, None] if scaled[name].ndim == 1 else scaled[name]
            f0 = val[0]
            jac = ((val[1:] - f0) / self.step).T  # derivative w.r.t. scaled variables
            out[name] = (f0, jac)
        self._key, self._values = key, out
        return out

    def value(self, name: str) -> Callable[[NDArray], NDArray]:
        return lambda u: self._compute(u)[name][0].squeeze() if name == "objective" else self._compute(u)[name][0]

    def jac(self, name: str) -> Callable[[NDArray], NDArray]:
        return lambda u: self._compute(u)[name][1].squeeze(0) if name == "objective" else self._compute(u)[name][1]


def design_gait(problem: GaitDesignProblem, x0: NDArray, max_iterations: int = 60,
                stages: tuple = ("periodic", "optimal"), verbose: bool = False) -> DesignResult:
    """Stage "periodic": least squares on the periodicity residual from ``x0``.
    Stage "optimal": SLSQP on effort per distance with every constraint.
    """
    t0 = time.perf_counter()
    scale = np.maximum(np.abs(x0), 0.1)
    objective0 = float(problem.evaluate(x0[None])["objective"][0])
    cache = _Cache(problem, scale, max(objective0, 1e-6))
    u = x0 / scale
    log = []
    if "periodic" in stages:
        sol = optimize.least_squares(cache.value("residual"), u, jac=cache.jac("residual"), method="trf",
                                     max_nfev=max_iterations, xtol=1e-12, ftol=1e-12, gtol=1e-12)
        u = sol.x
        log.append({"stage": "periodic", "residual": float(np.linalg.norm(sol.fun)), "nfev": sol.nfev})
        if verbose:
            print(log[-1])
    if "optimal" in stages:
        sol = optimize.minimize(
            cache.value("objective"), u, jac=cache.jac("objective"), method="SLSQP",
            constraints=[{"type": "eq", "fun": cache.value("residual"), "jac": cache.jac("residual")},
                         {"type": "ineq", "fun": cache.value("inequality"), "jac": cache.jac("inequality")}],
            options={"maxiter": max_iterations, "ftol": 1e-9, "disp": verbose})
        u = sol.x
        log.append({"stage": "optimal", "success": bool(sol.success), "message": str(sol.message),
                    "nit": int(sol.nit), "objective": float(sol.fun)})
        if verbose:
            print(log[-1])
    x = u * scale
    ev = problem.evaluate(x[None])
    names = problem.inequality_names()
    free = ["x2_minus (q, dq)"] + [f"alpha_{{1,{k}}}" for k in range(2, problem.degrees[0] - 1)]
    free += [f"alpha_{{2,{k}}}" for k in range(2, problem.degrees[1] - 1)]
    if problem.free_x1:
        free.append("x1_minus (q, dq)")
    return DesignResult(x, problem, float(np.linalg.norm(ev["residual"][0])), float(ev["objective"][0]),
                        dict(zip(names, ev["inequality"][0].tolist())), time.perf_counter() - t0, log, free)


def gait_from_vector(problem: GaitDesignProblem, vector: NDArray) -> Gait:
    """The :class:`~asym_biped_env.constraints.gait.Gait` (actuated outputs) of one decision vector."""
    from asym_biped_env.constraints.gait import Gait

    x1m, x2m, middle = problem.unpack(vector[None])
    model = problem.model
    imp2 = model.impact(x2m[:, :N_Q], x2m[:, N_Q:], Stance.RIGHT)
    imp1 = model.impact(x1m[:, :N_Q], x1m[:, N_Q:], Stance.LEFT)
    x1p = np.concatenate([imp2.q_plus, imp2.dq_plus], axis=1)
    x2p = np.concatenate([imp1.q_plus, imp1.dq_plus], axis=1)
    phases = {}
    for stance, degree, xp, xm, mid in ((Stance.LEFT, problem.degrees[0], x1p, x1m, middle[0]),
                                        (Stance.RIGHT, problem.degrees[1], x2p, x2m, middle[1])):
        batched = problem._phase(stance, degree, xp, xm, mid)
        phases[stance] = replace(batched, alpha=batched.alpha[0], theta_ini=float(np.asarray(batched.theta_ini)[0]),
                                 theta_f=float(np.asarray(batched.theta_f)[0]))
    q_minus = {Stance.LEFT: x1m[0, :N_Q].copy(), Stance.RIGHT: x2m[0, :N_Q].copy()}
    dq_minus = {Stance.LEFT: x1m[0, N_Q:].copy(), Stance.RIGHT: x2m[0, N_Q:].copy()}
    actuated = ("q3", "q4", "q5", "q6", "q7", "q8")
    return Gait(problem.params, phases, q_minus, dq_minus, (actuated, actuated), source="design")


def project_to_ground(model: BipedModel, q: NDArray, stance: Stance, iterations: int = 5) -> NDArray:
    """The nearest configuration (minimum-norm change) with the swing foot on the ground."""
    q = np.array(q, dtype=float)
    for _ in range(iterations):
        height = model.swing_foot_position(q, stance)[2]
        grad = model.swing_foot_jacobian(q, stance)[2]
        q = q - grad * height / (grad @ grad)
    return q
