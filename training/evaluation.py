"""Evaluation of step-level policies on AsymBiped-v0: the reference, beta = 0 and SB3 agents.

Every method of a condition is run on the **same seeds** (episode ``i`` of a condition is the
native vector env's robot ``i``, reset with seed ``seed + i``), batched in numpy through
:class:`~asym_biped_env.envs.vector.AsymBipedVectorEnv`. Robots that fall are removed from the
batch, so a fall costs no further simulation.

Metrics of one method on one condition (``episodes`` seeded episodes of ``max_steps`` = 50
walking steps, the registered time limit):

* ``success_rate``: fraction of episodes that take all ``max_steps`` steps without a failure,
  and ``success_interval``: its 95 % Wilson interval;
* ``convergence_rate``: fraction of episodes that succeed *and* end with a scaled section
  deviation ``||(z - z*) / observation_scale||_2`` below :data:`CONVERGENCE_THRESHOLD`
  (0.05: about 2.5 mrad on q2 and 12.5 mrad/s on the rates with the default scale; the
  paper's perturbation is up to 0.35 in these units);
* ``contraction_per_cycle``: median over the successful episodes of
  ``(|dz_end| / |dz_0|)^(1 / cycles)``, measured until the deviation first falls below
  :data:`CONTRACTION_FLOOR` (integration accuracy stops the decay there);
* ``mean_abs_beta``: rad, mean of ``|beta|`` over every component of every step taken;
* ``mean_steps``: mean number of successful steps (the steps before a fall);
* ``failures``: counts of ``StepResult.failure`` reasons.

Conditions: the paper's perturbation (``x1``), the basin sweep (:data:`BASIN_SCALES` times the
paper's box), model mismatch (torso mass +-20 %, leg lengths +-5 %, left and right legs
swapped; the gait and the reference gains stay those of the nominal model), a lower friction
coefficient (:data:`LOW_FRICTION`), the full-order mode, each for the heuristic and the
actuated output sets.

Aggregates over the conditions (IQM and mean with stratified-bootstrap intervals, rliable) come
from :mod:`training.statistics` when the ``stats`` extra is installed.

Suites: ``"paper"`` (the default of ``asym-biped evaluate``: x1, heuristic outputs),
``"quick"`` (the basin sweep, heuristic outputs) and ``"full"`` (everything).

Nothing here imports stable-baselines3 or matplotlib at module level: they are imported when
an agent is loaded or a plot is written.
"""

from __future__ import annotations

import ast
import collections
import json
import pathlib
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from asym_biped_env.envs.observation import HISTORY_STEP_SIZE as HISTORY_DIM
from asym_biped_env.envs.observation import ObservationLayout
from asym_biped_env.published import PAPER_PERTURBATION, PAPER_WALK_STEPS
from training.statistics import aggregate, wilson_interval

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

__all__ = ["CONVERGENCE_THRESHOLD", "CONTRACTION_FLOOR", "SUITES", "BASIN_SCALES", "MISMATCHES", "LOW_FRICTION",
           "Condition", "method_groups", "pretrained_names", "pretrained_dir",
           "suite_conditions", "run_condition", "run_policy", "WalkerBatch", "run_suite", "load_agent", "AgentPolicy",
           "reference_policy",
           "format_table", "write_results", "parse_env_kwargs", "evaluate_main"]

CONVERGENCE_THRESHOLD = 0.05  # scaled deviation norm, see the module docstring
CONTRACTION_FLOOR = 1e-3  # scaled deviation norm below which the per-cycle contraction is not measured
BASIN_SCALES = (0.1, 0.3, 1, 2, 3, 5, 10, 20)  # x the paper perturbation box (3: the aim of the robust gait)
SUITES = ("paper", "quick", "full")
OUTPUT_SETS = ("heuristic", "actuated")
# name -> the mismatched robot, a function of the gait's BipedParams
MISMATCHES = {
    "torso_mass+20%": lambda p: replace(p, m3=1.2 * p.m3),
    "torso_mass-20%": lambda p: replace(p, m3=0.8 * p.m3),
    "leg_lengths+5%": lambda p: replace(p, L1=1.05 * p.L1, L2=1.05 * p.L2, L4=1.05 * p.L4, L5=1.05 * p.L5),
    "leg_lengths-5%": lambda p: replace(p, L1=0.95 * p.L1, L2=0.95 * p.L2, L4=0.95 * p.L4, L5=0.95 * p.L5),
    "swapped_asymmetry": lambda p: p.mirrored(),
}
# The lower friction coefficient of the "friction" condition. The default gait's friction ratio
# peaks at 0.347; at 1x the reference walks 97 % of 100 episodes at mu = 0.45, 73 % at 0.4
# (the others slip) and 6 % at 0.35.
LOW_FRICTION = 0.4


