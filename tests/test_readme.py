"""The commands and file names of the README and of every ``docs/*.md`` page.

* Every ``asym-biped <command>`` named in a bash block or in backticks is a real subcommand,
  matched exactly against the command line's subparsers (``gait``'s own too), and every full
  command line there parses with the real parser: a renamed option or subcommand fails here.
* The README names every subcommand and every shipped agent (``pretrained:NAME``).
* Every repository path a page names exists: its links and images (relative to the page) and
  every path under the repository's top-level folders. Output paths (after ``--out``,
  ``--json``, ...) and patterns (``<name>``, ``*``) are not checked.
* The README is at most :data:`README_MAX_LINES` lines, ``docs/`` has at least
  :data:`MIN_DOCS_PAGES` pages, and the README's test command is the one ``.ci/run`` runs.

Nothing here compiles a kernel or trains; the README's examples run in test_readme_examples.py.
"""

from __future__ import annotations

import argparse
import functools
import pathlib
import re
import shlex

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 250
MIN_DOCS_PAGES = 4
TOP_FOLDERS = ("asym_biped_env", "controllers", "training", "tests", "benchmarks", "experiments", "docs", ".ci")
OUTPUT_OPTIONS = ("--out", "--json", "--results", "--figure", "--write", "--log-folder")
REPO_PATH = re.compile(r"(?<![\w./~-])((?:%s)/[\w./-]*)" % "|".join(re.escape(f) for f in TOP_FOLDERS))  # noqa: UP031
OUTPUT_PATH = re.compile(r"(?:%s)[ =]+(\S+)" % "|".join(OUTPUT_OPTIONS))  # noqa: UP031
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _name(page: pathlib.Path) -> str:
    return str(page.relative_to(ROOT))


