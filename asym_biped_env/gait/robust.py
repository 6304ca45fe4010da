"""Robustness of a gait under its event-based closed loop, as margins a gait design can keep.

From the 8 corners of ``scale`` times the paper's perturbation box (``PAPER_PERTURBATION`` on
z = (q2, dtheta, dq2) at the end of right support), the closed loop walks ``steps`` steps:
each step's beta is the periodic LQR's (:mod:`asym_biped_env.event_design`), with the gains of
the gait's own phase Jacobians. Every step is run with relaxed limits, so that a violation is
measured rather than stopped at, and gives the normalised margins of :data:`MARGINS`
(>= 0 when the step is valid with the margin of :class:`RobustLimits`). A walk whose step does
not reach its impact (a fall, theta reversing, a missed impact) scores :data:`FAILED`, below
every measured margin.

:func:`maximise_robust_margin` raises the smallest of these margins by SLSQP on the epigraph
``max t s.t. margins >= t``, keeping periodicity and the nominal margins of a
:class:`~asym_biped_env.gait.design.GaitDesignProblem`, inside a trust box around its start.
The gains are those of the current iterate, held fixed over its finite differences.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.event_design import lqr_weights, periodic_lqr
from asym_biped_env.gait.design import _INEQUALITY_SCALE, _RESIDUAL_SCALE, GaitDesignProblem, gait_from_vector
from asym_biped_env.hybrid.section import pre_impact_state
from asym_biped_env.hybrid.step import StepOptions, StepResult, simulate_steps
from asym_biped_env.model.biped import Stance
from asym_biped_env.poincare import phase_jacobians
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS

__all__ = ["RobustLimits", "MARGINS", "FAILED", "box_corners", "closed_loop_gains", "walk_batch", "corner_margins",
           "closed_loop_success", "maximise_robust_margin"]

MARGINS = ("normal_force", "friction_ratio", "clearance", "dtheta", "impact_normal", "impact_friction", "lift_off")
_MARGIN_SCALE = np.array([10.0, 0.1, 0.01, 0.5, 0.1, 0.1, 0.1])  # N, 1, m, rad/s, N s, N s, m/s
FAILED = -10.0

# Steps of the robustness walks: limits off, so that every margin is measured.
RELAXED = StepOptions(friction_coefficient=1e9, min_normal_force=-1e9, fall_height=1e-3, decoupling_tolerance=1e-12,
                      measure_decoupling=False, scuff_tolerance=0.05)


@dataclass(frozen=True)
class RobustLimits:
    """What a closed-loop step from a corner must keep (the env's own limits, with a margin)."""

    scale: float = 1.0  # x the paper's perturbation box
    steps: int = 2  # closed-loop steps walked from each corner
    beta_weight: float = 0.01  # the LQR's price of beta (event_design.lqr_weights)
    min_normal_force: float = 10.0  # N
    max_friction_ratio: float = 0.6  # mu of the env
    min_clearance: float = 0.0  # m, swing foot for s in [0.1, 0.9]
    min_dtheta: float = 0.1  # rad/s
    min_impulse: float = 0.01  # N s, normal impact impulse
    min_lift_off: float = 0.02  # m/s, trailing foot after the impact


def box_corners(scale: float) -> NDArray:
    """The 8 corners (8, 3) of ``scale`` times the paper's perturbation box."""
    return np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * PAPER_PERTURBATION * scale


def closed_loop_gains(gait: Gait, beta_weight: float, options: StepOptions = RELAXED) -> tuple[NDArray, NDArray]:
    """The periodic LQR gains (K_1, K_2) of the gait's phase Jacobians."""
    j1 = phase_jacobians(gait, Stance.LEFT, options=options)
    j2 = phase_jacobians(gait, Stance.RIGHT, options=options)
    return periodic_lqr((j1.A, j2.A), (j1.F, j2.F), *lqr_weights(beta_weight))


def _step_margins(result: StepResult[list[str | None]], limits: RobustLimits) -> NDArray:
    """(n, len(MARGINS)) normalised margins of a batched step."""
    n = len(result.failure)
    if result.impact is None:
        impulse, lift = np.full((n, 4), np.nan), np.full(n, np.nan)
    else:
        impulse, lift = result.impact.impulse, result.impact.trailing_foot_velocity[:, 2]
    values = np.stack([result.min_normal_force - limits.min_normal_force,
                       limits.max_friction_ratio - result.max_friction_ratio,
                       result.min_clearance - limits.min_clearance,
                       result.min_dtheta - limits.min_dtheta,
                       impulse[:, 2] - limits.min_impulse,
                       limits.max_friction_ratio * impulse[:, 2] - np.hypot(impulse[:, 0], impulse[:, 1]),
                       lift - limits.min_lift_off], axis=1) / _MARGIN_SCALE
    values = np.where(np.isfinite(values), values, FAILED)
    # Below -5 the margins saturate softly (a hard clip would leave the optimiser no gradient);
    # they stay above FAILED, which only a failed walk scores.
    soft = -5.0 - np.log1p(np.maximum(-5.0 - values, 0.0))
    return np.maximum(np.where(values > -5.0, values, soft), FAILED + 1.0)


def walk_batch(gait: Gait, gains: tuple[NDArray, NDArray], deviations: NDArray, steps: int,
               options: StepOptions) -> list:
    """Closed-loop walks from z_2* + deviations (n, 3), beta by Eq. 30 with ``gains``; per step
    (the batched StepResult, the mask of walks alive after it). A walk that fails stays in the
    batch from the nominal fixed point, so every step is one call; it stays dead."""
    model = gait.model
    z_prev = gait.z_star(Stance.RIGHT) + deviations
    prev, alive, out = Stance.RIGHT, np.ones(len(deviations), dtype=bool), []
    for _ in range(steps):
        stance = prev.other
        beta = -(z_prev - gait.z_star(prev)) @ gains[0 if stance == Stance.LEFT else 1].T  # Eq. 30
        q_m, dq_m, _ = pre_impact_state(model, gait.phase(prev), z_prev)
        impact = model.impact(q_m, dq_m, prev)
        r = simulate_steps(model, gait.phase(stance), impact.q_plus, impact.dq_plus, beta, "hzd", options)
        alive = alive & np.array([f is None for f in r.failure]) & np.all(np.isfinite(r.z), axis=1)
        out.append((r, alive))
        z_prev = np.where(alive[:, None], r.z, gait.z_star(stance))
        prev = stance
    return out


def corner_margins(gait: Gait, gains: tuple[NDArray, NDArray], limits: RobustLimits) -> NDArray:
    """(8, len(MARGINS)): each corner walk's smallest margins over its steps (FAILED once a
    step fails)."""
    worst = np.full((8, len(MARGINS)), np.inf)
    for r, alive in walk_batch(gait, gains, box_corners(limits.scale), limits.steps, RELAXED):
        margins = _step_margins(r, limits)
        margins[~alive] = FAILED
        worst = np.minimum(worst, margins)
    return worst


def closed_loop_success(gait: Gait, gains: tuple[NDArray, NDArray], scale: float = 1.0, walks: int = 100,
                        steps: int = PAPER_WALK_STEPS, seed: int = 0, options: StepOptions | None = None) -> float:
    """Fraction of ``walks`` closed-loop walks from deviations uniform in ``scale`` x the
    paper's box (seeded) that take ``steps`` valid steps (the env's limits by default)."""
    rng = np.random.default_rng(seed)
    deviations = rng.uniform(-1.0, 1.0, (walks, 3)) * PAPER_PERTURBATION * scale
    return float(np.mean(walk_batch(gait, gains, deviations, steps, options or StepOptions())[-1][1]))


class _Epigraph:
    """Values and forward-difference Jacobians of (residual, nominal margins, corner margins)
    at u = [V / scale, t], one batch per iterate; the gains follow the iterate."""

    _values: dict[str, tuple[NDArray, NDArray]]  # of the last u (its bytes: _key)

    def __init__(self, problem: GaitDesignProblem, limits: RobustLimits, scale: NDArray, step: float = 1e-6):
        self.problem, self.limits, self.scale, self.step = problem, limits, scale, step
        self._key: bytes | None = None
        self._gains: tuple[NDArray, NDArray] | None = None
        self._gains_at: NDArray | None = None

    def gains(self, V: NDArray) -> tuple[NDArray, NDArray]:
        if self._gains_at is None or not np.array_equal(self._gains_at, V):
            try:
                self._gains = closed_loop_gains(gait_from_vector(self.problem, V), self.limits.beta_weight)
                self._gains_at = V.copy()
            except (RuntimeError, ValueError):  # no Jacobians here (a step fails): keep the last gains
                if self._gains is None:
                    raise
        assert self._gains is not None  # computed now, or kept from before
        return self._gains

    def __call__(self, u: NDArray) -> dict:
        key = u.tobytes()
        if key == self._key:
            return self._values
        V = u[:-1] * self.scale
        gains = self.gains(V)
        Vs = np.vstack([V, V + np.diag(self.step * self.scale)])
        ev = self.problem.evaluate(Vs)
        parts = {"residual": ev["residual"] / _RESIDUAL_SCALE,
                 "nominal": ev["inequality"] / np.tile(_INEQUALITY_SCALE, 2),
                 "robust": np.array([corner_margins(gait_from_vector(self.problem, v), gains, self.limits).ravel()
                                     for v in Vs])}
        self._values = {name: (a[0], ((a[1:] - a[0]) / self.step).T) for name, a in parts.items()}
        self._key = key
        return self._values


def maximise_robust_margin(problem: GaitDesignProblem, V0: NDArray, limits: RobustLimits, iterations: int = 40,
                           trust: float = 0.05, verbose: bool = False) -> tuple[NDArray, list]:
    """SLSQP on ``max t`` s.t. corner margins >= t, nominal margins >= 0, periodicity = 0,
    each variable within ``trust`` x max(|V0|, 0.1) of V0. Returns (V, a log line per iterate)."""
    scale = np.maximum(np.abs(V0), 0.1)
    f = _Epigraph(problem, limits, scale)
    u0 = np.r_[V0 / scale, 0.0]
    u0[-1] = float(np.min(f(u0)["robust"][0]))
    n_res, n_nom = f(u0)["residual"][0].size, f(u0)["nominal"][0].size
    n_rob = f(u0)["robust"][0].size
    log, t0 = [], time.perf_counter()

    def record(u: NDArray) -> None:
        v = f(u)
        log.append({"t": float(u[-1]), "smallest_margin": float(np.min(v["robust"][0])),
                    "residual": float(np.linalg.norm(v["residual"][0])),
                    "smallest_nominal_margin": float(np.min(v["nominal"][0])), "seconds": time.perf_counter() - t0})
        if verbose:
            print(log[-1], flush=True)

    constraints = [
        {"type": "eq", "fun": lambda u: f(u)["residual"][0],
         "jac": lambda u: np.c_[f(u)["residual"][1], np.zeros(n_res)]},
        {"type": "ineq", "fun": lambda u: f(u)["nominal"][0],
         "jac": lambda u: np.c_[f(u)["nominal"][1], np.zeros(n_nom)]},
        {"type": "ineq", "fun": lambda u: f(u)["robust"][0] - u[-1],
         "jac": lambda u: np.c_[f(u)["robust"][1], -np.ones(n_rob)]},
    ]
    bounds = [(u - trust, u + trust) for u in u0[:-1]] + [(FAILED, 5.0)]
    sol = optimize.minimize(lambda u: -u[-1], u0, jac=lambda u: np.r_[np.zeros(u.size - 1), -1.0], method="SLSQP",
                            constraints=constraints, bounds=bounds, callback=record,
                            options={"maxiter": iterations, "ftol": 1e-8})
    record(sol.x)
    return sol.x[:-1] * scale, log
