"""The event-based law that identifies its robot: ``EventBasedController(design="identified")``.

The periodic LQR (``design="lqr"``) regulates the section state to the gait's z*. A robot whose
leg segment is half a percent longer has its own orbit 0.7 of the paper's box away; regulating
it to the gait's z*, the LQR holds a large beta and slips within a few steps. This law:

1. identifies the robot from the joint rates just after the episode's first impact (the
   ``observe_impact`` part of the observation; :func:`~asym_biped_env.identification.identify_from_impact`):
   a relative error ``dp`` of each length and mass;
2. regulates to that robot's own fixed point (beta = 0), linearised in dp:
   ``z*_v + dz*_v/dp dp`` (:meth:`~asym_biped_env.poincare.ParameterSensitivity.orbit_shift`);
3. with integral action (:func:`~asym_biped_env.event_design.integral_lqr`), so neither the
   linearisation of that target nor the identification's error leaves an offset:

       beta_v = -K_v [z_{v-1} - z*_{v-1}(dp), iota_1, iota_2],   iota_v += z_v - z*_v(dp) as phase v ends

Each robot's memory (dp, whether it is identified, iota) is the SB3-style ``state`` of
:meth:`EventBasedController.predict`; ``episode_start`` clears it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.event_design import integral_lqr, integral_system, lqr_weights
from asym_biped_env.hybrid.step import StepOptions
from asym_biped_env.identification import FIELDS, identify_from_impact, impact_rates
from asym_biped_env.model.biped import N_U, Stance
from asym_biped_env.poincare import PhaseJacobians, parameter_sensitivity, spectral_radius

__all__ = ["IdentifyingLaw", "STATE_SIZE", "betas_per_robot"]

_DP = slice(0, len(FIELDS))  # the identified relative parameter error
_IDENTIFIED = len(FIELDS)  # 1 once the robot is identified
# the running sums of the deviations at the end of each phase (left, then right support)
_IOTA = {Stance.LEFT: slice(len(FIELDS) + 1, len(FIELDS) + 4), Stance.RIGHT: slice(len(FIELDS) + 4, len(FIELDS) + 7)}
_SUMS = slice(len(FIELDS) + 1, len(FIELDS) + 7)
STATE_SIZE = len(FIELDS) + 7


class IdentifyingLaw:
    """The gains, targets and per-robot memory of the identifying law (module docstring)."""

    def __init__(self, gait: Gait, jacobians: tuple[PhaseJacobians, PhaseJacobians], beta_weight: float,
                 integral_weight: float, options: StepOptions | None = None) -> None:
        j1, j2 = jacobians
        K1, K2 = integral_lqr((j1.A, j2.A), (j1.F, j2.F), *lqr_weights(beta_weight), integral_weight)
        self.gain = {Stance.LEFT: K1, Stance.RIGHT: K2}
        self.A_closed = _augmented_closed_loop((j1, j2), (K1, K2))
        self.rho_closed = spectral_radius(self.A_closed)
        self.gait = gait
        self.sensitivity = parameter_sensitivity(gait, options=options)
        self.z_star = {s: gait.z_star(s) for s in (Stance.LEFT, Stance.RIGHT)}
        # the gait's own rates after each phase's impact on the orbit: what the env's observation subtracts
        self.orbit_rates = {s: impact_rates(gait, s, self.z_star[s])[0] for s in (Stance.LEFT, Stance.RIGHT)}

    def betas(self, coming: NDArray, z_prev: NDArray, rates: NDArray, valid: NDArray,
              state: NDArray) -> tuple[NDArray, NDArray]:
        """beta (n, 6) for the phases ``coming`` (n,) of Stance values that start now, and the
        updated memory (n, STATE_SIZE): :func:`betas_per_robot` of this law."""
        return betas_per_robot(self._beta, coming, z_prev, rates, valid, state)

    def _beta(self, stance: Stance, z_prev: NDArray, rates: NDArray, valid: NDArray,
              memory: NDArray) -> tuple[NDArray, NDArray]:
        ended = stance.other
        first = not memory[_IDENTIFIED]
        if first:  # the first impact this robot shows: identify it
            memory[_DP] = self.identify(ended, z_prev, rates, valid)
            memory[_IDENTIFIED] = 1.0
        deviation = self.deviation(ended, z_prev, memory[_DP])
        if not first:  # a step this law chose has ended: its deviation joins its phase's sum
            memory[_IOTA[ended]] += deviation
        return -self.gain[stance] @ np.concatenate([deviation, memory[_SUMS]]), memory

    def identify(self, ended: Stance, z: NDArray, rates: NDArray, valid: NDArray) -> NDArray:
        """The relative parameter error (11,) of the robot that shows ``rates`` after the impact
        that ends phase ``ended`` at z."""
        return identify_from_impact(self.gait, ended, z, rates, valid)

    def deviation(self, ended: Stance, z: NDArray, dp: NDArray) -> NDArray:
        """z minus the identified robot's own fixed point at the end of phase ``ended``."""
        return z - (self.z_star[ended] + self.sensitivity.orbit_shift(dp)[ended])


def betas_per_robot(decide: Callable[[Stance, NDArray, NDArray, NDArray, NDArray], tuple[NDArray, NDArray]],
                    coming: NDArray, z_prev: NDArray, rates: NDArray, valid: NDArray,
                    state: NDArray) -> tuple[NDArray, NDArray]:
    """beta (n, 6) for the phases ``coming`` (n,) of Stance values that start now, from the
    section states z_prev (n, 3) of the phases that ended, the joint rates after their impacts
    (n, 8; ``valid`` marks those not clipped) and each robot's memory (n, k); and the updated
    memory. ``decide(stance, z_prev, rates, valid, memory)`` is a law's choice for one robot,
    on a copy of its memory row that it may change and returns."""
    state = np.array(state, dtype=float)
    betas = np.empty((len(z_prev), N_U))
    for i, stance in enumerate(Stance(int(s)) for s in coming):
        betas[i], state[i] = decide(stance, np.asarray(z_prev[i], dtype=float), rates[i], valid[i], state[i].copy())
    return betas, state


def _augmented_closed_loop(jacobians: tuple[PhaseJacobians, PhaseJacobians], gains: tuple[NDArray, NDArray]) -> NDArray:
    """The cycle's closed-loop matrix of the augmented state [z - z*, iota_1, iota_2] (Eq. 40
    with integral action): (A_2 - F_2 K_2)(A_1 - F_1 K_1) of :func:`integral_system`'s maps."""
    A, F = integral_system(tuple(j.A for j in jacobians), tuple(j.F for j in jacobians))
    return (A[1] - F[1] @ gains[1]) @ (A[0] - F[0] @ gains[0])
