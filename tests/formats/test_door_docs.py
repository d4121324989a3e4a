"""Every ```python block of docs/own-models.md ("Your own model") runs on its own, from a
temporary folder (no path in it may depend on where it runs)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[2] / "docs" / "own-models.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```", DOC.read_text(encoding="utf-8"), flags=re.S | re.M)
#: The optional packages a block needs (skipped when one is missing).
NEEDS = {"gymnasium": "gymnasium", "mdptoolbox": "mdptoolbox"}


def test_the_guide_shows_each_door():
    text = "\n".join(BLOCKS)
    assert len(BLOCKS) >= 4
    for door in ("se.SurvivalModel(", "se.load(", "se.from_gymnasium(", "se.from_mdptoolbox("):
        assert door in text


@pytest.mark.parametrize("code", BLOCKS, ids=[f"block{k}" for k in range(len(BLOCKS))])
def test_each_block_runs_on_its_own_from_any_folder(code, tmp_path, monkeypatch, capsys):
    for word, module in NEEDS.items():
        if re.search(rf"^\s*(import|from) {word}\b", code, flags=re.M):
            pytest.importorskip(module)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(DOC), "exec"), {"__name__": "__docs__"})  # noqa: S102
    assert list(tmp_path.iterdir()) == []          # nothing left behind
    out = capsys.readouterr().out
    if "except" in code:                           # the refusal it shows did happen
        assert re.search(r"`|from_mdptoolbox:", out)
