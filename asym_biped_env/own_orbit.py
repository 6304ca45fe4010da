"""A robot's own periodic orbit under the gait's constraints, and the LQR around it.

A robot whose legs or torso differ a little from the gait's has its own periodic orbits under
the gait's constraints, with a constant beta_v per phase: the fixed points of its return map
``P(z_2) = P_2(P_1(z_2, beta_1), beta_2)`` (Eq. 20 / 27, the zero dynamics of that robot).
:func:`own_orbit` finds the one nearest to the gait's (Gauss-Newton steps of least change, in
units of the paper's box and of BETA_UNIT of beta), continued from the gait's robot through
robots in between. :func:`own_orbit_law` linearises the robot's phase maps there (Eq. 29, 39)
and designs the periodic LQR of the reference (``event_design``) around the orbit:

    beta_v = beta_v* - K_v (z_{v-1} - z_{v-1}*)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.coordinates import Stance
from asym_biped_env.event_design import lqr_weights, periodic_lqr
from asym_biped_env.params import BipedParams
from asym_biped_env.poincare import phase_map
from asym_biped_env.published import PAPER_PERTURBATION

__all__ = ["OwnOrbit", "OwnOrbitLaw", "own_orbit", "own_orbit_law", "BETA_UNIT"]

Z_UNIT = np.asarray(PAPER_PERTURBATION, dtype=float)  # rad, rad/s, rad/s
BETA_UNIT = 0.05  # rad
# boxes: 1e-7 rad on q2, the adaptive integration's own accuracy (the gait's fixed point reads 1e-6 here)
RESIDUAL_TOLERANCE = 1e-5


@dataclass(frozen=True)
class OwnOrbit:
    """A robot's fixed point of the return map, or why none was found (``converged`` False, the
    arrays NaN)."""

    converged: bool
    reason: str  # "" when converged
    iterations: int  # Gauss-Newton steps of the last stage
    z1: NDArray  # (3,) the section state at the end of left support
    z2: NDArray  # (3,) at the end of right support
    beta1: NDArray  # (6,) the constant beta of left support
    beta2: NDArray  # (6,) of right support

    @classmethod
    def failed(cls, reason: str, iterations: int) -> OwnOrbit:
        return cls(False, reason, iterations, *(np.full(n, np.nan) for n in (3, 3, 6, 6)))

    def to_dict(self) -> dict:
        return {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in asdict(self).items()}


def own_orbit(nominal: Gait, plant: BipedParams, stages: int = 10) -> OwnOrbit:
    """The fixed point of the robot ``plant`` nearest to the gait's, continued from the gait's
    robot through ``stages`` robots in between (each stage starts from the last's orbit, with
    the last's Jacobian)."""
    if stages < 1:
        raise ValueError(f"stages must be >= 1, found {stages}")
    x = np.concatenate([nominal.z_star(Stance.RIGHT), np.zeros(12)])
    a, b = asdict(nominal.params), asdict(plant)
    result, jacobian = OwnOrbit.failed("no stage", 0), None
    for k in range(1, stages + 1):
        blend = BipedParams(**{name: a[name] + k / stages * (b[name] - a[name]) for name in a})
        result, jacobian = _fixed_point(replace(nominal, params=blend), x, jacobian)
        if not result.converged:
            return replace(result, reason=f"{result.reason} (stage {k} of {stages})")
        x = np.concatenate([result.z2, result.beta1, result.beta2])
    return result


def _return_map(gait: Gait, x: NDArray) -> tuple[NDArray, NDArray]:
    """(z_1, z_2) after one cycle from rows x = [z_2, beta_1, beta_2] (n, 15); NaN where a step failed."""
    r1 = phase_map(gait, Stance.LEFT, x[:, :3], x[:, 3:9])
    z1 = np.where(np.array([f is None for f in r1.failure])[:, None], r1.z, np.nan)
    ok = np.all(np.isfinite(z1), axis=1)
    z2 = np.full_like(z1, np.nan)
    if ok.any():
        r2 = phase_map(gait, Stance.RIGHT, z1[ok], x[ok, 9:])
        z2[ok] = np.where(np.array([f is None for f in r2.failure])[:, None], r2.z, np.nan)
    return z1, z2


def _residual(gait: Gait, x: NDArray) -> NDArray:
    """(P(z_2) - z_2) in units of the paper's box; NaN where a step failed."""
    return (_return_map(gait, x[None])[1][0] - x[:3]) / Z_UNIT


_SCALE = np.concatenate([Z_UNIT, np.full(12, BETA_UNIT)])  # the units of x = [z_2, beta_1, beta_2]


def _residual_jacobian(gait: Gait, x: NDArray, h: float = 1e-5) -> NDArray | None:
    """d (residual) / d (x / _SCALE) (3, 15) by central differences of h units; None if a step of
    the differences failed."""
    pts = np.concatenate([x + np.diag(h * _SCALE), x - np.diag(h * _SCALE)])
    _, z2 = _return_map(gait, pts)
    if not np.all(np.isfinite(z2)):
        return None
    J = ((z2[:15] - z2[15:]) / (2 * h)).T / Z_UNIT[:, None]  # d (P / unit) / d (x / scale)
    J[:, :3] -= np.eye(3)  # minus z_2 itself, in the same units
    return J


def _lowering_step(gait: Gait, x: NDArray, delta: NDArray, residual: NDArray) -> tuple[NDArray, NDArray] | None:
    """x - delta, halved until the residual falls, and its residual; None if 30 halvings don't."""
    for _ in range(30):
        trial = _residual(gait, x - delta)
        if np.all(np.isfinite(trial)) and np.linalg.norm(trial) < np.linalg.norm(residual):
            return x - delta, trial
        delta = delta * 0.5
    return None


def _fixed_point(gait: Gait, x: NDArray, jacobian: NDArray | None = None,
                 iterations: int = 40) -> tuple[OwnOrbit, NDArray | None]:
    """The fixed point nearest to x = [z_2, beta_1, beta_2], and the Jacobian last used: damped
    Gauss-Newton steps of least change, in units of the paper's box and of BETA_UNIT (halved
    until the residual falls). ``jacobian`` (say a nearby robot's) serves while each of its steps
    at least halves the residual; otherwise the Jacobian is taken again at the iterate."""
    residual, J, fresh = _residual(gait, x), jacobian, False
    for it in range(iterations):
        if not np.all(np.isfinite(residual)):
            return OwnOrbit.failed("the start does not walk a cycle", it), J
        if np.max(np.abs(residual)) < RESIDUAL_TOLERANCE:
            z1, _ = _return_map(gait, x[None])
            return OwnOrbit(True, "", it, z1[0], x[:3].copy(), x[3:9].copy(), x[9:].copy()), J
        if J is None:
            J, fresh = _residual_jacobian(gait, x), True
            if J is None:
                return OwnOrbit.failed("a step of the differences failed", it), None
        step = _lowering_step(gait, x, _SCALE * (np.linalg.pinv(J) @ residual), residual)
        if step is None:
            if fresh:
                return OwnOrbit.failed("no step lowers the residual", it), J
            J = None  # an older Jacobian that no longer serves: take it again at this iterate
            continue
        halved = np.linalg.norm(step[1]) <= 0.5 * np.linalg.norm(residual)
        x, residual = step
        if not (fresh or halved):
            J = None  # it served, but barely: take it again at the next iterate
        fresh = False
    return OwnOrbit.failed("no convergence", iterations), J


def own_phase_jacobians(gait: Gait, stance: Stance, z_prev: NDArray, beta: NDArray,
                        h: float = 1e-5) -> tuple[NDArray, NDArray]:
    """A_v, F_v (Eq. 29, 39) of the robot's own phase map at (z_{v-1}*, beta_v*), by central
    differences of h units (the paper's box, BETA_UNIT). Raises RuntimeError if a perturbed step
    fails."""
    x = np.concatenate([z_prev, beta])
    steps = np.concatenate([Z_UNIT, np.full(6, BETA_UNIT)]) * h
    pts = np.concatenate([x + np.diag(steps), x - np.diag(steps)])
    r = phase_map(gait, stance, pts[:, :3], pts[:, 3:])
    failed = [f for f in r.failure if f is not None]
    if failed:
        raise RuntimeError(f"the own orbit's A_{int(stance)}, F_{int(stance)}: {len(failed)} of {len(pts)} "
                           f"perturbed steps failed ({failed[0]})")
    d = ((r.z[:9] - r.z[9:]) / (2 * steps[:, None])).T
    return d[:, :3], d[:, 3:]


@dataclass(frozen=True)
class OwnOrbitLaw:
    """``beta_v = beta_v* - K_v (z_{v-1} - z_{v-1}*)`` around a robot's own orbit."""

    beta_star: dict[Stance, NDArray]  # the phase's constant beta (6,)
    gain: dict[Stance, NDArray]  # K_v (6, 3)
    z_before: dict[Stance, NDArray]  # z*_{v-1}: the orbit's section state as the phase starts
    rho_open: float  # rho(A_2 A_1) of the robot's own orbit
    rho_closed: float  # rho((A_2 - F_2 K_2)(A_1 - F_1 K_1))

    def beta(self, stance: Stance, z_prev: NDArray, beta_max: float) -> NDArray:
        """The law's beta for phase ``stance`` from the section state z_prev of the phase that
        ended, clipped to +-beta_max."""
        return np.clip(self.beta_star[stance] - self.gain[stance] @ (z_prev - self.z_before[stance]),
                       -beta_max, beta_max)


def own_orbit_law(gait: Gait, orbit: OwnOrbit, beta_weight: float = 0.01) -> OwnOrbitLaw:
    """The periodic LQR (``event_design.periodic_lqr``, beta per 0.01 rad at the price
    ``beta_weight``) of the robot ``gait.params`` around its own orbit ``orbit``. Raises
    ValueError for an orbit not found, RuntimeError where its phase maps can't be differentiated."""
    if not orbit.converged:
        raise ValueError(f"own_orbit_law needs a converged orbit; this one failed: {orbit.reason}")
    A1, F1 = own_phase_jacobians(gait, Stance.LEFT, orbit.z2, orbit.beta1)
    A2, F2 = own_phase_jacobians(gait, Stance.RIGHT, orbit.z1, orbit.beta2)
    K1, K2 = periodic_lqr((A1, A2), (F1, F2), *lqr_weights(beta_weight))
    return OwnOrbitLaw({Stance.LEFT: orbit.beta1, Stance.RIGHT: orbit.beta2}, {Stance.LEFT: K1, Stance.RIGHT: K2},
                       {Stance.LEFT: orbit.z2, Stance.RIGHT: orbit.z1},
                       float(max(abs(np.linalg.eigvals(A2 @ A1)))),
                       float(max(abs(np.linalg.eigvals((A2 - F2 @ K2) @ (A1 - F1 @ K1))))))