# ------------------------------------------------------------------ conditions
@dataclass(frozen=True)
class Condition:
    """One evaluation setting: output set, perturbation scale, plant mismatch, mode."""

    group: str  # "paper", "basin", "mismatch", "friction" or "full_order"
    outputs: str = "heuristic"
    scale: float = 1.0
    mismatch: str | None = None
    mode: str = "hzd"
    friction: float | None = None  # None: the env's friction coefficient

    @property
    def name(self) -> str:
        parts = [self.outputs, f"x{self.scale:g}"]
        if self.mismatch:
            parts.append(self.mismatch)
        if self.friction is not None:
            parts.append(f"mu{self.friction:g}")
        if self.mode != "hzd":
            parts.append(self.mode)
        return "/".join(parts)


def suite_conditions(suite: str = "paper", scales=BASIN_SCALES, output_sets=OUTPUT_SETS,
                     mismatches=tuple(MISMATCHES)) -> list[Condition]:
    """The conditions of a suite (``scales``, ``output_sets``, ``mismatches`` trim the full one)."""
    if suite not in SUITES:
        raise ValueError(f"suite must be one of {SUITES}, found {suite!r}")
    if suite == "paper":
        return [Condition("paper")]
    if suite == "quick":
        return [Condition("paper" if s == 1 else "basin", "heuristic", float(s)) for s in scales]
    out = []
    for outputs in output_sets:
        out += [Condition("paper" if s == 1 else "basin", outputs, float(s)) for s in scales]
        out += [Condition("mismatch", outputs, 1.0, m) for m in mismatches]
        out.append(Condition("friction", outputs, 1.0, friction=LOW_FRICTION))
        out.append(Condition("full_order", outputs, 1.0, None, "full"))
    return out


