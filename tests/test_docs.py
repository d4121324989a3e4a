"""Every ```python block of docs/*.md runs on its own, from a temporary directory.

A block may not rely on the repository root as its working directory (a reader runs it from
anywhere); a block that needs an optional package is skipped when it is missing.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
NEEDS = {"gymnasium": "gymnasium", "stormpy": "stormpy", "mdptoolbox": "mdptoolbox",
         "matplotlib": "matplotlib"}


def _blocks():
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        for k, code in enumerate(re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)):
            marks = [pytest.mark.slow] if "paper_grid(" in code else []
            yield pytest.param(code, id=f"{path.stem}-{k}", marks=marks)


@pytest.mark.parametrize("code", list(_blocks()))
def test_docs_block_runs_on_its_own(code, tmp_path, monkeypatch):
    for word, module in NEEDS.items():
        if re.search(rf"^\s*(import|from) {word}\b", code, flags=re.M):
            pytest.importorskip(module)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs", "exec"), {"__name__": "__docs__"})  # noqa: S102
