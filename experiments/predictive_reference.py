"""Study: ``EventBasedController(design="predictive")`` on the model-error suite's conditions (issue 24).

The planning reference steps 10-100 times slower than the linear designs where it searches, so
``asym-biped evaluate --suite model_error --agent reference:predictive`` (23 conditions in each
mode, 100 episodes each) takes hours. This runs it on the conditions named, through the
evaluation's own rollout (``training.rollout.run_condition``, the same seeded episodes as the
suite), beside the evaluation's reference, and writes a row per condition as it finishes
(resumable: conditions already in ``--json`` are skipped).

    python experiments/predictive_reference.py --conditions nominal torso_mass+5% L1+0.5% ...
        [--episodes 100] [--mode hzd] [--json OUT]

A condition is ``nominal`` (the paper's box, the gait's robot), ``param_noiseS`` (say
``param_noise0.01``) or a robot of ``training.robots.MODEL_ERRORS``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
from collections.abc import Sequence

from training.agents import load_agent
from training.conditions import Condition
from training.robots import MODEL_ERRORS
from training.rollout import run_condition
from training.statistics import wilson_interval

METHODS = ("predictive", "reference")


def condition(name: str, mode: str) -> Condition:
    """The evaluation's condition called ``name`` (module docstring) in ``mode``."""
    if name == "nominal":
        return Condition("paper", mode=mode)
    if name.startswith("param_noise"):
        return Condition("model_error", "heuristic", 1.0, mode=mode, param_noise=float(name[len("param_noise"):]))
    if name not in MODEL_ERRORS:
        raise ValueError(f"unknown condition {name!r}; expected 'nominal', 'param_noiseS' or one of {MODEL_ERRORS}")
    return Condition("model_error", "heuristic", 1.0, name, mode)


def run(name: str, mode: str, episodes: int) -> dict:
    """Each method's success and failures on the condition, and the wall time of each."""
    policies = {"predictive": load_agent("reference:predictive"), "reference": "reference"}
    results = run_condition(condition(name, mode), policies, episodes, 0, {})
    return {m: {"successes": round(results[m]["success_rate"] * episodes), "episodes": episodes,
                "failures": results[m].get("failures"), "wall_time": results[m]["wall_time"]} for m in METHODS}


def table(rows: dict) -> list[str]:
    lines = ["| condition | predictive | reference (identified) | predictive's time per episode |", "|---|---|---|---|"]
    for name, row in rows.items():
        cells = []
        for m in METHODS:
            k, n = row[m]["successes"], row[m]["episodes"]
            lo, hi = wilson_interval(k, n)
            cells.append(f"{100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]")
        seconds = row["predictive"]["wall_time"] / row["predictive"]["episodes"]
        lines.append(f"| {name} | {cells[0]} | {cells[1]} | {seconds:.1f} s |")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--conditions", nargs="+", required=True, help="nominal, param_noiseS or MODEL_ERRORS robots")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--mode", choices=("hzd", "full"), default="hzd")
    parser.add_argument("--json", help="write (and resume from) the rows in this JSON file")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, found {args.episodes}")
    try:
        for name in args.conditions:
            condition(name, args.mode)
    except ValueError as exc:
        parser.error(str(exc))
    path = pathlib.Path(args.json) if args.json else None
    rows = json.loads(path.read_text()) if path and path.is_file() else {}
    for name in args.conditions:
        if name in rows:
            continue
        start = time.perf_counter()
        rows[name] = run(name, args.mode, args.episodes)
        print(f"{name}: {json.dumps(rows[name])} ({time.perf_counter() - start:.0f} s)", flush=True)
        if path:
            path.write_text(json.dumps(rows, indent=1))
    print("\n".join(table(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
