"""Policies for the evaluation: the reference controller, SB3 agents and the shipped ones.

:class:`AgentPolicy` adapts an SB3 model to an evaluation env: its part of the observation
(:class:`~asym_biped_env.envs.observation.ObservationLayout`), its training's units, its
VecNormalize statistics and, for a residual agent, the reference it corrects.
:func:`load_agent` loads one from a run directory or a shipped agent (:data:`SHIPPED`).

Nothing here imports stable-baselines3 at module level: it is imported when an agent is loaded.
"""

from __future__ import annotations

import pathlib
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from asym_biped_env.envs.config import EnvConfig, action_of_beta, beta_of_action
from asym_biped_env.envs.observation import ObservationLayout

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

    from asym_biped_env.constraints.gait import Gait
    from controllers import EventBasedController

__all__ = ["SHIPPED", "REFERENCE_DESIGN", "AgentPolicy", "ReferencePolicy", "load_agent", "pretrained_names",
           "pretrained_dir", "reference_policy", "cached_reference", "reads_impact"]

# The shipped agents (training/agents/<name>, ``pretrained:NAME``), each the best seed of its method
# (experiments/rl_pipeline.py): PPO, SAC, residual PPO, and the one student that walks the gait's robot
# and the lighter mismatches (the other mismatch methods walk one or the other).
SHIPPED = ("ppo", "sac", "residual-ppo", "sac-mismatch-h2-impact-distilled")


# ------------------------------------------------------------------ the reference
# The evaluation's reference: the event-based design that identifies its robot at the first impact
# (issue 24: it walks the small model errors the LQR does not, and the paper's box as the LQR does).
# ``reference:lqr`` evaluates the LQR, the reference until 2026-12-20 (and a residual agent's base).
REFERENCE_DESIGN = "identified"


def reference_policy(gait: Gait, config: EnvConfig, design: str = REFERENCE_DESIGN) -> EventBasedController:
    """The event-based controller of design ``design`` (default :data:`REFERENCE_DESIGN`) for a
    gait, in the env's action units."""
    from controllers import EventBasedController

    return EventBasedController(gait, design=design, beta_scale=config.beta_scale,
                                observation_scale=config.observation_scale, options=config.step_options())


_REFERENCES: dict = {}


def cached_reference(config: EnvConfig, design: str = REFERENCE_DESIGN) -> EventBasedController:
    """The reference controller of a (nominal, hzd) env config, designed once per process."""
    gait = config.loaded_gait
    # a gait by its own content: a file rewritten since, or a gait built or changed in memory
    # (which may carry another's source), is another gait
    key = (_gait_fingerprint(gait), repr(gait.selection), repr(config.step_options()), config.beta_scale,
           config.observation_scale, design)
    if key not in _REFERENCES:
        _REFERENCES[key] = reference_policy(gait, config, design)
    return _REFERENCES[key]


def _gait_fingerprint(gait: Gait) -> bytes:
    """The orbit and constraints of a gait as bytes: its pre-impact states and each phase's Bezier
    coefficients, theta range, output gains N and roll profile q2*(theta), and its robot."""
    parts = [np.asarray(gait.q_minus[s]).tobytes() + np.asarray(gait.dq_minus[s]).tobytes()
             for s in sorted(gait.q_minus)]
    for stance in sorted(gait.phases):
        ph = gait.phases[stance]
        parts.append(np.asarray(ph.alpha).tobytes() + np.asarray([ph.theta_ini, ph.theta_f]).tobytes()
                     + np.asarray(ph.outputs.N).tobytes()
                     + (b"" if ph.roll is None else ph.roll.theta.tobytes() + ph.roll.q2.tobytes()))
    return b"".join(parts) + repr(gait.params).encode()


def reads_impact(design: str) -> bool:
    """Whether the event-based design ``design`` reads the impact's joint rates (its env needs
    ``observe_impact=True``)."""
    from controllers.event_based import IMPACT_DESIGNS

    return design in IMPACT_DESIGNS


