"""print(result): short tables with the result's own numbers, never array dumps (issue 9, item 4)."""

from __future__ import annotations

import math

import numpy as np

import survival_em as se
from survival_em.rl.reference import ground_truth
from survival_em.rl.scoring import score_policy
from survival_em.verify.checks import CheckResult
from survival_em.verify.cli import format_table
from survival_em.worlds.random_models import random_model


def _lines(text):
    return text.splitlines()


def test_evaluation_em_and_planners_print_short_tables_with_their_numbers():
    model = random_model(2, 300, 3)          # arrays of 300 entries: never printed
    ev = se.evaluate(model, se.uniform_policy(model), 40)
    text = str(ev)
    assert text == repr(ev) and len(_lines(text)) <= 10 and len(text) < 1200
    assert f"{ev.log_survival:.10g}" in text and f"{ev.expected_log_reward:.10g}" in text
    assert "array(41,)" in text
    em = se.run_em(model, 10, 20, progress=False)
    text = str(em)
    assert len(_lines(text)) <= 14
    assert f"{em.history[-1].log_survival:.10g}" in text and "…" in text
    for result in (se.value_iteration(model, 10), se.survival_dp(model, 10)):
        assert len(str(result)) < 1000
    # the fields and numbers are unchanged: still a tuple of the same values
    assert ev._fields[0] == "log_survival" and ev[0] == ev.log_survival


def test_groundtruth_and_score_name_truncated_and_infinite_discounted_values():
    model = random_model(1, 5, 3)
    gt = ground_truth(model, 12, 0.9)
    text = str(gt)
    assert "truncated at T" in text and "infinite-horizon" in text
    rows = {line.split("  ")[1].strip(): line for line in _lines(text) if line.startswith("  ")
            and not line.startswith("  -")}
    assert gt.value_iteration.discounted_horizon == 12 and rows["value iteration"].endswith("t < 12")
    assert gt.discounted_value_iteration.discounted_horizon is None
    assert rows["discounted VI"].endswith("∞")
    assert f"{gt.max_discounted_value:.10g}" in rows["optimum"]
    score = score_policy(model, se.uniform_policy(model), 12, discount=0.9, ground_truth=gt)
    text = str(score)
    assert len(_lines(text)) <= 8
    assert f"{score.regret.log_survival:.10g}" in text


def test_a_skipped_check_is_reported_as_skipped():
    rows = [CheckResult("S1", "survival DP = Storm (stormpy not installed)", math.nan, 1e-12,
                        True, False, {"skipped": "stormpy is not installed"}, "tiny random models"),
            CheckResult("C9", "a gap", 0.1, 1e-10, True, True, None, "m")]
    lines = _lines(format_table(rows))
    assert lines[2].endswith("skipped") and "nan" not in lines[2]
    assert lines[3].endswith("finding")
    assert np.isnan(rows[0].residual)
