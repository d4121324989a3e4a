"""Deterministic memoryless policies by enumeration, and the aliased-rooms POMDP."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from numpy.testing import assert_allclose

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import observation_policy
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
from survival_em.pomdp.memoryless import (
    TooManyPolicies,
    aliased_memoryless_optimum,
    aliased_memoryless_values,
    aliased_pomdp,
    best_deterministic_memoryless,
    local_search_memoryless,
    n_memoryless_policies,
)
from survival_em.verify.oracle import brute_force
from survival_em.verify.testing import horizons, models
from survival_em.worlds.random_models import random_model

ATOL = 1e-10
RTOL = 1e-12
TINY = dict(max_states=3, max_actions=2, max_observations=3, observed=False)


@given(model=models(**TINY), horizon=horizons(3))
@settings(max_examples=20)
def test_batched_enumeration_equals_evaluate_on_every_policy(model, horizon):
    fast = best_deterministic_memoryless(model, horizon)
    slow = best_deterministic_memoryless(model, horizon, method="evaluate")
    assert fast.n_policies == slow.n_policies == model.n_actions ** model.n_observations
    assert_allclose(fast.expected_log_reward, slow.expected_log_reward, atol=ATOL, rtol=RTOL)
    assert_allclose(fast.log_survival, slow.log_survival, atol=ATOL, rtol=RTOL)
    for which in ("expected_log_reward", "log_survival"):
        policy = getattr(fast, which + "_policy")
        assert policy.over == "observation" and policy.deterministic
        assert_allclose(getattr(evaluate(model, policy, horizon), which), getattr(fast, which),
                        atol=ATOL, rtol=RTOL)


@pytest.mark.parametrize("seed", range(3))
def test_best_memoryless_policy_matches_the_trajectory_oracle(seed):
    model = random_model(seed, 3, 2, 2, sparse=True)
    best = best_deterministic_memoryless(model, 3)
    bf = brute_force(model, best.log_survival_policy, 3)  # the literal sum over τ, o's included
    assert_allclose(bf.log_survival, best.log_survival, atol=ATOL, rtol=RTOL)
    bf = brute_force(model, best.expected_log_reward_policy, 3)
    assert_allclose(bf.expected_log_reward, best.expected_log_reward, atol=ATOL, rtol=RTOL)


@given(model=models(max_states=3, max_actions=2, observed=True), horizon=horizons(3))
@settings(max_examples=20)
def test_time_varying_memoryless_attains_the_mdp_optimum_when_o_is_s(model, horizon):
    if n_memoryless_policies(model, horizon, time_varying=True) > 5000:
        horizon = 1
    tv = best_deterministic_memoryless(model, horizon, time_varying=True)
    stationary = best_deterministic_memoryless(model, horizon)
    assert_allclose(tv.expected_log_reward, value_iteration(model, horizon).value, atol=ATOL, rtol=RTOL)
    assert_allclose(tv.log_survival, survival_dp(model, horizon).log_survival, atol=ATOL, rtol=RTOL)
    assert tv.expected_log_reward_policy.table.shape == (horizon, model.n_states)
    assert stationary.expected_log_reward <= tv.expected_log_reward + ATOL
    assert stationary.log_survival <= tv.log_survival + ATOL + RTOL * abs(tv.log_survival)


def test_ties_go_to_the_lexicographically_first_policy():
    # every action does the same thing: all A^O policies tie, the first is all zeros
    trans = np.broadcast_to(np.array([[0.5, 0.5], [0.2, 0.8]]), (3, 2, 2)).copy()
    model = SurvivalModel(trans, np.array([0.9, 0.4]), np.array([0.3, 0.7]),
                          np.array([[0.6, 0.4], [0.1, 0.9]]))
    best = best_deterministic_memoryless(model, 3)
    assert best.n_policies == 9
    assert best.expected_log_reward_policy.table.tolist() == [0, 0]
    assert best.log_survival_policy.table.tolist() == [0, 0]


def test_too_many_policies_raises_a_value_error():
    model = random_model(0, 2, 3, 5)
    assert n_memoryless_policies(model) == 3**5
    with pytest.raises(TooManyPolicies, match="max_policies"):
        best_deterministic_memoryless(model, 2, max_policies=100)
    with pytest.raises(TooManyPolicies, match=r"A\^\(O·T\)"):
        best_deterministic_memoryless(model, 4, time_varying=True)
    assert issubclass(TooManyPolicies, ValueError)


def test_local_search_is_a_lower_bound_and_exact_for_its_policy():
    for seed in range(3):
        model = random_model(seed, 3, 3, 3)
        best = best_deterministic_memoryless(model, 3)
        for objective in ("expected_log_reward", "log_survival"):
            found = local_search_memoryless(model, 3, objective=objective,
                                            initial=np.zeros(3, dtype=int))
            assert found.local_optimum
            assert found.value <= getattr(best, objective) + ATOL
            assert_allclose(getattr(evaluate(model, found.policy, 3), objective), found.value,
                            atol=1e-14)


# -- the aliased rooms ----------------------------------------------------------------


@pytest.mark.parametrize("horizon", [1, 2, 5, 10])
def test_aliased_closed_forms_equal_evaluate(horizon):
    model = aliased_pomdp()
    for x in (0.0, 0.13, 0.5, 0.8, 1.0):
        ev = evaluate(model, observation_policy(model, np.array([[x, 1 - x], [0.3, 0.7]])), horizon)
        j, log_s = aliased_memoryless_values(x, horizon)
        assert_allclose(j, ev.expected_log_reward, atol=1e-14, rtol=1e-13)
        assert_allclose(log_s, ev.log_survival, atol=1e-14, rtol=1e-13)


def test_stochastic_memoryless_beats_every_deterministic_one_in_the_aliased_rooms():
    model, horizon = aliased_pomdp(), 10
    det = best_deterministic_memoryless(model, horizon)
    assert det.n_policies == 4
    opt = aliased_memoryless_optimum(horizon)
    assert 0 < opt.expected_log_reward_east < 1 and 0 < opt.log_survival_east < 1
    assert opt.expected_log_reward > det.expected_log_reward + 0.3  # −0.4925 vs −0.8365
    assert opt.log_survival > det.log_survival + 0.2  # −0.4116 vs −0.6117
    # the optimum is attained by the stochastic policy it names
    for value, x, which in ((opt.expected_log_reward, opt.expected_log_reward_east, "expected_log_reward"),
                            (opt.log_survival, opt.log_survival_east, "log_survival")):
        ev = evaluate(model, observation_policy(model, np.array([[x, 1 - x], [0.5, 0.5]])), horizon)
        assert_allclose(getattr(ev, which), value, atol=1e-13)
    # ... and the whole ordering is strict: memory (two steps) does better, the state better still
    belief_j = belief_value_iteration(model, horizon).value
    belief_s = belief_survival_dp(model, horizon).log_survival
    observed = model.fully_observed()
    mdp_j, mdp_s = value_iteration(observed, horizon).value, survival_dp(observed, horizon).log_survival
    assert det.expected_log_reward < opt.expected_log_reward < belief_j < mdp_j
    assert det.log_survival < opt.log_survival < belief_s < mdp_s
    # a clock is memory enough here: WEST then EAST, deterministically (any T >= 2)
    tv = best_deterministic_memoryless(model, 4, time_varying=True)
    assert_allclose(tv.expected_log_reward, belief_value_iteration(model, 4).value, atol=1e-14)
    assert tv.expected_log_reward_policy.table[:2, 0].tolist() == [1, 0]


@pytest.mark.parametrize("horizon", [3, 10, 30])
def test_aliased_optimum_is_the_global_maximum(horizon):
    """Both objectives are unimodal on the dense grid, and nothing on it beats the optimum."""
    opt = aliased_memoryless_optimum(horizon)
    grid = np.linspace(0, 1, 20_001)
    for k, values in enumerate(aliased_memoryless_values(grid, horizon)):
        signs = np.sign(np.diff(values))
        signs = signs[signs != 0]
        assert np.count_nonzero(np.diff(signs)) <= 1  # rises, then falls (or monotone)
        assert values.max() <= (opt.expected_log_reward, opt.log_survival)[k] + 1e-15
