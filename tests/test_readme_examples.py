"""The README's and the docs pages' examples run as written (they walk the robot, so they use
the compiled kernels; tests/test_readme.py checks the pages' commands and file names).

* The Python blocks of each page run in order in one namespace, as a reader types them into
  one session: the README's quick-start walk, the docs' examples.
* The quick start's ``asym-biped evaluate`` runs and prints the columns the README explains.
"""

from __future__ import annotations

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
QUICK_START_COLUMNS = ("success", "mean steps", "final dev", "conv/cycle", "converged", "|beta|")


def _python_blocks(page: pathlib.Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)


def test_the_pages_have_examples():
    assert len(_python_blocks(README)) >= 1
    assert sum(len(_python_blocks(p)) for p in PAGES) >= 3


@pytest.mark.parametrize("page", [p for p in PAGES if _python_blocks(p)], ids=lambda p: str(p.relative_to(ROOT)))
def test_python_blocks_run_in_order(page, env_kwargs):
    if env_kwargs:
        pytest.skip("the examples use the shipped gait")
    namespace: dict = {}
    for index, block in enumerate(_python_blocks(page)):
        exec(compile(block, f"{page.name} python block {index}", "exec"), namespace)


def test_quick_start_evaluate_runs(tmp_path, monkeypatch, capsys):
    from training.cli import main

    text = README.read_text()
    assert "pip install -e . && asym-biped evaluate" in text
    monkeypatch.chdir(tmp_path)
    assert main(["evaluate", "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "heuristic/x1" in out
    for column in QUICK_START_COLUMNS:
        assert column in out, column
        assert f"`{column}`" in text, f"the README does not explain the column {column!r}"
    assert (tmp_path / "results" / "results.json").exists()
