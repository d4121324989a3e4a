"""Sure death (survival exactly 0, reward log 0 = −inf): every recursion against brute force.

Exact in the extended reals (proofs/recursions.md §8): no NaN, no RuntimeWarning (every
warning is an error in this module), −inf where death is sure.
"""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from survival_em import (
    SurvivalModel,
    backward_messages,
    evaluate,
    forward_messages,
    free_energy,
    survival_dp,
    uniform_policy,
    value_iteration,
)
from survival_em.core.errors import PolicyError
from survival_em.core.policy import policy_table
from survival_em.mdp.death import DegenerateObjectiveWarning, rl_objective_reach
from survival_em.mdp.em import posterior_e_step, run_em, soft_bellman_e_step
from survival_em.mdp.inference import posterior_marginals
from survival_em.verify.oracle import best_deterministic, brute_force
from survival_em.verify.testing import model_and_policy, models, policies

pytestmark = pytest.mark.filterwarnings("error")

TOL = {"atol": 1e-10, "rtol": 1e-12}
dead_mdps = models(max_states=3, max_actions=2, observed=True, zeros=True)


def _same(actual, expected, **tol):
    """Equal in the extended reals: the same infinities, finite values within ``tol``."""
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    assert not np.isnan(actual).any()
    assert_array_equal(np.isneginf(actual), np.isneginf(expected))
    assert_array_equal(np.isposinf(actual), np.isposinf(expected))
    fin = np.isfinite(expected)
    assert_allclose(actual[fin], expected[fin], **(tol or TOL))


def _trap():
    """State 0: action 0 survives (p=1) and stays; action 1 dies for sure (p=0). State 1: every
    action is fatal. State 2: action 0 goes to 1 (so dies next step), action 1 goes to 0."""
    t = np.zeros((2, 3, 3))
    t[0, 0, 0] = t[1, 0, 0] = 1.0
    t[0, 1, 1] = t[1, 1, 1] = 1.0
    t[0, 2, 1] = t[1, 2, 0] = 1.0
    survival = np.array([[1.0, 0.0], [0.0, 0.0], [0.5, 0.25]])
    return SurvivalModel(t, survival, [0.25, 0.25, 0.5])


@settings(max_examples=60)
@given(model_and_policy(max_states=3, max_actions=2, observed=True, zeros=True, max_horizon=3))
def test_evaluate_and_messages_match_brute_force(mp):
    model, policy, horizon = mp
    bf = brute_force(model, policy, horizon)
    ev = evaluate(model, policy, horizon)
    _same(ev.log_survival, bf.log_survival)
    _same(ev.expected_log_reward, bf.expected_log_reward)
    assert ev.log_survival_curve[0] == 0.0
    assert np.all(np.diff(ev.survival_curve) <= 1e-15)  # nonincreasing, 0 absorbing
    fwd = forward_messages(model, policy, horizon)
    _same(fwd.log_survival_curve, ev.log_survival_curve)
    log_beta = backward_messages(model, policy, horizon)
    _same(np.logaddexp.reduce(model.log_initial + log_beta[0]), bf.log_survival)
    if bf.log_survival > -np.inf:
        _same(posterior_marginals(model, policy, horizon), bf.posterior_marginals, atol=1e-10)
    else:
        with pytest.raises(PolicyError, match="probability 0"):
            posterior_marginals(model, policy, horizon)


@settings(max_examples=60)
@given(st.data())
def test_free_energy_matches_brute_force(data):
    model = data.draw(dead_mdps)
    horizon = data.draw(st.integers(1, 3))
    prior = data.draw(policies(model, horizon, over="state"))
    q = data.draw(policies(model, horizon, over="state"))
    bf = brute_force(model, prior, horizon, q_policy=q)
    fe = free_energy(model, q, prior, horizon)
    _same(fe.log_survival, bf.log_survival)
    _same(fe.q_expected_log_reward, bf.q_expected_log_reward)
    _same(fe.kl_prior, bf.kl_prior)
    _same(fe.neg_free_energy, bf.neg_free_energy)
    _same(fe.kl_posterior, bf.kl_posterior)