# -------------------------------------------------------------------- policies
def reference_policy(gait, config):
    """The event-based controller (its default design, the periodic LQR) for a gait, in the env's
    action units."""
    from controllers import EventBasedController

    return EventBasedController(gait, beta_scale=config.beta_scale, observation_scale=config.observation_scale,
                                options=config.step_options())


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

    def __init__(self, model, obs_rms=None, train_env_kwargs: dict | None = None, path: str = "", algo: str = "",
                 residual_scale: float | None = None, started_from: str | None = None,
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
        self._eval_history, self._eval_impact = 0, False  # the evaluation env's layout (bind)
        self._reference = None

    @property
    def history_steps(self) -> int:
        """The earlier steps its observations held in training (the env's ``history_steps``)."""
        return int(self.train_env_kwargs.get("history_steps", 0))

    @property
    def observe_impact(self) -> bool:
        """Whether its observations held the impact's joint rates in training (``observe_impact``)."""
        return bool(self.train_env_kwargs.get("observe_impact", False))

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

    def bind(self, config) -> AgentPolicy:
        """Set the evaluation env's units (an EnvConfig), and a residual agent's reference."""
        self._eval_scale = np.asarray(config.observation_scale, float)
        self._eval_beta = float(config.beta_scale)
        self._train_beta = float(self.train_env_kwargs.get("beta_scale", self._eval_beta))
        self._eval_clip = float(config.observation_clip)
        self._eval_history, self._eval_impact = int(config.history_steps), bool(config.observe_impact)
        if self.residual_scale is not None:
            self._reference = _cached_reference(config)
        return self

    def _own_observation(self, observation) -> np.ndarray:
        """Its part of an evaluation env's observation, which may hold more earlier steps (for
        another agent): its own history and, if it trained with them, the impact's joint rates."""
        observation = np.asarray(observation)
        own = observation[..., :ObservationLayout(self.history_steps).history.stop]
        if self.observe_impact:
            if not self._eval_impact:
                raise ValueError(f"{self.path or 'this agent'} trained with observe_impact=True: it needs an env "
                                 f"with observe_impact=True, bound with bind(env config)")
            rates = ObservationLayout(self._eval_history, True).impact_rates
            own = np.concatenate([own, observation[..., rates]], axis=-1)
        return np.array(own, dtype=np.float32, copy=True)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = self._own_observation(observation)
        if self._eval_scale is not None and self._eval_beta is not None and self._train_beta is not None:
            train_scale = np.broadcast_to(np.asarray(self.train_env_kwargs.get("observation_scale", self._eval_scale),
                                                     float), (3,))
            clip = float(self.train_env_kwargs.get("observation_clip", self._eval_clip))
            earlier = [ObservationLayout(self.history_steps).earlier_step(k).start for k in range(self.history_steps)]
            for start in [0, *earlier]:  # the deviations: the current one, then each earlier step's
                obs[..., start:start + 3] = np.clip(obs[..., start:start + 3] * self._eval_scale / train_scale,
                                                    -clip, clip)
            for start in earlier:  # and each earlier step's action, in the training's beta units
                obs[..., start + 3:start + HISTORY_DIM] *= self._eval_beta / self._train_beta
            if self.observe_impact:  # the impact's joint rates, in the training's rate unit
                rates = ObservationLayout(self.history_steps, True).impact_rates
                obs[..., rates] = np.clip(obs[..., rates] * self._eval_scale[1] / train_scale[1], -clip, clip)
        if self.vecnormalize is not None:
            obs = self.vecnormalize.normalize_obs(obs)
        actions, state = self.model.predict(obs, state=state, episode_start=episode_start,
                                            deterministic=deterministic)
        actions = np.asarray(actions, dtype=np.float64)
        if self.residual_scale is not None:
            if self._reference is None:
                raise RuntimeError("a residual agent needs bind(env config) first: its reference is designed there")
            actions = self._reference.predict(observation)[0] + actions * self.residual_scale / self._eval_beta
        elif self._eval_beta is not None and self._train_beta is not None:
            actions = actions * self._train_beta / self._eval_beta
        return np.clip(actions, -1.0, 1.0).astype(np.float32), state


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


def load_agent(path: str | pathlib.Path, algo: str | None = None) -> AgentPolicy:
    """Load an SB3 agent: a ``model.zip`` (or a run directory holding one), ``[algo:]PATH``, or
    ``pretrained:NAME`` for a shipped agent (:func:`pretrained_names`).

    The algorithm comes from ``algo``, a ``ppo:`` prefix, the run's ``config.yml``, or else
    each of PPO, SAC, TD3, A2C is tried. ``vecnormalize.pkl`` next to the model is applied.
    """
    try:
        import stable_baselines3 as sb3
    except ImportError as exc:
        raise ImportError('evaluating an SB3 agent needs stable-baselines3: install it with '
                          '`pip install "asym-biped[train]"`') from exc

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
    obs_rms = None
    for cand in (p.with_name(p.stem + "_vecnormalize.pkl"), p.parent / "vecnormalize.pkl",
                 run_dir / "vecnormalize.pkl"):
        if cand.exists():
            import pickle

            with open(cand, "rb") as fh:
                obs_rms = pickle.load(fh)  # a VecNormalize without its venv: normalize_obs works
            break
    return AgentPolicy(model, obs_rms, run_cfg.get("env_kwargs") or {}, str(p), algo or "",
                       run_cfg.get("residual_scale"), run_cfg.get("started_from"), run_cfg.get("distilled_from"))


# --------------------------------------------------------------------- running
class WalkerBatch:
    """``n`` robots of the native vector env, stepped only while they walk.

    The single place that touches the vector env's walkers (the batched core it shares with
    the single env): it steps a subset of robots.
    """

    def __init__(self, n: int, max_steps: int, env_kwargs: dict):
        from asym_biped_env.envs.vector import AsymBipedVectorEnv

        self.env = AsymBipedVectorEnv(n, max_steps, **env_kwargs)
        self.config = self.env.config
        self.walkers = self.env._walkers

    def reset(self, seeds: list[int]) -> np.ndarray:
        obs, _ = self.env.reset(seed=list(seeds))
        return obs

    def observation(self, idx) -> np.ndarray:
        return self.walkers.observation()[idx]

    def deviation(self, idx) -> np.ndarray:
        return self.walkers.scaled_deviation(idx)

    def step(self, actions: np.ndarray, idx: np.ndarray) -> tuple[list, np.ndarray]:
        from asym_biped_env.envs.core import validate_actions

        clipped, _ = validate_actions(actions, (len(idx), actions.shape[-1]))
        beta = self.config.beta_scale * clipped
        res = self.walkers.step(beta, idx)
        return res["failure"], beta


def run_policy(policy, batch: WalkerBatch, seeds: list[int], max_steps: int, record: int = 0) -> dict:
    """Run one policy on ``seeds`` (one robot each) for up to ``max_steps`` walking steps."""
    n = len(seeds)
    batch.reset(seeds)
    if hasattr(policy, "bind"):
        policy.bind(batch.config)
    dev0 = batch.deviation(np.arange(n)).copy()
    active = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=int)
    failures = [None] * n
    abs_beta_sum, beta_count = 0.0, 0
    norms = [[float(np.linalg.norm(dev0[i]))] for i in range(n)]
    traj = [[dev0[i].tolist()] for i in range(min(record, n))]
    for _ in range(max_steps):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        actions, _ = policy.predict(batch.observation(idx), deterministic=True)
        actions = np.asarray(actions, dtype=np.float64).reshape(len(idx), -1)
        failure, beta = batch.step(actions, idx)
        abs_beta_sum += float(np.abs(beta).sum())
        beta_count += beta.size
        dev = batch.deviation(idx)
        for k, i in enumerate(idx):
            if failure[k] is not None:
                active[i] = False
                failures[i] = failure[k]
            else:
                steps[i] += 1
                norms[i].append(float(np.linalg.norm(dev[k])))
                if i < len(traj):
                    traj[i].append(dev[k].tolist())
    success = steps >= max_steps
    final = np.array([nm[-1] for nm in norms])
    converged = success & (final < CONVERGENCE_THRESHOLD)
    contraction = []
    for i in np.flatnonzero(success):
        nm = np.asarray(norms[i])
        if nm[0] <= CONTRACTION_FLOOR:
            continue
        below = np.flatnonzero(nm < CONTRACTION_FLOOR)
        k = int(below[0]) if below.size else len(nm) - 1
        if k >= 2:
            contraction.append(float((max(nm[k], 1e-300) / nm[0]) ** (2.0 / k)))  # 2 steps per cycle
    counts = collections.Counter(f for f in failures if f is not None)
    return {
        "success_rate": float(success.mean()),
        "success_interval": list(wilson_interval(int(success.sum()), n)),
        "convergence_rate": float(converged.mean()),
        "contraction_per_cycle": float(np.median(contraction)) if contraction else None,
        "mean_abs_beta": abs_beta_sum / beta_count if beta_count else 0.0,
        "mean_steps": float(steps.mean()),
        "final_deviation": float(np.median(final[success])) if success.any() else None,
        "failures": dict(sorted(counts.items())),
        "seeds": [int(s) for s in seeds],
        "initial_deviation": dev0.tolist(),
        "steps": steps.tolist(),
        "episode_failure": failures,
        "trajectories": traj,
    }


