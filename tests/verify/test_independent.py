"""``verify.independent``: the Monte Carlo check of C4, the identity (★) of C7, rows D1 and G1."""

from __future__ import annotations

import numpy as np
import pytest

from survival_em.core.policy import uniform_policy
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.verify.independent import (
    check_d1,
    check_g1,
    deterministic_model,
    mc_excess,
    monte_carlo_log_reward,
    star_residual,
)
from survival_em.worlds.random_models import random_model, random_policy


def _gap(model, horizon):
    vi = value_iteration(model, horizon)
    return survival_dp(model, horizon).log_survival - evaluate(model, vi.policy, horizon).log_survival


@pytest.mark.parametrize("seed", range(8))
def test_deterministic_transitions_give_a_zero_gap(seed):
    model = deterministic_model(seed, 6, 3)
    dense = model.dense_transitions()
    assert set(np.unique(dense)) == {0.0, 1.0}  # the condition (a) of proofs/G1
    assert abs(_gap(model, 7)) <= 1e-12
    # and log W_t = V_t state by state (the induction of the proof)
    vi, dp = value_iteration(model, 7), survival_dp(model, 7)
    np.testing.assert_allclose(dp.state_log_survival, vi.state_values, rtol=0, atol=1e-12)


def test_a_model_violating_the_condition_has_a_positive_gap():
    model = random_model(2, 5, 3, survival_per_action=True)  # the D1 model
    assert _gap(model, 20) > 0.1


def test_the_rows_pass_and_report():
    d1, g1 = check_d1(), check_g1(range(6))
    assert d1.passed and d1.detail["values"]["gap_nats"] > 0.2
    assert g1.passed and 0 <= g1.detail["values"]["general_zero_gap"] <= 6


@pytest.mark.parametrize("seed", range(3))
def test_monte_carlo_interval_covers_the_exact_value_and_not_a_shifted_one(seed):
    model = random_model(seed, 5, 3, survival_per_action=True)
    policy = random_policy(np.random.default_rng(seed), model, 6)
    exact = evaluate(model, policy, 6).expected_log_reward
    mc = monte_carlo_log_reward(model, policy, 6, 4000, np.random.default_rng(100 + seed))
    assert mc_excess(mc, exact) == 0.0
    assert mc_excess(mc, exact + 3 * mc.half_width) > 0


@pytest.mark.parametrize("seed", range(4))
def test_star_identity_holds_for_random_markov_policies(seed):
    model = random_model(seed, 4, 3, survival_per_action=seed % 2 == 0)
    rng = np.random.default_rng(seed)
    pi, prior = random_policy(rng, model, 5), random_policy(rng, model, 5)
    assert star_residual(model, pi, prior, 5) <= 1e-12
    assert star_residual(model, pi, uniform_policy(model), 5) <= 1e-12
