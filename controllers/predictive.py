"""The event-based law that plans: ``EventBasedController(design="predictive")``.

The identifying law (``design="identified"``) regulates, linearly, to the orbit of the robot it
identifies. On a robot 1 % off the gait's, the first steps need large betas, and a linear law
chooses betas that break a limit a step or two later. This law searches instead. At every
impact:

1. it identifies the robot again from the joint rates after each impact seen so far, up to
   IDENTIFIED_IMPACTS of them (:func:`~asym_biped_env.identification.identify_from_impacts`,
   from the last impact's estimate), and rebuilds the post-impact state from the observed z on that robot.
   In full order it identifies from the first impact alone (``identified_impacts=1``, what
   :meth:`EventBasedController.bind` sets for a full-order env): the identification's model is
   the zero dynamics, where the outputs are zero at every impact, and only the first impact
   (from the reset, on the zero dynamics) keeps to it. After it the inner loop's tracking error
   moves the rates: fitted to three impacts, a 5 % lighter torso comes out 10 % lighter, with
   the other masses 9-15 % and the lengths 1-2 % off;
2. on that model it plans HORIZON steps of beta, toward the model's own orbit
   (:mod:`asym_biped_env.own_orbit`; where the model has none, toward its linearised orbit
   with beta* = 0), and takes the plan's first beta:

   a. the own-orbit LQR's beta, then beta*, walked H steps: taken if every step keeps the
      env's limits with MARGIN (:func:`~asym_biped_env.hybrid.walk.step_violations`);
   b. else the last plan's tail, if it holds so and ends nearer the orbit than its first step;
   c. else a cross-entropy search over H-step sequences in the action box (from those two and,
      if no sequence holds but one walks with the limits off, from the best and from 0): the
      violations beyond -MARGIN weighed 100 x 10^(H-1-k) for step k (the first step's limits
      count most), plus the distance to the orbit (boxes of the paper's perturbation) at the
      horizon and 0.3 x its mean. Once a sequence holds, the search stops after PATIENCE
      generations that barely lower its cost.

Each robot's memory (the impacts seen, the last plan, the step count) is the SB3-style
``state`` of :meth:`EventBasedController.predict`. The search draws from a generator seeded by
the step count and the observed z, so a decision depends on its observation alone.
"""

from __future__ import annotations

import copy
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.hybrid.section import post_impact_state
from asym_biped_env.hybrid.step import StepOptions
from asym_biped_env.hybrid.walk import FAILED_STEP, step_violations
from asym_biped_env.identification import FIELDS, Impact, identify_from_impacts, relative_error, scaled_params
from asym_biped_env.model.biped import N_Q, N_U, BipedModel, Stance
from asym_biped_env.own_orbit import OwnOrbitLaw, own_orbit, own_orbit_law
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import ParameterSensitivity
from asym_biped_env.published import PAPER_PERTURBATION
from controllers.identified import betas_per_robot

__all__ = ["PlanningModel", "PredictiveLaw", "choose_beta", "cross_entropy_plan", "cross_entropy_draws",
           "cross_entropy_update", "HORIZON", "MARGIN", "IDENTIFIED_IMPACTS", "MemoryLayout",
           "predictive_state_size"]

MARGIN = 0.03  # of the limits' units (0.03 of mu, 3 N, 0.3 mm): what a planned step keeps
HORIZON = 3  # steps planned ahead
IDENTIFIED_IMPACTS = 3  # the impacts after which the robot is identified again
PATIENCE = 5  # generations without a 1 % lower cost after which a search that holds stops
_IMPACT_SIZE = 1 + 3 + 2 * N_Q  # ended stance, z, rates, valid


def cross_entropy_draws(mean: NDArray, spread: NDArray, population: int, beta_scale: float,
                        rng: np.random.Generator) -> NDArray:
    """``population`` beta sequences (population, K, 6) drawn around ``mean`` (K, 6) with
    ``spread``, clipped to the action box."""
    return np.clip(mean + spread * rng.standard_normal((population, *mean.shape)), -beta_scale, beta_scale)