class ReferencePolicy:
    """An event-based design as a method of the evaluation (``reference:DESIGN``): designed for
    each condition's env (its gait, outputs, units and step options) on the gait's robot, like
    the reference; ``reference:identified`` observes the impact's joint rates."""

    def __init__(self, design: str) -> None:
        from controllers.event_based import DESIGNS

        if design not in DESIGNS:
            raise ValueError(f"reference:DESIGN needs one of {DESIGNS}, found {design!r}")
        self.design = design
        self.method = self.path = f"reference-{design}"
        self.algo = ""
        self.history_steps = 0
        self.observe_impact = reads_impact(design)
        self._controller: EventBasedController | None = None

    def bind(self, config: EnvConfig) -> ReferencePolicy:
        self._controller = cached_reference(config, self.design).bind(config)
        return self

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray, Any]:
        if self._controller is None:
            raise ValueError("bind(config) the policy to its evaluation env first")
        return self._controller.predict(observation, state, episode_start, deterministic)

    def summary(self) -> dict:
        return {} if self._controller is None else self._controller.summary()


# --------------------------------------------------------------------- an agent
class AgentPolicy:
    """An SB3 model as a policy on the evaluation env's observation and action units.

    If the agent was trained with another ``observation_scale`` or ``beta_scale`` (read from
    the run's ``config.yml``), observations and actions are converted, so beta means the
    same in radians. VecNormalize statistics are applied when the run saved them. A residual
    agent (``residual_scale`` in its run) acts as beta = beta_ref(z) + residual_scale * action,
    with the reference designed for the evaluation env. An agent that trained with
    ``history_steps`` reads its own part of an observation that may hold more earlier steps; one
    that trained with ``observe_impact`` also reads the impact's joint rates, which the
    evaluation env must then observe.
    """

    def __init__(self, model: Any, obs_rms: Any = None, train_env_kwargs: dict | None = None, path: str = "",
                 algo: str = "", residual_scale: float | None = None, started_from: str | None = None,
                 distilled_from: dict | None = None):
        self.model = model
        self.residual_scale = None if residual_scale is None else float(residual_scale)  # rad per action unit
        self.vecnormalize = obs_rms
        self.train_env_kwargs = dict(train_env_kwargs or {})
        self.started_from = started_from  # the model it was tuned from, if any
        self.distilled_from = distilled_from  # its teachers (robot -> agent), if it was distilled (training.distill)
        self.path = path
        self.algo = algo
        self._eval_scale: np.ndarray | None = None
        self._eval_beta: float | None = None
        self._train_beta: float | None = None
        self._eval_clip = 0.0
        self._eval_layout: ObservationLayout | None = None  # the evaluation env's observations (bind)
        self._reference: EventBasedController | None = None

    @property
    def history_steps(self) -> int:
        """The earlier steps its observations held in training (the env's ``history_steps``)."""
        return int(self.train_env_kwargs.get("history_steps", 0))

    @property
    def observe_impact(self) -> bool:
        """Whether its observations held the impact's joint rates in training (``observe_impact``)."""
        return bool(self.train_env_kwargs.get("observe_impact", False))

    @property
    def layout(self) -> ObservationLayout:
        """Its observations' layout in training."""
        return ObservationLayout(self.history_steps, self.observe_impact)

    @property
    def method(self) -> str:
        """The method's name: the algorithm, ``residual-<algo>`` for a residual agent, and a
        ``-mismatch`` suffix when it trained against other robots than the gait's (plant_params
        or param_noise), ``-h<k>`` when its observations held k earlier steps, ``-impact`` when they
        held the impact's joint rates, ``-distilled``
        when it learnt from teachers (:mod:`training.distill`), and ``-tuned`` when its training
        started from another run's model."""
        name = self.algo or "agent"
        name = f"residual-{name}" if self.residual_scale is not None else name
        kwargs = self.train_env_kwargs
        name = f"{name}-mismatch" if kwargs.get("plant_params") is not None or kwargs.get("param_noise") else name
        name = f"{name}-h{self.history_steps}" if self.history_steps else name
        name = f"{name}-impact" if self.observe_impact else name
        name = f"{name}-distilled" if self.distilled_from else name
        return f"{name}-tuned" if self.started_from else name

    def bind(self, config: EnvConfig) -> AgentPolicy:
        """Set the evaluation env's units (an EnvConfig), and a residual agent's reference."""
        self._eval_scale = np.asarray(config.observation_scale, float)
        self._eval_beta = float(config.beta_scale)
        self._train_beta = float(self.train_env_kwargs.get("beta_scale", self._eval_beta))
        self._eval_clip = float(config.observation_clip)
        self._eval_layout = ObservationLayout.of(config)
        if self.residual_scale is not None:
            self._reference = cached_reference(config, "lqr")  # the design it was trained on
        return self

    def _own_observation(self, observation: Any) -> NDArray:
        """Its part of an evaluation env's observation, which may hold more earlier steps (for
        another agent): its own history and, if it trained with them, the impact's joint rates."""
        source = self._eval_layout
        if self.observe_impact and (source is None or not source.observe_impact):
            raise ValueError(f"{self.path or 'this agent'} trained with observe_impact=True: it needs an env "
                             f"with observe_impact=True, bound with bind(env config)")
        if source is None:  # not bound: the observation starts with its own entries
            source = ObservationLayout(self.history_steps)
        return np.asarray(self.layout.extract(observation, source), dtype=np.float32)

    def _in_training_units(self, obs: NDArray) -> None:
        """Convert its observation, in place, from the evaluation env's units to its training's."""
        if self._eval_scale is None or self._eval_beta is None or self._train_beta is None:
            return
        train_scale = np.broadcast_to(np.asarray(self.train_env_kwargs.get("observation_scale", self._eval_scale),
                                                 float), (3,))
        clip = float(self.train_env_kwargs.get("observation_clip", self._eval_clip))
        layout = self.layout
        for part in layout.deviations():  # the current deviation, then each earlier step's
            obs[..., part] = np.clip(obs[..., part] * self._eval_scale / train_scale, -clip, clip)
        for k in range(layout.history_steps):  # and each earlier step's action, in the training's beta units
            obs[..., layout.earlier_action(k)] *= self._eval_beta / self._train_beta
        if self.observe_impact:  # the impact's joint rates, in the training's rate unit
            rates = layout.impact_rates
            obs[..., rates] = np.clip(obs[..., rates] * self._eval_scale[1] / train_scale[1], -clip, clip)

    def _env_actions(self, actions: NDArray, observation: Any) -> NDArray:
        """Its actions in the evaluation env's units (a residual agent's added to the reference's)."""
        if self.residual_scale is not None:
            if self._reference is None or self._eval_beta is None:
                raise RuntimeError("a residual agent needs bind(env config) first: its reference is designed there")
            return self._reference.predict(observation)[0] + action_of_beta(actions * self.residual_scale,
                                                                             self._eval_beta)
        if self._eval_beta is not None and self._train_beta is not None:
            return action_of_beta(beta_of_action(actions, self._train_beta), self._eval_beta)
        return actions

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray, Any]:
        obs = self._own_observation(observation)
        self._in_training_units(obs)
        if self.vecnormalize is not None:
            obs = self.vecnormalize.normalize_obs(obs)
        actions, state = self.model.predict(obs, state=state, episode_start=episode_start,
                                            deterministic=deterministic)
        actions = self._env_actions(np.asarray(actions, dtype=np.float64), observation)
        return np.clip(actions, -1.0, 1.0).astype(np.float32), state


