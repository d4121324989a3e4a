"""Progress of a stage without a total (issue 21, item 1): ``desc (t s)`` rather than
``desc: 0 , t s``; live on a terminal, plain lines off one, never wider than the width."""

from __future__ import annotations

import io
import re
import time

import pytest

from survival_em.core import progress as _progress
from survival_em.core.progress import progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def _no_columns(monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)


def _lines_of(bar, seconds: float, stream) -> list[str]:
    time.sleep(seconds)
    bar.close()
    return stream.getvalue().splitlines()


def test_a_stage_without_a_total_reads_desc_and_seconds():
    stream = io.StringIO()
    bar = progress(None, "verify: planning on the model (VI, survival DP, uniform π)", "",
                   interval=0.05, stream=stream)
    lines = _lines_of(bar, 0.2, stream)
    assert lines and all(re.fullmatch(r"verify: planning on the model \(VI, survival DP, uniform π\) "
                                      r"\(\d+ s\)", line) for line in lines), lines


def test_a_count_without_a_total_is_shown_once_there_is_one():
    stream = io.StringIO()
    bar = progress(None, "reading", "files", interval=0.05, stream=stream)
    bar.update(3)
    bar.set_postfix(last="a.npz")
    lines = _lines_of(bar, 0.2, stream)
    assert re.fullmatch(r"reading: 3 files, \d+ s, last=a.npz", lines[-1]), lines


def test_lines_are_cut_to_the_width(monkeypatch):
    monkeypatch.setenv("COLUMNS", "60")
    stream = io.StringIO()
    bar = progress(100, "a very long description " * 5, "it", interval=0.05, stream=stream)
    lines = _lines_of(bar, 0.2, stream)
    assert lines and all(len(line) <= 60 and line.endswith("…") for line in lines)


def test_on_a_terminal_a_stage_without_a_total_is_redrawn_in_place(monkeypatch):
    monkeypatch.setattr(_progress, "REFRESH", 0.05)
    stream = _Terminal()
    bar = progress(None, "verify: EM on the model", "", stream=stream)
    time.sleep(0.3)
    bar.set_description("verify: the claims")
    bar.close()
    out = stream.getvalue()
    assert "\n" not in out                          # rewritten with \r, never scrolled
    draws = [d for d in out.split("\r") if d.strip()]
    assert len(draws) >= 3 and re.fullmatch(r"verify: EM on the model \(\d+ s\)", draws[0])
    assert any(d.startswith("verify: the claims (") for d in draws)
    assert " 0 " not in out and "?" not in out and "it/s" not in out
    count = len(stream.getvalue())
    time.sleep(0.15)
    assert len(stream.getvalue()) == count          # closed: the clock stopped


def test_on_a_terminal_the_description_is_cut_to_its_width(monkeypatch):
    monkeypatch.setenv("COLUMNS", "60")
    stream = _Terminal()
    bar = progress(None, "x" * 200, "", stream=stream)
    bar.close()
    assert all(len(d) <= 60 for d in stream.getvalue().split("\r"))
