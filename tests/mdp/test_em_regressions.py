"""Regressions of the soft-Bellman E-step that a two-action model cannot see.

With A = 2 the change π_Q − π^k of a row is (d, −d), so max(π_Q − π^k) equals
max |π_Q − π^k|; with A ≥ 3 a row can change by (−2d, d, d), where they differ.
"""

from __future__ import annotations

import numpy as np
import pytest

from survival_em.core.policy import policy_table
from survival_em.mdp.em import soft_bellman_e_step
from survival_em.worlds.random_models import random_model, random_policy


@pytest.mark.parametrize("seed", range(6))
def test_max_change_is_the_largest_absolute_change_with_three_actions(seed):
    model = random_model(seed, 4, 3, survival_per_action=seed % 2 == 0)
    horizon = 4
    prior = random_policy(np.random.default_rng(100 + seed), model, horizon)
    step = soft_bellman_e_step(model, prior, horizon)
    diff = policy_table(model, step.policy, horizon) - policy_table(model, prior, horizon)
    assert step.max_change == pytest.approx(float(np.max(np.abs(diff))), rel=0, abs=1e-15)


def test_a_change_that_is_largest_downwards_is_reported():
    # Some seed must have its largest |change| as a decrease, else the test above cannot
    # tell max|Δ| from max Δ: assert that case occurs among the seeds used.
    seen = False
    for seed in range(6):
        model = random_model(seed, 4, 3, survival_per_action=seed % 2 == 0)
        prior = random_policy(np.random.default_rng(100 + seed), model, 4)
        step = soft_bellman_e_step(model, prior, 4)
        diff = policy_table(model, step.policy, 4) - policy_table(model, prior, 4)
        seen |= bool(np.max(-diff) > np.max(diff) + 1e-12)
    assert seen
