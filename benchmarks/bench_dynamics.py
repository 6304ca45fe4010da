"""Benchmark: D(q) and H(q, dq) of Eq. 3, one robot and batched, against MuJoCo.

Measures, in one run:

* asym-biped ``BipedModel.dynamics`` (D and H together, the compiled kernels of
  ``model/kernels.py``) called from Python: one robot (q of shape (8,)), and batches
  N = 1 .. 4096 (q of shape (N, 8), one parallel kernel call), also a mixed-stance batch;
* the speed peer: MuJoCo computing the same two quantities (``mj_fullM`` of ``qM`` and
  ``qfrc_bias``) for the same chain, built as MJCF with point masses, one robot per call
  from Python (the way a Gymnasium MuJoCo env drives it);
* the agreement of the two (max |D - D_mj|, max |H - H_mj|) as a check that both compute
  the same thing;
* with ``--compile-times``: the time a fresh process takes to import the model and run every
  model kernel once, with numba's on-disk cache empty (cold: compiles) and filled (warm).

    python benchmarks/bench_dynamics.py [--json OUT] [--repeat R] [--compile-times]

Targets: one robot at most 5 µs per call, a batch of 1024 at most 1 ms. Speeds are also
reported as ratios within this one run; absolute times on a shared 2-core machine vary by
about 30 % (more while another process keeps a core busy: the batch uses both).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.params import BipedParams

BATCH_SIZES = (1, 16, 64, 256, 1024, 4096)
TARGET_ONE_US, TARGET_1024_US = 5.0, 1000.0

# Runs every kernel of the model once (one robot and a mixed batch); prints the seconds taken.
FIRST_CALLS = """
import time
t0 = time.perf_counter()
import numpy as np
from asym_biped_env.model import BipedModel
m = BipedModel()
q, dq, s = np.full((2, 8), 0.1), np.full((2, 8), 0.2), np.array([1, 2])
for qq, dd, st in ((q, dq, s), (q[0], dq[0], 1)):
    m.dynamics(qq, dd, st), m.mass_matrix(qq, st), m.points_and_jacobians(qq, st), m.skeleton(qq, st)
    m.swing_foot_acceleration_bias(qq, dd, st), m.relabel(qq, st), m.impact(qq, dd, st)
print(time.perf_counter() - t0)
"""


def _best_time(fun, repeat: int, number: int) -> float:
    """Best of ``repeat`` runs of ``number`` calls, in seconds per call."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fun()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def mujoco_chain_xml(p: BipedParams) -> str:
    """The left-support chain of ``kinematics.py`` as MJCF: hinge joints, point masses.

    Joint order and signs follow the chain table (q1 Ry, q2 Rx, q3 Ry, q4 Ry, q5 Rx, q6 -Rx,
    q7 -Ry, q8 -Ry); MuJoCo composes the joints of one body in order, about body-fixed axes.
    """
    tiny = "1e-12 1e-12 1e-12"

    def mass(pos, m):
        return f'<inertial pos="{pos}" mass="{m}" diaginertia="{tiny}"/>'

    return f"""
<mujoco model="asym-biped-left-support">
  <option gravity="0 0 {-p.g}" integrator="RK4"/>
  <worldbody>
    <body name="shin_st">
      <joint name="q1" type="hinge" axis="0 1 0"/>
      <joint name="q2" type="hinge" axis="1 0 0"/>
      {mass(f"0 0 {p.L1 / 2}", p.m1)}
      <body name="thigh_st" pos="0 0 {p.L1}">
        <joint name="q3" type="hinge" axis="0 1 0"/>
        {mass(f"0 0 {p.L2 / 2}", p.m2)}
        <body name="pelvis" pos="0 0 {p.L2}">
          <joint name="q4" type="hinge" axis="0 1 0"/>
          <joint name="q5" type="hinge" axis="1 0 0"/>
          {mass(f"0 {p.W / 2} {p.L3 / 2}", p.m3)}
          <body name="thigh_sw" pos="0 {p.W} 0">
            <joint name="q6" type="hinge" axis="-1 0 0"/>
            <joint name="q7" type="hinge" axis="0 -1 0"/>
            {mass(f"0 0 {-p.L4 / 2}", p.m4)}
            <body name="shin_sw" pos="0 0 {-p.L4}">
              <joint name="q8" type="hinge" axis="0 -1 0"/>
              {mass(f"0 0 {-p.L5 / 2}", p.m5)}
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def bench_mujoco(params: BipedParams, q: np.ndarray, dq: np.ndarray, repeat: int):
    import mujoco

    model = mujoco.MjModel.from_xml_string(mujoco_chain_xml(params))
    data = mujoco.MjData(model)
    D = np.zeros((model.nv, model.nv))

    def once():
        data.qpos[:] = q
        data.qvel[:] = dq
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, D)
        return D, data.qfrc_bias.copy()

    D_mj, H_mj = once()
    return _best_time(once, repeat, 2000), D_mj.copy(), H_mj, mujoco.__version__


def compile_times() -> dict:
    """Seconds for a fresh process to import the model and run all its kernels once, with
    an empty numba cache (cold) and then with the cache it left (warm)."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)

        def run():
            out = subprocess.run([sys.executable, "-c", FIRST_CALLS], env=env, capture_output=True,
                                 text=True, check=True)
            return float(out.stdout.split()[-1])

        return {"cold_s": run(), "warm_s": run()}