_REFERENCES: dict = {}


def _cached_reference(config):
    """The reference controller of a (nominal, hzd) env config, designed once per process."""
    import os

    gait = config.loaded_gait
    source = pathlib.Path(gait.source) if gait.source else None
    stamp = os.stat(source).st_mtime_ns if source is not None and source.exists() else None
    key = (str(source), stamp, repr(gait.selection), repr(config.step_options()), config.beta_scale,
           config.observation_scale)
    if key not in _REFERENCES:
        _REFERENCES[key] = reference_policy(gait, config)
    return _REFERENCES[key]


def run_condition(cond: Condition, policies: dict, episodes: int, seed: int, env_kwargs: dict | None = None,
                  max_steps: int = PAPER_WALK_STEPS, record: int = 0, reference_cache: dict | None = None) -> dict:
    """All methods on one condition, on the same seeds ``seed .. seed + episodes - 1``.

    ``policies`` maps a method name to a policy, or to ``"reference"`` (the event-based
    controller designed on the nominal model of this condition's output set, in hzd mode).
    """
    from asym_biped_env.envs.config import EnvConfig

    kw = dict(env_kwargs or {})
    # Observations long enough for every agent's history (each reads its own part).
    histories = [getattr(policy, "history_steps", 0) for policy in policies.values()]
    kw["history_steps"] = max([kw.get("history_steps", 0), *histories])
    if any(getattr(policy, "observe_impact", False) for policy in policies.values()):
        kw["observe_impact"] = True  # and the impact's joint rates for an agent that reads them
    base_noise = np.broadcast_to(np.asarray(kw.pop("reset_noise", PAPER_PERTURBATION), float), (3,))
    kw.update(outputs=cond.outputs, mode=cond.mode, reset_noise=tuple(cond.scale * base_noise))
    if cond.friction is not None:
        kw["friction_coefficient"] = cond.friction
    seeds = [seed + i for i in range(episodes)]
    if cond.mismatch:  # the simulated robot differs; the gait and the reference stay nominal
        nominal = EnvConfig.from_kwargs(**{**kw, "mode": "hzd"}).loaded_gait.params
        kw["plant_params"] = MISMATCHES[cond.mismatch](nominal)
    batch = WalkerBatch(episodes, max_steps, kw)
    out = {}
    for name, given in policies.items():
        policy = given
        if isinstance(given, str) and given == "reference":
            nominal_cfg = EnvConfig.from_kwargs(**{**kw, "mode": "hzd", "plant_params": None})
            policy = _cached_reference(nominal_cfg)
            if reference_cache is not None:
                reference_cache[id(policy)] = policy
        t0 = time.perf_counter()
        out[name] = run_policy(policy, batch, seeds, max_steps, record)
        out[name]["wall_time"] = time.perf_counter() - t0
    return out


