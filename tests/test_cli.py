"""Tests of the ``asym-biped`` command-line entry point."""

import subprocess
import sys

import pytest

from training.cli import main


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


@pytest.mark.parametrize("package", ["asym_biped_env", "training"])
def test_module_help_lists_every_subcommand(package):
    proc = subprocess.run([sys.executable, "-m", package, "--help"], check=False, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    for command in ("demo", "gait", "reproduce", "evaluate", "train", "search", "animate"):
        assert command in proc.stdout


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
