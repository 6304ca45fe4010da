"""The event-based feedback controller (paper Sect. 3.2, Eq. 30-44) and the open-loop baseline.

Once per step, at the impact that starts phase v, the parameter of the constraints
``y_{v,beta}`` (Eq. 23) is set from the section coordinate of the step that just ended:

    beta_v = -K_v (z_{v-1} - z*_{v-1})                                  (Eq. 30)

With ``A_v = dP_v/dz_{v-1}`` and ``F_v = dP_v/dbeta_v`` at the fixed point (Eq. 29, 39), the
closed-loop Jacobian is ``A_e = (A_2 - F_2 K_2)(A_1 - F_1 K_1)`` (Eq. 40). The designs:

* ``design="paper"``: Eq. 42 as printed, ``K_v = (1 - 1/m_v) F_v^+ A_v``. When F_v has full
  row rank, ``F_v F_v^+ = I`` and ``A_e = A / (m_1 m_2)`` exactly (Eq. 43). With a badly
  conditioned F_v the gains are large and the nonlinear loop can leave the region where
  the linearisation holds.
* ``design="robust"``: Eq. 42 with a Tikhonov-regularised pseudo-inverse
  ``F^T (F F^T + lambda^2 I)^-1``, ``lambda = regularization * sigma_max(F_v)``, and beta
  clipped to ``max_beta``. It trades the exact ``rho(A)/(m1 m2)`` for smaller gains;
  ``regularization="auto"`` takes the largest lambda whose linear closed loop still has
  ``rho(A_e) <= 0.8``.
* ``design="lqr"`` (default): the periodic discrete-time LQR of the two-phase linearisation
  (:mod:`asym_biped_env.event_design`), with z weighed per unit of the paper's perturbation
  and beta per 0.01 rad at the price ``lqr_beta_weight``. Unlike Eq. 42 it neither inverts a
  weak direction of F_v (the paper's design) nor drops it (the robust one), and it bounds
  the deviation in between the two phases, which the product ``A_e`` alone does not.
* ``design="identified"``: the same LQR with integral action, around the orbit of the robot it
  identifies from the joint rates after the episode's first impact (:mod:`controllers.identified`).
  It reads the ``observe_impact`` part of the observation and keeps a memory per robot: the
  SB3-style ``state`` of :meth:`EventBasedController.predict`.
* ``design="predictive"``: at every impact, a search over the next steps' betas on the robot it
  identifies from the impacts so far, toward that robot's own orbit (:mod:`controllers.predictive`).
  It reads the impacts as "identified" does, with a memory per robot; it steps 10-100 times
  slower than the linear laws where it searches (off the orbit).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.envs.config import EnvConfig, action_of_beta
from asym_biped_env.envs.observation import ObservationLayout
from asym_biped_env.event_design import eq42_gain, lqr_weights, periodic_lqr
from asym_biped_env.hybrid.step import StepOptions
from asym_biped_env.model.biped import N_U, Stance
from asym_biped_env.poincare import PhaseJacobians, phase_jacobians, spectral_radius
from controllers.identified import STATE_SIZE, IdentifyingLaw
from controllers.predictive import PredictiveLaw

__all__ = ["EventBasedController", "ZeroAction", "DESIGNS", "IMPACT_DESIGNS", "RankDeficientError"]

DESIGNS = ("paper", "robust", "lqr", "identified", "predictive")
IMPACT_DESIGNS = ("identified", "predictive")  # the designs that read the impact's joint rates (observe_impact=True)
# The observation's first parts, which every AsymBiped-v0 observation starts with.
_LAYOUT = ObservationLayout()


class RankDeficientError(ValueError):
    """F_v lacks full row rank (3): the identity F F^+ = I of Eq. 43 fails."""


@dataclass(frozen=True)
class _PhaseGain:
    stance: Stance
    K: NDArray  # (6, 3); the identifying law's (6, 9), on [z - z*, iota_1, iota_2]
    A: NDArray  # (3, 3)
    F: NDArray  # (3, 6)
    m: float


def _check_rank(jac: PhaseJacobians) -> None:
    sv = np.linalg.svd(jac.F, compute_uv=False)
    rank = int(np.sum(sv > 1e-10 * max(sv[0], 1e-300)))
    if rank < 3:
        raise RankDeficientError(
            f"F_{int(jac.stance)} has rank {rank} < 3 (singular values {sv}); Eq. 42-43 need full row rank")


def _check_arguments(design: str, regularization: float | str, max_beta: float | None, beta_scale: float,
                     lqr_beta_weight: float, integral_weight: float) -> None:
    """EventBasedController's scalar arguments, each named in the error that refuses it."""
    if design not in DESIGNS:
        raise ValueError(f"design must be one of {DESIGNS}, found {design!r}")
    if not (np.isfinite(beta_scale) and beta_scale > 0):
        raise ValueError(f"beta_scale must be positive, found {beta_scale}")
    for name, value in (("lqr_beta_weight", lqr_beta_weight), ("integral_weight", integral_weight)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive, found {value}")
    if max_beta is not None and not (np.isfinite(max_beta) and max_beta > 0):
        raise ValueError(f"max_beta must be None or positive, found {max_beta}")
    if not (regularization == "auto" or (isinstance(regularization, (int, float))
                                         and np.isfinite(regularization) and regularization >= 0)):
        raise ValueError(f"regularization must be 'auto' or a number >= 0, found {regularization!r}")


class EventBasedController:
    """``beta_v = -K_v (z_{v-1} - z*_{v-1})`` with the gains of Eq. 42.

    Parameters
    ----------
    gait: the gait (with its output selection) the controller is designed on.
    m: (m_1, m_2) of Eq. 42, default (4, 4); or ``target_rho`` in [0.3, 0.8] to solve
        ``m_1 = m_2 = sqrt(rho(A) / target_rho)`` (paper, end of Sect. 3.2).
    design: ``"paper"``, ``"robust"``, ``"lqr"`` (default), ``"identified"`` or ``"predictive"``.
    regularization: the robust design's lambda as a fraction of sigma_max(F_v), or "auto".
    max_beta: rad, the robust and LQR designs' bound on every beta component (None: unbounded).
    lqr_beta_weight: the LQR design's price of beta (per 0.01 rad) against z (per unit of the
        paper's perturbation); smaller is stronger feedback.
    beta_scale: rad per unit of action, for :meth:`predict` (the env's ``beta_scale``).
    jacobians: precomputed phase Jacobians (left, right), to skip the differentiation.
    options: the StepOptions of the steps that are differentiated.
    """

    def __init__(self, gait: Gait, m: Sequence[float] = (4.0, 4.0), target_rho: float | None = None,
                 design: str = "lqr", regularization: float | str = "auto", max_beta: float | None = 0.3,
                 beta_scale: float = 0.3, jacobians: tuple[PhaseJacobians, PhaseJacobians] | None = None,
                 observation_scale: ArrayLike | None = None, options: StepOptions | None = None,
                 lqr_beta_weight: float = 0.01, integral_weight: float = 1.0) -> None:
        _check_arguments(design, regularization, max_beta, beta_scale, lqr_beta_weight, integral_weight)
        self.gait = gait
        self.design = design
        self.beta_scale = float(beta_scale)
        self.max_beta = None if design == "paper" else max_beta
        self.lqr_beta_weight = float(lqr_beta_weight)
        self._regularization = regularization if design == "robust" else 0.0
        self.observation_scale = None if observation_scale is None else np.asarray(observation_scale, float)
        if jacobians is None:
            jacobians = (phase_jacobians(gait, Stance.LEFT, options=options),
                         phase_jacobians(gait, Stance.RIGHT, options=options))
        j1, j2 = jacobians
        self.jacobians = (j1, j2)  # reusable: EventBasedController(gait, jacobians=other.jacobians, ...)
        self.A_open = j2.A @ j1.A  # Eq. (22)
        self.rho_open = spectral_radius(self.A_open)
        if target_rho is not None:
            if not 0.3 <= target_rho <= 0.8:
                raise ValueError(f"target_rho must be in [0.3, 0.8] (paper Sect. 3.2), found {target_rho}")
            m_value = float(np.sqrt(self.rho_open / target_rho))
            m = (m_value, m_value)
        m = tuple(float(v) for v in m)
        if len(m) != 2 or not all(np.isfinite(v) and v > 0 for v in m):
            raise ValueError(f"m must be two positive numbers (m_1, m_2), found {m}")
        self.m = m
        if design in ("paper", "robust"):  # Eq. 42-43 need F_v of full row rank; the LQR stabilisability only
            for j in (j1, j2):
                _check_rank(j)
        if self._regularization == "auto":
            self.regularization = self._auto_regularization(j1, j2)
        else:
            self.regularization = float(self._regularization)
        self.z_star = {s: gait.z_star(s) for s in (Stance.LEFT, Stance.RIGHT)}
        self.integral_weight = float(integral_weight)
        self.identifying: IdentifyingLaw | None = None
        self.predictive: PredictiveLaw | None = None
        if design in IMPACT_DESIGNS:
            law = IdentifyingLaw(gait, self.jacobians, self.lqr_beta_weight, self.integral_weight, options)
            self.identifying = law
            if design == "predictive":
                self.predictive = PredictiveLaw(gait, law.sensitivity, options, self.beta_scale)
            self.gains = {j.stance: _PhaseGain(j.stance, law.gain[j.stance], j.A, j.F, 1.0) for j in (j1, j2)}
            self.A_closed, self.rho_closed = law.A_closed, law.rho_closed
        else:
            self.gains, self.A_closed, self.rho_closed = self._design(j1, j2, self.regularization)
        self.layout, self.observation_clip = _LAYOUT, np.inf  # the env's: bind()

    @property
    def observe_impact(self) -> bool:
        """Whether this design reads the impact's joint rates (the env's ``observe_impact``)."""
        return self.design in IMPACT_DESIGNS

    def bind(self, config: EnvConfig) -> EventBasedController:
        """A copy (sharing the design) that reads observations of the env ``config``: its layout
        and clip. ``from_env`` and the evaluation do this. The identifying design needs
        ``observe_impact=True``; the predictive one identifies from the first impact alone in
        full order."""
        if self.observe_impact and not config.observe_impact:
            raise ValueError(f"design={self.design!r} reads the joint rates after each impact: make the env with "
                             "observe_impact=True")
        bound = copy.copy(self)
        bound.layout, bound.observation_clip = ObservationLayout.of(config), float(config.observation_clip)
        if self.predictive is not None:
            bound.predictive = self.predictive.for_mode(config.mode)
        return bound

    @classmethod
    def from_env(cls, env: object, **kwargs: Any) -> EventBasedController:
        """Design the controller for an AsymBiped-v0 env, wrapped or not, or a vector env.

        Accepts ``gym.make(...)`` (any wrappers), :class:`AsymBipedEnv`, ``gym.make_vec(...)``
        / :class:`AsymBipedVectorEnv`, and the SB3 adapter of :mod:`asym_biped_env.sb3`. The
        gait (with the env's output selection), ``beta_scale``, ``observation_scale`` and the
        step options (friction, torque limit, dt) are the env's; ``kwargs`` go to the
        constructor (``design``, ``m``, ``target_rho``, ...). The design uses the nominal gait:
        an env's ``param_noise`` randomises the plant, not the controller.
        """
        config = _env_config(env)
        for key in ("beta_scale", "observation_scale", "options"):
            if key in kwargs:
                raise ValueError(f"{key} is taken from the env; do not pass it to from_env")
        controller = cls(config.loaded_gait, beta_scale=config.beta_scale,
                         observation_scale=config.observation_scale, options=config.step_options(), **kwargs)
        return controller.bind(config)

    # Largest regularisation (fraction of sigma_max(F_v)) whose closed loop keeps
    # rho(A_e) <= AUTO_TARGET_RHO: the smallest gains that still stabilise the linearisation.
    AUTO_TARGET_RHO = 0.8

    def _auto_regularization(self, j1: PhaseJacobians, j2: PhaseJacobians) -> float:
        grid = np.concatenate([[0.0], np.logspace(-4, 0, 41)])
        stable = [lam for lam in grid if self._design(j1, j2, lam)[2] <= self.AUTO_TARGET_RHO]
        return float(max(stable)) if stable else 0.0

    def _design(self, j1: PhaseJacobians, j2: PhaseJacobians,
                regularization: float) -> tuple[dict[Stance, _PhaseGain], NDArray, float]:
        if self.design == "lqr":
            K1, K2 = periodic_lqr((j1.A, j2.A), (j1.F, j2.F), *lqr_weights(self.lqr_beta_weight))
            gains = {j.stance: _PhaseGain(j.stance, K, j.A, j.F, 1.0) for j, K in zip((j1, j2), (K1, K2))}
        else:
            gains = {j.stance: self._gain(j, mv, regularization) for j, mv in zip((j1, j2), self.m)}
        g1, g2 = gains[Stance.LEFT], gains[Stance.RIGHT]
        A_closed = (g2.A - g2.F @ g2.K) @ (g1.A - g1.F @ g1.K)  # Eq. (40)
        return gains, A_closed, spectral_radius(A_closed)

    def _gain(self, jac: PhaseJacobians, m: float, regularization: float) -> _PhaseGain:
        K = eq42_gain(jac.A, jac.F, m, 0.0 if self.design == "paper" else regularization)  # Eq. (42)
        return _PhaseGain(jac.stance, K, jac.A, jac.F, m)

    # ------------------------------------------------------------------ law
    def beta(self, stance: Stance | int, z_prev: NDArray) -> NDArray:
        """Eq. (30): beta for the phase ``stance`` that starts now, from z of the phase that ended."""
        if self.identifying is not None:
            raise ValueError(f"design={self.design!r} needs the impact's joint rates and a memory per robot: "
                             "use predict")
        stance = Stance(stance)
        z_prev = np.asarray(z_prev, dtype=float)
        dz = z_prev - self.z_star[stance.other]
        beta = -dz @ self.gains[stance].K.T
        if self.max_beta is not None:
            beta = np.clip(beta, -self.max_beta, self.max_beta)
        return beta

    def predict(self, observation: ArrayLike, state: NDArray | None = None, episode_start: NDArray | None = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], NDArray | None]:
        """SB3-style: observations (obs_dim,) or (n, obs_dim) of AsymBiped-v0 -> (actions, state).

        The observation holds the scaled section deviation ``(z - z*) / observation_scale``
        and a one-hot of the stance leg of the phase that starts (``ObservationLayout``'s
        ``deviation`` and ``stance``); the designs but "identified" and "predictive" read nothing
        else and return ``state`` None. Those two also read the impact's joint rates and return
        each robot's memory (n, state_size) to pass back with the next observation;
        ``state=None`` or ``episode_start`` True starts a robot afresh.
        """
        obs = np.asarray(observation, dtype=float)
        single = obs.ndim == 1
        obs = np.atleast_2d(obs)
        layout = self.layout if self.observe_impact else _LAYOUT  # the others read the first parts only
        if obs.shape[1] < layout.size:
            raise ValueError(f"observations must have {layout.size} entries ({', '.join(layout.parts)}), "
                             f"found {obs.shape}")
        scale = np.ones(3) if self.observation_scale is None else self.observation_scale
        dz = obs[:, _LAYOUT.deviation] * scale
        left = _LAYOUT.coming_left(obs)
        if self.identifying is not None:
            betas, state = self._identifying_betas(obs, left, state, episode_start)
        else:
            betas = np.empty((len(obs), N_U))
            for stance in (Stance.LEFT, Stance.RIGHT):
                k = left if stance == Stance.LEFT else ~left
                betas[k] = -dz[k] @ self.gains[stance].K.T
        if self.max_beta is not None:
            betas = np.clip(betas, -self.max_beta, self.max_beta)
        actions = np.clip(action_of_beta(betas, self.beta_scale), -1.0, 1.0).astype(np.float32)
        if single:
            return actions[0], (None if state is None else state[0])
        return actions, state

    @property
    def state_size(self) -> int:
        """The length of one robot's memory in predict's ``state`` (0 for the memoryless designs)."""
        if self.predictive is not None:
            return self.predictive.state_size
        return STATE_SIZE if self.identifying is not None else 0

    def _identifying_betas(self, obs: NDArray, left: NDArray, state: NDArray | None,
                           episode_start: NDArray | None) -> tuple[NDArray, NDArray]:
        """The identifying or predictive law's betas and memories for observations ``obs`` (see predict)."""
        law = self.predictive or self.identifying
        assert law is not None
        if not self.layout.observe_impact:
            raise ValueError(f"design={self.design!r} reads the joint rates after each impact: bind() the "
                             "controller to an env made with observe_impact=True (from_env does)")
        n, size = len(obs), self.state_size
        memory = np.zeros((n, size)) if state is None else np.array(state, dtype=float)
        if memory.size != n * size:
            raise ValueError(f"state must have shape ({n}, {size}), as predict returned it for these "
                             f"observations, found {memory.shape}")
        memory = memory.reshape(n, size)
        if episode_start is not None:
            memory[np.asarray(episode_start, bool).reshape(n)] = 0.0
        coming = np.where(left, int(Stance.LEFT), int(Stance.RIGHT))
        _, z_prev, rates, valid = self.observed_impacts(obs)
        return law.betas(coming, z_prev, rates, valid, memory)

    def observed_impacts(self, observation: ArrayLike) -> tuple[list[Stance], NDArray, NDArray, NDArray]:
        """What observations (n, obs_dim) of an env made with ``observe_impact`` say of the impact
        each shows: the phases it ended (n,), the section states z there (n, 3), the joint rates
        just after it (n, 8) and which of those the observation did not clip (n, 8)."""
        law = self.identifying
        if law is None or not self.layout.observe_impact:
            raise ValueError("observed_impacts needs design='identified' or 'predictive' bound to an env made with "
                             "observe_impact=True")
        obs = np.atleast_2d(np.asarray(observation, dtype=float))
        scale = np.ones(3) if self.observation_scale is None else self.observation_scale
        ended = [Stance.RIGHT if left else Stance.LEFT for left in _LAYOUT.coming_left(obs)]
        z_prev = np.array([self.z_star[e] for e in ended]) + obs[:, _LAYOUT.deviation] * scale
        scaled_rates = obs[:, self.layout.impact_rates]
        rates = scaled_rates * scale[1] + np.array([law.orbit_rates[e] for e in ended])
        valid = np.abs(scaled_rates) < self.observation_clip  # a clipped rate says only that it is large
        return ended, z_prev, rates, valid

    def summary(self) -> dict:
        return {"design": self.design, "m": list(self.m), "regularization": self.regularization,
                "lqr_beta_weight": self.lqr_beta_weight if self.design in ("lqr", *IMPACT_DESIGNS) else None,
                "integral_weight": self.integral_weight if self.design in IMPACT_DESIGNS else None,
                "rho_A": self.rho_open, "rho_Ae": self.rho_closed,
                "K_max": float(max(np.max(np.abs(g.K)) for g in self.gains.values())),
                "F_singular_values": {s.name.lower(): np.linalg.svd(g.F, compute_uv=False).tolist()
                                      for s, g in self.gains.items()}}


