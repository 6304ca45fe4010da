"""Robustness of a gait under its event-based closed loop, as margins a gait design can keep.

From the 8 corners of ``scale`` times the paper's perturbation box (``PAPER_PERTURBATION`` on
z = (q2, dtheta, dq2) at the end of right support), the closed loop walks ``steps`` steps:
each step's beta is the periodic LQR's (:mod:`asym_biped_env.event_design`), or Eq. 42's
(``RobustLimits.design="paper"``), with the gains of the gait's own phase Jacobians. Every
step is run with relaxed limits, so that a violation is measured rather than stopped at, and
gives the normalised margins of :data:`MARGINS`
(>= 0 when the step is valid with the margin of :class:`RobustLimits`). A walk whose step does
not reach its impact (a fall, theta reversing, a missed impact) scores :data:`FAILED`, below
every measured margin.

With ``RobustLimits.model_error`` the same walks also run on robots with one leg segment
(:data:`MODEL_ERROR_FIELDS`) changed by +-model_error, each regulated to its own fixed point
(linearised), from z_2* or from box corners (:func:`model_error_margins`).

:func:`maximise_robust_margin` raises the smallest of these margins by SLSQP on the epigraph
``max t s.t. margins >= t``, keeping periodicity and the nominal margins of a
:class:`~asym_biped_env.gait.design.GaitDesignProblem`, inside a trust box around its start.
The gains are those of the current iterate, held fixed over its finite differences.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.constraints.outputs import OutputSelection
from asym_biped_env.constraints.virtual import PhaseSpec
from asym_biped_env.event_design import eq42_gain, lqr_weights, periodic_lqr
from asym_biped_env.gait.design import _INEQUALITY_SCALE, _RESIDUAL_SCALE, GaitDesignProblem, gait_from_vector
from asym_biped_env.gait.orbit import orbit_roll_profiles
from asym_biped_env.hybrid.section import post_impact_state
from asym_biped_env.hybrid.step import RELAXED, StepOptions, StepResult, simulate_steps
from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.poincare import ParameterSensitivity, first_step_sensitivity, parameter_sensitivity, phase_jacobians
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS

__all__ = ["RELAXED", "RobustLimits", "MARGINS", "FAILED", "MODEL_ERROR_FIELDS", "GAIN_DESIGNS", "box_corners",
           "closed_loop_gains", "walk_batch", "corner_margins", "error_robots", "model_error_sensitivity",
           "model_error_margins", "closed_loop_success", "maximise_robust_margin", "AUTHORITY_UNIT", "beta_authority",
           "walked_gait"]

MARGINS = ("normal_force", "friction_ratio", "clearance", "dtheta", "impact_normal", "impact_friction", "lift_off")
_MARGIN_SCALE = np.array([10.0, 0.1, 0.01, 0.5, 0.1, 0.1, 0.1])  # N, 1, m, rad/s, N s, N s, m/s
FAILED = -10.0

# The robustness walks' steps are hybrid.step.RELAXED: limits off, so that every margin is measured.


@dataclass(frozen=True)
class RobustLimits:
    """What a closed-loop step from a corner must keep (the env's own limits, with a margin)."""

    scale: float = 1.0  # x the paper's perturbation box
    steps: int = 2  # closed-loop steps walked from each corner
    beta_weight: float = 0.01  # the LQR's price of beta (event_design.lqr_weights)
    design: str = "lqr"  # the walks' gains: "lqr" (periodic LQR) or "paper" (Eq. 42 as printed, m below)
    m: float = 4.0  # Eq. 42's m_v, both phases
    min_normal_force: float = 10.0  # N
    max_friction_ratio: float = 0.6  # mu of the env
    min_clearance: float = 0.0  # m, swing foot for s in [0.1, 0.9]
    min_dtheta: float = 0.1  # rad/s
    min_impulse: float = 0.01  # N s, normal impact impulse
    min_lift_off: float = 0.02  # m/s, trailing foot after the impact
    # Model-error walks: robots with each of MODEL_ERROR_FIELDS changed by +-model_error
    # (relative; 0: none), walked from the corners of model_error_scale x the box (0: from z_2*).
    model_error: float = 0.0
    model_error_scale: float = 0.0
    model_error_steps: int = 0  # closed-loop steps of each model-error walk (0: ``steps``)
    # The authority of beta: each phase's sigma_min(F_v) (rad of z per rad of beta) at least this,
    # a hard constraint beside the nominal margins (0: none). Eq. 42's gains grow as 1 / sigma_min.
    min_authority: float = 0.0
    # The first step's leg sensitivity: |d P_1(z_2*) / d(p/p0)| x 1 % in units of the paper's box,
    # each section coordinate and each of MODEL_ERROR_FIELDS, at most this (0: not a margin).
    # A leg-length error moves the touchdown theta; the joints' slope there carries into the
    # next step's roll (poincare.first_step_sensitivity; the default gait: 8-11 boxes in q2).
    max_leg_sensitivity: float = 0.0


MODEL_ERROR_FIELDS = ("L1", "L2", "L4", "L5")  # the leg segments: 1 % moves a step most (poincare)
AUTHORITY_UNIT = 1e-3  # rad per rad: the scale of the authority constraint


def beta_authority(gait: Gait) -> NDArray:
    """sigma_min(F_v) of each phase (left, right): how far beta can move the step's end along
    the direction it reaches least (on the shipped gaits the roll angle q2)."""
    return np.array([np.linalg.svd(phase_jacobians(gait, s, options=RELAXED).F, compute_uv=False).min()
                     for s in (Stance.LEFT, Stance.RIGHT)])


def box_corners(scale: float) -> NDArray:
    """The 8 corners (8, 3) of ``scale`` times the paper's perturbation box."""
    return np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * PAPER_PERTURBATION * scale


GAIN_DESIGNS = ("lqr", "paper")


def closed_loop_gains(gait: Gait, beta_weight: float, options: StepOptions = RELAXED, design: str = "lqr",
                      m: float = 4.0) -> tuple[NDArray, NDArray]:
    """The gains (K_1, K_2) of the gait's phase Jacobians: the periodic LQR, or Eq. 42 with m."""
    if design not in GAIN_DESIGNS:
        raise ValueError(f"design must be one of {GAIN_DESIGNS}, found {design!r}")
    j1 = phase_jacobians(gait, Stance.LEFT, options=options)
    j2 = phase_jacobians(gait, Stance.RIGHT, options=options)
    if design == "paper":
        return eq42_gain(j1.A, j1.F, m), eq42_gain(j2.A, j2.F, m)  # Eq. (42)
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
               options: StepOptions, plants: Sequence[BipedModel] | None = None,
               shifts: dict[Stance, NDArray] | None = None) -> list:
    """Closed-loop walks from z_2* + deviations (n, 3), beta by Eq. 30 with ``gains``; per step
    (the batched StepResult, the mask of walks alive after it). A walk that fails stays in the
    batch from its target, so every step is one call; it stays dead.

    ``plants``: the robot of each walk (default the gait's own). ``shifts``: per stance, each
    walk's target minus the gait's z* (n, 3), such as a changed robot's own fixed point
    (:meth:`~asym_biped_env.poincare.ParameterSensitivity.orbit_shift`); default none."""
    n = len(deviations)
    shifts = shifts or {s: np.zeros((n, 3)) for s in (Stance.LEFT, Stance.RIGHT)}
    target = {s: gait.z_star(s) + shifts[s] for s in (Stance.LEFT, Stance.RIGHT)}
    z_prev = gait.z_star(Stance.RIGHT) + deviations
    prev, alive, out = Stance.RIGHT, np.ones(n, dtype=bool), []
    for _ in range(steps):
        stance = prev.other
        beta = -(z_prev - target[prev]) @ gains[0 if stance == Stance.LEFT else 1].T  # Eq. 30
        q_plus, dq_plus = _impacts(plants or [gait.model], gait.phase(prev), z_prev)
        r = simulate_steps(plants or gait.model, gait.phase(stance), q_plus, dq_plus, beta, "hzd", options)
        alive = alive & np.array([f is None for f in r.failure]) & np.all(np.isfinite(r.z), axis=1)
        out.append((r, alive))
        z_prev = np.where(alive[:, None], r.z, target[stance])
        prev = stance
    return out


