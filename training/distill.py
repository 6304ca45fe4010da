"""Teacher-student distillation into one policy with history (``asym-biped distill``).

Each *teacher* is an agent that walks one robot: the gait's own, or one of the evaluation's
mismatches (:data:`training.robots.MISMATCHES`). The *student* sees only what every agent
sees, its observation with ``history_steps`` earlier steps (their deviations and actions),
never which robot it walks: it has to tell the robots apart from that history. This is the
privileged-teacher scheme of learnt legged locomotion (Lee et al. 2020, "Learning quadrupedal
locomotion over challenging terrain"; Kumar et al. 2021, RMA), with the teacher's privilege
being the robot it was trained on.

The student learns by DAgger (Ross, Gordon and Bagnell 2011, "A reduction of imitation
learning and structured prediction to no-regret online learning"):

1. iteration 0 walks every robot with its teacher (behaviour cloning data); iteration ``i``
   acts with the teacher with probability ``teacher_share ** i`` at each step, else with the
   student;
2. every state visited is labelled with the teacher of the robot that visited it, and added
   to the data of all earlier iterations;
3. the student's actor is fitted to all the data (mean squared error of its deterministic
   action).

Each robot's own teacher labels every step of it, the first included. The first step comes
before any history, so the student can tell the robots apart there only if its env observes the
impact (``observe_impact=True`` in ``env_kwargs``): the joint rates after the impact differ
between robots from the first step on. Without them it learns the teachers' average first step.

The student is saved as a SAC model (actor and untrained critics), with a ``config.yml`` like
``asym-biped train``'s, so ``asym-biped evaluate --agent sac:DIR`` and ``asym-biped train
--resume DIR/model.zip`` work on it. ``distilled_from`` in that file names the teachers. The run
is resumable: every iteration saves the student, the data and the log.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from asym_biped_env.published import PAPER_WALK_STEPS
from training._deps import require_sb3
from training.robots import GAIT_ROBOT, robot_fields  # the teachers' robots, by name

if TYPE_CHECKING:
    from training.agents import AgentPolicy, ReferencePolicy

__all__ = ["GAIT_ROBOT", "DistillConfig", "robot_fields", "distill"]


@dataclass
class DistillConfig:
    """The settings of one distillation run (the CLI options)."""

    teachers: dict[str, str]  # robot name -> agent ([algo:]PATH or pretrained:NAME)
    out: str = "runs/distill"
    weights: dict[str, float] = field(default_factory=dict)  # robot name -> share of the episodes (default 1 each)
    history_steps: int = 2
    iterations: int = 12
    episodes: int = 512  # per iteration, over all robots
    teacher_share: float = 0.5  # iteration i acts with the teacher with probability teacher_share ** i
    epochs: int = 20  # passes over the data per iteration
    batch_size: int = 1024
    learning_rate: float = 1e-3
    net_arch: tuple[int, ...] = (256, 256)
    env_kwargs: dict = field(default_factory=dict)  # the training distribution (e.g. reset_scale_range)
    eval_episodes: int = 64  # per robot and iteration, at 1x the paper's perturbation
    seed: int = 0
    max_episode_steps: int = PAPER_WALK_STEPS
    torch_threads: int = 1

    def validate(self) -> None:
        if not self.teachers:
            raise ValueError("distill needs at least one teacher (ROBOT=AGENT)")
        for robot in (*self.teachers, *self.weights):
            robot_fields(robot)  # names a known robot
        if unknown := sorted(set(self.weights) - set(self.teachers)):
            raise ValueError(f"weights for robots without a teacher: {unknown}; the teachers' robots are "
                             f"{sorted(self.teachers)}")
        if fixed := sorted({"history_steps", "plant_params"} & set(self.env_kwargs)):
            raise ValueError(f"env_kwargs may not set {fixed}: the student's history is history_steps, and its "
                             f"robots are the teachers'")
        if any(not w > 0 for w in self.weights.values()):
            raise ValueError(f"weights must be positive, found {self.weights}")
        if not 0.0 <= self.teacher_share <= 1.0:
            raise ValueError(f"teacher_share must be in [0, 1], found {self.teacher_share}")
        for name in ("iterations", "episodes", "epochs", "batch_size", "eval_episodes", "history_steps"):
            if int(getattr(self, name)) < (0 if name == "history_steps" else 1):
                raise ValueError(f"{name} must be a positive whole number, found {getattr(self, name)!r}")

    def episodes_per_robot(self) -> dict[str, int]:
        """The iteration's episodes, shared among the robots by weight (at least one each)."""
        weights = {r: float(self.weights.get(r, 1.0)) for r in self.teachers}
        total = sum(weights.values())
        return {r: max(1, round(self.episodes * w / total)) for r, w in weights.items()}