def _blocks(text: str, language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


def _code_spans(text: str) -> list[str]:
    """Inline code of the text outside its fenced blocks."""
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    return re.findall(r"`([^`\n]+)`", prose)


def _without_assignments(command: str) -> str:
    """A shell command without its leading VAR=value words."""
    return re.sub(r"^(?:[A-Z_][A-Z0-9_]*=\S*\s+)+", "", command.strip())


def _bash_commands(text: str) -> list[str]:
    """The commands of the bash blocks: continuations joined, comments dropped, split at && ; &."""
    found = []
    for block in _blocks(text, "bash"):
        for raw in block.replace("\\\n", " ").splitlines():
            line = raw.split(" #")[0]
            found += [_without_assignments(p) for p in re.split(r"&&|;|&(?!&)", line) if p.strip()]
    return found


def _asym_biped_commands(text: str) -> list[str]:
    """Every ``asym-biped ...`` of the bash blocks and of the inline code."""
    spans = [_without_assignments(s) for s in _code_spans(text)]
    return [c for c in _bash_commands(text) + spans if c == "asym-biped" or c.startswith("asym-biped ")]


def _full_commands(text: str) -> list[str]:
    """The commands that can be parsed as written (no "..." and no usage brackets)."""
    return [c for c in _asym_biped_commands(text) if "..." not in c and "[" not in c and c != "asym-biped"]


@functools.cache
def _subcommands() -> dict[str, set[str]]:
    """The command line's subcommands, each with its own subcommands (only ``gait`` has some)."""
    from training.cli import build_parser

    def choices(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
        actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        return dict(actions[0].choices) if actions else {}

    return {name: set(choices(sub)) for name, sub in choices(build_parser()).items()}


def _named_subcommands(text: str) -> list[tuple[str, str | None]]:
    """(subcommand, its own subcommand or None) of every ``asym-biped`` command a text names."""
    named = []
    for command in _asym_biped_commands(text):
        words = command.split()[1:]
        if not words or words[0].startswith("-"):
            continue
        second = words[1] if len(words) > 1 and not words[1].startswith("-") else None
        named.append((words[0], second))
    return named


def _named_paths(page: pathlib.Path, text: str | None = None) -> set[pathlib.Path]:
    """The repository files and folders a page names (its text, or ``text`` as if it were the
    page's): links, and paths under the top folders."""
    text = page.read_text() if text is None else text
    outputs = {p.strip("`\"'),.;:") for p in OUTPUT_PATH.findall(text)}
    paths = set()
    for target in LINK.findall(text):
        if not re.match(r"[a-z]+:", target) and not target.startswith("#"):
            paths.add((page.parent / target.split("#")[0]).resolve())
    for raw in REPO_PATH.findall(text):
        path = raw.rstrip(".,:;")
        if path not in outputs:
            paths.add(ROOT / path)
    return paths


# ----------------------------------------------------------------------------------- commands
@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_every_named_subcommand_exists(page):
    commands = _subcommands()
    named = _named_subcommands(page.read_text())
    unknown = sorted({sub for sub, _ in named if sub not in commands})
    assert not unknown, f"{_name(page)} names asym-biped subcommands that do not exist: {unknown}"
    wrong = sorted({f"{sub} {second}" for sub, second in named if commands.get(sub) and second is not None
                    and second not in commands[sub]})
    assert not wrong, f"{_name(page)} names subcommands that do not exist: {wrong}"


def test_the_readme_names_every_subcommand():
    named = {sub for sub, _ in _named_subcommands(README.read_text())}
    missing = sorted(set(_subcommands()) - named)
    assert not missing, f"the README does not name these subcommands: {missing}"


def test_the_pages_name_commands():
    assert len(_full_commands(README.read_text())) >= 10
    assert sum(len(_full_commands(p.read_text())) for p in PAGES) >= 30


@pytest.mark.parametrize("command", sorted({c for p in PAGES for c in _full_commands(p.read_text())}))
def test_command_parses(command):
    from training.cli import build_parser

    words = shlex.split(command)
    assert words[0] == "asym-biped"
    try:
        build_parser().parse_args(words[1:])
    except SystemExit as exc:  # argparse exits: 0 after --help, 2 on a bad command line
        if exc.code != 0:
            pytest.fail(f"the docs' command does not parse: {command!r} (exit {exc.code})")


def test_the_readme_names_every_shipped_agent():
    from training.agents import pretrained_names

    named = set(re.findall(r"pretrained:([\w-]+)", README.read_text()))
    shipped = set(pretrained_names())
    assert len(shipped) >= 4
    assert named == shipped, f"the README names {sorted(named)}, the shipped agents are {sorted(shipped)}"


# ------------------------------------------------------------------------------------- files
@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_every_named_path_exists(page):
    paths = _named_paths(page)
    assert paths, f"{_name(page)} names no file"
    missing = sorted(str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p) for p in paths if not p.exists())
    assert not missing, f"{_name(page)} names paths that do not exist: {missing}"


def test_the_path_check_can_fail():
    text = "see `docs/no-such-page.md`, [a link](no-such-file.md) and `asym-biped evaluate --out docs/new`"
    named = _named_paths(ROOT / "docs" / "a-page.md", text)
    missing = {str(p.relative_to(ROOT)) for p in named if not p.exists()}
    assert missing == {"docs/no-such-page.md", "docs/no-such-file.md"}


def test_the_subcommand_check_is_exact():
    named = _named_subcommands("`asym-biped eval --suite full` and `asym-biped gait ranks`")
    assert named == [("eval", None), ("gait", "ranks")]
    commands = _subcommands()
    assert "eval" not in commands and "ranks" not in commands["gait"]


# ------------------------------------------------------------------------------------ shape
def test_the_readme_is_short():
    lines = README.read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES})"


def test_docs_has_its_pages():
    pages = sorted(p.name for p in (ROOT / "docs").glob("*.md"))
    assert len(pages) >= MIN_DOCS_PAGES, pages


def test_the_readme_test_command_is_the_one_ci_runs():
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()
          if "python -m pytest" in line and not line.lstrip().startswith("#")]
    readme = [c for block in _blocks(README.read_text(), "bash") for c in block.splitlines()
              if "python -m pytest" in c and c.startswith("pip install")]
    assert len(ci) == 1, ci
    assert readme, "the README gives no test command"
    assert readme[0].strip() == ci[0]
