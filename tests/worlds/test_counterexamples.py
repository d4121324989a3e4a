"""Claims C11 and C9: soft-Bellman EM need not raise log P(Ā_T|π); π_VI need not maximise it."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em import evaluate, survival_dp, uniform_policy, value_iteration
from survival_em.mdp.em import m_step, posterior_e_step, run_em, soft_bellman_e_step
from survival_em.worlds.counterexamples import (
    c9_gap_example,
    c11_counterexample,
    first_survival_decrease,
    search_c11,
)

MONOTONE_ATOL = 1e-12  # rounding allowance for "non-decreasing"
DECREASE = 1e-6  # a counterexample must lower log P by more than this


def _em_chain(model, horizon, iterations, e_step):
    """π⁰ = uniform, π¹, …, π^K by E-step + M-step, each evaluated by `evaluate`."""
    step = soft_bellman_e_step if e_step == "soft-bellman" else posterior_e_step
    policy = uniform_policy(model)
    chain = [policy]
    for _ in range(iterations):
        policy = m_step(step(model, policy, horizon))
        chain.append(policy)
    return chain, np.array([evaluate(model, p, horizon).log_survival for p in chain])


def test_c11_counterexample_is_the_hand_built_three_state_model():
    ce = c11_counterexample()
    assert (ce.model.n_states, ce.model.n_actions, ce.horizon, ce.k) == (3, 2, 2, 0)
    assert_allclose(ce.model.survival, [1.0, 0.5, 0.1], rtol=0, atol=0)
    assert_allclose(ce.model.initial, [1.0, 0.0, 0.0], rtol=0, atol=0)
    # Closed form (docstring): P(Ā₂|π) = 0.55 − 0.05 π(safe|home), π¹(safe) = 0.5/(0.5 + √0.1).
    assert_allclose(ce.log_survival_before, np.log(0.525), rtol=0, atol=1e-14)
    assert_allclose(ce.log_survival_after, np.log(0.55 - 0.05 * 0.5 / (0.5 + np.sqrt(0.1))),
                    rtol=0, atol=1e-14)


def test_soft_bellman_em_lowers_log_survival_on_the_c11_counterexample():
    ce = c11_counterexample()
    _, log_p = _em_chain(ce.model, ce.horizon, ce.iterations, "soft-bellman")
    assert log_p[ce.k] - log_p[ce.k + 1] > DECREASE
    assert_allclose([log_p[ce.k], log_p[ce.k + 1]], [ce.log_survival_before, ce.log_survival_after],
                    rtol=0, atol=1e-14)
    # Here it falls at every iteration, towards log P(Ā₂|safe) = log 0.5.
    _, long_run = _em_chain(ce.model, ce.horizon, 40, "soft-bellman")
    assert np.all(np.diff(long_run) < 0)
    assert np.all(np.diff(long_run[:11]) < -DECREASE)
    assert_allclose(long_run[-1], np.log(0.5), rtol=0, atol=1e-6)


def test_neg_free_energy_is_non_decreasing_on_the_c11_counterexample():
    ce = c11_counterexample()
    history = run_em(ce.model, ce.horizon, 40, e_step="soft-bellman").history
    neg_f = np.array([r.neg_free_energy for r in history])
    log_p = np.array([r.log_survival for r in history])
    assert np.all(np.diff(neg_f) >= -MONOTONE_ATOL)
    assert neg_f[-1] - neg_f[0] > 0.1  # the bound rises while log P falls
    assert np.all(np.diff(log_p) < 0)
    assert_allclose(neg_f, [r.expected_log_reward for r in history], rtol=0, atol=1e-12)  # C4


def test_posterior_em_raises_log_survival_on_the_c11_counterexample():
    ce = c11_counterexample()
    _, log_p = _em_chain(ce.model, ce.horizon, 40, "posterior")
    assert np.all(np.diff(log_p) >= -MONOTONE_ATOL)
    assert log_p[1] - log_p[0] > DECREASE
    history = run_em(ce.model, ce.horizon, 40, e_step="posterior").history
    assert_allclose([r.log_survival for r in history], log_p[1:], rtol=0, atol=1e-13)
    assert log_p[-1] <= survival_dp(ce.model, ce.horizon).log_survival + MONOTONE_ATOL


def test_c9_gap_example_vi_policy_survives_less_than_the_survival_dp_policy():
    ex = c9_gap_example()
    vi = value_iteration(ex.model, ex.horizon)
    dp = survival_dp(ex.model, ex.horizon)
    vi_log_p = evaluate(ex.model, vi.policy, ex.horizon).log_survival
    assert_allclose([ex.vi_log_survival, ex.optimal_log_survival], [vi_log_p, dp.log_survival],
                    rtol=0, atol=0)
    assert dp.log_survival - vi_log_p > 0.01
    assert_allclose(ex.gap, np.log(1.1), rtol=0, atol=1e-14)
    assert_allclose(vi_log_p, np.log(0.5), rtol=0, atol=1e-15)
    # The C9 chain: max T·J_T ≤ log P(π_VI) ≤ max log P, strict on the right.
    assert ex.max_expected_log_reward <= vi_log_p + 1e-12
    assert vi.policy.table[0, 0] == 0 and dp.policy.table[0, 0] == 1  # safe vs gamble at home


@pytest.mark.parametrize(("seeds", "initial"), [(range(12), "uniform"), (range(150, 152), "random")])
def test_search_c11_finds_a_counterexample_that_replays(seeds, initial):
    found = search_c11(seeds, initial=initial)
    assert found is not None and found.seed in seeds
    assert found.decrease > DECREASE
    again = first_survival_decrease(found.model, found.horizon, found.iterations,
                                    initial_policy=found.initial_policy)
    assert again is not None and again.k == found.k
    history = run_em(found.model, found.horizon, found.k + 1,
                     initial_policy=found.initial_policy).history
    pol0 = found.initial_policy if found.initial_policy is not None else uniform_policy(found.model)
    log_p = [evaluate(found.model, pol0, found.horizon).log_survival] + [r.log_survival for r in history]
    assert log_p[found.k] - log_p[found.k + 1] > DECREASE
    neg_f = [r.neg_free_energy for r in history]
    assert np.all(np.diff(neg_f) >= -MONOTONE_ATOL)


def test_search_c11_returns_none_without_a_counterexample_and_rejects_bad_initial():
    assert search_c11(range(1, 3)) is None
    with pytest.raises(ValueError, match="`initial`"):
        search_c11(range(1), initial="greedy")
