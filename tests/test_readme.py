"""README.md is the front door: its set-up lines come first, and every ```python block runs on its
own from a temporary directory (issue 9, item 7; issue 21, item 5)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCKS = re.findall(r"^```python\n(.*?)^```", README, flags=re.S | re.M)
#: Blocks that build the full paper grid (196,344 states) are slow.
SLOW = ("paper_grid(", "PaperGrid")
#: The optional packages a block needs (skipped when one is missing).
NEEDS = {"gymnasium": "gymnasium", "stormpy": "stormpy", "mdptoolbox": "mdptoolbox",
         "matplotlib": "matplotlib"}
#: The two set-up commands that CI and readers take from the top of the README, in this order.
SETUP = ["pip install -e . && python -m survival_em.verify", "pip install -e '.[test]' && pytest"]


def _params():
    for k, code in enumerate(BLOCKS):
        first = next(line for line in code.splitlines() if line.strip())
        marks = [pytest.mark.slow] if any(x in code for x in SLOW) else []
        yield pytest.param(code, id=f"block{k}-{first[:30]}", marks=marks)


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 3


def test_the_readme_opens_with_the_two_setup_commands_in_one_bash_block():
    first = re.search(r"^```(\w*)\n(.*?)^```", README, flags=re.S | re.M)
    assert first is not None and first.group(1) == "bash"
    assert first.group(2).splitlines() == SETUP
    assert README.index(first.group(0)) < README.index("\n## ")


def test_the_readme_is_a_front_door_of_at_most_200_lines():
    assert len(README.splitlines()) <= 200


@pytest.mark.parametrize("code", list(_params()))
def test_readme_block_runs_on_its_own(code, tmp_path, monkeypatch):
    for word, module in NEEDS.items():
        if re.search(rf"^\s*(import|from) {word}\b", code, flags=re.M):
            pytest.importorskip(module)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})  # noqa: S102