def cross_entropy_update(mean: NDArray, spread: NDArray, elite: NDArray, beta_scale: float) -> tuple[NDArray, NDArray]:
    """The next generation's mean and spread: 0.7 of the elite's (n, K, 6), 0.3 of the last; the
    spread at least 1e-3 of the box."""
    return (0.3 * mean + 0.7 * elite.mean(axis=0),
            np.maximum(0.3 * spread + 0.7 * elite.std(axis=0), 1e-3 * beta_scale))


@dataclass(frozen=True)
class PlanningModel:
    """What the planner knows of a robot: its model and the gait's constraints on it, its own
    orbit's targets (the section state at the end of each phase) and the LQR around that orbit
    (None where the robot has no own orbit, or none whose phase maps can be differentiated:
    beta* = 0 toward the linearised one)."""

    model: BipedModel
    gait: Gait
    target: dict[Stance, NDArray]
    law: OwnOrbitLaw | None

    @classmethod
    def of(cls, nominal: Gait, params: BipedParams, sensitivity: ParameterSensitivity) -> PlanningModel:
        gait = replace(nominal, params=params)
        orbit = own_orbit(nominal, params)
        if orbit.converged:
            try:
                law = own_orbit_law(gait, orbit)
                return cls(gait.model, gait, {Stance.LEFT: orbit.z1, Stance.RIGHT: orbit.z2}, law)
            except RuntimeError:  # its phase maps can't be differentiated there: as if it had none
                pass
        shift = sensitivity.orbit_shift(relative_error(params, nominal.params, sensitivity.fields))
        return cls(gait.model, gait, {s: nominal.z_star(s) + shift[s] for s in shift}, None)

    @property
    def own_orbit(self) -> bool:
        return self.law is not None

    def post_impact(self, ended: Stance, z: NDArray) -> tuple[NDArray, NDArray]:
        """The model's post-impact state (1, 8) x2 after the phase ``ended`` ended at z."""
        impact = post_impact_state(self.model, self.gait.phase(ended), np.asarray(z, dtype=float)[None])
        return impact.q_plus, impact.dq_plus

    def law_plan(self, stance: Stance, z_prev: NDArray, horizon: int, beta_scale: float) -> NDArray:
        """(H, 6): the own-orbit LQR's beta for ``stance`` from z_prev, then each phase's beta*
        (zeros without an own orbit)."""
        if self.law is None:
            return np.zeros((horizon, N_U))
        phases = [stance if k % 2 == 0 else stance.other for k in range(horizon)]
        return np.vstack([self.law.beta(stance, z_prev, beta_scale)] + [self.law.beta_star[s] for s in phases[1:]])

    def score(self, options: StepOptions, q_plus: NDArray, dq_plus: NDArray, stance: Stance,
              plans: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Each plan's (n, H, 6) cost, its worst violation and its distance to the orbit after each
        step (n, H; boxes)."""
        violation, z = step_violations(self.model, self.gait, options, q_plus, dq_plus, plans, stance)
        targets = np.array([self.target[stance if k % 2 == 0 else stance.other] for k in range(plans.shape[1])])
        distance = np.max(np.abs(z - targets) / PAPER_PERTURBATION, axis=2)
        distance = np.where(np.isfinite(distance), distance, 50.0)
        weights = 100.0 * 10.0 ** np.arange(plans.shape[1] - 1, -1, -1)
        cost = np.maximum(violation + MARGIN, 0.0) @ weights + distance[:, -1] + 0.3 * distance.mean(axis=1)
        return cost, violation.max(axis=1), distance


def cross_entropy_plan(robot: PlanningModel, options: StepOptions, q_plus: NDArray, dq_plus: NDArray,
                       stance: Stance, starts: Sequence[NDArray], beta_scale: float, rng: np.random.Generator,
                       population: int = 128, generations: int = 30,
                       patience: int = PATIENCE) -> tuple[NDArray, float, float]:
    """The best H-step plan (H, 6) found from ``starts``, its worst violation and final distance:
    ``generations`` of ``population``, ended early once the best plan holds with MARGIN and
    ``patience`` generations in a row lowered its cost by less than 1 %; if no plan holds with
    MARGIN but some plan walks with the limits off, as many again from the best and then from 0
    at a wider spread."""
    cost, worst, distance = robot.score(options, q_plus, dq_plus, stance, np.array(starts))
    i = int(np.argmin(cost))
    best = (cost[i], np.array(starts[i]), worst[i], distance[i, -1])
    mean, spread = best[1].copy(), np.full_like(best[1], 0.3 * beta_scale)
    stalled = 0
    for generation in range(3 * generations):
        restart = generation in (generations, 2 * generations)
        if (best[2] < -MARGIN and (stalled >= patience or restart)) or (restart and best[2] >= FAILED_STEP):
            break  # it holds; or no plan even walks with the limits off, which no traced restart mended
        if restart:  # nothing holds yet: start again, wider
            mean = best[1].copy() if generation == generations else np.zeros_like(mean)
            spread = np.full_like(mean, 0.5 * beta_scale)
        plans = cross_entropy_draws(mean, spread, population, beta_scale, rng)
        plans[0] = best[1]
        cost, worst, distance = robot.score(options, q_plus, dq_plus, stance, plans)
        order = np.argsort(cost)
        stalled = stalled + 1 if cost[order[0]] > 0.99 * best[0] else 0
        if cost[order[0]] < best[0]:
            best = (cost[order[0]], plans[order[0]].copy(), worst[order[0]], distance[order[0], -1])
        mean, spread = cross_entropy_update(mean, spread, plans[order[:population // 8]], beta_scale)
    return best[1], float(best[2]), float(best[3])


def choose_beta(robot: PlanningModel, options: StepOptions, q_plus: NDArray, dq_plus: NDArray, stance: Stance,
                z_prev: NDArray, last_plan: NDArray | None, horizon: int, beta_scale: float,
                rng: np.random.Generator) -> tuple[NDArray, NDArray | None, str]:
    """This step's beta, the plan it came from (None: the law's) and how it was chosen
    (module docstring: "law", "tail" or "search")."""
    law = robot.law_plan(stance, z_prev, horizon, beta_scale)
    starts = [law] if last_plan is None else [law, np.vstack([last_plan[1:], law[-1:]])]
    _, worst, distance = robot.score(options, q_plus, dq_plus, stance, np.array(starts))
    if worst[0] < -MARGIN:
        return law[0], None, "law"
    if len(starts) > 1 and worst[1] < -MARGIN and distance[1, -1] < distance[1, 0]:
        return starts[1][0], starts[1], "tail"
    plan, _, _ = cross_entropy_plan(robot, options, q_plus, dq_plus, stance, starts, beta_scale, rng)
    return plan[0], plan, "search"


@dataclass(frozen=True)
class MemoryLayout:
    """Where each part of one robot's memory lies: the impacts seen (ended stance, z, rates,
    valid), their count, the robot identified from them, the last plan, whether there is one,
    and the steps chosen."""

    impacts: slice
    count: int
    dp: slice
    plan: slice
    has_plan: int
    steps: int

    @classmethod
    def of(cls, horizon: int) -> MemoryLayout:
        n_impacts = IDENTIFIED_IMPACTS * _IMPACT_SIZE
        dp = slice(n_impacts + 1, n_impacts + 1 + len(FIELDS))
        plan = slice(dp.stop, dp.stop + horizon * N_U)
        return cls(slice(0, n_impacts), n_impacts, dp, plan, plan.stop, plan.stop + 1)

    @property
    def size(self) -> int:
        return self.steps + 1

    def impact_row(self, k: int) -> slice:
        """Where the k-th impact seen lies."""
        return slice(self.impacts.start + k * _IMPACT_SIZE, self.impacts.start + (k + 1) * _IMPACT_SIZE)


def predictive_state_size(horizon: int = HORIZON) -> int:
    """The length of one robot's memory (:class:`MemoryLayout`)."""
    return MemoryLayout.of(horizon).size