def default_policies(agents=()) -> dict:
    from controllers import ZeroAction

    policies = {"reference": "reference", "beta0": ZeroAction()}
    for a in agents:
        name = base = a.method
        k = 2
        while name in policies:
            name, k = f"{base}_{k}", k + 1
        policies[name] = a
    return policies


def run_suite(suite: str = "paper", agents=(), episodes: int = 20, seed: int = 0, env_kwargs: dict | None = None,
              max_steps: int = PAPER_WALK_STEPS, conditions: list[Condition] | None = None, record: int = 5,
              progress=None) -> dict:
    """Run the reference, beta = 0 and each agent on every condition of a suite."""
    conditions = suite_conditions(suite) if conditions is None else conditions
    policies = default_policies(agents)
    cache: dict = {}
    results: dict[str, Any] = {
        "suite": suite, "episodes": episodes, "seed": seed, "max_steps": max_steps,
        "seeds": [seed + i for i in range(episodes)],
        "convergence_threshold": CONVERGENCE_THRESHOLD, "contraction_floor": CONTRACTION_FLOOR,
        "env_kwargs": {k: _jsonable(v) for k, v in (env_kwargs or {}).items()},
        "methods": {n: {**_describe(p), "group": getattr(p, "method", n)} for n, p in policies.items()},
        "conditions": [],
    }
    t0 = time.perf_counter()
    for k, cond in enumerate(conditions):
        if progress:
            progress(f"[{k + 1}/{len(conditions)}] {cond.name}")
        res = run_condition(cond, policies, episodes, seed, env_kwargs, max_steps,
                            record if cond.group == "paper" else 0, cache)
        results["conditions"].append({"name": cond.name, "group": cond.group, "outputs": cond.outputs,
                                      "scale": cond.scale, "mismatch": cond.mismatch, "friction": cond.friction,
                                      "mode": cond.mode, "results": res})
    for ref in cache.values():
        results["methods"]["reference"].setdefault("designs", []).append(_jsonable(ref.summary()))
    results["wall_time"] = time.perf_counter() - t0
    return results