def _impacts(plants: Sequence[BipedModel], phase: PhaseSpec, z: NDArray) -> tuple[NDArray, NDArray]:
    """Post-impact states (n, 8) of the pre-impact states with section coordinates z (n, 3) at
    the end of ``phase``, each walk on its robot (one robot for all when ``plants`` has one)."""
    models = list(plants) if len(plants) == len(z) else [plants[0]] * len(z)
    q_plus, dq_plus = np.empty((len(z), 8)), np.empty((len(z), 8))
    groups: dict[int, list[int]] = {}
    for i, model in enumerate(models):
        groups.setdefault(id(model), []).append(i)
    for index in groups.values():
        model = models[index[0]]
        impact = post_impact_state(model, phase, z[index])
        q_plus[index], dq_plus[index] = impact.q_plus, impact.dq_plus
    return q_plus, dq_plus


def corner_margins(gait: Gait, gains: tuple[NDArray, NDArray], limits: RobustLimits) -> NDArray:
    """(8, len(MARGINS)): each corner walk's smallest margins over its steps (FAILED once a
    step fails)."""
    return _worst_margins(walk_batch(gait, gains, box_corners(limits.scale), limits.steps, RELAXED), limits)


def _worst_margins(walks: list, limits: RobustLimits) -> NDArray:
    """(n, len(MARGINS)): each walk's smallest margins over its steps (FAILED once one fails)."""
    worst = np.full((len(walks[0][1]), len(MARGINS)), np.inf)
    for r, alive in walks:
        margins = _step_margins(r, limits)
        margins[~alive] = FAILED
        worst = np.minimum(worst, margins)
    return worst


