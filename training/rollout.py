"""Running policies on the evaluation's conditions: the seeded episodes and their metrics.

Every method of a condition is run on the **same seeds** (episode ``i`` of a condition is the
native vector env's robot ``i``, reset with seed ``seed + i``), batched in numpy through
:class:`~asym_biped_env.envs.vector.AsymBipedVectorEnv`. Robots that fall are no longer
stepped, so a fall costs no further simulation.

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
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from asym_biped_env.envs.config import EnvConfig
from asym_biped_env.published import PAPER_WALK_STEPS
from training.agents import REFERENCE_DESIGN, AgentPolicy, ReferencePolicy, cached_reference, reads_impact
from training.conditions import Condition, condition_env_kwargs, hzd_kwargs, suite_conditions
from training.statistics import wilson_interval

__all__ = ["CONVERGENCE_THRESHOLD", "CONTRACTION_FLOOR", "WalkerBatch", "run_policy", "run_condition",
           "default_policies", "run_suite", "jsonable"]

CONVERGENCE_THRESHOLD = 0.05  # scaled deviation norm, see the module docstring
CONTRACTION_FLOOR = 1e-3  # scaled deviation norm below which the per-cycle contraction is not measured


class WalkerBatch:
    """``n`` robots of the native vector env, stepped only while they walk (through the vector
    env's ``step_robots``, outside its episodes)."""

    def __init__(self, n: int, max_steps: int, env_kwargs: dict):
        from asym_biped_env.envs.vector import AsymBipedVectorEnv

        self.env = AsymBipedVectorEnv(n, max_steps, **env_kwargs)
        self.config = self.env.config
        self.layout = self.env.observation_layout

    def reset(self, seeds: list[int]) -> np.ndarray:
        obs, _ = self.env.reset(seed=list(seeds))
        return obs

    def observation(self, idx: np.ndarray) -> np.ndarray:
        return self.env.robot_observations(idx)

    def deviation(self, idx: np.ndarray) -> np.ndarray:
        return self.env.scaled_deviations(idx)

    def step(self, actions: np.ndarray, idx: np.ndarray) -> tuple[list, np.ndarray]:
        """One walking step of robots ``idx``: their failure reasons and beta (rad)."""
        return self.env.step_robots(actions, idx)


class _PolicyMemory:
    """A stateful policy's memory of each robot (the SB3-style ``state`` that ``predict``
    returns and takes back), and which robots start their episode."""

    def __init__(self, n: int) -> None:
        self.starts = np.ones(n, dtype=bool)
        self.memory: np.ndarray | None = None

    def state(self, idx: np.ndarray) -> np.ndarray | None:
        return None if self.memory is None else self.memory[idx]

    def keep(self, idx: np.ndarray, state: Any) -> None:
        self.starts[idx] = False
        if state is None:
            return
        state = np.asarray(state)
        if self.memory is None:
            self.memory = np.zeros((len(self.starts), *state.shape[1:]), dtype=state.dtype)
        self.memory[idx] = state


def _contraction(norms: list[list[float]], success: np.ndarray) -> list[float]:
    """Each successful episode's deviation contraction per cycle (see the module docstring)."""
    contraction = []
    for i in np.flatnonzero(success):
        nm = np.asarray(norms[i])
        if nm[0] <= CONTRACTION_FLOOR:
            continue
        below = np.flatnonzero(nm < CONTRACTION_FLOOR)
        k = int(below[0]) if below.size else len(nm) - 1
        if k >= 2:
            contraction.append(float((max(nm[k], 1e-300) / nm[0]) ** (2.0 / k)))  # 2 steps per cycle
    return contraction


def _metrics(seeds: list[int], dev0: np.ndarray, steps: np.ndarray, failures: list, norms: list[list[float]],
             abs_beta: tuple[float, int], traj: list, max_steps: int) -> dict:
    """The metrics of one policy's episodes (see the module docstring)."""
    n = len(seeds)
    success = steps >= max_steps
    final = np.array([nm[-1] for nm in norms])
    converged = success & (final < CONVERGENCE_THRESHOLD)
    contraction = _contraction(norms, success)
    counts = collections.Counter(f for f in failures if f is not None)
    abs_beta_sum, beta_count = abs_beta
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


def run_policy(policy: Any, batch: WalkerBatch, seeds: list[int], max_steps: int, record: int = 0) -> dict:
    """Run one policy on ``seeds`` (one robot each) for up to ``max_steps`` walking steps."""
    n = len(seeds)
    batch.reset(seeds)
    if hasattr(policy, "bind"):
        policy = policy.bind(batch.config)
    dev0 = batch.deviation(np.arange(n)).copy()
    active = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=int)
    failures: list[str | None] = [None] * n
    abs_beta_sum, beta_count = 0.0, 0
    norms = [[float(np.linalg.norm(dev0[i]))] for i in range(n)]
    traj = [[dev0[i].tolist()] for i in range(min(record, n))]
    memory = _PolicyMemory(n)
    for _ in range(max_steps):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        actions, state = policy.predict(batch.observation(idx), state=memory.state(idx),
                                        episode_start=memory.starts[idx], deterministic=True)
        memory.keep(idx, state)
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
    return _metrics(seeds, dev0, steps, failures, norms, (abs_beta_sum, beta_count), traj, max_steps)


