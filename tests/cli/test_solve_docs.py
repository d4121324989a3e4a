"""docs/solve.md runs: its ```python block from a temporary folder, and each ``$ survival-em
solve ...`` block prints what the command prints now."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from survival_em.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[2]
TEXT = (ROOT / "docs" / "solve.md").read_text(encoding="utf-8")
PYTHON = re.findall(r"^```python\n(.*?)^```", TEXT, flags=re.S | re.M)
SHELL = re.findall(r"^```bash\n\$ (survival-em .*?)\n(.*?)^```", TEXT, flags=re.S | re.M)


def test_the_page_has_its_blocks():
    assert len(PYTHON) == 1 and len(SHELL) >= 3


def test_the_python_block_runs_from_any_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    exec(compile(PYTHON[0], "docs/solve.md", "exec"), {"__name__": "__docs__"})
    assert capsys.readouterr().out


@pytest.mark.parametrize("command, expected", SHELL, ids=[c for c, _ in SHELL])
def test_each_sample_output_is_what_solve_prints(monkeypatch, capsys, command, expected):
    argv = shlex.split(command)[1:]
    if any(a.startswith("gym:") for a in argv):
        pytest.importorskip("gymnasium")
    monkeypatch.chdir(ROOT)
    assert cli_main.main(argv) == 0
    assert capsys.readouterr().out == expected