def error_robots(gait: Gait, relative_error: float) -> tuple[list[BipedModel], NDArray]:
    """The robots with one field of MODEL_ERROR_FIELDS changed by +-relative_error each, and
    their relative errors (2k, k)."""
    errors = np.vstack([sign * relative_error * np.eye(len(MODEL_ERROR_FIELDS))[i]
                        for i in range(len(MODEL_ERROR_FIELDS)) for sign in (1.0, -1.0)])
    params = gait.params
    robots = [BipedModel(replace(params, **{f: (1.0 + e) * getattr(params, f) for f, e in zip(MODEL_ERROR_FIELDS, dp)}))
              for dp in errors]
    return robots, errors


def model_error_sensitivity(gait: Gait) -> ParameterSensitivity:
    """The gait's orbit sensitivity to MODEL_ERROR_FIELDS, for the model-error walks' targets."""
    return parameter_sensitivity(gait, fields=MODEL_ERROR_FIELDS, options=RELAXED)


def leg_sensitivity(gait: Gait) -> NDArray:
    """(3, len(MODEL_ERROR_FIELDS)): the first step's end moved by 1 % of each leg segment, in
    units of the paper's box (beta = 0, from z_2*)."""
    return first_step_sensitivity(gait, MODEL_ERROR_FIELDS, options=RELAXED) * 0.01 / PAPER_PERTURBATION[:, None]


def leg_sensitivity_margins(gait: Gait, limits: RobustLimits) -> NDArray:
    """max_leg_sensitivity - |leg_sensitivity| (boxes), flattened; FAILED when a changed step fails."""
    try:
        return (limits.max_leg_sensitivity - np.abs(leg_sensitivity(gait))).ravel()
    except RuntimeError:
        return np.full(3 * len(MODEL_ERROR_FIELDS), FAILED)


def model_error_margins(gait: Gait, gains: tuple[NDArray, NDArray], sensitivity: ParameterSensitivity,
                        limits: RobustLimits) -> NDArray:
    """(robots x starts, len(MARGINS)): the smallest margins of closed-loop walks on the changed
    robots of :func:`error_robots`, each regulated to its own fixed point, linearised
    (``sensitivity.orbit_shift``; what the identifying reference aims at once it knows the robot),
    from the gait's z_2* or the corners of ``limits.model_error_scale`` x the box; FAILED once a
    step fails."""
    robots, errors = error_robots(gait, limits.model_error)
    starts = box_corners(limits.model_error_scale) if limits.model_error_scale > 0 else np.zeros((1, 3))
    plants = [robot for robot in robots for _ in starts]
    shifts = {s: np.repeat(shift, len(starts), axis=0) for s, shift in sensitivity.orbit_shift(errors).items()}
    steps = limits.model_error_steps or limits.steps
    return _worst_margins(walk_batch(gait, gains, np.tile(starts, (len(robots), 1)), steps, RELAXED,
                                     plants, shifts), limits)