class _Data:
    """The labelled states of all iterations: observations and the teachers' actions."""

    def __init__(self, path: pathlib.Path):
        self.path = path
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        if path.exists():
            saved = np.load(path)
            self.obs, self.actions = [saved["obs"]], [saved["actions"]]

    def add(self, obs: np.ndarray, actions: np.ndarray) -> None:
        self.obs.append(np.asarray(obs, np.float32))
        self.actions.append(np.asarray(actions, np.float32))

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.obs), np.concatenate(self.actions)

    def save(self) -> None:
        obs, actions = self.arrays()
        np.savez_compressed(self.path, obs=obs, actions=actions)

    def __len__(self) -> int:
        return sum(len(o) for o in self.obs)


def _student_env_kwargs(cfg: DistillConfig) -> dict:
    """The student's env: the training distribution with history, over the teachers' robots."""
    return {**cfg.env_kwargs, "history_steps": int(cfg.history_steps),
            "plant_params": [robot_fields(r, cfg.env_kwargs) for r in cfg.teachers]}


def _batch(cfg: DistillConfig, robot: str, n: int, env_kwargs: dict):
    from training.rollout import WalkerBatch

    kwargs = {**env_kwargs, "history_steps": int(cfg.history_steps),
              "plant_params": robot_fields(robot, cfg.env_kwargs) or None}
    return WalkerBatch(n, cfg.max_episode_steps, kwargs)


