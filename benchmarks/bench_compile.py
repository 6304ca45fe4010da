"""Benchmark: a newcomer's first use from an empty kernel cache, and what later commands compile.

In fresh processes, with ``NUMBA_CACHE_DIR`` an empty temporary directory:

1. ``asym-biped evaluate`` (the README's quick start): its wall time, and the seconds of it
   spent compiling (the first process compiles every entry kernel, in worker processes);
2. the same ``evaluate`` again: the wall time once everything is cached;
3. each later README command, small (``demo``, ``reproduce``, ``animate``, ``train``,
   ``evaluate --suite full``), counting the kernels it compiles: one set of kernels serves
   them all, so every count is 0.

Each figure is a whole process's wall time (interpreter start-up included). Give the figures
of one run, on a machine that runs nothing else.

    python benchmarks/bench_compile.py [--json OUT] [--skip-later]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

# Runs the command line of asym-biped, counting the compiles of the package's kernels
# (numba's compile events) and the seconds they took; prints both as the last stderr line.
LAUNCHER = """
import sys, time, runpy
from numba.core import event
count, depth, start, spent = [0], [0], [0.0], [0.0]
class Count(event.Listener):
    def on_start(self, ev):
        if depth[0] == 0:
            start[0] = time.perf_counter()
        depth[0] += 1
        function = getattr(ev.data.get("dispatcher"), "py_func", None)
        count[0] += bool(function is not None and function.__module__.startswith("asym_biped_env"))
    def on_end(self, ev):
        depth[0] -= 1
        if depth[0] == 0:
            spent[0] += time.perf_counter() - start[0]
event.register("numba:compile", Count())
sys.argv = ["asym-biped", *sys.argv[1:]]
try:
    runpy.run_module("training", run_name="__main__")
finally:
    print(f"COMPILES {count[0]} {spent[0]:.2f}", file=sys.stderr)
"""

LATER = {
    "demo": ["demo"],
    "reproduce": ["reproduce", "--cycles", "2", "--out", "{out}/reproduce"],
    "animate": ["animate", "--out", "{out}/walk.gif", "--steps", "2"],
    "train": ["train", "--algo", "ppo", "--total-timesteps", "256", "--out", "{out}/train"],
    "evaluate --suite full": ["evaluate", "--suite", "full", "--episodes", "1", "--max-steps", "2", "--out",
                              "{out}/full"],
}


def _run(args: list[str], cache: str, out: str) -> dict:
    """One command in a fresh process: wall time, the compile notice's seconds, compiles."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", LAUNCHER, *(a.format(out=out) for a in args)], env=env,
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"asym-biped {' '.join(args)} failed:\n{done.stderr[-3000:]}")
    compiled = [line for line in done.stderr.splitlines() if line.startswith("asym-biped: compiled in")]
    count, spent = done.stderr.strip().splitlines()[-1].split()[1:]
    worker_s = float(compiled[0].split()[3]) if compiled else 0.0
    return {"wall_s": wall, "compiling_s": worker_s + float(spent), "kernels_compiled": int(count)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--json", help="write the figures to this JSON file")
    parser.add_argument("--skip-later", action="store_true", help="only the first and the second evaluate")
    args = parser.parse_args(argv)
    figures: dict = {}
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        figures["first evaluate"] = _run(["evaluate", "--out", f"{out}/first"], cache, out)
        figures["second evaluate"] = _run(["evaluate", "--out", f"{out}/second"], cache, out)
        for name, command in ({} if args.skip_later else LATER).items():
            figures[name] = _run(command, cache, out)
    for name, f in figures.items():
        print(f"{name:24s} {f['wall_s']:7.1f} s in all, {f['compiling_s']:6.1f} s compiling, "
              f"{f['kernels_compiled']} kernels compiled in this process")
    if args.json:
        with open(args.json, "w") as file:
            json.dump(figures, file, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
