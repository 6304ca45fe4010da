"""Tests of the ``asym-biped`` command-line entry point."""

import subprocess
import sys

import pytest

from asym_biped_env.cli import main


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


def test_module_help_runs():
    proc = subprocess.run(
        [sys.executable, "-m", "asym_biped_env", "--help"],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "demo" in proc.stdout


def test_animate_writes_a_gif_of_the_walk(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    PIL = pytest.importorskip("PIL.Image")
    from training.cli import standalone_main

    out = tmp_path / "walk.gif"
    assert standalone_main(["animate", "--out", str(out), "--steps", "1", "--fps", "10"]) == 0
    printed = capsys.readouterr().out
    assert "1 walking steps" in printed
    frames = int(printed.split(" frames at")[0].rsplit(" ", 1)[1])
    with PIL.open(out) as gif:
        assert gif.n_frames == frames and gif.info["duration"] == 100
    assert standalone_main(["animate", "--out", str(tmp_path / "walk.avi"), "--steps", "1"]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err