@settings(max_examples=60)
@given(dead_mdps, st.integers(1, 3))
def test_planners_match_the_best_deterministic_policy(model, horizon):
    best = best_deterministic(model, horizon)
    vi, dp = value_iteration(model, horizon), survival_dp(model, horizon)
    _same(vi.value, best.expected_log_reward)
    _same(dp.log_survival, best.log_survival)
    # Each planner's value is the exact value of its own policy.
    _same(evaluate(model, vi.policy, horizon).expected_log_reward, vi.value)
    _same(evaluate(model, dp.policy, horizon).log_survival, dp.log_survival)
    slack = 1e-12 * max(1.0, abs(dp.log_survival)) if np.isfinite(dp.log_survival) else 0.0
    assert vi.value <= dp.log_survival + slack


@settings(max_examples=60)
@given(st.data())
def test_soft_bellman_e_step_with_sure_death(data):
    model = data.draw(dead_mdps)
    horizon = data.draw(st.integers(1, 3))
    prior = data.draw(policies(model, horizon, over="state", deterministic=False))
    est = soft_bellman_e_step(model, prior, horizon)
    table = est.policy.table
    assert not np.isnan(table).any()
    assert_allclose(table.sum(axis=2), 1.0, atol=1e-12)
    fe = free_energy(model, est.policy, prior, horizon)
    _same(fe.neg_free_energy, est.value)
    # At t = T−1 (Ψ = r) a fatal action gets probability 0 wherever π allows a non-fatal one;
    # π_Q ≪ π at every t.
    prior_t = policy_table(model, prior, horizon)
    fatal = np.isneginf(model.reward) & (prior_t[-1] > 0)
    alive = ((prior_t[-1] > 0) & ~np.isneginf(model.reward)).any(axis=1, keepdims=True)
    assert np.all(table[-1][fatal & alive] == 0.0)
    assert np.all(table[prior_t == 0] == 0.0)


@settings(max_examples=60)
@given(st.data())
def test_posterior_e_step_with_sure_death(data):
    model = data.draw(dead_mdps)
    horizon = data.draw(st.integers(1, 3))
    prior = data.draw(policies(model, horizon, over="state", deterministic=False))
    est = posterior_e_step(model, prior, horizon)
    bf = brute_force(model, prior, horizon)
    _same(est.value, bf.log_survival)
    if bf.log_survival == -np.inf:
        return
    mass = bf.posterior_marginals.sum(axis=2, keepdims=True)
    reach = mass[..., 0] > 1e-9
    assert_allclose((bf.posterior_marginals / np.where(mass > 0, mass, 1))[reach],
                    est.policy.table[reach], atol=1e-8)


@settings(max_examples=40)
@given(dead_mdps, st.integers(1, 3), st.sampled_from(["soft-bellman", "posterior"]))
def test_em_records_match_separate_evaluations(model, horizon, kind):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DegenerateObjectiveWarning)
        result = run_em(model, horizon, 3, e_step=kind, progress=False)
    # the flag is the support recursion's verdict; the warning only when the soft E-step is stuck
    assert result.degenerate == rl_objective_reach(model, horizon).degenerate
    stuck = kind == "soft-bellman" and result.history[0].e_step_value == -np.inf
    assert [w.category for w in caught] == [DegenerateObjectiveWarning] * stuck
    assert not np.isnan(result.policy.table).any()
    # The last record is of the returned policy: check it against evaluate and brute force.
    last = result.history[-1]
    ev = evaluate(model, result.policy, horizon)
    _same(last.log_survival, ev.log_survival)
    _same(last.expected_log_reward, ev.expected_log_reward)
    bf = brute_force(model, result.policy, horizon, q_policy=result.policy)
    _same(last.kl_to_posterior, bf.kl_posterior)