def _rollout(cfg: DistillConfig, robot: str, n: int, student: AgentPolicy,
             teachers: dict[str, AgentPolicy | ReferencePolicy], share: float, rng: np.random.Generator,
             seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``n`` episodes of ``robot``: its states (observations), their labels (the actions of the
    robot's teacher, ``teachers[robot]``) and the share of episodes that walked
    ``max_episode_steps`` steps."""
    batch = _batch(cfg, robot, n, cfg.env_kwargs)
    batch.reset([seed + i for i in range(n)])
    for policy in (student, *teachers.values()):
        policy.bind(batch.config)
    active = np.ones(n, dtype=bool)
    states, labels = [], []
    for _ in range(cfg.max_episode_steps):
        idx = np.flatnonzero(active)
        if not idx.size:
            break
        obs = batch.observation(idx)
        label = teachers[robot].predict(obs)[0]
        acted = student.predict(obs)[0]
        by_teacher = rng.random(len(idx)) < share
        acted[by_teacher] = label[by_teacher]
        states.append(obs)
        labels.append(label)
        failure, _ = batch.step(np.asarray(acted, np.float64), idx)
        active[idx[[f is not None for f in failure]]] = False
    return np.concatenate(states), np.concatenate(labels), float(active.mean())


def _fit(actor, obs: np.ndarray, actions: np.ndarray, cfg: DistillConfig, rng: np.random.Generator) -> float:
    """Fit the actor's deterministic action to the labels; the last epoch's mean squared error."""
    import torch

    optimiser = torch.optim.Adam(actor.parameters(), lr=cfg.learning_rate)
    x, y = torch.as_tensor(obs), torch.as_tensor(actions)
    loss_sum = 0.0
    for _ in range(cfg.epochs):
        order = torch.as_tensor(rng.permutation(len(x)))
        loss_sum = 0.0
        for start in range(0, len(x), cfg.batch_size):
            rows = order[start:start + cfg.batch_size]
            loss = torch.mean((actor(x[rows], deterministic=True) - y[rows]) ** 2)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            loss_sum += loss.item() * len(rows)
    return loss_sum / len(x)


def _evaluate(cfg: DistillConfig, student) -> dict[str, float]:
    """The student's success per robot at 1x the paper's perturbation (seeds the training does not use)."""
    from training.rollout import run_policy

    out = {}
    kwargs = {k: v for k, v in cfg.env_kwargs.items() if k != "reset_scale_range"}
    for robot in cfg.teachers:
        batch = _batch(cfg, robot, cfg.eval_episodes, kwargs)
        seeds = [1_000_000 + i for i in range(cfg.eval_episodes)]
        out[robot] = run_policy(student, batch, seeds, cfg.max_episode_steps)["success_rate"]
    return out


def _make_student(cfg: DistillConfig, out: pathlib.Path):
    """The student SAC model: resumed from ``out/model.zip``, else new."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    import asym_biped_env  # noqa: F401 - registers AsymBiped-v0

    saved = out / "model.zip"
    if saved.exists():
        return SAC.load(str(saved), device="cpu")
    env = gym.make("AsymBiped-v0", **_student_env_kwargs(cfg))
    return SAC("MlpPolicy", env, seed=cfg.seed, device="cpu", policy_kwargs={"net_arch": list(cfg.net_arch)})


def _write_config(cfg: DistillConfig, out: pathlib.Path) -> None:
    import yaml

    from training.train import ENV_ID, software_versions, yaml_plain

    record = {"algo": "sac", "env_id": ENV_ID, "seed": cfg.seed, "env_kwargs": _student_env_kwargs(cfg),
              "max_episode_steps": cfg.max_episode_steps, "residual_scale": None, "started_from": None,
              "distilled_from": dict(cfg.teachers), "distill": {k: v for k, v in vars(cfg).items() if k != "out"},
              "command": " ".join(sys.argv), "versions": software_versions()}
    (out / "config.yml").write_text(yaml.safe_dump(yaml_plain(record), sort_keys=False))


def distill(cfg: DistillConfig, log: Callable[[str], Any] = print) -> pathlib.Path:
    """Run (or resume) a distillation into ``cfg.out``; returns the student's model path."""
    require_sb3("asym-biped distill")
    import torch

    from training.agents import AgentPolicy, load_agent

    cfg.validate()
    torch.set_num_threads(int(cfg.torch_threads))
    out = pathlib.Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    teachers = {robot: load_agent(path) for robot, path in cfg.teachers.items()}
    model = _make_student(cfg, out)
    student = AgentPolicy(model, None, _student_env_kwargs(cfg), str(out / "model.zip"), "sac")
    data = _Data(out / "data.npz")
    log_path = out / "distill_log.jsonl"
    done = len(log_path.read_text().splitlines()) if log_path.exists() else 0
    _write_config(cfg, out)
    for iteration in range(done, cfg.iterations):
        t0 = time.perf_counter()
        rng = np.random.default_rng([cfg.seed, iteration])
        share = cfg.teacher_share ** iteration
        walked = {}
        for k, (robot, n) in enumerate(cfg.episodes_per_robot().items()):
            seed = (cfg.seed * 1000 + iteration) * 100_000 + k * 10_000
            obs, labels, walked[robot] = _rollout(cfg, robot, n, student, teachers, share, rng, seed)
            data.add(obs, labels)
        loss = _fit(model.actor, *data.arrays(), cfg, rng)
        success = _evaluate(cfg, student)
        model.save(str(out / "model.zip"))
        data.save()
        entry = {"iteration": iteration, "teacher_share": share, "samples": len(data), "loss": loss,
                 "walked_in_rollouts": walked, "student_success_x1": success, "wall_s": time.perf_counter() - t0}
        with open(log_path, "a") as fh:
            fh.write(json.dumps(entry) + "\n")
        log(json.dumps(entry))
    return out / "model.zip"
