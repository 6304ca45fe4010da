"""Where each part of an AsymBiped-v0 observation lies: :class:`ObservationLayout`.

An observation is, in this order (the env docstring's table gives units and scales):

* ``deviation`` (3): the section deviation ``(z - z*) / observation_scale`` at the last impact;
* ``stance`` (2): a one-hot of the coming step's support, (left, right);
* ``history`` (9 per earlier step, ``history_steps`` of them, the latest first): each step's
  starting deviation (3) and its action (6);
* ``impact_rates`` (8, with ``observe_impact``): the joint rates just after the impact that
  starts the coming step, minus the gait's own at the fixed point, over ``observation_scale[1]``.

Every reader of an observation (policies, evaluation, distillation, studies) takes its slices
from here: ``env.unwrapped.observation_layout`` and ``vector_env.observation_layout``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.model.biped import N_Q, N_U

__all__ = ["ObservationLayout", "DEVIATION_SIZE", "STANCE_SIZE", "HISTORY_STEP_SIZE", "IMPACT_SIZE"]

DEVIATION_SIZE = 3  # (q2, dtheta, dq2) - their fixed point's, scaled
STANCE_SIZE = 2  # one-hot (left, right) of the coming step's support
HISTORY_STEP_SIZE = DEVIATION_SIZE + N_U  # per earlier step: its starting deviation, its action
IMPACT_SIZE = N_Q  # observe_impact: the joint rates after the impact, minus the fixed point's, scaled


@dataclass(frozen=True)
class ObservationLayout:
    """The slices of an observation with ``history_steps`` earlier steps and, with
    ``observe_impact``, the impact's joint rates (see the module docstring)."""

    history_steps: int = 0
    observe_impact: bool = False

    @classmethod
    def of(cls, config: Any) -> ObservationLayout:
        """The layout of an env's observations (an EnvConfig, or anything with its two fields)."""
        return cls(int(config.history_steps), bool(config.observe_impact))

    @property
    def deviation(self) -> slice:
        return slice(0, DEVIATION_SIZE)

    @property
    def stance(self) -> slice:
        return slice(DEVIATION_SIZE, DEVIATION_SIZE + STANCE_SIZE)

    @property
    def history(self) -> slice:
        """All earlier steps, the latest first (empty without history)."""
        start = self.stance.stop
        return slice(start, start + HISTORY_STEP_SIZE * self.history_steps)

    @property
    def impact_rates(self) -> slice:
        """The impact's joint rates (empty without observe_impact)."""
        start = self.history.stop
        return slice(start, start + (IMPACT_SIZE if self.observe_impact else 0))

    @property
    def size(self) -> int:
        """Entries of an observation: the env's observation_space shape is ``(size,)``."""
        return self.impact_rates.stop

    @property
    def parts(self) -> dict[str, slice]:
        """Every part by name, in order: together they cover the observation exactly."""
        return {"deviation": self.deviation, "stance": self.stance, "history": self.history,
                "impact_rates": self.impact_rates}

    def earlier_step(self, k: int) -> slice:
        """The k-th earlier step's entries (k = 0: the latest), its deviation then its action."""
        if not 0 <= k < self.history_steps:
            raise IndexError(f"earlier step {k} is outside the history of {self.history_steps} steps")
        start = self.history.start + HISTORY_STEP_SIZE * k
        return slice(start, start + HISTORY_STEP_SIZE)

    def earlier_deviation(self, k: int) -> slice:
        """The deviation that the k-th earlier step started from."""
        start = self.earlier_step(k).start
        return slice(start, start + DEVIATION_SIZE)

    def earlier_action(self, k: int) -> slice:
        """The action of the k-th earlier step (in the env's action units)."""
        step = self.earlier_step(k)
        return slice(step.start + DEVIATION_SIZE, step.stop)

    def deviations(self) -> list[slice]:
        """Every scaled deviation of an observation: the current one, then each earlier step's."""
        return [self.deviation, *(self.earlier_deviation(k) for k in range(self.history_steps))]

    def coming_left(self, observation: ArrayLike) -> NDArray:
        """Whether each observation's coming step is in left support (from the stance one-hot)."""
        stance = np.asarray(observation)[..., self.stance]
        return stance[..., 0] > stance[..., 1]

    def first_step(self, observation: ArrayLike) -> NDArray:
        """Whether each observation is an episode's first (its history is all zeros; needs
        ``history_steps`` >= 1)."""
        if not self.history_steps:
            raise ValueError("an observation without history_steps cannot tell an episode's first step")
        return np.all(np.asarray(observation)[..., self.history] == 0, axis=-1)

    def extract(self, observation: ArrayLike, source: ObservationLayout) -> NDArray:
        """This layout's observation out of one of layout ``source``, which may hold more earlier
        steps and the impact's rates: the entries this layout has, in its order (a copy)."""
        if source.history_steps < self.history_steps or (self.observe_impact and not source.observe_impact):
            raise ValueError(f"an observation of {source} does not hold one of {self}")
        observation = np.asarray(observation)
        own = observation[..., :self.history.stop]
        if self.observe_impact:
            own = np.concatenate([own, observation[..., source.impact_rates]], axis=-1)
        return np.array(own, copy=True)