def closed_loop_success(gait: Gait, gains: tuple[NDArray, NDArray], scale: float = 1.0, walks: int = 100,
                        steps: int = PAPER_WALK_STEPS, seed: int = 0, options: StepOptions | None = None) -> float:
    """Fraction of ``walks`` closed-loop walks from deviations uniform in ``scale`` x the
    paper's box (seeded) that take ``steps`` valid steps (the env's limits by default)."""
    rng = np.random.default_rng(seed)
    deviations = rng.uniform(-1.0, 1.0, (walks, 3)) * PAPER_PERTURBATION * scale
    return float(np.mean(walk_batch(gait, gains, deviations, steps, options or StepOptions())[-1][1]))


def walked_gait(problem: GaitDesignProblem, V: NDArray, selection: OutputSelection | None = None) -> Gait:
    """The gait of decision vector ``V`` as the robustness walks run it: the actuated outputs, or
    ``selection`` with the q2*(theta) of the candidate's own orbit. ValueError when the
    candidate's own nominal step fails."""
    gait = gait_from_vector(problem, V)
    return gait if selection is None else gait.with_outputs(selection, orbit_roll_profiles(gait, RELAXED))


class _Epigraph:
    """Values and forward-difference Jacobians of (residual, nominal margins, walk margins) at
    u = [V / scale, t], one batch per iterate; the gains (and the model-error walks' targets)
    follow the iterate. The walks run with the actuated outputs, or ``selection`` with the
    q2*(theta) of each candidate's own orbit."""

    _values: dict[str, tuple[NDArray, NDArray]]  # of the last u (its bytes: _key)

    def __init__(self, problem: GaitDesignProblem, limits: RobustLimits, scale: NDArray, step: float = 1e-6,
                 selection: OutputSelection | None = None):
        self.problem, self.limits, self.scale, self.step, self.selection = problem, limits, scale, step, selection
        self._key: bytes | None = None
        self._design: tuple[tuple[NDArray, NDArray], ParameterSensitivity | None] | None = None
        self._design_at: NDArray | None = None

    def walked_gait(self, V: NDArray) -> Gait:
        return walked_gait(self.problem, V, self.selection)

    def _candidate(self, V: NDArray) -> Gait | None:
        """The walked gait of ``V``, or None when its own nominal step fails."""
        try:
            return self.walked_gait(V)
        except ValueError:
            return None

    def design(self, V: NDArray, gait: Gait | None) -> tuple[tuple[NDArray, NDArray], ParameterSensitivity | None]:
        """The iterate's gains and (with model-error walks) its orbit sensitivity; ``gait`` its
        walked gait (None: its nominal step fails)."""
        if self._design_at is None or not np.array_equal(self._design_at, V):
            try:
                gait = gait if gait is not None else self.walked_gait(V)  # raises why it fails
                sensitivity = model_error_sensitivity(gait) if self.limits.model_error > 0 else None
                gains = closed_loop_gains(gait, self.limits.beta_weight, design=self.limits.design, m=self.limits.m)
                self._design = gains, sensitivity
                self._design_at = V.copy()
            except (RuntimeError, ValueError):  # no Jacobians here (a step fails): keep the last ones
                if self._design is None:
                    raise
        assert self._design is not None  # computed now, or kept from before
        return self._design

    def walk_margins(self, gait: Gait | None,
                     design: tuple[tuple[NDArray, NDArray], ParameterSensitivity | None]) -> NDArray:
        """The corner walks' margins, then the model-error walks' and the leg-sensitivity margins
        (flattened, when ``limits`` asks); all FAILED when the candidate's own nominal step fails
        (``gait`` None)."""
        gains, sensitivity = design
        legs = self.limits.max_leg_sensitivity > 0
        if gait is None:  # as many as the walks give: the corners, each robot's starts
            starts = 8 if self.limits.model_error_scale > 0 else 1
            walks = 8 + (2 * len(MODEL_ERROR_FIELDS) * starts if sensitivity is not None else 0)
            return np.full(walks * len(MARGINS) + (3 * len(MODEL_ERROR_FIELDS) if legs else 0), FAILED)
        margins = [corner_margins(gait, gains, self.limits).ravel()]
        if sensitivity is not None:
            margins.append(model_error_margins(gait, gains, sensitivity, self.limits).ravel())
        if legs:
            margins.append(leg_sensitivity_margins(gait, self.limits))
        return np.concatenate(margins)

    def authority(self, gait: Gait | None) -> NDArray:
        """(sigma_min(F_v) - min_authority) / AUTHORITY_UNIT per phase; FAILED where the candidate's
        steps give no Jacobians (or its nominal step fails: ``gait`` None)."""
        if gait is None:
            return np.full(2, FAILED)
        try:
            return (beta_authority(gait) - self.limits.min_authority) / AUTHORITY_UNIT
        except (RuntimeError, ValueError):
            return np.full(2, FAILED)

    def __call__(self, u: NDArray) -> dict:
        key = u.tobytes()
        if key == self._key:
            return self._values
        V = u[:-1] * self.scale
        Vs = np.vstack([V, V + np.diag(self.step * self.scale)])
        gaits = [self._candidate(v) for v in Vs]  # each candidate's walked gait, once
        design = self.design(V, gaits[0])
        ev = self.problem.evaluate(Vs)
        nominal = ev["inequality"] / np.tile(_INEQUALITY_SCALE, 2)
        if self.limits.min_authority > 0:
            nominal = np.hstack([nominal, np.array([self.authority(g) for g in gaits])])
        parts = {"residual": ev["residual"] / _RESIDUAL_SCALE, "nominal": nominal,
                 "robust": np.array([self.walk_margins(g, design) for g in gaits])}
        self._values = {name: (a[0], ((a[1:] - a[0]) / self.step).T) for name, a in parts.items()}
        self._key = key
        return self._values


