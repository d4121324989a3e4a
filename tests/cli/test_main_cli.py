"""``survival-em COMMAND``: solve, and verify / groundtruth / sweep handed the rest of the argv."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from survival_em.cli import main as cli_main

REPO = Path(__file__).resolve().parents[2]


def _code(argv):
    try:
        return cli_main.main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize("command, module", [
    ("verify", "survival_em.verify.cli"), ("groundtruth", "survival_em.rl.groundtruth"),
    ("sweep", "survival_em.sweep.cli"), ("solve", "survival_em.cli.solve"),
])
def test_each_command_gets_the_rest_of_the_argv(monkeypatch, command, module):
    import importlib

    seen = []
    monkeypatch.setattr(importlib.import_module(module), "main", lambda argv: seen.append(argv) or 7)
    assert cli_main.main([command, "--model", "random:1", "--horizon", "3"]) == 7
    assert seen == [["--model", "random:1", "--horizon", "3"]]


@pytest.mark.parametrize("argv, match", [
    ([], "expected a command: solve, verify, groundtruth, sweep"),
    (["fly"], "`COMMAND` 'fly': expected one of solve"),
    (["--fly"], "unrecognized arguments: --fly"),
])
def test_a_missing_or_unknown_command_is_one_line_and_exit_2(capsys, argv, match):
    assert _code(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and match in err


def test_help_lists_the_commands(capsys):
    assert _code(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in cli_main.COMMANDS)


def test_solve_through_the_top_level_command(capsys):
    assert cli_main.main(["solve", "random:0", "--horizon", "5", "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["horizon"] == 5


def test_python_dash_m_survival_em_cli_runs_main():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "survival_em.cli", "solve", "random:0", "--horizon", "5",
                           "--quiet"], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("survival    max P(survive 5) = ")
    bad = subprocess.run([sys.executable, "-m", "survival_em.cli", "solve", "random:0", "--horizon", "0"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_the_console_script_is_this_main():
    import tomllib

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    module, _, name = scripts["survival-em"].partition(":")
    assert (module, name) == ("survival_em.cli.main", "main")