def method_groups(results: dict) -> dict[str, list[str]]:
    """The methods of a result, pooled by method (the seeds of one algorithm form one group)."""
    groups: dict[str, list[str]] = {}
    for name, info in results["methods"].items():
        groups.setdefault(info.get("group", name), []).append(name)
    return groups


def add_aggregates(results: dict, reps: int = 2000) -> bool:
    """Put rliable's IQM and mean over the conditions into ``results["aggregates"]``; False
    (with a note in the results) when the stats extra is missing."""
    try:
        results["aggregates"] = aggregate(results, method_groups(results), reps=reps)
    except ImportError as exc:
        results["aggregates_note"] = str(exc)
        return False
    return True


def _describe(policy) -> dict:
    if isinstance(policy, str):
        return {"kind": "EventBasedController", "design": "lqr", "gains": "designed on the nominal model, hzd"}
    if isinstance(policy, AgentPolicy):
        return {"kind": "sb3", "algo": policy.algo, "path": policy.path, "residual_scale": policy.residual_scale,
                "train_env_kwargs": _jsonable(policy.train_env_kwargs)}
    return {"kind": type(policy).__name__}


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


# --------------------------------------------------------------------- output
def _fmt(v, pct=False):
    if v is None:
        return "-"
    return f"{100 * v:.0f} %" if pct else f"{v:.3g}"


def format_table(results: dict) -> str:
    """A markdown table: one row per condition and method."""
    lines = [(f"Suite `{results['suite']}`: {results['episodes']} episodes of {results['max_steps']} steps, "
              f"seeds {results['seed']}..{results['seed'] + results['episodes'] - 1}; converged = success and final "
              f"scaled deviation < {results['convergence_threshold']}."), "",
             ("| condition | method | success [95 % Wilson] | converged | contraction / cycle | "
              "mean abs(beta) (rad) | mean steps | failures |"),
             "|---|---|---|---|---|---|---|---|"]
    for c in results["conditions"]:
        for m, r in c["results"].items():
            fails = ", ".join(f"{k}: {v}" for k, v in r["failures"].items()) or "-"
            lo, hi = r["success_interval"]
            lines.append(f"| {c['name']} | {m} | {_fmt(r['success_rate'], True)} [{100 * lo:.0f}, {100 * hi:.0f}] | "
                         f"{_fmt(r['convergence_rate'], True)} | {_fmt(r['contraction_per_cycle'])} | "
                         f"{_fmt(r['mean_abs_beta'])} | {r['mean_steps']:.1f} | {fails} |")
    groups = method_groups(results)
    if any(len(members) > 1 for members in groups.values()):
        lines += ["", *format_pooled_table(results, groups)]
    if results.get("aggregates"):
        lines += ["", ("Over all conditions (rliable; score = share of the steps walked per episode; 95 % "
                       "stratified-bootstrap intervals):"), "",
                  "| method | runs x conditions | IQM | mean |", "|---|---|---|---|"]
        for name, a in results["aggregates"].items():
            lines.append(f"| {name} | {a['runs']} x {a['conditions']} | {a['iqm'][1]:.3f} [{a['iqm'][0]:.3f}, "
                         f"{a['iqm'][2]:.3f}] | {a['mean'][1]:.3f} [{a['mean'][0]:.3f}, {a['mean'][2]:.3f}] |")
    return "\n".join(lines) + "\n"