# keep_best: an iterate counts when it keeps periodicity and the nominal margins to these
# tolerances (the scaled residual, the smallest scaled nominal margin).
BEST_RESIDUAL, BEST_NOMINAL = 1e-5, -1e-4


def maximise_robust_margin(problem: GaitDesignProblem, V0: NDArray, limits: RobustLimits, iterations: int = 40,
                           trust: float = 0.05, verbose: bool = False, selection: OutputSelection | None = None,
                           keep_best: bool = False) -> tuple[NDArray, list]:
    """SLSQP on ``max t`` s.t. walk margins (corners, and model errors when ``limits`` asks)
    >= t, nominal margins (and beta's authority when ``limits`` asks) >= 0, periodicity = 0,
    each variable within ``trust`` x max(|V0|, 0.1) of V0; the walks with the actuated outputs
    or ``selection``. Returns (V, a log line per iterate): SLSQP's last iterate, or with
    ``keep_best`` the start or iterate with the largest smallest walk margin among those that
    keep periodicity and the nominal margins (SLSQP on an infeasible epigraph may end below
    where it started)."""
    scale = np.maximum(np.abs(V0), 0.1)
    f = _Epigraph(problem, limits, scale, selection=selection)
    u0 = np.r_[V0 / scale, 0.0]
    u0[-1] = float(np.min(f(u0)["robust"][0]))
    n_res, n_nom = f(u0)["residual"][0].size, f(u0)["nominal"][0].size
    n_rob = f(u0)["robust"][0].size
    log, t0 = [], time.perf_counter()
    best: list = [-np.inf, u0.copy()]  # keep_best: (smallest walk margin, u) of the best counted iterate

    def record(u: NDArray) -> None:
        v = f(u)
        log.append({"t": float(u[-1]), "smallest_margin": float(np.min(v["robust"][0])),
                    "residual": float(np.linalg.norm(v["residual"][0])),
                    "smallest_nominal_margin": float(np.min(v["nominal"][0])), "seconds": time.perf_counter() - t0})
        line = log[-1]
        if (line["residual"] <= BEST_RESIDUAL and line["smallest_nominal_margin"] >= BEST_NOMINAL
                and line["smallest_margin"] > best[0]):
            best[:] = [line["smallest_margin"], u.copy()]
        if verbose:
            print(line, flush=True)

    if keep_best:
        record(u0)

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
    u = best[1] if keep_best else sol.x
    return u[:-1] * scale, log
