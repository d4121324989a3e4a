"""The verify table and --explain for a terminal (issue 21, item 1): every line fits the width,
the columns a reader scans stay visible, the rest is in --explain and the --json report,
colour only on a terminal and never with NO_COLOR."""

from __future__ import annotations

import io
import json
import math
import os
import re
from pathlib import Path

import pytest
from rich.cells import cell_len

from survival_em.core.display import DEFAULT_WIDTH, MIN_WIDTH, terminal_width
from survival_em.verify import report
from survival_em.verify.checks import CheckResult
from survival_em.verify.cli import main

DATA = Path(__file__).resolve().parents[1] / "data"
LONG = "a statement long enough to be cut: " + "x" * 150 + " END"
COLOUR = re.compile(r"\x1b\[[0-9;]*(3[0-9]|9[0-7])[0-9;]*m")  # a foreground colour


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _rows(about_a="m", about_b="m"):
    return [CheckResult("P1", LONG, 1.25e-15, 1e-10, True, about=about_a, method="a vs b",
                        detail={"x": 0.1, "nested": {"y": [1, 2]}}),
            CheckResult("C9", "a gap", 0.0953, 1e-10, True, True, about=about_b),
            CheckResult("S1", "skipped row", math.nan, 1e-12, True, detail={"skipped": "no storm"},
                        about=about_a),
            CheckResult("C4", "a failure", 3e-3, 1e-10, False, about=about_a)]


def _widest(text: str) -> int:
    return max(cell_len(line) for line in text.splitlines())


@pytest.fixture(autouse=True)
def _no_columns(monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)
    monkeypatch.delenv("NO_COLOR", raising=False)
    monkeypatch.delenv("FORCE_COLOR", raising=False)


@pytest.mark.parametrize("width", [MIN_WIDTH, 100, 160])
def test_table_fits_the_width_and_keeps_id_residual_tolerance_and_verdict(width):
    text = report.format_table(_rows(), width)
    assert _widest(text) <= width
    lines = {line.split()[0]: line for line in text.splitlines()[3:]}
    assert lines["P1"].endswith("1.25e-15   1e-10   pass") and "…" in lines["P1"]
    assert "END" not in text                       # the statement was cut, not the numbers
    assert lines["C9"].endswith("9.53e-02       -   finding")
    assert lines["S1"].endswith("-       -   skipped") and "nan" not in lines["S1"]
    assert lines["C4"].endswith("FAIL")
    assert not any(line != line.rstrip() for line in text.splitlines())


def test_a_shared_about_is_one_line_above_the_table_and_no_column():
    lines = report.format_table(_rows(), 100).splitlines()
    assert lines[0] == "rows about m"
    assert lines[1].split() == ["id", "check", "residual", "tol", "verdict"]


def test_other_abouts_get_short_codes_and_a_legend():
    rows = _rows("tiger (hidden state)", "tiger (hidden state) + built-in example")
    rows.append(CheckResult("Q2", "a POMDP row", 0.0, 1e-10, True, about="tiger"))
    rows.append(CheckResult("R1", "a tiny row", 0.0, 1e-10, True, about="tiny random models"))
    lines = report.format_table(rows, 100).splitlines()
    assert lines[0].startswith("rows about tiger (hidden state), except where")
    assert lines[1].split()[:2] == ["id", "about"]
    by_id = {line.split()[0]: line.split() for line in lines[3:-1]}
    assert by_id["C9"][1] == "hidden+example" and by_id["Q2"][1] == "model"
    assert by_id["R1"][1] == "tiny" and by_id["P1"][1] != "hidden"   # the common about: blank
    legend = " ".join(" ".join(lines[-2:]).split())
    assert "model = tiger" in legend and "tiny = tiny random models" in legend
    assert "hidden = tiger's hidden-state MDP" in legend


def test_two_names_with_one_code_keep_their_full_about():
    rows = _rows("m") + [CheckResult("Q1", "q", 0.0, 1e-10, True, about="other"),
                         CheckResult("Q2", "q", 0.0, 1e-10, True, about="third")]
    text = report.format_table(rows, 120)
    assert "other" in text and "third" in text and "about:" not in text