def format_pooled_table(results: dict, groups: dict[str, list[str]]) -> list[str]:
    """Markdown lines: success per condition and method, the seeds of a method pooled, with
    the pooled episodes' 95 % Wilson interval."""
    names = list(groups)
    heads = [f"{g} ({len(groups[g])})" if len(groups[g]) > 1 else g for g in names]
    lines = ["Success per method, its seeds' episodes pooled (95 % Wilson interval):", "",
             "| condition | " + " | ".join(heads) + " |", "|---" * (len(names) + 1) + "|"]
    for c in results["conditions"]:
        cells = []
        for g in names:
            rate, low, high = _pooled_success(c, groups[g])
            cells.append(f"{100 * rate:.0f} % [{100 * low:.0f}, {100 * high:.0f}]")
        lines.append(f"| {c['name']} | " + " | ".join(cells) + " |")
    return lines


def _save(plt, fig, path: pathlib.Path, written: list) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)


def _pooled_success(condition: dict, members: list[str]) -> tuple[float, float, float]:
    """(rate, Wilson low, Wilson high) of the episodes of ``members`` pooled."""
    runs = [condition["results"][m] for m in members]
    n = sum(len(r["steps"]) for r in runs)
    wins = sum(round(r["success_rate"] * len(r["steps"])) for r in runs)
    return (wins / n, *wilson_interval(wins, n))


def write_plots(results: dict, out: pathlib.Path, training_logs: dict | None = None) -> list[pathlib.Path]:
    """Success rate vs perturbation scale, section portraits, training curves (if matplotlib)."""
    from gymnasium.error import DependencyNotInstalled

    from asym_biped_env.gait.plots import require_matplotlib

    try:
        plt = require_matplotlib()
    except DependencyNotInstalled:
        print('matplotlib is missing, no plots written: install it with `pip install "asym-biped[plot]"`')
        return []
    written: list[pathlib.Path] = []
    by_outputs = collections.defaultdict(list)
    for c in results["conditions"]:
        if c["group"] in ("paper", "basin") and c["mode"] == "hzd" and not c["mismatch"]:
            by_outputs[c["outputs"]].append(c)
    if any(len(v) > 1 for v in by_outputs.values()):
        fig, axes = plt.subplots(1, len(by_outputs), figsize=(5 * len(by_outputs), 3.6), squeeze=False)
        for ax, (outputs, unsorted) in zip(axes[0], sorted(by_outputs.items())):
            conds = sorted(unsorted, key=lambda c: c["scale"])
            scales = [c["scale"] for c in conds]
            for group, members in method_groups(results).items():
                rate, low, high = np.array([_pooled_success(c, members) for c in conds]).T
                line, = ax.plot(scales, 100 * rate, marker="o", label=f"{group} ({len(members)})"
                                if len(members) > 1 else group)
                ax.fill_between(scales, 100 * low, 100 * high, color=line.get_color(), alpha=0.15)
            ax.set_xscale("log")
            ax.set_xticks([c["scale"] for c in conds], [f"x{c['scale']:g}" for c in conds])
            ax.set_xlabel("perturbation scale (x paper's)")
            ax.set_ylabel(f"success over {results['max_steps']} steps (%)")
            ax.set_ylim(-5, 105)
            ax.set_title(f"outputs = {outputs} (bands: 95 % Wilson)")
            ax.grid(alpha=0.3)
            ax.legend()
        _save(plt, fig, out / "success_vs_scale.png", written)
    for c in results["conditions"]:
        if c["group"] != "paper":
            continue
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
        for k, (m, r) in enumerate(c["results"].items()):
            color = f"C{k}"
            for j, samples in enumerate(r["trajectories"]):
                tr = np.asarray(samples)
                a1.plot(tr[:, 0], tr[:, 2], ".-", color=color, alpha=0.6, lw=0.8, label=m if j == 0 else None)
                a2.semilogy(np.linalg.norm(tr, axis=1) + 1e-12, color=color, alpha=0.6, label=m if j == 0 else None)
        a1.set_xlabel("(q2 - q2*) / scale")
        a1.set_ylabel("(dq2 - dq2*) / scale")
        a1.set_title(f"section portrait ({c['outputs']})")
        a2.set_xlabel("walking step")
        a2.set_ylabel("|z - z*| (scaled)")
        a2.axhline(results["convergence_threshold"], color="k", ls=":", lw=0.8)
        for a in (a1, a2):
            a.grid(alpha=0.3)
            a.legend()
        _save(plt, fig, out / f"phase_portrait_{c['outputs']}.png", written)
    logs = {k: v for k, v in (training_logs or {}).items() if pathlib.Path(v).exists()}
    if logs:
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for name, npz in logs.items():
            d = np.load(npz)
            res = np.asarray(d["results"])
            mean = res.mean(axis=1)
            ax.plot(d["timesteps"], mean, marker=".", label=name)
            ax.fill_between(d["timesteps"], res.min(axis=1), res.max(axis=1), alpha=0.15)
        ax.set_xlabel("timesteps (walking steps)")
        ax.set_ylabel("evaluation return")
        ax.set_title("training curves (EvalCallback)")
        ax.grid(alpha=0.3)
        ax.legend()
        _save(plt, fig, out / "training_curve.png", written)
    return written


