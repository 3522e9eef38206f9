"""The snippets the docs mark as runnable (a ``<!-- snippet: run by tests/test_docs_snippets.py -->``
line before the block) run as a reader would paste them: a plain block as a script, a block that
defines ``make_agent(spec)`` as an agent file through ``con-bench evaluate``."""

from __future__ import annotations

import json
import re
import runpy
from pathlib import Path

import pytest

from con_bench.cli import main

DOCS = Path(__file__).resolve().parent.parent / "docs"
MARK = "<!-- snippet: run by tests/test_docs_snippets.py -->"


def marked_snippets() -> list[tuple[str, str]]:
    found = []
    for page in sorted(DOCS.glob("*.md")):
        blocks = re.findall(re.escape(MARK) + r"\n```python\n(.*?)```", page.read_text(), flags=re.DOTALL)
        found += [(f"{page.name}[{i}]", code) for i, code in enumerate(blocks)]
    return found


SNIPPETS = marked_snippets()


def test_the_pages_mark_their_runnable_snippets():
    pages = {name.split("[")[0] for name, _ in SNIPPETS}
    assert {"envs.md", "rl.md", "agents.md"} <= pages


@pytest.mark.slow
@pytest.mark.parametrize("name, code", SNIPPETS, ids=[name for name, _ in SNIPPETS])
def test_a_marked_snippet_runs(name, code, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    script = tmp_path / "snippet.py"
    script.write_text(code)
    if "def make_agent(spec)" not in code:
        runpy.run_path(str(script), run_name="__main__")
        assert capsys.readouterr().out.strip(), f"{name} printed nothing"
        return
    for env_id, steps in (("ConMaze-v0", 200), ("ConRoom-v0", 80)):
        out = tmp_path / env_id
        args = ["evaluate", str(script), "--env", env_id, "--n-envs", "2", "--steps", str(steps), "--workers", "1"]
        assert main([*args, "--batch-size", "2", "--out", str(out)]) == 0, name
        results = json.loads((out / "results.json").read_text())
        assert results["complete"] and results["summary"]["success_rate"]["value"] > 0
