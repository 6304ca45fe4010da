"""Benchmark: D(q) and H(q, dq) of Eq. 3, single robot and batched, against MuJoCo.

Measures, in one run:

* asym-biped ``BipedModel.dynamics`` (D and H together) for one robot (plain-float path,
  q of shape (8,)) and for batches N = 1 .. 4096 (numpy path, q of shape (N, 8));
* the speed peer: MuJoCo computing the same two quantities (``mj_fullM`` of ``qM`` and
  ``qfrc_bias``) for the same chain, built as MJCF with point masses, one robot per call
  from Python (the way a Gymnasium MuJoCo env drives it);
* the agreement of the two (max |D - D_mj|, max |H - H_mj|) as a check that both compute
  the same thing.

    python benchmarks/bench_dynamics.py [--json OUT] [--repeat R]

Speeds are reported as ratios within this one run; absolute times on a shared 2-core
machine vary by about 30 %.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from asym_biped_env.model.biped import BipedModel, Stance
from asym_biped_env.params import BipedParams

BATCH_SIZES = (1, 16, 64, 256, 1024, 4096)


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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the figures to this JSON file")
    parser.add_argument("--repeat", type=int, default=5, help="best of R runs (default 5)")
    args = parser.parse_args(argv)

    params = BipedParams()
    model = BipedModel(params)
    rng = np.random.default_rng(0)
    q = 0.3 * rng.standard_normal(8)
    dq = rng.standard_normal(8)

    single = _best_time(lambda: model.dynamics(q, dq, Stance.LEFT), args.repeat, 2000)
    rows = [{"config": "asym-biped, 1 robot (plain floats)", "n": 1, "us_per_call": single * 1e6,
             "us_per_robot": single * 1e6}]
    for n in BATCH_SIZES:
        qb = 0.3 * rng.standard_normal((n, 8))
        dqb = rng.standard_normal((n, 8))
        number = max(3, int(20000 // n))
        t = _best_time(lambda: model.dynamics(qb, dqb, Stance.LEFT), args.repeat, number)
        rows.append({"config": f"asym-biped, batch N={n}", "n": n, "us_per_call": t * 1e6,
                     "us_per_robot": t * 1e6 / n})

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

    print("| configuration | µs per call | µs per robot | speed vs MuJoCo, 1 robot |")
    print("|---|---|---|---|")
    for r in rows:
        ratio = f"{peer['us_per_robot'] / r['us_per_robot']:.2f}×" if peer else "n/a"
        print(f"| {r['config']} | {r['us_per_call']:.1f} | {r['us_per_robot']:.2f} | {ratio} |")
    if peer:
        print(f"\nagreement with MuJoCo: max |D - D_mj| = {peer['max_abs_D_difference']:.1e}, "
              f"max |H - H_mj| = {peer['max_abs_H_difference']:.1e}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
