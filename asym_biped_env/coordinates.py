"""The coordinates that every layer shares: the bottom of the package.

* the sizes: ``N_Q = 8`` generalised coordinates q1..q8 in single support, ``N_U = 6`` actuated
  joints q3..q8;
* the support leg :class:`Stance`, the paper's v;
* the phase variable ``theta = -q1 - q3 / 2`` (Sect. 3.1), which grows during a step. It is
  linear in q, so its rate is the same function of dq;
* the chart of the Poincare sections, ``z = (q2, dtheta, dq2)`` (Sect. 3.2).

See ``docs/conventions.md`` ("Coordinates", "Signs", "Section coordinates").
"""

from __future__ import annotations

import enum

import numpy as np
from numpy.typing import NDArray

from asym_biped_env._jit import jit

__all__ = ["N_Q", "N_U", "Stance", "phase_variable", "theta_of", "section_coordinates"]

N_Q = 8  # generalised coordinates in single support
N_U = 6  # actuated joints q3..q8


class Stance(enum.IntEnum):
    """The support leg, the paper's v: 1 is left support, 2 is right support."""

    LEFT = 1
    RIGHT = 2

    @property
    def other(self) -> Stance:
        return Stance.RIGHT if self is Stance.LEFT else Stance.LEFT


@jit
def phase_variable(q: NDArray[np.float64]) -> float:
    """theta of one configuration q (8,), or its rate from dq (8,): the compiled kernels' form."""
    return -q[0] - 0.5 * q[2]


def theta_of(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """theta = -q1 - q3 / 2 of configurations (..., 8), or its rate from velocities (..., 8)."""
    return -q[..., 0] - 0.5 * q[..., 2]


def section_coordinates(q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
    """z = (q2, dtheta, dq2) of states (..., 8)."""
    return np.stack([q[..., 1], theta_of(dq), dq[..., 1]], axis=-1)