# -------------------------------------------------------------------- loading
def _read_run_config(directory: pathlib.Path) -> dict:
    cfg = directory / "config.yml"
    if not cfg.exists():
        return {}
    try:
        import yaml
    except ImportError:
        return {}
    return yaml.safe_load(cfg.read_text()) or {}


def _agents_dir() -> pathlib.Path:
    import importlib.resources

    return pathlib.Path(str(importlib.resources.files("training") / "agents"))


def pretrained_names() -> list[str]:
    """The shipped agents (``training/agents/<name>`` with a model), by name."""
    agents = _agents_dir()
    return sorted(d.name for d in agents.iterdir() if (d / "model.zip").exists()) if agents.is_dir() else []


def pretrained_dir(name: str) -> pathlib.Path:
    """The directory of a shipped agent (``training/agents/<name>``: model, config, selection)."""
    shipped = pretrained_names()
    if name not in shipped:
        raise ValueError(f"no pretrained agent {name!r}; the shipped ones are {shipped}")
    return _agents_dir() / name


def _model_path(path: str | pathlib.Path, algo: str | None) -> tuple[pathlib.Path, str | None]:
    """The model file of ``[algo:]PATH`` or ``pretrained:NAME``, and the algorithm it names."""
    text = str(path)
    if text.startswith("pretrained:"):
        text = str(pretrained_dir(text.split(":", 1)[1]))
    if algo is None and ":" in text and text.split(":", 1)[0].lower() in ("ppo", "sac", "td3", "a2c"):
        algo, text = text.split(":", 1)
    p = pathlib.Path(text)
    if p.is_dir():
        p = p / "model.zip"
    if not p.exists():
        raise FileNotFoundError(f"no SB3 model at {p}")
    return p, algo