def test_hand_solved_trap():
    model = _trap()
    assert_array_equal(model.reward[1], [-np.inf, -np.inf])
    horizon = 3
    vi = value_iteration(model, horizon)
    # State 0: stay alive with action 0 (value 0); state 1: dead for sure (−inf); state 2: action
    # 0 reaches state 1 (−inf), so VI takes action 1: log 0.25 + 0.
    assert_array_equal(vi.state_values, [0.0, -np.inf, np.log(0.25)])
    assert_array_equal(vi.policy.table[:, 0], 0)
    assert_array_equal(vi.policy.table[:, 1], 0)  # all −inf: ties go to action 0 (documented)
    assert vi.policy.table[0, 2] == 1
    dp = survival_dp(model, horizon)
    assert_array_equal(dp.state_log_survival, [0.0, -np.inf, np.log(0.25)])
    assert dp.log_survival == np.log(0.25 + 0.5 * 0.25)
    # Soft-Bellman from uniform: state 1 keeps its prior (every action impossible), state 0
    # drops the fatal action, state 2 at t = 0 drops action 0 (it leads to certain death).
    est = soft_bellman_e_step(model, uniform_policy(model), horizon)
    assert_array_equal(est.policy.table[:, 1], 0.5)
    assert_array_equal(est.policy.table[:, 0], [[1.0, 0.0]] * horizon)
    assert_array_equal(est.policy.table[0, 2], [0.0, 1.0])
    assert est.state_values[1] == -np.inf
    ev = evaluate(model, uniform_policy(model), horizon)
    assert ev.expected_log_reward == -np.inf
    assert_allclose(ev.log_survival, np.log(0.25 * 0.5 ** 3 + 0.5 * (0.5 * 0.25) * 0.5 ** 2), rtol=1e-15)


def test_everything_dead_for_sure():
    model = SurvivalModel(np.eye(2)[None].repeat(2, axis=0), np.zeros(2), [0.5, 0.5])
    ev = evaluate(model, uniform_policy(model), 4)
    assert_array_equal(ev.log_survival_curve, [0.0] + [-np.inf] * 4)
    assert ev.expected_log_reward == -np.inf and ev.median_lifetime == 0
    assert value_iteration(model, 4).value == -np.inf
    assert survival_dp(model, 4).log_survival == -np.inf
    with pytest.warns(DegenerateObjectiveWarning, match=r"states \[0, 1\]"):
        res = run_em(model, 4, 2, progress=False)
    assert res.degenerate and not res.converged and res.unavoidable_starts == (0, 1)
    hist = res.history
    assert all(r.log_survival == -np.inf and r.kl_to_posterior == np.inf for r in hist)
    est = posterior_e_step(model, uniform_policy(model), 4)
    assert est.value == -np.inf
    assert_array_equal(est.policy.table, 0.5)


def test_convex_e_step_with_sure_death():
    from survival_em.mdp.convex import ConvexSolveError, convex_e_step

    model = _trap()
    # From state 0 and 2 only (state 1 is dead for sure, so P(s₀ = 1) > 0 makes the optimum −inf).
    alive = SurvivalModel(model.transition_matrix, model.survival, [0.5, 0.0, 0.5])
    prior = uniform_policy(alive)
    est = soft_bellman_e_step(alive, prior, 3)
    convex = convex_e_step(alive, prior, 3)
    assert np.isfinite(est.value)
    assert_allclose(convex.value, est.value, atol=1e-7)
    assert soft_bellman_e_step(model, prior, 3).value == -np.inf
    with pytest.raises(ConvexSolveError, match="survival 0"):
        convex_e_step(model, prior, 3)


