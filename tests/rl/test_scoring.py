"""Exact scoring of an agent (survival_em.rl.scoring) against brute force, closed forms and
literal enumeration of the small paper grid's trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_allclose

from survival_em import (
    HorizonError,
    ModelError,
    PolicyError,
    SurvivalModel,
    evaluate,
    forward_messages,
    markov_policy,
    observation_policy,
    policy_table,
    state_marginals,
    survival_dp,
    uniform_policy,
    value_iteration,
)
from survival_em.mdp.discounted import discounted_value
from survival_em.pomdp.gradient_em import gradient_em
from survival_em.pomdp.memoryless import best_deterministic_memoryless
from survival_em.rl.lifetime import grid_lifetime_stats
from survival_em.rl.reference import GroundTruth, ground_truth, with_best_memoryless
from survival_em.rl.scoring import Score, q_table_policy, score_policy
from survival_em.verify.oracle import brute_force
from survival_em.worlds.grid import paper_grid
from survival_em.worlds.random_models import random_model, random_policy

TOL = {"atol": 1e-10, "rtol": 1e-12}


@pytest.fixture(scope="module")
def small_grid():
    return paper_grid(width=2, height=2, battery_max=12, battery_start=8, optimum=8, scale=40,
                      recharge=3, battery_bins=4)


# -- q_table_policy ------------------------------------------------------------------------------
def test_q_table_policy_is_greedy_with_ties_to_the_lowest_action():
    model = random_model(0, 3, 4, 3)
    q = np.array([[1.0, 2.0, 2.0, 0.0], [5.0, 5.0, 5.0, 5.0], [-1.0, -3.0, -2.0, -1.0]])
    pol = q_table_policy(model, q)
    assert pol.over == "observation"
    expected = np.zeros((3, 4))
    expected[[0, 1, 2], [1, 0, 0]] = 1.0
    assert_allclose(pol.table, expected, atol=0)


def test_q_table_policy_epsilon_greedy_is_the_mixture_with_uniform():
    model = random_model(1, 4, 3, 5)
    q = np.random.default_rng(1).normal(size=(5, 3))
    eps = 0.3
    pol = q_table_policy(model, q, epsilon=eps)
    greedy = np.eye(3)[np.argmax(q, axis=1)]
    assert_allclose(pol.table, (1 - eps) * greedy + eps / 3, atol=1e-15)
    assert_allclose(q_table_policy(model, q, epsilon=1).table, np.full((5, 3), 1 / 3), atol=1e-15)


@pytest.mark.parametrize("q, eps, match", [
    (np.zeros((4, 3)), 0.0, r"`q_table` has shape \(4, 3\)"),
    (np.full((5, 3), np.nan), 0.0, r"`q_table\[0, 0\]` is nan"),
    (np.array([[0.0, np.inf, 0.0]] * 5), 0.0, r"`q_table\[0, 1\]` is inf"),
    (np.zeros((5, 3), dtype=bool), 0.0, "dtype bool"),
    (np.zeros((5, 3)), 1.5, "`epsilon` is 1.5"),
    (np.zeros((5, 3)), -0.1, "`epsilon` is -0.1"),
    (np.zeros((5, 3)), True, "`epsilon` is True"),
])
def test_q_table_policy_rejects_bad_input(q, eps, match):
    model = random_model(1, 4, 3, 5)
    with pytest.raises(PolicyError, match=match):
        q_table_policy(model, q, epsilon=eps)


# -- score_policy against brute force and closed forms -------------------------------------------
def _tiny_policies(model, seed, horizon):
    return [
        random_policy(seed, model),
        random_policy(seed + 1, model, over="observation"),
        random_policy(seed + 2, model, horizon, deterministic=True),
        q_table_policy(model, np.random.default_rng(seed).normal(size=(model.n_observations,
                                                                        model.n_actions)), 0.2),
    ]


@pytest.mark.parametrize("seed", range(4))
def test_score_equals_brute_force_sums_over_trajectories(seed):
    model = random_model(seed, 3, 2, 2, survival_per_action=seed % 2 == 1, sparse=seed >= 2)
    horizon = 3
    gt = ground_truth(model, horizon)
    for pol in _tiny_policies(model, seed, horizon):
        score = score_policy(model, pol, horizon, ground_truth=gt)
        bf = brute_force(model, pol, horizon)
        assert_allclose(score.log_survival, bf.log_survival, **TOL)
        assert_allclose(score.expected_log_reward, bf.expected_log_reward, **TOL)
        if not pol.time_varying:  # S(t) for t < T is log P(Ā_t) over the shorter horizon
            for t in range(1, horizon + 1):
                assert_allclose(score.log_survival_curve[t], brute_force(model, pol, t).log_survival,
                                **TOL)
        assert_allclose(score.mean_lifetime, score.survival_curve[1:].sum(), rtol=1e-14)


def test_score_of_a_one_state_model_has_the_closed_form():
    p, gamma, horizon = 0.9, 0.8, 12
    model = SurvivalModel(np.ones((2, 1, 1)), [p], [1.0])
    score = score_policy(model, uniform_policy(model), horizon, discount=gamma)
    t = np.arange(horizon + 1)
    assert_allclose(score.survival_curve, p ** t, rtol=1e-13)
    assert_allclose(score.log_survival, horizon * math.log(p), rtol=1e-14)
    assert_allclose(score.expected_log_reward, horizon * math.log(p), rtol=1e-14)
    assert_allclose(score.discounted_value, math.log(p) / (1 - gamma), rtol=1e-12)
    assert_allclose(score.mean_lifetime, sum(p ** k for k in range(1, horizon + 1)), rtol=1e-13)
    # smallest m with p^(m+1) <= 1/2: 0.9^7 = 0.478
    assert score.median_lifetime == 6
    for regret in (score.regret, score.regret_uniform):
        assert_allclose([regret.expected_log_reward, regret.log_survival], 0.0, atol=1e-12)
        # the discounted optimum is value iteration's, within its error bound (<= tol)
        assert abs(regret.discounted_value) <= score.ground_truth.max_discounted_error_bound + 1e-12
        assert_allclose(regret.survival_ratio, 1.0, rtol=1e-12)
    assert score.regret_best_memoryless is None and score.ground_truth.best_memoryless is None


def test_discounted_value_of_a_two_state_chain_has_the_closed_form():
    # One action; states 0 -> 1 w.p. a, 1 -> 0 w.p. b. V = (I - γP)^-1 r by the 2x2 inverse.
    a, b, gamma = 0.3, 0.6, 0.9
    p_mat = np.array([[1 - a, a], [b, 1 - b]])
    surv = np.array([0.95, 0.5])
    model = SurvivalModel(p_mat[None], surv, [1.0, 0.0])
    m = np.eye(2) - gamma * p_mat
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    inv = np.array([[m[1, 1], -m[0, 1]], [-m[1, 0], m[0, 0]]]) / det
    for method in ("direct", "iterative"):
        dv = discounted_value(model, uniform_policy(model), gamma, method=method)
        assert_allclose(dv.state_values, inv @ np.log(surv), rtol=1e-12)
        assert dv.horizon is None and dv.error_bound <= 1e-10


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("method", ["direct", "iterative"])
def test_discounted_value_equals_a_dense_linear_solve(seed, method):
    model = random_model(seed, 7, 3, 4, survival_per_action=seed % 2 == 0, sparse=True,
                         extreme_survival=seed == 3)
    gamma = 0.95
    for pol in (random_policy(seed, model), random_policy(seed, model, over="observation")):
        dv = discounted_value(model, pol, gamma, method=method)
        probs = policy_table(model, pol, 1)[0]
        dense = model.dense_transitions()
        p_pi = np.einsum("sa,ast->st", probs, dense)
        r_pi = np.sum(probs * model.reward, axis=1)
        v = np.linalg.solve(np.eye(model.n_states) - gamma * p_pi, r_pi)
        scale = max(1.0, float(np.max(np.abs(v))))
        assert_allclose(dv.state_values, v, atol=1e-10 * scale, rtol=0)
        assert_allclose(dv.value, model.initial @ v, atol=1e-10 * scale, rtol=0)
        assert dv.error_bound <= 1e-10 * scale
        assert dv.method == method


@pytest.mark.parametrize("seed", range(3))
def test_discounted_value_equals_a_long_finite_horizon_sum(seed):
    model = random_model(seed, 6, 3, 4)
    gamma = 0.9
    pol = random_policy(seed, model, over="observation")
    infinite = discounted_value(model, pol, gamma)
    finite = discounted_value(model, pol, gamma, horizon=800)  # γ^800 ~ 1e-37
    assert finite.method == "backward" and finite.horizon == 800
    assert_allclose(infinite.state_values, finite.state_values, atol=1e-11, rtol=0)


def test_finite_discounted_sum_of_a_time_varying_policy_equals_the_forward_sum():
    model = random_model(4, 5, 3, 3)
    horizon, gamma = 7, 0.8
    pol = random_policy(4, model, horizon, over="observation")
    d = state_marginals(model, pol, horizon)
    table = policy_table(model, pol, horizon)
    forward = sum(gamma ** t * np.sum(d[t][:, None] * table[t] * model.reward)
                  for t in range(horizon))
    assert_allclose(discounted_value(model, pol, gamma, horizon=horizon).value, forward, **TOL)
    score = score_policy(model, pol, horizon, discount=gamma)
    assert_allclose(score.discounted_value, forward, **TOL)
    # a time-varying agent is not compared with the infinite-horizon discounted optima
    assert score.regret.discounted_value is None and score.regret_uniform.discounted_value is None
    with pytest.raises(HorizonError, match="needs its `horizon`"):
        discounted_value(model, pol, gamma)


# -- regrets and the ground truth ----------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_regrets_against_the_optima_are_nonnegative(seed):
    model = random_model(seed, 5, 3, 4, survival_per_action=seed % 2 == 1)
    horizon = 6
    gt = ground_truth(model, horizon)
    for pol in _tiny_policies(model, seed, horizon):
        score = score_policy(model, pol, horizon, ground_truth=gt)
        assert score.regret.expected_log_reward >= -1e-12
        assert score.regret.log_survival >= -1e-12
        assert 0 < score.regret.survival_ratio <= 1 + 1e-12
        assert_allclose(score.regret.survival_ratio,
                        math.exp(score.log_survival - gt.max_log_survival), rtol=1e-12)
        if score.regret.discounted_value is not None:
            assert score.regret.discounted_value >= -2e-10
        assert_allclose(score.regret_uniform.log_survival,
                        gt.uniform.log_survival - score.log_survival, **TOL)


def test_the_optimal_policies_have_zero_regret_on_their_own_objective():
    model = random_model(11, 6, 3)
    horizon, gamma = 8, 0.9
    gt = ground_truth(model, horizon, gamma)
    vi, dp = value_iteration(model, horizon), survival_dp(model, horizon)
    assert_allclose(gt.max_expected_log_reward, vi.value, rtol=0, atol=0)
    assert_allclose(gt.max_log_survival, dp.log_survival, rtol=0, atol=0)
    assert_allclose(score_policy(model, vi.policy, horizon, discount=gamma, ground_truth=gt)
                    .regret.expected_log_reward, 0.0, atol=1e-12)
    assert_allclose(score_policy(model, dp.policy, horizon, discount=gamma, ground_truth=gt)
                    .regret.log_survival, 0.0, atol=1e-12)
    vd = value_iteration(model, discount=gamma)
    assert_allclose(score_policy(model, vd.policy, horizon, discount=gamma, ground_truth=gt)
                    .regret.discounted_value, 0.0, atol=2e-10)
    uniform = score_policy(model, uniform_policy(model), horizon, discount=gamma, ground_truth=gt)
    assert_allclose(uniform.regret_uniform[:2] + uniform.regret_uniform[3:], 0.0, atol=1e-12)


def test_a_precomputed_ground_truth_gives_the_same_score():
    model = random_model(5, 5, 2, 3)
    pol = random_policy(5, model, over="observation")
    gt = ground_truth(model, 5, 0.9)
    a, b = score_policy(model, pol, 5, discount=0.9), score_policy(model, pol, 5, discount=0.9,
                                                                   ground_truth=gt)
    assert isinstance(a, Score) and isinstance(gt, GroundTruth)
    for field in ("log_survival", "expected_log_reward", "discounted_value", "mean_lifetime"):
        assert getattr(a, field) == getattr(b, field)
    assert a.regret == b.regret and a.regret_uniform == b.regret_uniform


def test_a_ground_truth_for_another_horizon_discount_or_model_is_rejected():
    model = random_model(5, 5, 2, 3)
    gt = ground_truth(model, 5, 0.9)
    pol = uniform_policy(model)
    with pytest.raises(HorizonError, match="horizon 5 and discount 0.9"):
        score_policy(model, pol, 6, discount=0.9, ground_truth=gt)
    with pytest.raises(HorizonError, match="they must agree"):
        score_policy(model, pol, 5, discount=0.95, ground_truth=gt)
    other = random_model(5, 4, 2, 3)
    with pytest.raises(ModelError, match=r"\(S, A, O\) = \(5, 2, 3\)"):
        score_policy(other, uniform_policy(other), 5, discount=0.9, ground_truth=gt)
    with pytest.raises(HorizonError, match="`discount` is 1.0"):
        score_policy(model, pol, 5, discount=1.0)


# -- the best memoryless policy found ------------------------------------------------------------
def _exact_best_deterministic_memoryless(model, horizon):
    return best_deterministic_memoryless(model, horizon).expected_log_reward_policy


@pytest.mark.parametrize("seed", range(3))
def test_the_best_memoryless_policy_scored_against_itself_has_zero_regret(seed):
    model = random_model(seed, 4, 2, 3, survival_per_action=seed == 1)
    horizon, gamma = 5, 0.9
    best = _exact_best_deterministic_memoryless(model, horizon)
    gt = with_best_memoryless(ground_truth(model, horizon, gamma), model, best,
                              found_by="best_deterministic_memoryless: all A^O deterministic policies")
    assert gt.best_memoryless_method.startswith("best_deterministic_memoryless")
    score = score_policy(model, best, horizon, discount=gamma, ground_truth=gt)
    regret = score.regret_best_memoryless
    assert_allclose([regret.expected_log_reward, regret.log_survival, regret.discounted_value], 0.0,
                    atol=1e-12)
    assert_allclose(regret.survival_ratio, 1.0, rtol=1e-12)
    # the keyword of ground_truth stores the same reference
    direct = ground_truth(model, horizon, gamma, best_memoryless=best.table, best_memoryless_method="x")
    assert direct.best_memoryless_method == "x"
    for field in ("expected_log_reward", "log_survival", "discounted_value", "mean_lifetime"):
        assert getattr(direct.best_memoryless, field) == getattr(gt.best_memoryless, field)
    assert ground_truth(model, horizon, gamma).best_memoryless_method is None


@pytest.mark.parametrize("seed", range(3))
def test_the_uniform_policy_regret_against_the_best_memoryless_is_the_difference_of_exact_values(seed):
    model = random_model(seed + 10, 4, 3, 2)
    horizon, gamma = 6, 0.8
    best = _exact_best_deterministic_memoryless(model, horizon)
    gt = ground_truth(model, horizon, gamma, best_memoryless=best,
                      best_memoryless_method="best_deterministic_memoryless")
    score = score_policy(model, uniform_policy(model), horizon, discount=gamma, ground_truth=gt)
    ev_best, ev_uniform = evaluate(model, best, horizon), evaluate(model, uniform_policy(model), horizon)
    regret = score.regret_best_memoryless
    assert_allclose(regret.expected_log_reward,
                    ev_best.expected_log_reward - ev_uniform.expected_log_reward, rtol=0, atol=1e-12)
    assert_allclose(regret.log_survival, ev_best.log_survival - ev_uniform.log_survival,
                    rtol=0, atol=1e-12)
    assert_allclose(regret.discounted_value,
                    discounted_value(model, best, gamma).value
                    - discounted_value(model, uniform_policy(model), gamma).value, rtol=0, atol=1e-12)
    # the best deterministic memoryless policy is at least as good as uniform on T·J_T
    assert regret.expected_log_reward >= -1e-12


@pytest.mark.parametrize("seed", range(4))
def test_best_memoryless_values_are_at_most_the_markov_optima(seed):
    model = random_model(seed + 20, 4, 2, 2, survival_per_action=seed % 2 == 0)
    horizon, gamma = 5, 0.9
    for policy in (_exact_best_deterministic_memoryless(model, horizon),
                   gradient_em(model, horizon, 3, inner={"maxiter": 50}, progress=False).policy):
        gt = ground_truth(model, horizon, gamma, best_memoryless=policy)
        ref = gt.best_memoryless
        assert ref.expected_log_reward <= gt.max_expected_log_reward + 1e-12
        assert ref.log_survival <= gt.max_log_survival + 1e-12
        assert ref.discounted_value <= gt.max_discounted_value + gt.max_discounted_error_bound + 1e-12
        assert gt.best_memoryless_method == "supplied to ground_truth; search not recorded"


def test_a_memoryless_agent_can_beat_the_found_reference():
    # the reference is whatever was found, not the class optimum: here a weak one (uniform)
    model = random_model(12, 4, 3, 3)
    horizon = 6
    uniform_obs = observation_policy(model, np.full((3, 3), 1 / 3))
    gt = with_best_memoryless(ground_truth(model, horizon), model, uniform_obs, found_by="no search")
    best = _exact_best_deterministic_memoryless(model, horizon)
    regret = score_policy(model, best, horizon, ground_truth=gt).regret_best_memoryless
    assert regret.expected_log_reward < -1e-6
    assert_allclose(regret.expected_log_reward,
                    gt.uniform.expected_log_reward - evaluate(model, best, horizon).expected_log_reward,
                    atol=1e-12)


def test_a_fully_observed_model_takes_an_s_by_a_memoryless_table():
    model = random_model(3, 4, 2)  # o = s: memoryless policies are the stationary Markov ones
    table = np.array([[0.2, 0.8], [1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    gt = ground_truth(model, 4, best_memoryless=table)
    ev = evaluate(model, markov_policy(model, table), 4)
    assert gt.best_memoryless.policy.over == "observation"
    assert_allclose(gt.best_memoryless.expected_log_reward, ev.expected_log_reward, rtol=0, atol=1e-14)
    found = gradient_em(model, 4, 2, inner={"maxiter": 20}, progress=False).policy
    stored = with_best_memoryless(gt, model, found, found_by="gradient EM").best_memoryless.policy
    assert np.array_equal(stored.table, found.table) and stored.over == "observation"


_OBS = np.full((3, 2), 0.5)
BAD_MEMORYLESS = [  # (O, A) = (3, 2) and S = 4; {name} is the argument's name
    ("state policy", lambda m: uniform_policy(m), "`{name}` is a policy over states"),
    ("state table", lambda m: markov_policy(m, np.full((4, 2), 0.5)), "`{name}` is a policy over states"),
    ("time-varying", lambda m: observation_policy(m, np.stack([_OBS] * 5)),
     "`{name}` is time-varying over T=5"),
    ("(S, A) floats", lambda m: np.full((4, 2), 0.5),
     r"`{name}` has shape \(4, 2\) and dtype float64: expected \(3, 2\) probabilities"),
    ("(S,) actions", lambda m: np.zeros(4, dtype=int), r"`{name}` has shape \(4,\)"),
    ("(O, A) integers", lambda m: np.zeros((3, 2), dtype=int), r"`{name}` has shape \(3, 2\) and dtype int"),
    ("action out of range", lambda m: np.array([0, 1, 2]),
     r"`{name}\[2\]` is 2: expected an action in 0 .. 1"),
    ("row sum", lambda m: np.array([[0.5, 0.5], [0.6, 0.6], [1.0, 0.0]]), r"`{name}\[1\]` sums to 1.2"),
    ("negative", lambda m: np.array([[0.5, 0.5], [-0.5, 1.5], [1.0, 0.0]]), r"`{name}\[1, 0\]` is -0.5"),
    ("bool", lambda m: np.ones(3, dtype=bool), "`{name}` has dtype bool"),
    ("strings", lambda m: np.array(["a", "b", "c"]), "`{name}` has dtype <U1"),
]


@pytest.mark.parametrize("make, pattern", [c[1:] for c in BAD_MEMORYLESS],
                         ids=[c[0] for c in BAD_MEMORYLESS])
def test_a_bad_best_memoryless_policy_raises_naming_the_argument(make, pattern):
    model = random_model(4, 4, 2, 3)
    with pytest.raises(PolicyError, match=pattern.format(name="best_memoryless")):
        ground_truth(model, 3, best_memoryless=make(model))
    with pytest.raises(PolicyError, match=pattern.format(name="policy")):
        with_best_memoryless(ground_truth(model, 3), model, make(model), found_by="x")


def test_with_best_memoryless_rejects_a_missing_description_and_other_models():
    model = random_model(4, 4, 2, 3)
    gt = ground_truth(model, 3)
    good = np.full((3, 2), 0.5)
    for found_by in ("", "  ", None, 3):
        with pytest.raises(PolicyError, match="`found_by` is"):
            with_best_memoryless(gt, model, good, found_by=found_by)
    with pytest.raises(PolicyError, match="`gt` is a dict"):
        with_best_memoryless({}, model, good, found_by="x")
    other = random_model(4, 4, 2, 2)
    with pytest.raises(ModelError, match=r"`gt` is for a model with \(S, A, O\) = \(4, 2, 3\)"):
        with_best_memoryless(gt, other, np.full((2, 2), 0.5), found_by="x")
    assert gt.best_memoryless is None  # pure: the input is untouched
    with pytest.raises(PolicyError, match="`best_memoryless_method` is given without"):
        ground_truth(model, 3, best_memoryless_method="gradient EM")


# -- the paper grid: battery at death and eaten objects ------------------------------------------
def _enumerate_lifetimes(model, policy, horizon):
    """The literal sum over every path τ = (s₀, a₀, s₁, …, s_T) with P(τ|π) > 0.

    Each path is one row; at draw t+1 the agent dies in s_t w.p. 1 − p(s_t, a_t), so
    the event {L = t} of τ has weight P(τ) Π_{u<t} p(s_u,a_u) (1 − p(s_t,a_t)), its battery
    at death is E(s_t) and its counts #{1 ≤ u ≤ t : c(s_u) = 2 (3)}; {L ≥ T} has weight
    P(τ) Π_{u<T} p(s_u,a_u) and the counts up to T.  No recursion merges paths.
    """
    table = policy_table(model, policy, horizon)
    tm = model.transition_matrix
    n_a = model.n_actions
    p_sa = np.broadcast_to(model.survival if model.survival.ndim == 2 else model.survival[:, None],
                           (model.n_states, n_a))
    e_of, c_of = model.state_labels["E"].astype(int), model.state_labels["c"].astype(int)
    s = np.flatnonzero(model.initial > 0)
    prob, alive = model.initial[s].copy(), np.ones(s.size)
    n_a_eaten, n_b_eaten = np.zeros(s.size, int), np.zeros(s.size, int)
    battery = np.zeros(int(e_of.max()) + 1)
    pmf_a, pmf_b = np.zeros(horizon + 1), np.zeros(horizon + 1)
    n_paths = 0
    for t in range(horizon):
        # choose a_t
        s, prob, alive, n_a_eaten, n_b_eaten = (np.repeat(v, n_a) for v in
                                                (s, prob, alive, n_a_eaten, n_b_eaten))
        a = np.tile(np.arange(n_a), prob.size // n_a)
        prob = prob * table[t][s, a]
        keep = prob > 0
        s, a, prob, alive, n_a_eaten, n_b_eaten = (v[keep] for v in
                                                   (s, a, prob, alive, n_a_eaten, n_b_eaten))
        # draw A_{t+1}
        die = prob * alive * (1.0 - p_sa[s, a])
        np.add.at(battery, e_of[s], die)
        np.add.at(pmf_a, n_a_eaten, die)
        np.add.at(pmf_b, n_b_eaten, die)
        alive = alive * p_sa[s, a]
        # s_{t+1} (the path goes on after a death, with no effect on the death's event)
        rows = s * n_a + a
        lo, hi = tm.indptr[rows], tm.indptr[rows + 1]
        counts = hi - lo
        first = np.repeat(lo, counts)
        offset = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        nz = first + offset
        s_next = tm.indices[nz]
        prob = np.repeat(prob, counts) * tm.data[nz]
        alive, n_a_eaten, n_b_eaten = (np.repeat(v, counts) for v in (alive, n_a_eaten, n_b_eaten))
        s = s_next
        n_a_eaten = n_a_eaten + (c_of[s] == 2)
        n_b_eaten = n_b_eaten + (c_of[s] == 3)
        n_paths = s.size
    final = prob * alive
    np.add.at(pmf_a, n_a_eaten, final)
    np.add.at(pmf_b, n_b_eaten, final)
    return battery, pmf_a, pmf_b, float(final.sum()), n_paths


def _capped(pmf, max_count):
    """P(N = n) for n < max_count and P(N >= max_count) last."""
    out = np.zeros(max_count + 1)
    head = pmf[:max_count]
    out[:head.size] = head
    out[max_count] = pmf[max_count:].sum()
    return out


def _grid_policies(model, horizon):
    q = np.random.default_rng(7).normal(size=(model.n_observations, model.n_actions))
    return {
        "deterministic state": (random_policy(3, model, deterministic=True), horizon),
        "greedy Q": (q_table_policy(model, q), horizon),
        "value iteration (time-varying)": (value_iteration(model.fully_observed(), horizon).policy,
                                           horizon),
        "survival DP (time-varying)": (survival_dp(model.fully_observed(), horizon).policy,
                                       horizon),
        "eat-heavy deterministic": (
            observation_policy(model, np.eye(model.n_actions)[np.where(
                np.arange(model.n_observations) % 2 == 0, 4, 0)]), horizon),
        "epsilon-greedy Q": (q_table_policy(model, q, epsilon=0.3), 3),
        "uniform": (uniform_policy(model), 3),
    }


@pytest.mark.parametrize("name", ["deterministic state", "greedy Q", "value iteration (time-varying)",
                                  "survival DP (time-varying)", "eat-heavy deterministic",
                                  "epsilon-greedy Q", "uniform"])
def test_grid_lifetime_stats_equal_the_enumeration_of_every_trajectory(small_grid, name):
    pol, horizon = _grid_policies(small_grid, 4)[name]
    battery, pmf_a, pmf_b, alive, n_paths = _enumerate_lifetimes(small_grid, pol, horizon)
    assert n_paths > 1000  # the enumeration is not trivial
    for max_count in (horizon + 1, 1):
        st = grid_lifetime_stats(small_grid, pol, horizon, max_count=max_count)
        assert_allclose(st.alive_probability, alive, **TOL)
        assert_allclose(st.death_probability, battery.sum(), **TOL)
        assert_allclose(st.battery_at_death * st.death_probability, battery, atol=1e-14)
        assert_allclose(st.eaten_a.pmf, _capped(pmf_a, max_count), atol=1e-14)
        assert_allclose(st.eaten_b.pmf, _capped(pmf_b, max_count), atol=1e-14)
        assert_allclose(st.eaten_a.expected, pmf_a @ np.arange(pmf_a.size), **TOL)
        assert_allclose(st.eaten_b.expected, pmf_b @ np.arange(pmf_b.size), **TOL)
        levels = np.arange(battery.size)
        mean = battery @ levels / battery.sum()
        assert_allclose(st.battery_at_death_mean, mean, **TOL)
        assert_allclose(st.battery_at_death_std,
                        math.sqrt(battery @ (levels - mean) ** 2 / battery.sum()), **TOL)


def test_grid_eating_policy_actually_eats(small_grid):
    pol, horizon = _grid_policies(small_grid, 4)["eat-heavy deterministic"]
    st = grid_lifetime_stats(small_grid, pol, horizon, max_count=5)
    assert st.eaten_a.expected > 0.05 and st.eaten_b.expected > 0.05


def test_grid_lifetime_distributions_are_consistent_over_a_longer_horizon(small_grid):
    horizon = 40
    pol = q_table_policy(small_grid, np.random.default_rng(2).normal(
        size=(small_grid.n_observations, small_grid.n_actions)), epsilon=0.1)
    st = grid_lifetime_stats(small_grid, pol, horizon, max_count=horizon + 1)
    ev = evaluate(small_grid, pol, horizon)
    assert_allclose(st.alive_probability, ev.survival_curve[-1], rtol=1e-11)
    assert_allclose(st.death_probability + st.alive_probability, 1.0, atol=1e-12)
    assert_allclose(st.battery_at_death.sum(), 1.0, atol=1e-12)
    for counts, c in ((st.eaten_a, 2), (st.eaten_b, 3)):
        assert_allclose(counts.pmf.sum(), 1.0, atol=1e-12)
        assert counts.mass_at_cap == 0.0  # at most one object per step: N <= T
        assert_allclose(counts.pmf @ np.arange(counts.pmf.size), counts.expected, atol=1e-10)
        # E[N] by the independent log-space filter of forward_messages
        fwd = forward_messages(small_grid, pol, horizon)
        mask = small_grid.state_labels["c"] == c
        direct = sum(math.exp(fwd.log_survival_curve[t]) * np.exp(fwd.log_filtered[t][mask]).sum()
                     for t in range(1, horizon + 1))
        assert_allclose(counts.expected, direct, rtol=1e-10)
        cdf = np.cumsum(counts.pmf)
        assert counts.median == int(np.flatnonzero(cdf >= 0.5)[0])


def test_grid_counter_cap_lumps_the_tail_and_censors_the_median(small_grid):
    horizon = 30
    pol = _grid_policies(small_grid, horizon)["eat-heavy deterministic"][0]
    full = grid_lifetime_stats(small_grid, pol, horizon, max_count=horizon)
    capped = grid_lifetime_stats(small_grid, pol, horizon, max_count=1)
    assert_allclose(capped.eaten_a.pmf, _capped(full.eaten_a.pmf, 1), atol=1e-14)
    assert_allclose(capped.eaten_a.mass_at_cap, 1 - full.eaten_a.pmf[0], atol=1e-14)
    assert_allclose(capped.eaten_a.expected, full.eaten_a.expected, rtol=1e-13)
    if full.eaten_a.pmf[0] < 0.5:
        assert capped.eaten_a.median is None and full.eaten_a.median >= 1


def test_grid_lifetime_stats_rejects_other_models_and_bad_caps(small_grid):
    model = random_model(0, 3, 2)
    with pytest.raises(ModelError, match="not built by paper_grid"):
        grid_lifetime_stats(model, uniform_policy(model), 3)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(HorizonError, match="`max_count`"):
            grid_lifetime_stats(small_grid, uniform_policy(small_grid), 3, max_count=bad)


@pytest.mark.slow
def test_default_grid_uniform_policy_smoke():
    grid = paper_grid()
    st = grid_lifetime_stats(grid, uniform_policy(grid), 60, max_count=5)
    assert st.eaten_b.expected > 0
    assert 0 <= st.battery_at_death_mean <= 100
    assert_allclose(st.death_probability + st.alive_probability, 1.0, atol=1e-12)
    assert_allclose(st.eaten_a.pmf.sum(), 1.0, atol=1e-12)
    assert_allclose(st.battery_at_death.sum(), 1.0, atol=1e-12)


def test_push_matrix_is_the_policy_weighted_transposed_transition_matrix(small_grid):
    from survival_em.rl import lifetime

    n_s = small_grid.n_states
    perm = np.random.default_rng(0).permutation(n_s)
    inverse = np.empty(n_s, dtype=np.int64)
    inverse[perm] = np.arange(n_s)
    w = np.random.default_rng(1).random((n_s, small_grid.n_actions))
    push = lifetime._push_matrix(small_grid, lifetime._push_structure(small_grid, inverse), w)
    direct = sp.csr_array(sum(sp.diags_array(w[:, a]) @ small_grid.transitions(a)
                              for a in range(small_grid.n_actions)))
    assert_allclose(push.toarray(), direct.T.toarray()[perm][:, perm], atol=1e-15)