def bench_model(model: BipedModel, q, dq, rng, repeat: int) -> list:
    """Rows of the asym-biped configurations: one robot, the batches, a mixed-stance batch."""
    single = _best_time(lambda: model.dynamics(q, dq, Stance.LEFT), 2 * repeat, 20000)
    rows = [{"config": "asym-biped, 1 robot (compiled kernel, from Python)", "n": 1,
             "us_per_call": single * 1e6, "us_per_robot": single * 1e6}]
    for n in BATCH_SIZES:
        qb = 0.3 * rng.standard_normal((n, 8))
        dqb = rng.standard_normal((n, 8))
        number = max(5, int(100000 // n))
        t = _best_time(lambda: model.dynamics(qb, dqb, Stance.LEFT), repeat, number)  # noqa: B023 - timed right here
        rows.append({"config": f"asym-biped, batch N={n}", "n": n, "us_per_call": t * 1e6,
                     "us_per_robot": t * 1e6 / n})
    n = 1024
    qb, dqb, stance = 0.3 * rng.standard_normal((n, 8)), rng.standard_normal((n, 8)), rng.integers(1, 3, n)
    t = _best_time(lambda: model.dynamics(qb, dqb, stance), repeat, 100)
    rows.append({"config": f"asym-biped, batch N={n}, mixed stances", "n": n, "us_per_call": t * 1e6,
                 "us_per_robot": t * 1e6 / n})
    return rows


def print_report(rows, peer, compile_s) -> None:
    print("| configuration | µs per call | µs per robot | speed vs MuJoCo, 1 robot |")
    print("|---|---|---|---|")
    for r in rows:
        ratio = f"{peer['us_per_robot'] / r['us_per_robot']:.2f}×" if peer else "n/a"
        print(f"| {r['config']} | {r['us_per_call']:.1f} | {r['us_per_robot']:.3f} | {ratio} |")
    one = rows[0]["us_per_call"]
    batch = next(r["us_per_call"] for r in rows if r["config"] == "asym-biped, batch N=1024")
    print(f"\nD + H per call: one robot {one:.2f} µs (target <= {TARGET_ONE_US:g}: "
          f"{'met' if one <= TARGET_ONE_US else 'NOT met'}), batch of 1024 {batch:.0f} µs "
          f"(target <= {TARGET_1024_US:g}: {'met' if batch <= TARGET_1024_US else 'NOT met'})")
    if peer:
        print(f"agreement with MuJoCo: max |D - D_mj| = {peer['max_abs_D_difference']:.1e}, "
              f"max |H - H_mj| = {peer['max_abs_H_difference']:.1e}")
    if compile_s:
        print(f"model kernels, fresh process: {compile_s['cold_s']:.1f} s with an empty numba cache, "
              f"{compile_s['warm_s']:.2f} s with the cache filled")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the figures to this JSON file")
    parser.add_argument("--repeat", type=int, default=5, help="best of R runs (default 5)")
    parser.add_argument("--compile-times", action="store_true",
                        help="also time the kernels' compilation in fresh processes (cold cache: ~30 s)")
    args = parser.parse_args(argv)

    params = BipedParams()
    model = BipedModel(params)
    rng = np.random.default_rng(0)
    q = 0.3 * rng.standard_normal(8)
    dq = rng.standard_normal(8)
    model.dynamics(q, dq, Stance.LEFT)  # load (or compile) the kernels before timing
    model.dynamics(np.stack([q, q]), np.stack([dq, dq]), np.array([1, 2]))
    rows = bench_model(model, q, dq, rng, args.repeat)

    peer = None
    try:
        t_mj, D_mj, H_mj, version = bench_mujoco(params, q, dq, args.repeat)
    except ImportError:
        print("mujoco is not installed (pip install 'asym-biped[bench]'): no speed peer")
    else:
        D, H = model.dynamics(q, dq, Stance.LEFT)
        peer = {"config": f"MuJoCo {version} mj_forward + mj_fullM, 1 robot", "n": 1,
                "us_per_call": t_mj * 1e6, "us_per_robot": t_mj * 1e6,
                "max_abs_D_difference": float(np.max(np.abs(D - D_mj))),
                "max_abs_H_difference": float(np.max(np.abs(H - H_mj)))}
        rows.append(peer)
    compile_s = compile_times() if args.compile_times else None
    print_report(rows, peer, compile_s)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "compile_times": compile_s}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
