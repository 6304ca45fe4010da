"""Benchmark of one walking step (``simulate_step`` / ``simulate_steps``).

Measures, in one run on this machine:

* wall time per step: HZD single robot, full-order single robot, HZD batched for N robots
  (per batched step and per robot-step; a batch runs on every core, each robot with its own
  adaptive step size);
* right-hand-side evaluations per step (stable where timings are not);
* accuracy of the pre-impact state against an independent zero-dynamics reference
  (``solve_ivp`` DOP853, rtol 1e-11, on the full 8-DOF dynamics with the outputs held at
  zero by the torques, written here, not taken from the library);
* MuJoCo Walker2d-v5 (gymnasium) simulated seconds per wall second, the speed peer, and
  our simulated seconds per wall second as a ratio to it, measured in the same run.

Usage::

    python benchmarks/bench_step.py [--gait GAIT.json] [--outputs actuated] [--repeats 5]
                                    [--batch 1 16 64 256] [--json out.json] [--no-walker]

Without ``--gait`` the shipped gait is used.
Timings on a shared machine vary by tens of percent; compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from asym_biped_env.constraints.gait import Gait
from asym_biped_env.constraints.virtual import PhaseSpec, StepConstraint, theta_of
from asym_biped_env.hybrid import step as step_module
from asym_biped_env.hybrid.step import StepOptions, StepResult
from asym_biped_env.model import BipedModel, Stance

ROOT = pathlib.Path(__file__).resolve().parents[1]


_T = TypeVar("_T")
Row = dict[str, Any]


def load(args: argparse.Namespace) -> Gait:
    from asym_biped_env.gait.io import load_gait
    return load_gait(args.gait, outputs=args.outputs)


def timed(fn: Callable[[], _T], repeats: int) -> tuple[float, _T]:
    """Median wall time of ``repeats`` calls (after one warm-up call) and the last result."""
    out = fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


# ----------------------------------------------------------- independent reference
def reference_step(model: BipedModel, phase: PhaseSpec, q_plus: NDArray, dq_plus: NDArray,
                   rule: str) -> tuple[NDArray, NDArray, float]:
    """x^- by DOP853 (rtol 1e-11) on [D, -B; J, 0] [ddq; u] = [-H; phi'' dtheta^2]."""
    c = StepConstraint.from_post_impact(phase, q_plus[None], dq_plus[None], rule=rule)
    B = model.actuation_matrix
    N = phase.outputs.N
    stance = phase.stance

    def state(xi: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        theta, q2, dtheta, dq2 = xi
        phi, dphi, ddphi = (a[0] for a in c.phi(np.array([theta])))
        qa, dqa = phi - N * q2, dphi * dtheta - N * dq2
        q = np.concatenate([[-theta - 0.5 * qa[0], q2], qa])
        dq = np.concatenate([[-dtheta - 0.5 * dqa[0], dq2], dqa])
        return q, dq, dphi, ddphi

    def rhs(t: float, xi: NDArray) -> list[float]:
        q, dq, dphi, ddphi = state(xi)
        D, H = model.dynamics(q, dq, stance)
        J = np.zeros((6, 8))
        J[:, 2:] = np.eye(6)
        J[:, 1] = N
        J[:, 0] += dphi
        J[:, 2] += 0.5 * dphi
        kkt = np.block([[D, -B], [J, np.zeros((6, 6))]])
        ddq = np.linalg.solve(kkt, np.concatenate([-H, ddphi * xi[2] ** 2]))[:8]
        return [xi[2], xi[3], -ddq[0] - 0.5 * ddq[2], ddq[1]]

    class Touchdown:
        """The swing tip's height past mid-step: solve_ivp's terminal event, crossed downwards."""

        terminal, direction = True, -1

        def __call__(self, t: float, xi: NDArray) -> float:
            s = (xi[0] - phase.theta_ini) / (phase.theta_f - phase.theta_ini)
            return 1.0 if s < 0.5 else model.swing_foot_position(state(xi)[0], stance)[2]

    xi0 = [theta_of(q_plus), q_plus[1], -dq_plus[0] - 0.5 * dq_plus[2], dq_plus[1]]
    sol = solve_ivp(rhs, (0.0, 2.0), xi0, method="DOP853", rtol=1e-11, atol=1e-12, events=Touchdown())
    q, dq, _, _ = state(sol.y_events[0][0])
    return q, dq, float(sol.t_events[0][0])


# ------------------------------------------------------------------------ Walker2d
def walker2d_speed(seconds: float) -> tuple[float | None, str | None]:
    """Simulated seconds per wall second of gymnasium's Walker2d-v5 under random actions."""
    try:
        import gymnasium as gym
        from gymnasium.envs.mujoco import MujocoEnv
        env = gym.make("Walker2d-v5")
    except Exception as exc:  # noqa: BLE001 - an optional peer
        return None, f"Walker2d-v5 unavailable ({exc}); pip install 'gymnasium[mujoco]'"
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    action_shape = env.action_space.shape
    assert action_shape is not None  # a Box
    actions = rng.uniform(-1, 1, (4096, *action_shape)).astype(np.float32)
    mujoco_env = env.unwrapped
    assert isinstance(mujoco_env, MujocoEnv)
    dt = mujoco_env.dt
    steps = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for k in range(256):
            _, _, terminated, truncated, _ = env.step(actions[(steps + k) % 4096])
            if terminated or truncated:
                env.reset()
        steps += 256
    wall = time.perf_counter() - t0
    env.close()
    return steps * dt / wall, None