def _load_vecnormalize(p: pathlib.Path, run_dir: pathlib.Path) -> Any:
    """The VecNormalize statistics saved next to a model, or None."""
    for cand in (p.with_name(p.stem + "_vecnormalize.pkl"), p.parent / "vecnormalize.pkl",
                 run_dir / "vecnormalize.pkl"):
        if cand.exists():
            import pickle

            with open(cand, "rb") as fh:
                return pickle.load(fh)  # a VecNormalize without its venv: normalize_obs works
    return None


def load_agent(path: str | pathlib.Path, algo: str | None = None) -> AgentPolicy | ReferencePolicy:
    """Load an SB3 agent: a ``model.zip`` (or a run directory holding one), ``[algo:]PATH``, or
    ``pretrained:NAME`` for a shipped agent (:func:`pretrained_names`); or ``reference:DESIGN``,
    an event-based design (:class:`ReferencePolicy`).

    The algorithm comes from ``algo``, a ``ppo:`` prefix, the run's ``config.yml``, or else
    each of PPO, SAC, TD3, A2C is tried. ``vecnormalize.pkl`` next to the model is applied.
    """
    if str(path).startswith("reference:"):
        return ReferencePolicy(str(path).split(":", 1)[1])
    try:
        import stable_baselines3 as sb3
    except ImportError as exc:
        raise ImportError('evaluating an SB3 agent needs stable-baselines3: install it with '
                          '`pip install "asym-biped[train]"`') from exc

    p, algo = _model_path(path, algo)
    run_dir = p.parent if p.parent.name != "checkpoints" else p.parent.parent
    run_cfg = _read_run_config(run_dir)
    algo = (algo or run_cfg.get("algo") or "").lower() or None
    classes: dict[str, type[BaseAlgorithm]] = {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3, "a2c": sb3.A2C}
    tried = [algo] if algo else list(classes)
    model, errors = None, []
    for name in tried:
        if name not in classes:
            raise ValueError(f"unknown algorithm {name!r}; expected one of {sorted(classes)}")
        try:
            model = classes[name].load(str(p), device="cpu")
            algo = name
            break
        except Exception as exc:  # noqa: BLE001 - try the next algorithm
            errors.append(f"{name}: {exc}")
    if model is None:
        raise ValueError(f"could not load {p} as any of {tried}: {errors}")
    return AgentPolicy(model, _load_vecnormalize(p, run_dir), run_cfg.get("env_kwargs") or {}, str(p), algo or "",
                       run_cfg.get("residual_scale"), run_cfg.get("started_from"), run_cfg.get("distilled_from"))
