"""Command-line interface: ``asym-biped <subcommand>``.

Each subcommand is registered by one ``_add_<name>(subparsers)`` function that
creates its parser and binds its handler with ``set_defaults(func=...)``. A
handler takes the parsed ``argparse.Namespace`` and returns an exit code.
Heavy imports happen inside the handlers so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="asym-biped",
        description="Underactuated asymmetric 3-D five-link biped: "
        "Gymnasium environment and event-based controller.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_demo(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # unknown subcommand: SystemExit(2)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_usage(sys.stderr)
        print(f"{parser.prog}: error: a subcommand is required", file=sys.stderr)
        return 2
    return func(args)


if __name__ == "__main__":
    raise SystemExit(main())
