"""The README's commands: every one parses as written, the quick ones run.

* Every ``asym-biped ...`` line of a bash block, and every command in backticks in the text,
  parses with the real command-line parser (a renamed option or subcommand fails here).
* Every ``python benchmarks/<script>.py`` it names exists, and so does every file under
  ``docs/`` that it links or names.
* The Python blocks run as written (the quick-start walk, the mismatch example).
"""

from __future__ import annotations

import pathlib
import re
import shlex

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, flags=re.S)


def _commands() -> list[str]:
    """asym-biped commands of the bash blocks (continuations joined) and of inline code."""
    found = []
    for block in _blocks("bash"):
        text = block.replace("\\\n", " ")
        for raw in text.splitlines():
            line = raw.split(" #")[0].strip()
            parts = (p.strip() for p in re.split(r"&&|;|&(?!&)", line))
            found += [p for p in parts if p.startswith("asym-biped ")]
    for inline in re.findall(r"`(asym-biped [^`]+)`", README):
        if "..." not in inline and "[" not in inline:  # not a usage line ("[--gait NAME]")
            found.append(inline)
    return found


def _split(command: str) -> list[str]:
    words = shlex.split(command)
    return [w for w in words if not re.fullmatch(r"[A-Z_]+=\S*", w)]  # leading VAR=value


def test_the_readme_names_commands():
    assert len(_commands()) >= 15


@pytest.mark.parametrize("command", _commands())
def test_readme_command_parses(command):
    from training.cli import build_parser

    words = _split(command)
    assert words[0] == "asym-biped"
    try:
        build_parser().parse_args(words[1:])
    except SystemExit as exc:  # argparse exits: 0 after --help, 2 on a bad command line
        if exc.code != 0:
            pytest.fail(f"README command does not parse: {command!r} (exit {exc.code})")


def test_readme_scripts_and_files_exist():
    scripts = set(re.findall(r"python (benchmarks/\w+\.py)", README))
    assert scripts, "no benchmark command found"
    files = set(re.findall(r"\((docs/[^)\s]+)\)", README)) | set(re.findall(r"`(docs/[^`\s]+\.\w+)`", README))
    missing = [p for p in sorted(scripts | files) if not (ROOT / p).exists()]
    assert not missing, f"the README names files that do not exist: {missing}"


def test_readme_python_blocks_run_in_order(env_kwargs):
    """Each block continues the one before it, as a reader types them into one session."""
    if env_kwargs:
        pytest.skip("the README's examples use the shipped gait")
    namespace: dict = {}
    blocks = _blocks("python")
    assert len(blocks) >= 2
    for index, block in enumerate(blocks):
        exec(compile(block, f"README.md python block {index}", "exec"), namespace)


def test_readme_quick_start_evaluate_runs(tmp_path, monkeypatch, capsys):
    from training.cli import main

    monkeypatch.chdir(tmp_path)
    assert "pip install -e . && asym-biped evaluate" in README
    assert main(["evaluate", "--no-plots"]) == 0
    assert "heuristic/x1" in capsys.readouterr().out
    assert (tmp_path / "results" / "results.json").exists()