def test_explain_prints_the_full_record_within_the_width():
    text = report.format_explain(_rows(), {"P1", "X3"}, 80,
                                 missing_hint=lambda rid: f" (hint for {rid})")
    assert _widest(text) <= 80
    flat = " ".join(text.split())
    assert "END" in flat and "a vs b" in flat and "x = 0.1" in flat and "y = [1, 2]" in flat
    assert "1.25e-15" in flat and "1e-10" in flat
    assert "X3: no row with this id in this run (hint for X3)" in flat
    assert report.format_explain(_rows(), "all", 100).count("verdict") == 4


def test_colour_only_on_a_terminal_and_never_with_no_color(monkeypatch):
    plain = io.StringIO()
    report.print_table(_rows(), plain, 100)
    assert plain.getvalue() == report.format_table(_rows(), 100) + "\n"
    terminal = _Terminal()
    report.print_table(_rows(), terminal, 100)
    assert COLOUR.search(terminal.getvalue())
    assert _widest(re.sub(r"\x1b\[[0-9;]*m", "", terminal.getvalue())) <= 100
    monkeypatch.setenv("NO_COLOR", "1")
    terminal = _Terminal()
    report.print_table(_rows(), terminal, 100)
    report.print_explain(_rows(), "all", terminal, 100)
    assert not COLOUR.search(terminal.getvalue())


def test_terminal_width_reads_columns_then_the_terminal_else_100(monkeypatch):
    assert terminal_width(io.StringIO()) == DEFAULT_WIDTH == 100
    monkeypatch.setattr("shutil.get_terminal_size", lambda fallback: os.terminal_size((132, 40)))
    assert terminal_width(_Terminal()) == 132
    assert terminal_width(io.StringIO()) == 100    # not a terminal: its size is not asked
    monkeypatch.setenv("COLUMNS", "120")
    assert terminal_width(io.StringIO()) == 120 and terminal_width(_Terminal()) == 120
    monkeypatch.setenv("COLUMNS", "20")
    assert terminal_width(io.StringIO()) == MIN_WIDTH
    monkeypatch.setenv("COLUMNS", "wide")
    assert terminal_width(io.StringIO()) == 100


@pytest.mark.parametrize("model", ["random:3", str(DATA / "tiger.95.POMDP")])
def test_every_line_verify_prints_fits_100_columns(model, monkeypatch, capsys, tmp_path):
    """COLUMNS=100: the summary, the table, --explain all, the verdict line; the --json report
    keeps every row's full statement, about, method and detail."""
    monkeypatch.setenv("COLUMNS", "100")
    path = tmp_path / "r.json"
    assert main(["--model", model, "--horizon", "10", "--explain", "all", "--json", str(path)]) == 0
    captured = capsys.readouterr()
    for stream in (captured.out, captured.err):
        assert not stream or _widest(stream) <= 100
    checks = json.loads(path.read_text())["checks"]
    assert all({"statement", "about", "method", "detail"} <= set(c) for c in checks)
    table = captured.out.split("\n\n")[1]
    ids = [line.split()[0] for line in table.splitlines() if re.match(r"[A-Z]\d+ ", line)]
    assert ids == [c["id"] for c in checks]
    flat = " ".join(captured.out.split())
    for c in checks:       # --explain all: every statement in full
        assert " ".join(c["statement"].split()) in flat
    assert re.search(r"^\d+ passed, 0 failed", captured.out.splitlines()[-1])


def test_explain_names_a_missing_row_and_refuses_unknown_ids(capsys):
    assert main(["--model", "random:1", "--horizon", "4", "--claims", "P1", "--explain", "P1,R1",
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "P1  pass" in out and "R1: no row with this id in this run (--self-check" in out
    with pytest.raises(SystemExit) as exc:
        main(["--model", "random:1", "--explain", "Z9"])
    assert exc.value.code == 2 and "`--explain` 'Z9'" in capsys.readouterr().err