def write_results(results: dict, out: str | pathlib.Path, agents=(), plots: bool = True) -> dict:
    """Write ``results.json``, ``results.md`` and the plots into ``out``; their paths."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Any] = {"json": out / "results.json", "table": out / "results.md"}
    paths["json"].write_text(json.dumps(_jsonable(results), indent=1) + "\n")
    paths["table"].write_text(format_table(results))
    if plots:
        logs = {}
        for a in agents:
            run_dir = pathlib.Path(a.path).parent
            if run_dir.name == "checkpoints":
                run_dir = run_dir.parent
            logs[a.algo or run_dir.name] = run_dir / "evaluations.npz"
        paths["plots"] = write_plots(results, out, logs)
    return paths


# ------------------------------------------------------------------------ CLI
def parse_env_kwargs(items) -> dict:
    """``["k=v", ...]`` -> dict; values are Python/JSON literals when they parse, else strings."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise ValueError(f"--env-kwargs entries must be key=value, found {item!r}")
        k, v = item.split("=", 1)
        try:
            val = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            low = v.strip().lower()
            val = {"true": True, "false": False, "none": None, "null": None}.get(low, v)
        out[k.strip()] = val
    return out


def short_table(results: dict) -> str:
    """The printed summary: one line per condition and method."""
    rows = [(f"{'condition':<28} {'method':<10} {'success':>8} {'mean steps':>10} {'final dev':>10} "
             f"{'conv/cycle':>10} {'converged':>9} {'|beta|':>8}")]
    for c in results["conditions"]:
        for m, r in c["results"].items():
            rows.append(f"{c['name']:<28} {m:<10} {100 * r['success_rate']:>7.0f}% {r['mean_steps']:>10.1f} "
                        f"{_fmt(r['final_deviation']):>10} {_fmt(r['contraction_per_cycle']):>10} "
                        f"{100 * r['convergence_rate']:>8.0f}% {r['mean_abs_beta']:>8.3g}")
    return "\n".join(rows)


def evaluate_main(agent_paths=(), suite: str | None = None, out: str = "results", episodes: int | None = None,
                  seed: int = 0, env_kwargs: dict | None = None, max_steps: int = PAPER_WALK_STEPS, plots: bool = True,
                  conditions: list[Condition] | None = None, verbose: bool = True) -> dict:
    """``asym-biped evaluate``: run the suite, print the short table, write results; the results."""
    suite = suite or "paper"
    if episodes is None:
        episodes = {"paper": 20, "quick": 20, "full": 20}[suite]
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, found {episodes}")
    agents = [load_agent(p) for p in agent_paths]
    say = print if verbose else None
    results = run_suite(suite, agents, episodes, seed, env_kwargs, max_steps, conditions,
                        progress=say)
    if not add_aggregates(results) and verbose:
        print(f"no aggregates over the conditions: {results['aggregates_note']}")
    paths = write_results(results, out, agents, plots)
    if verbose:
        print(short_table(results))
        print(f"wrote {paths['json']}, {paths['table']}" +
              "".join(f", {p}" for p in paths.get("plots", [])) + f" ({results['wall_time']:.0f} s)")
    return results
