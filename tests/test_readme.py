"""Every ```python block of README.md runs on its own, from the repository root (issue 9, item 7)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"^```python\n(.*?)^```", (ROOT / "README.md").read_text(encoding="utf-8"),
                    flags=re.S | re.M)
#: Blocks that build the full paper grid (196,344 states) are slow.
SLOW = ("paper_grid(", "PaperGrid")
#: The optional packages a block needs (skipped when one is missing).
NEEDS = {"gymnasium": "gymnasium", "stormpy": "stormpy", "mdptoolbox": "mdptoolbox",
         "matplotlib": "matplotlib"}


def _params():
    for k, code in enumerate(BLOCKS):
        first = next(line for line in code.splitlines() if line.strip())
        marks = [pytest.mark.slow] if any(x in code for x in SLOW) else []
        yield pytest.param(code, id=f"block{k}-{first[:30]}", marks=marks)


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 8


@pytest.mark.parametrize("code", list(_params()))
def test_readme_block_runs_on_its_own(code, monkeypatch):
    for word, module in NEEDS.items():
        if re.search(rf"^\s*(import|from) {word}\b", code, flags=re.M):
            pytest.importorskip(module)
    monkeypatch.chdir(ROOT)
    exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})  # noqa: S102
