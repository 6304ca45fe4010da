"""Tests of the ``asym-biped`` command-line entry point."""

import argparse
import os
import re
import subprocess
import sys

import pytest

from training.cli import build_parser, main

SUBCOMMANDS = {"demo", "gait", "reproduce", "evaluate", "train", "search", "distill", "animate"}


def test_unknown_subcommand_exits_2_with_usage(capsys):
    try:
        code = main(["no-such-command"])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    assert "usage:" in capsys.readouterr().err


def test_no_subcommand_returns_2_with_usage(capsys):
    assert main([]) == 2
    assert "usage:" in capsys.readouterr().err


def test_the_parser_has_exactly_the_subcommands():
    (subparsers,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    assert set(subparsers.choices) == SUBCOMMANDS


def _listed_subcommands(help_text: str) -> set[str]:
    """The subcommand names of ``--help``'s "positional arguments" section: argparse indents
    each by 4 spaces under COMMAND (and its wrapped help lines further)."""
    section = help_text.split("positional arguments:\n", 1)[1].split("\n\n", 1)[0]
    return set(re.findall(r"^ {4}(\S+)", section, flags=re.MULTILINE))


def test_listed_subcommands_are_whole_names():
    assert _listed_subcommands("positional arguments:\n  COMMAND\n    demo      a demo\n    reproduce\n"
                               "              the paper's results\n\noptions:\n    -h") == {"demo", "reproduce"}


@pytest.mark.parametrize("package", ["asym_biped_env", "training"])
def test_module_help_lists_every_subcommand(package):
    proc = subprocess.run([sys.executable, "-m", package, "--help"], check=False, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "COLUMNS": "80"})
    assert proc.returncode == 0, proc.stderr
    assert _listed_subcommands(proc.stdout) == SUBCOMMANDS


def test_animate_writes_a_gif_of_the_walk(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    PIL = pytest.importorskip("PIL.Image")

    out = tmp_path / "walk.gif"
    assert main(["animate", "--out", str(out), "--steps", "1", "--fps", "10"]) == 0
    printed = capsys.readouterr().out
    assert "1 walking steps" in printed
    frames = int(printed.split(" frames at")[0].rsplit(" ", 1)[1])
    with PIL.open(out) as gif:
        assert gif.n_frames == frames and gif.info["duration"] == 100
    assert main(["animate", "--out", str(tmp_path / "walk.avi"), "--steps", "1"]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err


def test_gait_sensitivity_prints_each_fields_row(capsys):
    """`asym-biped gait sensitivity`: a row per parameter, the first step's q2 moving by about 10
    boxes for a leg segment 1 % longer and by less than 1 for a mass."""
    assert main(["gait", "sensitivity"]) == 0
    rows = {line.split("|")[1].strip(): line for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and "---" not in line and "field" not in line}
    assert set(rows) == {"L1", "L2", "L3", "L4", "L5", "W", "m1", "m2", "m3", "m4", "m5"}
    first_q2 = {name: float(row.split("|")[2].split(",")[0]) for name, row in rows.items()}
    assert all(7.0 < abs(first_q2[f]) < 14.0 for f in ("L1", "L2", "L4", "L5")), first_q2
    assert all(abs(first_q2[f]) < 1.0 for f in ("m1", "m2", "m3", "m4", "m5")), first_q2


def test_reproduce_reports_a_gait_it_cannot_differentiate_in_one_line(monkeypatch, capsys):
    """A gait whose perturbed steps fail (say a C1/C2 gait, 1e-4 rad off its roll): status 1 and
    the error on one line, not a traceback."""
    import training.reproduce

    def undifferentiable(*args, **kwargs):
        raise RuntimeError("A_1, F_1: 1 of 36 perturbed steps failed, the first with z_prev +0.0001 in q2")

    monkeypatch.setattr(training.reproduce, "reproduce", undifferentiable)
    assert main(["reproduce", "--no-basins", "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("asym-biped reproduce: error: A_1, F_1: 1 of 36") and err.count("\n") == 1
