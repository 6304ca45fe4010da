"""Batched walking-step logic shared by AsymBipedEnv and AsymBipedVectorEnv.

The state between two env steps is the pre-impact state ``x^-`` of the phase that just ended
(and its stance), with the post-impact state ``x^+`` that starts the coming step. One env step
is phase v from ``x^+`` with ``beta_v = beta_scale * action`` (``EnvConfig.beta``) to its guard,
the validity checks, then the impact and relabeling at its end: the compiled step computes that
impact once, and it serves both the coming step and the observation's impact rates.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.envs.config import EnvConfig
from asym_biped_env.envs.observation import HISTORY_STEP_SIZE, IMPACT_SIZE, ObservationLayout
from asym_biped_env.hybrid.section import pre_impact_state
from asym_biped_env.hybrid.step import section_coordinates, simulate_steps
from asym_biped_env.identification import impact_rates
from asym_biped_env.model.biped import N_Q, BipedModel, Stance
from asym_biped_env.params import BipedParams

__all__ = ["Walkers", "reward_terms", "validate_actions", "STEP_FIGURES", "FULL_ORDER_FIGURES"]

# The figures of a walking step that the envs report (StepResult's), and those of full order
# alone (the inner loop's torque and tracking error; the zero dynamics tracks exactly).
STEP_FIGURES = ("step_time", "max_friction_ratio", "min_normal_force", "peak_torque", "z", "peak_output_error",
                "peak_output_rate_error")
FULL_ORDER_FIGURES = ("peak_torque", "peak_output_error", "peak_output_rate_error")

_RANDOMISED = ("L1", "L2", "L3", "L4", "L5", "W", "m1", "m2", "m3", "m4", "m5")
# One generator for all the robots reset, or one per robot
_Generators: TypeAlias = "np.random.Generator | list[np.random.Generator] | tuple[np.random.Generator, ...]"


def validate_actions(actions: ArrayLike, shape: tuple[int, ...]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Refuse NaN/inf/wrong shapes; clip to [-1, 1]. Returns (clipped, was_clipped per row)."""
    a = np.asarray(actions, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, found {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, found {a}")
    clipped = np.clip(a, -1.0, 1.0)
    return clipped, np.any(clipped != a, axis=-1)


def reward_terms(config: EnvConfig, dz_scaled: NDArray, beta: NDArray, failed: NDArray) -> dict[str, NDArray]:
    """The reward's terms (n,) each: they sum to the reward."""
    alive = np.where(failed, 0.0, config.alive_bonus)
    deviation = -config.deviation_weight * np.sum(dz_scaled**2, axis=-1)
    effort = -config.beta_weight * np.sum(beta**2, axis=-1)
    fall = np.where(failed, -config.fall_penalty, 0.0)
    return {"reward_alive": alive, "reward_deviation": deviation, "reward_beta": effort, "reward_fall": fall}


class Walkers:
    """n robots between steps (their states in numpy arrays; each step is one compiled kernel
    call per coming stance). Every random draw comes from the rng passed in.

    Each robot's state is in :attr:`ROBOT_STATE`: its pre-impact state, stance, section
    coordinates and history, and its post-impact state ``q_plus``, ``dq_plus`` (the impact at
    ``q_minus``, ``dq_minus``: computed at a reset, else taken from the step that ended there).
    """

    ROBOT_STATE = ("stance_prev", "q_minus", "dq_minus", "z_prev", "history", "q_plus", "dq_plus")

    def __init__(self, config: EnvConfig, n: int) -> None:
        config.check_outputs_along_orbit()
        self.config = config
        self.gait = config.loaded_gait
        self.n = n
        self.options = config.step_options()
        # The simulated robots: the gait's own, or plant_params (a mismatch: the gait and the
        # reference gains stay nominal), of which each episode draws one when there are several;
        # param_noise draws each episode's robot around the drawn one.
        self.plants = [self.gait.model if p == self.gait.params else BipedModel(p) for p in config.plants]
        self.models = [self.plants[0]] * n
        # mode "full": the inner loop's model (Eq. 16), the gait's robot unless controller_params
        self.controller = BipedModel(config.controller)
        self.stance_prev = np.full(n, int(Stance.RIGHT))
        self.q_minus = np.zeros((n, N_Q))
        self.dq_minus = np.zeros((n, N_Q))
        self.q_plus = np.zeros((n, N_Q))
        self.dq_plus = np.zeros((n, N_Q))
        self.z_prev = np.zeros((n, 3))
        self.layout = ObservationLayout.of(config)
        self.scale = np.asarray(config.observation_scale)
        self.z_star = {s: self.gait.z_star(s) for s in (Stance.LEFT, Stance.RIGHT)}
        # The latest step first: the scaled deviation it started from and its action (zeros before
        # the episode's first steps).
        self.history = np.zeros((n, config.history_steps, HISTORY_STEP_SIZE))
        # The gait's own joint rates after the impact at each stance's fixed point (impact_rates).
        self.dq_plus_star: dict[Stance, NDArray] = {}

    def _fixed_point_rates(self, stance: Stance) -> NDArray:
        """dq+ of the gait's robot at the end of ``stance`` on the orbit (z* through its impact)."""
        return impact_rates(self.gait, stance, self.z_star[stance])[0]

    # ---------------------------------------------------------------- reset
    def _draw_model(self, rng: np.random.Generator) -> BipedModel:
        """An episode's robot: one of the plants (drawn when there are several), then param_noise."""
        plant = self.plants[int(rng.integers(len(self.plants)))] if len(self.plants) > 1 else self.plants[0]
        return BipedModel(self._sample_params(plant.params, rng)) if self.config.param_noise > 0 else plant

    def _sample_params(self, p: BipedParams, rng: np.random.Generator) -> BipedParams:
        spread = self.config.param_noise
        values = {f: getattr(p, f) * (1.0 + rng.uniform(-spread, spread)) for f in _RANDOMISED}
        return replace(p, **values)

    def reset(self, idx: ArrayLike, rng: _Generators, perturbation: NDArray | None = None,
              state: tuple[ArrayLike, ArrayLike] | None = None) -> None:
        """Start robots ``idx`` at the end of right support, ``z_2* + perturbation``.

        ``rng``: one Generator for all, or one per robot of ``idx`` (each robot then draws
        exactly what a single env with that generator draws: its parameters, then its
        deviation). ``perturbation`` (3,) or (len(idx), 3) overrides the uniform draw;
        ``state`` = (q, dq) sets an exact pre-impact state of right support.
        """
        idx = np.atleast_1d(idx)
        rngs = list(rng) if isinstance(rng, (list, tuple)) else [rng] * len(idx)
        if len(rngs) != len(idx):
            raise ValueError(f"need one generator per robot ({len(idx)}), found {len(rngs)}")
        noise = np.asarray(self.config.reset_noise)
        devs = np.empty((len(idx), 3))
        for k, (i, g) in enumerate(zip(idx, rngs)):
            self.models[i] = self._draw_model(g)
            if state is None and perturbation is None:
                devs[k] = self._episode_scale(g) * g.uniform(-noise, noise, size=3)
        if state is not None:
            q, dq = (np.asarray(v, dtype=float) for v in state)
            shapes = ((N_Q,), (len(idx), N_Q))
            if q.shape not in shapes or dq.shape not in shapes or not (np.all(np.isfinite(q))
                                                                        and np.all(np.isfinite(dq))):
                raise ValueError(f"options['state'] must be finite (q, dq) of shape (8,) each, found "
                                 f"{q.shape}, {dq.shape}")
            self.q_minus[idx], self.dq_minus[idx] = q, dq
            self.z_prev[idx] = section_coordinates(q, dq)
        else:
            if perturbation is not None:
                dev = np.asarray(perturbation, dtype=float)
                if dev.shape not in ((3,), (len(idx), 3)) or not np.all(np.isfinite(dev)):
                    raise ValueError(f"options['perturbation'] must be 3 finite numbers (q2 rad, dtheta rad/s, "
                                     f"dq2 rad/s), found {perturbation!r}")
                devs = np.broadcast_to(dev, (len(idx), 3))
            z = self.z_star[Stance.RIGHT] + devs
            pos = {int(i): k for k, i in enumerate(idx)}
            for group in self._groups(idx, by_stance=False):
                model = self.models[group[0]]
                rows = [pos[int(i)] for i in group]
                q, dq, _ = pre_impact_state(model, self.gait.phase(Stance.RIGHT), z[rows])
                self.q_minus[group], self.dq_minus[group] = q, dq
            self.z_prev[idx] = z
        self.stance_prev[idx] = int(Stance.RIGHT)
        self.history[idx] = 0.0
        self.q_plus[idx], self.dq_plus[idx] = self._post_impact(idx, Stance.RIGHT)

    def _episode_scale(self, rng: np.random.Generator) -> float:
        """The episode's multiple of reset_noise: 1, or log-uniform in reset_scale_range."""
        if self.config.reset_scale_range is None:
            return 1.0
        low, high = self.config.reset_scale_range
        return float(np.exp(rng.uniform(np.log(low), np.log(high))))

    def _groups(self, idx: ArrayLike, by_stance: bool = True) -> list[NDArray]:
        """Robots that share a phase (the same coming stance), or, for the resets, robots that
        share a model (with param_noise each robot brings its own)."""
        idx = np.asarray(idx)
        if not by_stance:
            return self._by_model(idx)
        return [idx[self.stance_prev[idx] == s] for s in (1, 2) if np.any(self.stance_prev[idx] == s)]

    def _by_model(self, idx: NDArray) -> list[NDArray]:
        """Robots of ``idx`` grouped by the model they simulate, in order of first appearance."""
        by_model: dict[int, list] = {}
        for i in idx:
            by_model.setdefault(id(self.models[i]), []).append(i)
        return [np.array(group) for group in by_model.values()]

    # ---------------------------------------------------------- observation
    def scaled_deviation(self, idx: NDArray | None = None) -> NDArray:
        idx = np.arange(self.n) if idx is None else idx
        z_star = np.where((self.stance_prev[idx] == 1)[:, None], self.z_star[Stance.LEFT], self.z_star[Stance.RIGHT])
        return (self.z_prev[idx] - z_star) / self.scale

    def observation(self) -> NDArray:
        """(n, layout.size) float32: every robot's observation (:class:`ObservationLayout`)."""
        clip = self.config.observation_clip
        layout = self.layout
        obs = np.empty((self.n, layout.size), dtype=np.float32)
        obs[:, layout.deviation] = np.clip(self.scaled_deviation(), -clip, clip)
        next_left = self.stance_prev == 2
        obs[:, layout.stance] = np.stack([next_left, ~next_left], axis=1)
        obs[:, layout.history] = self.history.reshape(self.n, -1)
        if self.config.observe_impact:
            obs[:, layout.impact_rates] = np.clip(self.impact_rates(), -clip, clip)
        return obs

    def impact_rates(self) -> NDArray:
        """(n, 8): each robot's joint rates just after the impact that starts its coming step, minus
        the gait's at the fixed point, over the rate scale (observation_scale[1]). The impact map
        depends on the robot's masses and lengths: these tell robots apart that show the same z.
        The rates are those of the stored post-impact state: no impact is computed again."""
        if not self.dq_plus_star:
            self.dq_plus_star = {s: self._fixed_point_rates(s) for s in (Stance.LEFT, Stance.RIGHT)}
        rates = np.empty((self.n, IMPACT_SIZE))
        for group in self._groups(np.arange(self.n)):
            prev = Stance(int(self.stance_prev[group[0]]))
            rates[group] = self.dq_plus[group] - self.dq_plus_star[prev]
        return rates / self.scale[1]

    def _remember(self, idx: NDArray, beta: NDArray) -> None:
        """Push each stepping robot's (scaled deviation, action) into its history."""
        if self.config.history_steps == 0:
            return
        clip = self.config.observation_clip
        self.history[idx, 1:] = self.history[idx, :-1]
        self.history[idx, 0, :3] = np.clip(self.scaled_deviation(idx), -clip, clip)
        self.history[idx, 0, 3:] = np.clip(self.config.action(beta), -clip, clip)

    # ----------------------------------------------------------------- step
    def step(self, beta: NDArray, idx: ArrayLike | None = None) -> dict[str, Any]:
        """One walking step of robots ``idx`` (default all) with beta (len(idx), 6)."""
        idx = np.arange(self.n) if idx is None else np.asarray(idx)
        n = len(idx)
        self._remember(idx, beta)
        out: dict[str, Any] = {key: np.zeros(n) for key in STEP_FIGURES}
        out.update(failure=[None] * n, stance=np.zeros(n, dtype=int), z=np.full((n, 3), np.nan))
        pos = {int(i): k for k, i in enumerate(idx)}
        for group in self._groups(idx):
            prev = Stance(int(self.stance_prev[group[0]]))
            stance = prev.other
            group_models = [self.models[i] for i in group]  # the plants: nominal, a mismatch, or per robot
            models = group_models[0] if all(m is group_models[0] for m in group_models) else group_models
            rows = np.array([pos[int(i)] for i in group])
            # One kernel call for the group: every robot has its own adaptive step size.
            r = simulate_steps(models, self.gait.phase(stance), self.q_plus[group], self.dq_plus[group], beta[rows],
                               self.config.mode, self.options, controller=self.controller)
            if r.trajectory is not None:  # StepOptions.record (one robot): the step's samples
                out["trajectory"] = r.trajectory
            for k, j in enumerate(rows):
                out["failure"][j] = r.failure[k]
            for key in STEP_FIGURES:
                out[key][rows] = getattr(r, key)
            out["stance"][rows] = int(stance)
            ok = np.array([f is None for f in r.failure])
            done = group[ok]  # a failed step is not applied: those robots keep their last state
            self.q_minus[done], self.dq_minus[done] = r.q_minus[ok], r.dq_minus[ok]
            self.z_prev[done] = r.z[ok]
            self.stance_prev[done] = int(stance)
            if done.size:  # the impact at the new pre-impact state, computed by the step kernel
                assert r.impact is not None  # a valid step ends in a valid impact
                self.q_plus[done], self.dq_plus[done] = r.impact.q_plus[ok], r.impact.dq_plus[ok]
        return out

    def _post_impact(self, group: NDArray, prev: Stance) -> tuple[NDArray, NDArray]:
        """Impact and relabeling of the robots' pre-impact states: one batched call per model
        (at a reset; a step takes the impact its kernel computed)."""
        q_plus, dq_plus = np.empty((len(group), N_Q)), np.empty((len(group), N_Q))
        row = {int(i): k for k, i in enumerate(group)}
        for same in self._by_model(group):
            imp = self.models[same[0]].impact(self.q_minus[same], self.dq_minus[same], prev)
            rows = [row[int(i)] for i in same]
            q_plus[rows], dq_plus[rows] = imp.q_plus, imp.dq_plus
        return q_plus, dq_plus