class PredictiveLaw:
    """The planner of the module docstring, with a memory per robot."""

    def __init__(self, gait: Gait, sensitivity: ParameterSensitivity, options: StepOptions | None,
                 beta_scale: float, horizon: int = HORIZON, cache_size: int = 64,
                 identified_impacts: int = IDENTIFIED_IMPACTS) -> None:
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, found {horizon}")
        if not 1 <= identified_impacts <= IDENTIFIED_IMPACTS:
            raise ValueError(f"identified_impacts must be in 1..{IDENTIFIED_IMPACTS}, found {identified_impacts}")
        self.identified_impacts = int(identified_impacts)  # the impacts the robot is identified from
        self.gait, self.sensitivity = gait, sensitivity
        self.options = options or StepOptions()
        self.beta_scale, self.horizon = float(beta_scale), int(horizon)
        self.layout = MemoryLayout.of(self.horizon)
        self._models: dict[bytes, PlanningModel] = {}
        self._cache_size = cache_size

    @property
    def state_size(self) -> int:
        return self.layout.size

    def for_mode(self, mode: str) -> PredictiveLaw:
        """This law for an env of ``mode``: in ``"full"`` it identifies from the first impact alone
        (module docstring), in ``"hzd"`` from IDENTIFIED_IMPACTS; the planning models' cache is
        shared."""
        law = copy.copy(self)
        law.identified_impacts = 1 if mode == "full" else IDENTIFIED_IMPACTS
        return law

    def betas(self, coming: NDArray, z_prev: NDArray, rates: NDArray, valid: NDArray,
              state: NDArray) -> tuple[NDArray, NDArray]:
        """beta (n, 6) for the phases ``coming`` (n,) of Stance values that start now, and the
        updated memory (n, state_size): :func:`~controllers.identified.betas_per_robot` of this law."""
        # a batch's robots each keep their own model: the cache holds several per robot
        self._cache_size = max(self._cache_size, 4 * len(z_prev))
        return betas_per_robot(self._beta, coming, z_prev, rates, valid, state)

    def _beta(self, stance: Stance, z_prev: NDArray, rates: NDArray, valid: NDArray,
              memory: NDArray) -> tuple[NDArray, NDArray]:
        seen = int(memory[self.layout.count])
        if seen < self.identified_impacts:  # identify the robot again, from this impact too
            memory[self.layout.impact_row(seen)] = np.concatenate([[int(stance.other)], z_prev, rates,
                                                                   np.asarray(valid, float)])
            memory[self.layout.count] = seen + 1
            memory[self.layout.dp] = identify_from_impacts(self.gait, self._stored_impacts(memory, seen + 1),
                                                           start=memory[self.layout.dp])  # from the last estimate
        robot = self.planning_model(memory[self.layout.dp])
        q_plus, dq_plus = robot.post_impact(stance.other, z_prev)
        steps = int(memory[self.layout.steps])
        last = memory[self.layout.plan].reshape(self.horizon, N_U) if memory[self.layout.has_plan] else None
        rng = np.random.default_rng([steps, zlib.crc32(z_prev.tobytes())])
        beta, plan, _ = choose_beta(robot, self.options, q_plus, dq_plus, stance, z_prev, last, self.horizon,
                                    self.beta_scale, rng)
        memory[self.layout.has_plan] = plan is not None
        memory[self.layout.plan] = 0.0 if plan is None else plan.ravel()
        memory[self.layout.steps] = steps + 1
        return beta, memory

    def _stored_impacts(self, memory: NDArray, seen: int) -> list[Impact]:
        rows = memory[self.layout.impacts].reshape(IDENTIFIED_IMPACTS, _IMPACT_SIZE)[:seen]
        return [Impact(Stance(int(r[0])), r[1:4], r[4:4 + N_Q], r[4 + N_Q:] > 0.5) for r in rows]

    def planning_model(self, dp: NDArray) -> PlanningModel:
        """The planning model of the robot with the relative parameter error dp (11,), cached (the
        least recently used goes first)."""
        key = np.asarray(dp, dtype=float).tobytes()
        model = self._models.pop(key, None)
        if model is None:
            model = PlanningModel.of(self.gait, scaled_params(self.gait.params, dp), self.sensitivity)
            while len(self._models) >= self._cache_size:
                self._models.pop(next(iter(self._models)))
        self._models[key] = model
        return model