# ---------------------------------------------------------------------------- main
@dataclass(frozen=True)
class StepBench:
    """The measured step: left support from the gait's post-impact state, and its independent reference."""

    model: BipedModel
    phase: PhaseSpec
    q_plus: NDArray
    dq_plus: NDArray
    q_ref: NDArray
    dq_ref: NDArray
    t_ref: float

    @classmethod
    def of(cls, gait: Gait, rule: str) -> StepBench:
        model = gait.model
        stance = Stance.LEFT
        phase = gait.phase(stance)
        imp = model.impact(gait.q_minus[stance.other], gait.dq_minus[stance.other], stance.other)
        q_ref, dq_ref, t_ref = reference_step(model, phase, imp.q_plus, imp.dq_plus, rule)
        return cls(model, phase, imp.q_plus, imp.dq_plus, q_ref, dq_ref, t_ref)

    def run(self, q: NDArray, dq: NDArray, mode: str,
            opts: StepOptions) -> tuple[StepResult[list[str | None]], int]:
        """The steps of the robots at (q, dq), and the right-hand sides they evaluated."""
        r = step_module.simulate_steps(self.model, self.phase, q, dq, None, mode, opts)
        assert r.rhs_evaluations is not None  # always counted
        return r, int(np.sum(r.rhs_evaluations))

    def error(self, r: StepResult[list[str | None]]) -> float:
        """Robot 0's max |x^- - x^-_ref| over q and dq."""
        return float(max(np.max(np.abs(r.q_minus[0] - self.q_ref)), np.max(np.abs(r.dq_minus[0] - self.dq_ref))))


def arguments(argv: list[str] | None) -> argparse.Namespace:
    assert __doc__ is not None
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gait", help="gait file (default: the shipped gait)")
    parser.add_argument("--outputs", default="actuated", help="output selection of --gait")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64, 256])
    parser.add_argument("--walker-seconds", type=float, default=3.0)
    parser.add_argument("--no-walker", action="store_true")
    parser.add_argument("--json", help="write the figures to this file")
    return parser.parse_args(argv)


