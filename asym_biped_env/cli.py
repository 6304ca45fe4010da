"""The model's subcommands of ``asym-biped``: ``demo`` and ``gait design|plot|rank``.

They need the plant alone. The ``asym-biped`` parser itself, with the subcommands that run a
policy (``reproduce``, ``evaluate``, ``animate``) or train one, is :mod:`training.cli`, which
registers these with :func:`add_model_commands`: ``asym_biped_env`` never imports
``controllers`` or ``training``.

Each subcommand is registered by one ``_add_<name>(subparsers)`` function that
creates its parser and binds its handler with ``set_defaults(func=...)``. A
handler takes the parsed ``argparse.Namespace`` and returns an exit code.
Heavy imports happen inside the handlers so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys


def _cmd_demo(args: argparse.Namespace) -> int:
    from asym_biped_env.model.demo import run_demo

    return int(run_demo())


def _add_demo(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run a short demonstration of the biped model",
        description="Run a short demonstration of the biped model.",
    )
    p.set_defaults(func=_cmd_demo)


def _cmd_gait_design(args: argparse.Namespace) -> int:
    import json
    import pathlib
    import time

    from asym_biped_env.gait.io import save_gait
    from asym_biped_env.gait.pipeline import PIPELINES, NoGaitFound
    from asym_biped_env.params import BipedParams

    params = BipedParams()
    if args.params:
        params = BipedParams.from_dict(json.loads(pathlib.Path(args.params).read_text()))
    start = json.loads(pathlib.Path(args.resume).read_text()) if args.resume else None
    t0 = time.perf_counter()
    extra = {}
    if args.gait != "paper-x1":  # resumable: a checkpoint after every stage
        partial = f"{args.out}.partial.json"
        extra["checkpoint"] = lambda data: save_gait(partial, data)
        print(f"checkpoints go to {partial} (resume with --resume {partial})")
    try:
        data = PIPELINES[args.gait](params, start=start, verbose=not args.quiet, **extra)
    except NoGaitFound as exc:  # the candidate fails a requirement: kept for inspection, not as a gait
        rejected = f"{args.out}.rejected.json"
        save_gait(rejected, exc.data)
        print(f"no gait: {exc}\nthe rejected candidate and its evidence are in {rejected}")
        return 1
    save_gait(args.out, data)
    print(f"wrote {args.out} in {time.perf_counter() - t0:.0f} s")
    return 0


def _cmd_gait_plot(args: argparse.Namespace) -> int:
    from asym_biped_env.gait.io import load_gait
    from asym_biped_env.gait.plots import plot_gait

    for path in plot_gait(load_gait(args.gait), args.out):
        print(f"wrote {path}")
    return 0


def _cmd_gait_rank(args: argparse.Namespace) -> int:
    from asym_biped_env.gait.io import load_gait
    from asym_biped_env.gait.selection import format_ranking, rank_output_selections

    print(format_ranking(rank_output_selections(load_gait(args.gait))))
    return 0


def _cmd_gait_sensitivity(args: argparse.Namespace) -> int:
    import numpy as np

    from asym_biped_env.gait.io import load_gait
    from asym_biped_env.poincare import parameter_sensitivity
    from asym_biped_env.published import PAPER_PERTURBATION

    sens = parameter_sensitivity(load_gait(args.gait))
    box = np.asarray(PAPER_PERTURBATION, dtype=float)
    print("The first step from the gait's start (beta = 0) and the robot's own fixed point z_2*, moved by a "
          "1 % larger field, in boxes of the paper's perturbation (0.01 rad, 0.05 rad/s, 0.05 rad/s):\n")
    print("| field | first step: q2, dtheta, dq2 | fixed point: q2, dtheta, dq2 |\n|---|---|---|")
    for k, field in enumerate(sens.fields):
        first, fixed = (0.01 * m[:, k] / box for m in (sens.first_step, sens.fixed_point))
        print(f"| {field} | " + ", ".join(f"{v:+.2f}" for v in first) + " | " + ", ".join(f"{v:+.2f}" for v in fixed)
              + " |")
    return 0


def _add_gait(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("gait", help="design, plot, rank output selections on, or differentiate a gait",
                              description="Design a periodic gait, plot it, rank output selections on it, or "
                                          "report how its steps move with the robot's parameters.")
    sub = p.add_subparsers(dest="gait_command", metavar="GAIT_COMMAND")
    d = sub.add_parser("design", help="design a periodic asymmetric gait (deterministic)")
    d.add_argument("--out", required=True, help="gait JSON file to write")
    d.add_argument("--gait", choices=("default", "paper-x1", "paper-outputs"), default="default",
                   help="which gait's pipeline to run (default: the default gait; paper-x1 keeps x1^- "
                        "at the published value; paper-outputs tries to keep the paper's C1/C2 decoupling "
                        "non-singular, and on this model refuses its candidate with the evidence)")
    d.add_argument("--params", help="JSON file of BipedParams fields (default: the paper's Fig. 1 robot)")
    d.add_argument("--resume", metavar="GAIT", help="continue the design from a gait file or checkpoint this command "
                                                    "wrote")
    d.add_argument("--quiet", action="store_true")
    d.set_defaults(func=_cmd_gait_design)
    pl = sub.add_parser("plot", help="write the Fig. 3-5 analogues as PNGs")
    pl.add_argument("--gait", help="a shipped gait's name (default, paper-x1) or a gait JSON file "
                                           "(default: the default gait)")
    pl.add_argument("--out", default="results", help="output directory (default ./results)")
    pl.set_defaults(func=_cmd_gait_plot)
    r = sub.add_parser("rank", help="rank output selections by decoupling margin and spectral radius")
    r.add_argument("--gait", help="a shipped gait's name (default, paper-x1) or a gait JSON file "
                                           "(default: the default gait)")
    r.set_defaults(func=_cmd_gait_rank)
    se = sub.add_parser("sensitivity", help="how the first step and the fixed point move with each parameter")
    se.add_argument("--gait", help="a shipped gait's name (default, paper-x1) or a gait JSON file "
                                   "(default: the default gait)")
    se.set_defaults(func=_cmd_gait_sensitivity)

    def _no_sub(args: argparse.Namespace) -> int:
        p.print_usage(sys.stderr)
        print("asym-biped gait: error: choose design, plot, rank or sensitivity", file=sys.stderr)
        return 2

    p.set_defaults(func=_no_sub)


def add_model_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register the subcommands that need the model alone: ``demo`` and ``gait``."""
    _add_demo(subparsers)
    _add_gait(subparsers)
