"""Benchmark: the first compile of the simulation kernels, and a later process's start.

Runs one script twice in fresh processes with ``NUMBA_CACHE_DIR`` set to an empty temporary
directory: it imports the package, makes one walking step of the single env in each mode
(``hzd``, ``full``) and one step of a vector env of 4 robots. The first run compiles every
kernel those need into the empty cache; the second loads them from it. Each figure is the
wall time of the whole process (interpreter start-up included).

    python benchmarks/bench_compile.py [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

SCRIPT = """
import gymnasium as gym
import numpy as np
import asym_biped_env  # noqa: F401 - registers AsymBiped-v0

for mode in ("hzd", "full"):
    env = gym.make("AsymBiped-v0", mode=mode)
    env.reset(seed=0)
    env.step(np.zeros(6, dtype=np.float32))
vec = gym.make_vec("AsymBiped-v0", num_envs=4)
vec.reset(seed=0)
vec.step(np.zeros((4, 6), dtype=np.float32))
"""


def _timed_run(cache: str) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", SCRIPT], check=True, env=env, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the figures to this JSON file")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as cache:
        first = _timed_run(cache)
        second = _timed_run(cache)
    figures = {"first_process_s": first, "second_process_s": second}
    print(f"first process (compiles into an empty cache): {first:.1f} s; a second process: {second:.1f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