def single_robot_rows(bench: StepBench, options: StepOptions, repeats: int) -> tuple[list[Row], float]:
    """One robot under each integrator and mode, and the step's simulated time."""
    configs = [("HZD, 1 robot (adaptive DOP853, default)", "hzd", options),
               ("HZD, 1 robot (fixed RK4 2.5 ms, dt set)", "hzd", StepOptions(dt=2.5e-3, friction_coefficient=1e9,
                                                                             min_normal_force=-1e9)),
               ("full order, 1 robot (adaptive DOP853, default)", "full", options)]
    rows = []
    step_time = None
    q, dq = bench.q_plus[None], bench.dq_plus[None]
    for label, mode, opts in configs:
        wall, (r, evals) = timed(lambda: bench.run(q, dq, mode, opts), repeats)  # noqa: B023 - timed right here
        assert r.failure == [None], r.failure
        step_time = float(r.step_time[0]) if step_time is None else step_time
        rows.append(dict(config=label, n=1, ms_per_step=1e3 * wall, ms_per_robot_step=1e3 * wall, rhs_evals=evals,
                         error_vs_solve_ivp=bench.error(r), sim_s_per_wall_s=float(r.step_time[0]) / wall))
    assert step_time is not None
    return rows, step_time


def batch_rows(bench: StepBench, options: StepOptions, batches: list[int], repeats: int) -> list[Row]:
    """HZD batches of n robots about the nominal step (robot 0 is the nominal step)."""
    rows = []
    rng = np.random.default_rng(0)
    for n in batches:
        q = np.tile(bench.q_plus, (n, 1))
        dq = np.tile(bench.dq_plus, (n, 1))
        dq[1:] += 1e-3 * rng.standard_normal((n - 1, 8))  # robot 0 is the nominal step
        reps = max(1, repeats if n <= 64 else repeats // 2)
        wall, (r, evals) = timed(lambda: bench.run(q, dq, "hzd", options), reps)  # noqa: B023 - timed right here
        ok = sum(f is None for f in r.failure)
        rows.append(dict(config=f"HZD, batch of {n} ({ok} completed)", n=n, ms_per_step=1e3 * wall,
                         ms_per_robot_step=1e3 * wall / n, rhs_evals=evals // n, error_vs_solve_ivp=bench.error(r),
                         sim_s_per_wall_s=float(np.nansum(r.step_time)) / wall))
    return rows


def print_table(rows: list[Row], stance: Stance, step_time: float, walker: float | None, note: str | None) -> None:
    print(f"One walking step ({stance.name.lower()} support, {step_time:.3f} s simulated); "
          f"accuracy: max |x^- - x^-_ref| over q and dq, reference DOP853 rtol 1e-11.\n")
    print("| configuration | ms / step | ms / robot-step | RHS evals / robot-step | error vs solve_ivp "
          "| sim-s / wall-s | vs Walker2d |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        vs = "n/a" if row["vs_walker2d"] is None else f"{row['vs_walker2d']:.2f}x"
        print(f"| {row['config']} | {row['ms_per_step']:.1f} | {row['ms_per_robot_step']:.2f} | {row['rhs_evals']} "
              f"| {row['error_vs_solve_ivp']:.1e} | {row['sim_s_per_wall_s']:.1f} | {vs} |")
    if walker is not None:
        print(f"\nMuJoCo Walker2d-v5 (gymnasium, random actions): {walker:.1f} simulated s per wall s.")
    elif note:
        print(f"\n{note}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = arguments(argv)
    # Validity limits off: a trial gait may slip at mu = 0.6; the cost is the same.
    options = StepOptions(friction_coefficient=1e9, min_normal_force=-1e9)
    bench = StepBench.of(load(args), options.rule)
    figures: dict[str, Any] = {"machine_note": "2 shared cores; compare ratios within one run"}

    rows, step_time = single_robot_rows(bench, options, args.repeats)
    rows += batch_rows(bench, options, args.batch, args.repeats)

    walker, note = (None, "skipped") if args.no_walker else walker2d_speed(args.walker_seconds)
    figures["walker2d_sim_s_per_wall_s"] = walker
    if note:
        figures["walker2d_note"] = note
    for row in rows:
        row["vs_walker2d"] = None if walker is None else row["sim_s_per_wall_s"] / walker
    figures["rows"] = rows
    figures["reference_step_time_s"] = bench.t_ref

    print_table(rows, bench.phase.stance, step_time, walker, note)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