def run_condition(cond: Condition, policies: dict, episodes: int, seed: int, env_kwargs: dict | None = None,
                  max_steps: int = PAPER_WALK_STEPS, record: int = 0, reference_cache: dict | None = None) -> dict:
    """All methods on one condition, on the same seeds ``seed .. seed + episodes - 1``.

    ``policies`` maps a method name to a policy, or to ``"reference"`` (the event-based
    controller, design :data:`~training.agents.REFERENCE_DESIGN`, designed on the nominal model
    of this condition's output set, in hzd mode).
    """
    kw = dict(env_kwargs or {})
    # Observations long enough for every agent's history (each reads its own part).
    histories = [getattr(policy, "history_steps", 0) for policy in policies.values()]
    kw["history_steps"] = max([kw.get("history_steps", 0), *histories])
    observing = [getattr(policy, "observe_impact", False) for policy in policies.values()]
    if any(observing) or ("reference" in policies.values() and reads_impact(REFERENCE_DESIGN)):
        kw["observe_impact"] = True  # and the impact's joint rates for a policy that reads them
    kw = condition_env_kwargs(cond, kw)
    seeds = [seed + i for i in range(episodes)]
    batch = WalkerBatch(episodes, max_steps, kw)
    out = {}
    for name, given in policies.items():
        policy = given
        if isinstance(given, str) and given == "reference":
            nominal_cfg = EnvConfig.from_kwargs(**{**hzd_kwargs(kw), "plant_params": None})
            policy = cached_reference(nominal_cfg)
            if reference_cache is not None:
                reference_cache[id(policy)] = policy
        t0 = time.perf_counter()
        out[name] = run_policy(policy, batch, seeds, max_steps, record)
        out[name]["wall_time"] = time.perf_counter() - t0
    return out


def default_policies(agents: tuple | list = ()) -> dict:
    """The reference, beta = 0, then each agent by its method's name (``_2``, ... on repeats)."""
    from controllers import ZeroAction

    policies: dict[str, Any] = {"reference": "reference", "beta0": ZeroAction()}
    for a in agents:
        name = base = a.method
        k = 2
        while name in policies:
            name, k = f"{base}_{k}", k + 1
        policies[name] = a
    return policies


def _describe(policy: Any) -> dict:
    if isinstance(policy, str):
        return {"kind": "EventBasedController", "design": REFERENCE_DESIGN,
                "gains": "designed on the nominal model, hzd"}
    if isinstance(policy, ReferencePolicy):
        return {"kind": "EventBasedController", "design": policy.design,
                "gains": "designed on the nominal model, for each condition's env"}
    if isinstance(policy, AgentPolicy):
        return {"kind": "sb3", "algo": policy.algo, "path": policy.path, "residual_scale": policy.residual_scale,
                "train_env_kwargs": jsonable(policy.train_env_kwargs)}
    return {"kind": type(policy).__name__}


def jsonable(v: Any) -> Any:
    """``v`` with numpy values as Python's and anything else unknown as its string: for JSON."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


def run_suite(suite: str = "paper", agents: tuple | list = (), episodes: int = 20, seed: int = 0,
              env_kwargs: dict | None = None, max_steps: int = PAPER_WALK_STEPS,
              conditions: list[Condition] | None = None, record: int = 5,
              progress: Callable[[str], Any] | None = None) -> dict:
    """Run the reference, beta = 0 and each agent on every condition of a suite."""
    conditions = suite_conditions(suite) if conditions is None else conditions
    policies = default_policies(agents)
    cache: dict = {}
    results: dict[str, Any] = {
        "suite": suite, "episodes": episodes, "seed": seed, "max_steps": max_steps,
        "seeds": [seed + i for i in range(episodes)],
        "convergence_threshold": CONVERGENCE_THRESHOLD, "contraction_floor": CONTRACTION_FLOOR,
        "env_kwargs": {k: jsonable(v) for k, v in (env_kwargs or {}).items()},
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
                                      "param_noise": cond.param_noise, "mode": cond.mode, "results": res})
    for ref in cache.values():
        results["methods"]["reference"].setdefault("designs", []).append(jsonable(ref.summary()))
    results["wall_time"] = time.perf_counter() - t0
    return results
