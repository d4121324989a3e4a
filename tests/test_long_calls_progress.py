"""Long library calls show progress and can be told not to (issue 21, item 3).

``score_policy``, ``ground_truth``, ``grid_lifetime_stats`` and ``policy_class_ordering`` take
``progress``: off a terminal, ``True`` (and the default ``None``) print ``desc: n/N unit (p %),
t s`` on stderr every interval while the run lasts, ``False`` prints nothing, and the result is
the same either way.

The interval is cut to 0.01 s and one inner call of each run waits for the next line before it
goes on, so a line is printed at a known stage however fast or loaded the machine is.
"""

from __future__ import annotations

import io
import re
import threading
import time

import numpy as np
import pytest

from survival_em.core import progress as _progress
from survival_em.core.policy import uniform_policy
from survival_em.pomdp import bounds, ordering
from survival_em.rl import lifetime, reference, scoring
from survival_em.rl.reference import ground_truth
from survival_em.worlds.grid import paper_grid
from survival_em.worlds.random_models import random_model

HORIZON = 12


class _Stderr(io.StringIO):
    """A stderr that signals each write, so that a run can wait for its next line."""

    def __init__(self):
        super().__init__()
        self.written = threading.Event()

    def write(self, text: str) -> int:
        n = super().write(text)
        self.written.set()
        return n


@pytest.fixture(scope="module")
def small_grid():
    return paper_grid(width=2, height=2, battery_max=12, battery_start=8, optimum=8, scale=40,
                      recharge=3, battery_bins=4)


@pytest.fixture(scope="module")
def calls(small_grid):
    """name -> (run(progress), the inner call that waits for a line, that line, any line)."""
    policy = uniform_policy(small_grid)
    truth = ground_truth(small_grid, HORIZON)
    pomdp = random_model(0, 3, 2, 2)
    # A line may come before the first stage is named (the reporter's clock starts first).
    score_stage = r"score_policy(: (ground truth|forward pass|discounted value))?"
    return {
        "score_policy": (
            lambda p: scoring.score_policy(small_grid, policy, HORIZON, progress=p),
            (scoring, "evaluate"),
            r"score_policy: forward pass: 1/3 stages \(33 %\), \d+ s",
            score_stage + r": [0-3]/3 stages \(\d+ %\), \d+ s"),
        "score_policy with a ground truth": (
            lambda p: scoring.score_policy(small_grid, policy, HORIZON, ground_truth=truth,
                                           progress=p),
            (scoring, "evaluate"),
            r"score_policy: forward pass: 0/2 stages \(0 %\), \d+ s",
            score_stage + r": [0-2]/2 stages \(\d+ %\), \d+ s"),
        "ground_truth": (
            lambda p: ground_truth(small_grid, HORIZON, progress=p),
            (reference, "survival_dp"),
            r"ground_truth: survival DP: 1/7 stages \(14 %\), \d+ s",
            r"ground_truth(: [^:]+)?: [0-7]/7 stages \(\d+ %\), \d+ s"),
        "grid_lifetime_stats": (
            lambda p: lifetime.grid_lifetime_stats(small_grid, policy, HORIZON, max_count=4,
                                                   progress=p),
            (lifetime, "_push_matrix"),
            rf"grid_lifetime_stats: 0/{HORIZON} steps \(0 %\), \d+ s",
            rf"grid_lifetime_stats: \d+/{HORIZON} steps \(\d+ %\), \d+ s"),
        "policy_class_ordering": (
            lambda p: ordering.policy_class_ordering(pomdp, 3, seeds=(0,), em_iterations=2,
                                                     progress=p),
            (ordering, "observation_posterior_em"),
            r"policy_class_ordering: memoryless posterior EM, uniform start: 3/11 stages \(27 %\),"
            r" \d+ s",
            r"policy_class_ordering(: [^:]+)?: \d+/11 stages \(\d+ %\), \d+ s"),
        "pomdp_bounds": (
            lambda p: bounds.pomdp_bounds(pomdp, 4, n_beliefs=8, progress=p),
            (bounds, "evaluate_plan"),
            r"pomdp_bounds: exact value of the plan: 2/5 stages \(40 %\), \d+ s",
            r"pomdp_bounds(: [^:]+)?: [0-5]/5 stages \(\d+ %\), \d+ s"),
    }


NAMES = ["score_policy", "score_policy with a ground truth", "ground_truth",
         "grid_lifetime_stats", "policy_class_ordering", "pomdp_bounds"]


@pytest.fixture
def stderr(monkeypatch):
    """The reporters' stream and interval (their defaults, stderr and 10 s, are read at each call:
    pytest resets ``sys.stderr`` between a fixture and its test, so it is not patched), on 100
    columns (a line is cut to the width: the full line must fit)."""
    stream = _Stderr()
    monkeypatch.setenv("COLUMNS", "100")
    monkeypatch.setitem(_progress.progress.__kwdefaults__, "stream", stream)
    monkeypatch.setitem(_progress.progress.__kwdefaults__, "interval", 0.01)
    return stream


def _pausing(monkeypatch, target, pause):
    module, name = target
    inner = getattr(module, name)

    def paused(*args, **kwargs):
        pause()
        return inner(*args, **kwargs)

    monkeypatch.setattr(module, name, paused)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("progress", [True, None])
def test_a_long_call_prints_progress_lines_off_a_terminal(calls, name, progress, stderr,
                                                          monkeypatch):
    run, target, at_stage, any_line = calls[name]

    def next_line():
        stderr.written.clear()
        assert stderr.written.wait(60), "no progress line within 60 s"

    _pausing(monkeypatch, target, next_line)
    run(progress)
    lines = stderr.getvalue().splitlines()
    assert any(re.fullmatch(at_stage, line) for line in lines), lines
    assert all(re.fullmatch(any_line, line) for line in lines), lines


@pytest.mark.parametrize("name", NAMES)
def test_progress_false_prints_nothing_and_the_result_is_the_same(calls, name, stderr,
                                                                  monkeypatch):
    run, target, _, _ = calls[name]
    _pausing(monkeypatch, target, lambda: time.sleep(0.05))  # room for lines, were any due
    silent = run(False)
    assert stderr.getvalue() == ""
    np.testing.assert_equal(run(True), silent)
