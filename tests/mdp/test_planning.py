"""Value iteration and the survival DP against brute force, Storm-free."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from survival_em import HorizonError, SurvivalModel, evaluate, survival_dp, value_iteration
from survival_em.verify.oracle import best_deterministic
from survival_em.verify.testing import models, random_model

TOL = {"atol": 1e-10, "rtol": 1e-12}
tiny_mdps = models(max_states=3, max_actions=2, observed=True)


@given(tiny_mdps, st.integers(1, 3))
def test_value_iteration_and_survival_dp_equal_the_best_deterministic_policy(model, horizon):
    best = best_deterministic(model, horizon)
    assert_allclose(value_iteration(model, horizon).value, best.expected_log_reward, **TOL)
    assert_allclose(survival_dp(model, horizon).log_survival, best.log_survival, **TOL)


@given(models(max_states=6, max_actions=3, observed=True), st.integers(1, 10))
def test_planners_values_equal_the_exact_evaluation_of_their_policies(model, horizon):
    vi = value_iteration(model, horizon)
    dp = survival_dp(model, horizon)
    assert_allclose(evaluate(model, vi.policy, horizon).expected_log_reward, vi.value, **TOL)
    assert_allclose(evaluate(model, dp.policy, horizon).log_survival, dp.log_survival, **TOL)


@given(models(max_states=6, max_actions=3, observed=True), st.integers(1, 10))
def test_max_expected_log_reward_le_survival_of_vi_policy_le_survival_dp(model, horizon):
    vi = value_iteration(model, horizon)
    dp = survival_dp(model, horizon)
    vi_survival = evaluate(model, vi.policy, horizon).log_survival
    assert vi.value <= vi_survival + 1e-10
    assert vi_survival <= dp.log_survival + 1e-10


def test_ties_go_to_the_lowest_action_index():
    transitions = np.array([np.eye(2), np.eye(2), np.eye(2)])
    model = SurvivalModel(transitions, [0.5, 0.9], [0.5, 0.5])
    assert np.all(value_iteration(model, 4).policy.table == 0)
    assert np.all(survival_dp(model, 4).policy.table == 0)
    assert np.all(value_iteration(model, discount=0.9).policy.table == 0)


def test_survival_dp_with_survival_per_action_on_a_hand_solved_model():
    # One state, two actions: survival 0.9 or 0.5 per step; the optimum is 0.9^T.
    model = SurvivalModel(np.ones((2, 1, 1)), np.array([[0.9, 0.5]]), [1.0])
    dp = survival_dp(model, 7)
    assert_allclose(dp.log_survival, 7 * np.log(0.9), rtol=1e-14)
    assert np.all(dp.policy.table == 0)


@pytest.mark.parametrize("seed", range(5))
def test_discounted_value_iteration_is_optimal_within_its_error_bound(seed):
    # Optimality certificate, independent of the iteration: evaluate the greedy
    # policy exactly by a linear solve, V = (I − γP_π)⁻¹ r_π, and check that no
    # action improves on it (policy iteration's stopping rule).
    gamma = 0.95
    model = random_model(seed, 6, 3, survival_per_action=seed % 2 == 1)
    vi = value_iteration(model, discount=gamma, tol=1e-11)
    dense = model.dense_transitions()
    acts = vi.policy.table.astype(int)
    p_pi = dense[acts, np.arange(6)]
    r_pi = model.reward[np.arange(6), acts]
    v_pi = np.linalg.solve(np.eye(6) - gamma * p_pi, r_pi)
    q = model.reward + gamma * np.einsum("ast,t->sa", dense, v_pi)
    assert np.all(q.max(axis=1) <= v_pi + 1e-12)
    assert np.max(np.abs(vi.state_values - v_pi)) <= vi.error_bound + 1e-12
    assert vi.error_bound <= 1e-11


def test_value_iteration_argument_errors():
    model = random_model(0, 3, 2)
    with pytest.raises(HorizonError, match="exactly one"):
        value_iteration(model)
    with pytest.raises(HorizonError, match="exactly one"):
        value_iteration(model, 3, discount=0.9)
    with pytest.raises(HorizonError, match="`discount` is 1.0"):
        value_iteration(model, discount=1.0)
    with pytest.raises(HorizonError, match="`horizon` is 0"):
        survival_dp(model, 0)
