"""The evaluation's report: tables, plots, the results files and ``asym-biped evaluate``.

Aggregates over the conditions (IQM and mean with stratified-bootstrap intervals, rliable) come
from :mod:`training.statistics` when the ``stats`` extra is installed. matplotlib is imported
only when a plot is written.
"""

from __future__ import annotations

import collections
import json
import pathlib
from typing import Any

import numpy as np

from asym_biped_env.published import PAPER_WALK_STEPS
from training.agents import load_agent
from training.conditions import Condition
from training.robots import LEG_SEGMENTS
from training.rollout import jsonable, run_suite
from training.statistics import aggregate, wilson_interval

__all__ = ["method_groups", "add_aggregates", "format_table", "format_pooled_table", "format_model_error_table",
           "short_table", "write_plots", "write_results", "evaluate_main"]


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


# --------------------------------------------------------------------- tables
def _fmt(v: float | None, pct: bool = False) -> str:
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
    if any(c["group"] == "model_error" for c in results["conditions"]):
        lines += ["", *format_model_error_table(results, groups)]
    if results.get("aggregates"):
        lines += ["", ("Over all conditions (rliable; score = share of the steps walked per episode; 95 % "
                       "stratified-bootstrap intervals):"), "",
                  "| method | runs x conditions | IQM | mean |", "|---|---|---|---|"]
        for name, a in results["aggregates"].items():
            lines.append(f"| {name} | {a['runs']} x {a['conditions']} | {a['iqm'][1]:.3f} [{a['iqm'][0]:.3f}, "
                         f"{a['iqm'][2]:.3f}] | {a['mean'][1]:.3f} [{a['mean'][0]:.3f}, {a['mean'][2]:.3f}] |")
    return "\n".join(lines) + "\n"


def _pooled_success(condition: dict | list[dict], members: list[str]) -> tuple[float, float, float]:
    """(rate, Wilson low, Wilson high) of the episodes of ``members`` pooled (over several
    conditions when given a list)."""
    runs = [c["results"][m] for c in (condition if isinstance(condition, list) else [condition]) for m in members]
    n = sum(len(r["steps"]) for r in runs)
    wins = sum(round(r["success_rate"] * len(r["steps"])) for r in runs)
    return (wins / n, *wilson_interval(wins, n))


def _success_cell(condition: dict | list[dict], members: list[str]) -> str:
    """``rate % [low, high]``: the pooled success of ``members`` and its 95 % Wilson interval."""
    rate, low, high = _pooled_success(condition, members)
    return f"{_percent(rate)} % [{_percent(low)}, {_percent(high)}]"


def _percent(share: float) -> str:
    """A share in percent: whole numbers, one decimal below 1 % (a pooled interval's bound)."""
    return f"{100 * share:.1f}" if 0 < share < 0.01 else f"{100 * share:.0f}"


def _model_error_rows(conditions: list[dict]) -> list[tuple[str, list[dict]]]:
    """The model-error table's rows of one mode: each param_noise level, each named robot, and
    the leg segments' robots pooled into one row per size of error."""
    rows: list[tuple[str, list[dict]]] = []
    by_size: dict[str, list[dict]] = {}  # the leg segments' errors, by size ("1", "0.5")
    for c in conditions:
        if c["param_noise"] is not None:
            rows.append((f"param_noise {c['param_noise']:g}", [c]))
        elif c["mismatch"][:2] in LEG_SEGMENTS:
            by_size.setdefault(c["mismatch"][3:-1], []).append(c)
        else:
            rows.append((c["mismatch"], [c]))
    for size, segments in by_size.items():
        rows.append((f"each leg segment ±{size} % ({len(segments)} robots pooled)", segments))
    return rows


def format_model_error_table(results: dict, groups: dict[str, list[str]]) -> list[str]:
    """Markdown lines: success under each model error at 1x, per mode and method, with the
    pooled episodes' 95 % Wilson interval."""
    names = list(groups)
    lines = [("Model error at 1x (in full order the inner loop runs on the gait's model; 95 % Wilson "
              "interval):"), "", "| model error | mode | " + " | ".join(names) + " |", "|---" * (len(names) + 2) + "|"]
    for mode in ("hzd", "full"):
        mine = [c for c in results["conditions"] if c["group"] == "model_error" and c["mode"] == mode]
        for label, conds in _model_error_rows(mine):
            lines.append(f"| {label} | {mode} | " + " | ".join(_success_cell(conds, groups[g]) for g in names) + " |")
    return lines


def format_pooled_table(results: dict, groups: dict[str, list[str]]) -> list[str]:
    """Markdown lines: success per condition and method, the seeds of a method pooled, with
    the pooled episodes' 95 % Wilson interval."""
    names = list(groups)
    heads = [f"{g} ({len(groups[g])})" if len(groups[g]) > 1 else g for g in names]
    lines = ["Success per method, its seeds' episodes pooled (95 % Wilson interval):", "",
             "| condition | " + " | ".join(heads) + " |", "|---" * (len(names) + 1) + "|"]
    for c in results["conditions"]:
        lines.append(f"| {c['name']} | " + " | ".join(_success_cell(c, groups[g]) for g in names) + " |")
    return lines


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


# ---------------------------------------------------------------------- plots
def _save(plt: Any, fig: Any, path: pathlib.Path, written: list) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)


def _plot_success_vs_scale(plt: Any, results: dict, out: pathlib.Path, written: list) -> None:
    """Success rate against the perturbation scale, one panel per output set (with a sweep)."""
    by_outputs = collections.defaultdict(list)
    for c in results["conditions"]:
        if c["group"] in ("paper", "basin") and c["mode"] == "hzd" and not c["mismatch"]:
            by_outputs[c["outputs"]].append(c)
    if not any(len(v) > 1 for v in by_outputs.values()):
        return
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


def _plot_portraits(plt: Any, results: dict, out: pathlib.Path, written: list) -> None:
    """The recorded episodes' section portraits and deviation decay, per paper condition."""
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


def _plot_training_curves(plt: Any, training_logs: dict, out: pathlib.Path, written: list) -> None:
    """The agents' EvalCallback returns over their training (the logs that exist)."""
    logs = {k: v for k, v in training_logs.items() if pathlib.Path(v).exists()}
    if not logs:
        return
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
    _plot_success_vs_scale(plt, results, out, written)
    _plot_portraits(plt, results, out, written)
    _plot_training_curves(plt, training_logs or {}, out, written)
    return written


# ---------------------------------------------------------------------- files
def write_results(results: dict, out: str | pathlib.Path, agents: tuple | list = (), plots: bool = True) -> dict:
    """Write ``results.json``, ``results.md`` and the plots into ``out``; their paths."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Any] = {"json": out / "results.json", "table": out / "results.md"}
    paths["json"].write_text(json.dumps(jsonable(results), indent=1) + "\n")
    paths["table"].write_text(format_table(results))
    if plots:
        logs = {}
        for a in agents:
            if not a.algo:  # not an SB3 agent: no training logs
                continue
            run_dir = pathlib.Path(a.path).parent
            if run_dir.name == "checkpoints":
                run_dir = run_dir.parent
            logs[a.algo or run_dir.name] = run_dir / "evaluations.npz"
        paths["plots"] = write_plots(results, out, logs)
    return paths


def evaluate_main(agent_paths: tuple | list = (), suite: str | None = None, out: str = "results",
                  episodes: int | None = None, seed: int = 0, env_kwargs: dict | None = None,
                  max_steps: int = PAPER_WALK_STEPS, plots: bool = True, conditions: list[Condition] | None = None,
                  verbose: bool = True) -> dict:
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