def test_discounted_solvers_with_sure_death():
    from survival_em.mdp.em import soft_bellman_e_step_discounted

    model = _trap()
    vi = value_iteration(model, discount=0.9)
    assert_array_equal(vi.state_values[:2], [0.0, -np.inf])
    assert_allclose(vi.state_values[2], np.log(0.25), rtol=1e-12)
    assert vi.policy.table[2] == 1
    est = soft_bellman_e_step_discounted(model, uniform_policy(model), 0.9, tol=1e-12)
    assert est.state_values[1] == -np.inf
    assert_array_equal(est.policy.table[1], [0.5, 0.5])  # every action impossible: the prior
    assert est.policy.table[0, 1] == 0.0 and est.policy.table[2, 0] == 0.0  # fatal: exactly 0
    assert_allclose(est.policy.table[[0, 2]], [[1.0, 0.0], [0.0, 1.0]], rtol=0, atol=1e-12)
    assert est.value == -np.inf  # P(s₀ = 1) > 0


def _two_parts(seed):
    """States 0–2 closed among themselves (finite rewards); 3–5 can reach state 5, whose
    survival is 0 under every action: the discounted sum is finite on 0–2, −inf on 3–5."""
    rng = np.random.default_rng(seed)
    n_s, n_a = 6, 2
    p = np.zeros((n_s, n_a, n_s))
    for s in range(n_s):
        block = range(3) if s < 3 else range(3, 6)
        for a in range(n_a):
            w = rng.random(3) * (rng.random(3) < 0.8) + np.eye(3)[rng.integers(3)]
            p[s, a, list(block)] = w / w.sum()
    survival = rng.uniform(0.3, 1.0, (n_s, n_a))
    survival[5] = 0.0
    survival[4, 1] = 0.0  # a sure death for one action only
    return SurvivalModel(p.transpose(1, 0, 2), survival, np.full(n_s, 1 / n_s))  # (A, S, S)


@pytest.mark.parametrize("method", ["direct", "iterative"])
@pytest.mark.parametrize("seed", range(4))
def test_discounted_value_with_sure_death_is_minus_inf_where_it_is_reachable(seed, method):
    # the infinite sum by the split solve against the backward sum truncated at T (the
    # backward induction's own −inf, and γᵀ·max|r|/(1 − γ) < 1e-25 of truncation)
    from survival_em.core.policy import deterministic_policy
    from survival_em.mdp.discounted import discounted_value

    model, gamma = _two_parts(seed), 0.9
    safe_first = deterministic_policy(model, np.zeros(6, dtype=int))  # action 0: 4 is safe
    for pol in (uniform_policy(model), safe_first):
        inf = discounted_value(model, pol, gamma, method=method)
        fin = discounted_value(model, pol, gamma, horizon=600)
        _same(inf.state_values, fin.state_values, atol=1e-10, rtol=1e-12)
        assert np.all(np.isfinite(inf.state_values[:3]))
        assert np.all(np.isneginf(inf.state_values[3:]))  # 5 is reached from 3, 4 by both
        assert inf.value == -np.inf and inf.error_bound <= 1e-10
    live_only = SurvivalModel(model.transition_matrix, model.survival,
                              np.array([0.5, 0.5, 0, 0, 0, 0]))
    v = discounted_value(live_only, uniform_policy(live_only), gamma, method=method)
    assert np.isfinite(v.value)  # no weight on a doomed state: a finite value, 0·(−inf) = 0
    assert v.value == pytest.approx(0.5 * (v.state_values[0] + v.state_values[1]), rel=1e-15)


@pytest.mark.filterwarnings("default")
@pytest.mark.parametrize("sure_death", [False, True])
def test_a_loose_discounted_bound_warns_at_the_caller(sure_death):
    """A tol the iterative solve cannot reach (1e-300) gives a RuntimeWarning naming the bound,
    pointing at the caller of discounted_value, on the plain and the split (sure-death)
    solves alike; the returned error_bound is that bound."""
    from survival_em.mdp.discounted import discounted_value
    from survival_em.verify.testing import random_model

    model = _two_parts(0) if sure_death else random_model(1, 30, 3)
    with pytest.warns(RuntimeWarning, match="iterative solve reached an error bound") as rec:
        res = discounted_value(model, uniform_policy(model), 0.9, tol=1e-300, method="iterative")
    assert rec[0].filename == __file__
    assert res.error_bound > 1e-300
