"""AsymBiped-v0: one env step is one walking step of the asymmetric 3-D biped."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.envs.config import EnvConfig
from asym_biped_env.envs.core import FULL_ORDER_FIGURES, Walkers, reward_terms, validate_actions
from asym_biped_env.envs.observation import ObservationLayout
from asym_biped_env.envs.rendering import Pose, WalkTrack, render_frame
from asym_biped_env.model.biped import N_U, Stance

__all__ = ["AsymBipedEnv"]


class AsymBipedEnv(gym.Env):
    """
    ## Description

    The underactuated 3-D five-link biped with asymmetric legs of "A Novel Hybrid Control
    Strategy for an Underactuated 3-D Biped with Asymmetric Structure", walking on a shipped
    period-2 gait under its heuristic motion controller (the inner loop). The agent is the
    paper's *event-based* controller: once per walking step, at the impact, it chooses the
    6-D parameter ``beta_v`` that shifts the virtual constraints of the coming step (Eq. 23-24).
    One ``step`` integrates a whole walking step, to the next impact. The dynamics are the
    package's own: the walking step is one numba-compiled kernel (no physics engine), compiled
    once on first use and cached on disk.

    ## Action Space

    ``Box(-1, 1, (6,), float32)``; ``beta_v = beta_scale * action`` (rad, ``config.beta(action)``),
    one entry per actuated joint q3..q8. Out-of-range actions are clipped (``info["action_clipped"]``); NaN, inf or a
    wrong shape raise ``ValueError``.

    The default ``beta_scale`` = 0.3 rad is the range the reference policy needs, measured on
    the default gait by ``experiments/exploration.py`` (200 episodes per scale). In the
    first step from 5x the paper's perturbation, the reference's |beta| reaches its bound of
    0.3 rad on q3..q7 (90th percentile 0.30) and 0.19 rad on q8. From 1x, its 99th percentile
    over all steps is 0.02-0.07 rad. The joints differ by at most 1.5x, so one scale serves them
    all. The gait tolerates far less random beta than that range: uniform noise of +-0.01 rad
    on every joint on top of the reference keeps 97 % of the walks from the paper's box, but
    +-0.03 rad keeps 29 % and +-0.1 rad none. So the policies' initial standard deviation
    (``log_std_init`` in ``training/hyperparams``) comes from a search, not from this range.

    ## Observation Space

    ``Box(-clip, clip, (5,), float32)``, ``clip = observation_clip`` (default 10), longer with
    ``history_steps`` or ``observe_impact`` (below):

    | index | observation | unit (before scaling) | scale (default) |
    |---|---|---|---|
    | 0 | ``q2 - q2*``: stance-shin roll at the last impact, minus the fixed point | rad | 0.05 |
    | 1 | ``dtheta - dtheta*``: rate of theta = -q1 - q3/2 at the last impact | rad/s | 0.25 |
    | 2 | ``dq2 - dq2*``: roll rate at the last impact | rad/s | 0.25 |
    | 3 | 1 if the coming step is in left support | - | - |
    | 4 | 1 if the coming step is in right support | - | - |

    Entries 0-2 are the section deviation ``z_{v-1} - z*_{v-1}`` of the step that just ended,
    divided by ``observation_scale`` and clipped. The reference policy needs nothing else.

    ``history_steps=k`` (0..10, default 0) appends 9 entries for each of the k steps before,
    the latest first: the scaled deviation that the step started from (3) and its action (6);
    zeros before the episode's first steps. The shape is then ``(5 + 9 k,)``. A memoryless
    policy cannot tell apart robots that show it the same deviation (a ``plant_params`` list);
    the earlier steps show how the robot answered its actions.

    ``observe_impact=True`` (default False) appends 8 more entries, last: the joint rates
    ``dq+`` just after the impact that starts the coming step, minus the gait's own at the fixed
    point of that stance, divided by ``observation_scale[1]`` and clipped. A robot measures them
    at the same event at which it chooses beta. The impact map depends on the robot's masses
    and lengths, so they differ between robots that show the same ``z``: at an episode's start,
    before any history, they are the only entries that do. The reference policy ignores them.

    ``env.unwrapped.observation_layout`` (an ``ObservationLayout``) gives each part's slice:
    ``deviation``, ``stance``, ``history`` (with ``earlier_deviation(k)``, ``earlier_action(k)``)
    and ``impact_rates`` (empty without ``observe_impact``); ``layout.size`` is the shape.

    ## Rewards

    ``reward = reward_alive + reward_deviation + reward_beta + reward_fall`` with
    ``reward_alive = alive_bonus`` (0 on a failed step), ``reward_deviation =
    -deviation_weight * ||(z - z*) / observation_scale||^2`` of the step just taken,
    ``reward_beta = -beta_weight * ||beta||^2`` (rad^2), ``reward_fall = -fall_penalty`` on a
    failed step. The ``info["reward_*"]`` terms sum to the reward.

    ## Starting State

    The end of right support at ``z_2* + U(-reset_noise, reset_noise)``, by default the
    paper's perturbation (±0.01 rad on q2, ±0.05 rad/s on dtheta and dq2). ``reset(options=
    {"perturbation": (q2, dtheta, dq2) deviation})`` sets an exact deviation; ``options={"state": (q,
    dq)}`` an exact pre-impact state of right support. Randomness comes from ``np_random``.

    ``reset_scale_range=(low, high)`` draws each episode's multiple of ``reset_noise``
    log-uniformly from ``[low, high]`` (for example (0.1, 10)), then the deviation within it;
    the default None keeps the multiple at 1.

    ## The simulated robot

    ``plant_params`` (a ``BipedParams``, or a dict of the fields that differ, such as
    ``{"m3": 4.8}`` or on the command line ``--env-kwargs "plant_params={'m3': 4.8}"``) is the
    robot that is simulated, when it differs from the one the gait was designed for: a model
    mismatch. A list of robots (``[{"m3": 4.4}, {"m3": 6.6}, {}]``; ``{}`` is the gait's own)
    trains against several: each episode draws one, uniformly. The gait, its constraints and the
    reference gains stay nominal. ``param_noise`` (a relative spread, < 0.5) draws each
    episode's robot around it (or around the gait's robot): each link length, the hip width
    and each mass, uniform within ±spread.

    In ``mode="full"`` the inner loop (Eq. 16) computes its torques from the controller's own
    model: the gait's robot, or ``controller_params`` (as plant_params), whatever the plant is;
    the plant integrates its own dynamics. Under a mismatch the outputs then stay off zero:
    ``info["peak_output_error"]`` and ``info["peak_output_rate_error"]`` give the step's largest
    |y| and |dy/dt| (rad, rad/s). ``epsilon``, ``kp`` and ``kd`` set the gains of Eq. 16 (None:
    0.02 s, 1, 2) and ``torque_limit`` (N m) fails a step whose torque exceeds it.

    ## Episode End

    ``terminated`` when a step fails (``info["failure"]``: fall, slip, negative normal force,
    scuffing, theta reversal, missed impact, singular decoupling matrix, torque limit, invalid
    impact, solver failure). The observation of a failed step is the last valid one (the step
    is not applied), and ``info["z"]`` is absent when the step failed before its impact
    (the vector env has NaN there). ``truncated`` only by the registered TimeLimit (50
    steps, 25 cycles); the env itself never truncates. Step again only after ``reset``.

    ## Rendering

    ``render_mode="rgb_array"``: ``render()`` draws the robot at its last impact (or reset) in a
    side, a front and an oblique 3-D view. ``render_mode="rgb_array_list"``: each step is
    sampled at ``render_fps`` (30) from the integrator's dense output, without changing the
    integration, and ``render()`` returns every frame since its last call: the walk at real
    time. Each impact carries the drawing to the new stance foot. ``asym-biped animate --out
    walk.gif`` writes such a walk. Both modes need matplotlib.

    ## Arguments

    ``gym.make("AsymBiped-v0", mode="hzd"|"full", params=BipedParams(...), gait=path or Gait,
    beta_scale=0.3, reset_noise=(0.01, 0.05, 0.05), outputs="heuristic"|"paper"|"actuated"|
    (left names, right names), param_noise=0.0, plant_params=None, reset_scale_range=None,
    friction_coefficient=0.6, torque_limit=None, controller_params=None, epsilon=None, kp=None, kd=None,
    alive_bonus=1.0, deviation_weight=0.1, beta_weight=0.1, fall_penalty=10.0,
    observation_scale=(0.05, 0.25, 0.25), observation_clip=10.0, history_steps=0, observe_impact=False,
    dt=None, render_mode=None)``.

    ## Version History

    * v0: initial version.
    """

    # gymnasium's Env declares metadata an attribute (dict[str, Any]) that instances may rebind, not a ClassVar
    metadata = {"render_modes": ["rgb_array", "rgb_array_list"], "render_fps": 30}  # noqa: RUF012

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"found {render_mode!r}")
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.render_mode = render_mode
        self._walkers = Walkers(self.config, 1)
        if render_mode == "rgb_array_list":  # sample each step for the frames (the integration is unchanged)
            self._walkers.options = replace(self._walkers.options, record=True,
                                            record_dt=1.0 / self.metadata["render_fps"])
        self._track = WalkTrack()
        clip = self.config.observation_clip
        self.observation_space = spaces.Box(-clip, clip, (self.observation_layout.size,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (N_U,), np.float32)
        self._needs_reset = True

    @property
    def gait(self) -> Gait:
        return self.config.loaded_gait

    @property
    def observation_layout(self) -> ObservationLayout:
        """Where each part of an observation lies (deviation, stance, history, impact rates)."""
        return self._walkers.layout

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(set(options) - {"perturbation", "state"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; expected 'perturbation' or 'state'")
        self._walkers.reset([0], self.np_random, options.get("perturbation"), options.get("state"))
        self._needs_reset = False
        self._pose = self._track.reset(self._walkers.q_minus[0], Stance(int(self._walkers.stance_prev[0])))
        return self._walkers.observation()[0].copy(), self._info_reset()

    def _info_reset(self) -> dict[str, Any]:
        w = self._walkers
        return {"z": w.z_prev[0].copy(), "stance": int(w.stance_prev[0])}

    def step(self, action: ArrayLike) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        clipped, was_clipped = validate_actions(action, (N_U,))
        beta = self.config.beta(clipped)
        w = self._walkers
        res = w.step(beta[None])
        failure = res["failure"][0]
        failed = failure is not None
        dz = w.scaled_deviation()  # unchanged on failure: the last valid state
        terms = reward_terms(self.config, dz, beta[None], np.array([failed]))
        reward = float(sum(t[0] for t in terms.values()))
        info = {key: float(t[0]) for key, t in terms.items()}
        info.update(step_time=float(res["step_time"][0]), stance=int(res["stance"][0]),
                    max_friction_ratio=float(res["max_friction_ratio"][0]),
                    min_normal_force=float(res["min_normal_force"][0]), beta=beta.copy(),
                    action_clipped=bool(was_clipped), failure=failure)
        z = res["z"][0]
        if np.all(np.isfinite(z)):  # a step that failed before its impact has no z
            info["z"] = z.copy()
        if self.config.mode == "full":
            info.update({key: float(res[key][0]) for key in FULL_ORDER_FIGURES})
        if failed:
            self._needs_reset = True
        if self.render_mode is not None:
            self._track_step(res, failed)
        return w.observation()[0].copy(), reward, bool(failed), False, info

    def _track_step(self, res: dict[str, Any], failed: bool) -> None:
        """The step's samples for render(); the current pose is the new pre-impact state."""
        stance = Stance(int(res["stance"][0]))
        w = self._walkers
        samples = res["trajectory"]["q"] if "trajectory" in res else np.empty((0, 8))
        origin = self._track.origin.copy()
        self._track.add_step(w.models[0], samples, stance, None if failed else w.q_minus[0])
        if not failed:
            self._pose = Pose(w.q_minus[0].copy(), stance, origin)

    # gymnasium's Env.render returns list[RenderFrame], a list of any frame type (lists are invariant)
    def render(self) -> NDArray[np.uint8] | list[NDArray[np.uint8]] | None:  # type: ignore[override]
        """``"rgb_array"``: the robot at its last impact (or reset), in the side, front and oblique
        views. ``"rgb_array_list"``: every frame since the last call, sampled at ``render_fps``
        inside the steps (real time), and the reset pose first after a reset."""
        if self.render_mode is None:
            return None
        if not hasattr(self, "_pose"):
            raise RuntimeError("call reset() before render()")
        model = self._walkers.models[0]
        if self.render_mode == "rgb_array":
            return render_frame(model, self._pose)
        return [render_frame(model, pose) for pose in self._track.take()]
