"""Tests of the ``asym-biped`` command-line entry point."""

import subprocess
import sys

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