def _env_config(env: object) -> EnvConfig:
    """The EnvConfig of an AsymBiped-v0 env, vector env or SB3 adapter (through any wrappers)."""
    seen = env
    for _ in range(32):  # wrappers: gym.Wrapper.env, VectorWrapper.env, SB3 VecEnvWrapper.venv, adapter.native
        config = getattr(seen, "__dict__", {}).get("config")
        if isinstance(config, EnvConfig):
            return config
        inner = None
        for attr in ("native", "venv", "env", "unwrapped"):
            candidate = getattr(seen, attr, None)
            if candidate is not None and candidate is not seen:
                inner = candidate
                break
        if inner is None:
            break
        seen = inner
    raise ValueError(f"from_env needs an AsymBiped-v0 env or vector env, found {type(env).__name__}")


class ZeroAction:
    """The open-loop baseline: beta = 0 at every step."""

    def __init__(self, action_dim: int = N_U) -> None:
        self.action_dim = action_dim

    @classmethod
    def from_env(cls, env: object) -> ZeroAction:
        """The baseline for an AsymBiped-v0 env or vector env (any wrappers)."""
        _env_config(env)
        return cls()

    def beta(self, stance: Stance | int, z_prev: NDArray) -> NDArray[np.float64]:
        return np.zeros(N_U)

    def predict(self, observation: ArrayLike, state: tuple[NDArray, ...] | None = None,
                episode_start: NDArray | None = None, deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        obs = np.asarray(observation)
        shape = (self.action_dim,) if obs.ndim == 1 else (obs.shape[0], self.action_dim)
        return np.zeros(shape, dtype=np.float32), None
