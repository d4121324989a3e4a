"""The brute-force oracle against hand-derived cases and its own identities.

Every expected value in the hand cases is written out in the test from the
model's numbers; the property tests check the identities of the paper's
variational argument, which hold for the literal sums by construction.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    deterministic_policy,
    markov_policy,
    observation_policy,
    policy_table,
    uniform_policy,
)
from survival_em.verify.oracle import MAX_TRAJECTORIES, best_deterministic, brute_force, n_trajectories
from survival_em.verify.testing import (
    ROW_SUM_TOLERANCE,
    model_and_policy,
    models,
    policies,
    random_model,
    random_policy,
)

ATOL = 1e-10
# Sums of terms as large as |log 1e-300| ≈ 690 per step carry rounding ∝ their size.
RTOL = 1e-13

# Sizes that keep every enumeration below ~2e4 trajectories.
MDP = dict(max_states=4, max_actions=3, observed=True, max_horizon=3)
POMDP = dict(max_states=3, max_actions=2, max_observations=2, observed=False, max_horizon=3)
ANY = dict(max_states=3, max_actions=2, max_observations=2, max_horizon=3)


def identity_transitions(n_actions: int, n_states: int) -> np.ndarray:
    return np.broadcast_to(np.eye(n_states), (n_actions, n_states, n_states)).copy()


# -- hand-derived cases -------------------------------------------------------------------


@pytest.mark.parametrize("horizon", [1, 2, 5])
def test_one_state_log_survival_is_horizon_times_log_p(horizon):
    model = SurvivalModel(identity_transitions(2, 1), [0.7], [1.0])
    policy = markov_policy(model, [[0.25, 0.75]])
    result = brute_force(model, policy, horizon)
    assert_allclose(result.log_survival, horizon * math.log(0.7), rtol=0, atol=ATOL)
    assert_allclose(result.expected_log_reward, horizon * math.log(0.7), rtol=0, atol=ATOL)
    assert_allclose(result.state_marginals, np.ones((horizon + 1, 1)), rtol=0, atol=ATOL)
    assert_allclose(
        result.posterior_marginals, np.tile([[0.25, 0.75]], (horizon, 1, 1)), rtol=0, atol=ATOL
    )


def test_one_state_tiny_survival_stays_finite_in_log_space():
    model = SurvivalModel(identity_transitions(1, 1), [1e-300], [1.0])
    result = brute_force(model, uniform_policy(model), 4)
    assert_allclose(result.log_survival, 4 * math.log(1e-300), rtol=1e-15, atol=0)
    assert_allclose(result.posterior_marginals, np.ones((4, 1, 1)), rtol=0, atol=ATOL)


@pytest.mark.parametrize("horizon", [1, 3])
def test_one_state_action_survival_is_product_of_mixed_survival(horizon):
    p = np.array([0.9, 0.5])
    pi = np.array([0.25, 0.75])
    model = SurvivalModel(identity_transitions(2, 1), p[None, :], [1.0])
    result = brute_force(model, markov_policy(model, pi[None, :]), horizon)
    mixed = pi @ p  # 0.25·0.9 + 0.75·0.5
    assert_allclose(result.log_survival, horizon * math.log(mixed), rtol=0, atol=ATOL)
    assert_allclose(result.expected_log_reward, horizon * (pi @ np.log(p)), rtol=0, atol=ATOL)
    gamma = (pi * p / mixed)[None, None, :]  # the posterior tilts π by p at every step
    assert_allclose(result.posterior_marginals, np.tile(gamma, (horizon, 1, 1)), atol=ATOL)


def test_one_state_kl_between_uniform_and_deterministic_is_horizon_log_2():
    model = SurvivalModel(identity_transitions(2, 1), [0.6], [1.0])
    horizon = 3
    q = deterministic_policy(model, [1])
    result = brute_force(model, uniform_policy(model), horizon, q)
    assert_allclose(result.kl_prior, horizon * math.log(2), rtol=0, atol=ATOL)
    # P(Ā_T|τ) is the same for every τ, so the posterior is the prior.
    assert_allclose(result.kl_posterior, horizon * math.log(2), rtol=0, atol=ATOL)
    assert_allclose(
        result.neg_free_energy, horizon * (math.log(0.6) - math.log(2)), rtol=0, atol=ATOL
    )


def test_kl_is_infinite_where_q_leaves_the_support_of_p():
    model = SurvivalModel(identity_transitions(2, 1), [0.6], [1.0])
    pi, pi_q = deterministic_policy(model, [0]), deterministic_policy(model, [1])
    result = brute_force(model, pi, 2, pi_q)
    assert result.kl_prior == math.inf
    assert result.kl_posterior == math.inf
    assert result.neg_free_energy == -math.inf
    assert_allclose(result.q_expected_log_reward, 2 * math.log(0.6), rtol=0, atol=ATOL)


@pytest.mark.parametrize("horizon", [1, 2, 4])
def test_two_state_chain_survives_one_step_in_0_then_the_rest_in_1(horizon):
    p0, p1 = 0.3, 0.8
    transitions = np.array([[[0.0, 1.0], [0.0, 1.0]]])  # 0 → 1 → 1
    model = SurvivalModel(transitions, [p0, p1], [1.0, 0.0])
    result = brute_force(model, uniform_policy(model), horizon)
    expected = math.log(p0) + (horizon - 1) * math.log(p1)
    assert_allclose(result.log_survival, expected, rtol=0, atol=ATOL)
    assert_allclose(result.expected_log_reward, expected, rtol=0, atol=ATOL)
    marginals = np.array([[1.0, 0.0]] + [[0.0, 1.0]] * horizon)
    assert_allclose(result.state_marginals, marginals, rtol=0, atol=ATOL)
    assert_allclose(result.posterior_marginals[:, :, 0], marginals[:-1], rtol=0, atol=ATOL)


@pytest.mark.parametrize("horizon", [1, 3])
def test_two_state_frozen_chain_mixes_two_geometric_survivals(horizon):
    q, p0, p1 = 0.35, 0.9, 0.4
    model = SurvivalModel(identity_transitions(1, 2), [p0, p1], [q, 1 - q])
    result = brute_force(model, uniform_policy(model), horizon)
    z = q * p0**horizon + (1 - q) * p1**horizon
    assert_allclose(result.log_survival, math.log(z), rtol=0, atol=ATOL)
    assert_allclose(
        result.expected_log_reward,
        horizon * (q * math.log(p0) + (1 - q) * math.log(p1)),
        rtol=0,
        atol=ATOL,
    )
    gamma0 = q * p0**horizon / z
    assert_allclose(
        result.posterior_marginals[:, :, 0], np.tile([gamma0, 1 - gamma0], (horizon, 1)), atol=ATOL
    )


def test_two_state_switching_chain_under_a_time_varying_deterministic_policy():
    q, p0, p1 = 0.35, 0.9, 0.4
    stay, switch = np.eye(2), np.array([[0.0, 1.0], [1.0, 0.0]])
    model = SurvivalModel(np.stack([stay, switch]), [p0, p1], [q, 1 - q])
    # t = 0: state 0 switches, state 1 stays; t = 1: both stay.
    policy = deterministic_policy(model, [[1, 0], [0, 0]])
    result = brute_force(model, policy, 2)
    # Paths: 0 → 1 → 1 (p0·p1) and 1 → 1 → 1 (p1·p1).
    z = q * p0 * p1 + (1 - q) * p1 * p1
    assert_allclose(result.log_survival, math.log(z), rtol=0, atol=ATOL)
    assert_allclose(
        result.expected_log_reward,
        q * (math.log(p0) + math.log(p1)) + (1 - q) * 2 * math.log(p1),
        rtol=0,
        atol=ATOL,
    )
    assert_allclose(result.state_marginals, [[q, 1 - q], [0, 1], [0, 1]], rtol=0, atol=ATOL)
    gamma = np.zeros((2, 2, 2))
    gamma[0, 0, 1] = q * p0 * p1 / z
    gamma[0, 1, 0] = (1 - q) * p1 * p1 / z
    gamma[1, 1, 0] = 1.0
    assert_allclose(result.posterior_marginals, gamma, rtol=0, atol=ATOL)


def loop_over_trajectories(model, pi, pi_q, horizon):
    """The same sums as brute_force by a plain Python loop, in probability space.

    ``pi`` and ``pi_q`` are ``(T, X, A)`` probability tables, ``X = O`` (both
    read the observation) for a POMDP; the model must have observations.
    """
    n_s, n_a, n_o = model.n_states, model.n_actions, model.n_observations
    trans, obs, p = model.dense_transitions(), model.observations.toarray(), model.survival
    z = j = neg_f = kl = 0.0
    gamma = np.zeros((horizon, n_s, n_a))
    for s in itertools.product(range(n_s), repeat=horizon + 1):
        for o in itertools.product(range(n_o), repeat=horizon + 1):
            for a in itertools.product(range(n_a), repeat=horizon):
                seen = np.prod([obs[s[t], o[t]] for t in range(horizon + 1)])
                prior = q = model.initial[s[0]] * seen
                surv, log_r = 1.0, 0.0
                for t in range(horizon):
                    step = trans[a[t], s[t], s[t + 1]]
                    prior *= pi[t, o[t], a[t]] * step
                    q *= pi_q[t, o[t], a[t]] * step
                    pt = p[s[t]] if p.ndim == 1 else p[s[t], a[t]]
                    surv *= pt
                    log_r += math.log(pt)
                z += prior * surv
                j += prior * log_r
                if q > 0:
                    neg_f += q * (log_r - math.log(q) + math.log(prior))
                    kl += q * (math.log(q) - math.log(prior))
                for t in range(horizon):
                    gamma[t, s[t], a[t]] += prior * surv
    return math.log(z), j, neg_f, kl, gamma / z


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_brute_force_matches_a_python_loop_over_trajectories(seed):
    horizon = 2
    model = random_model(seed, 2, 2, 2, survival_per_action=seed == 1)
    pi = random_policy(seed + 10, model, horizon, over="observation")
    pi_q = random_policy(seed + 20, model, horizon, over="observation")
    r = brute_force(model, pi, horizon, pi_q)
    log_z, j, neg_f, kl, gamma = loop_over_trajectories(model, pi.table, pi_q.table, horizon)
    assert_allclose(r.log_survival, log_z, rtol=0, atol=ATOL)
    assert_allclose(r.expected_log_reward, j, rtol=0, atol=ATOL)
    assert_allclose(r.neg_free_energy, neg_f, rtol=0, atol=ATOL)
    assert_allclose(r.kl_prior, kl, rtol=0, atol=ATOL)
    assert_allclose(r.posterior_marginals, gamma, rtol=0, atol=ATOL)


# -- observation policies ---------------------------------------------------------------


def frozen_pomdp() -> SurvivalModel:
    """2 frozen states, p(s, a), noisy observations P(o|s)."""
    survival = np.array([[0.9, 0.2], [0.3, 0.8]])
    observations = np.array([[0.8, 0.2], [0.3, 0.7]])
    return SurvivalModel(identity_transitions(2, 2), survival, [0.6, 0.4], observations)


@pytest.mark.parametrize("horizon", [1, 2, 3])
def test_observation_policy_on_frozen_pomdp_matches_hand_sum(horizon):
    model = frozen_pomdp()
    policy = deterministic_policy(model, [0, 1], over="observation")  # a = o
    result = brute_force(model, policy, horizon)
    # Each step draws o ~ P(·|s) afresh and survives with p(s, o).
    z = 0.6 * (0.8 * 0.9 + 0.2 * 0.2) ** horizon + 0.4 * (0.3 * 0.3 + 0.7 * 0.8) ** horizon
    assert_allclose(result.log_survival, math.log(z), rtol=0, atol=ATOL)
    j = 0.6 * (0.8 * math.log(0.9) + 0.2 * math.log(0.2)) + 0.4 * (
        0.3 * math.log(0.3) + 0.7 * math.log(0.8)
    )
    assert_allclose(result.expected_log_reward, horizon * j, rtol=0, atol=ATOL)
    assert_allclose(result.state_marginals, np.tile([0.6, 0.4], (horizon + 1, 1)), atol=ATOL)


def test_kl_between_observation_policies_sums_kl_per_observation():
    model = frozen_pomdp()
    pi = np.array([[0.5, 0.5], [0.1, 0.9]])
    pi_q = np.array([[0.7, 0.3], [0.4, 0.6]])
    horizon = 3
    result = brute_force(
        model, observation_policy(model, pi), horizon, observation_policy(model, pi_q)
    )
    # Frozen states: Q(oₜ = o) = Σ_s P(s) P(o|s), the same at every t.
    q_o = np.array([0.6, 0.4]) @ np.array([[0.8, 0.2], [0.3, 0.7]])
    kl_o = np.sum(pi_q * np.log(pi_q / pi), axis=1)
    assert_allclose(result.kl_prior, horizon * q_o @ kl_o, rtol=0, atol=ATOL)


def test_observation_policy_of_fully_observed_model_equals_state_policy():
    model = random_model(7, 3, 2)
    probs = random_policy(8, model, 2).table
    by_obs = brute_force(model, observation_policy(model, probs), 2)
    by_state = brute_force(model, markov_policy(model, probs), 2)
    for got, want in zip(by_obs, by_state, strict=True):
        if want is not None:
            assert_allclose(got, want, rtol=0, atol=ATOL)


@given(model_and_policy(**POMDP, over="observation"))
def test_observation_policy_equals_its_induced_state_policy_on_states_and_actions(case):
    model, policy, horizon = case
    induced = markov_policy(model, policy_table(model, policy, horizon))
    by_obs = brute_force(model, policy, horizon)
    by_state = brute_force(model, induced, horizon)
    assert_allclose(by_obs.log_survival, by_state.log_survival, rtol=RTOL, atol=ATOL)
    assert_allclose(by_obs.expected_log_reward, by_state.expected_log_reward, rtol=RTOL, atol=ATOL)
    assert_allclose(by_obs.state_marginals, by_state.state_marginals, rtol=0, atol=ATOL)
    assert_allclose(by_obs.posterior_marginals, by_state.posterior_marginals, rtol=0, atol=ATOL)


# -- identities on random models ---------------------------------------------------------


@st.composite
def cases_with_q(draw, **kwargs):
    model, policy, horizon = draw(model_and_policy(**kwargs))
    return model, policy, horizon, draw(policies(model, horizon))


@given(cases_with_q(**ANY))
def test_log_survival_is_neg_free_energy_plus_kl_to_posterior(case):
    model, policy, horizon, q = case
    r = brute_force(model, policy, horizon, q)
    if math.isinf(r.kl_prior):
        assert r.neg_free_energy == -math.inf
        assert r.kl_posterior == math.inf
    else:
        assert_allclose(r.neg_free_energy + r.kl_posterior, r.log_survival, rtol=RTOL, atol=ATOL)
        assert_allclose(
            r.neg_free_energy, r.q_expected_log_reward - r.kl_prior, rtol=RTOL, atol=ATOL
        )
    assert r.neg_free_energy <= r.log_survival + ATOL + RTOL * abs(r.log_survival)
    assert r.kl_prior >= -ATOL
    assert r.kl_posterior >= -ATOL


@given(model_and_policy(**ANY))
def test_q_equal_to_p_gives_neg_free_energy_equal_to_expected_log_reward(case):
    model, policy, horizon = case
    r = brute_force(model, policy, horizon, policy)
    assert_allclose(r.kl_prior, 0.0, rtol=0, atol=ATOL)
    assert_allclose(r.neg_free_energy, r.expected_log_reward, rtol=RTOL, atol=ATOL)
    assert_allclose(r.q_expected_log_reward, r.expected_log_reward, rtol=RTOL, atol=ATOL)
    # Jensen: T·J_T = -F(P_π, P_π) <= log P(Ā_T|π).
    assert r.expected_log_reward <= r.log_survival + ATOL + RTOL * abs(r.log_survival)


@given(model_and_policy(**ANY))
def test_marginals_are_distributions_and_agree_with_the_policy(case):
    model, policy, horizon = case
    r = brute_force(model, policy, horizon)
    assert r.state_marginals.shape == (horizon + 1, model.n_states)
    assert r.posterior_marginals.shape == (horizon, model.n_states, model.n_actions)
    assert_allclose(r.state_marginals.sum(axis=1), np.ones(horizon + 1), rtol=0, atol=ATOL)
    assert_allclose(r.posterior_marginals.sum(axis=(1, 2)), np.ones(horizon), rtol=0, atol=ATOL)
    assert np.all(r.state_marginals >= 0) and np.all(r.posterior_marginals >= 0)
    assert_allclose(r.state_marginals[0], model.initial, rtol=0, atol=ATOL)
    # T·J_T = Σₜ Σ_{s,a} P_π(sₜ = s) πₜ(a|s) log p(s, a), with πₜ(a|s) = Σ_o P(o|s) πₜ(a|o).
    table = policy_table(model, policy, horizon)
    by_marginals = np.einsum("ts,tsa,sa->", r.state_marginals[:-1], table, model.reward)
    assert_allclose(r.expected_log_reward, by_marginals, rtol=RTOL, atol=ATOL)


@given(models(**{k: v for k, v in ANY.items() if k != "max_horizon"}), st.integers(1, 3))
def test_state_marginals_follow_the_transitions(model, horizon):
    policy = uniform_policy(model)
    r = brute_force(model, policy, horizon)
    step = np.einsum(
        "ts,sa,asz->tz", r.state_marginals[:-1], policy.table, model.dense_transitions()
    )
    assert_allclose(r.state_marginals[1:], step, rtol=0, atol=ATOL)


# -- limits and errors --------------------------------------------------------------------


def test_brute_force_refuses_more_trajectories_than_the_limit():
    model = random_model(0, 4, 3)
    with pytest.raises(HorizonError, match="max_trajectories"):
        brute_force(model, uniform_policy(model), 10)
    with pytest.raises(HorizonError, match=r"S\^\(T\+1\)·A\^T·O\^\(T\+1\) = 256 trajectories"):
        pomdp = random_model(0, 2, 2, 2)
        brute_force(pomdp, uniform_policy(pomdp), 2, max_trajectories=255)


@pytest.mark.parametrize("horizon", [0, -1, 1.5, True])
def test_brute_force_refuses_a_horizon_below_one_or_not_an_integer(horizon):
    model = random_model(0, 2, 2)
    with pytest.raises(HorizonError, match="`horizon`"):
        brute_force(model, uniform_policy(model), horizon)


def test_brute_force_refuses_a_time_varying_policy_of_another_horizon():
    model = random_model(0, 2, 2)
    with pytest.raises(PolicyError, match="T=3"):
        brute_force(model, random_policy(1, model, 3), 2)
    with pytest.raises(PolicyError, match="T=3"):
        brute_force(model, uniform_policy(model), 2, random_policy(1, model, 3))


def test_best_deterministic_refuses_more_policies_than_the_limit():
    model = random_model(0, 4, 3)
    with pytest.raises(HorizonError, match="max_policies"):
        best_deterministic(model, 5)


# -- best deterministic policy -------------------------------------------------------------


@pytest.mark.parametrize(
    ("seed", "n_states", "n_actions", "n_obs", "per_action", "horizon"),
    [(1, 2, 2, None, False, 3), (2, 3, 2, 2, True, 2), (3, 2, 3, None, True, 2)],
)
def test_best_deterministic_matches_a_loop_over_every_policy(
    seed, n_states, n_actions, n_obs, per_action, horizon
):
    model = random_model(seed, n_states, n_actions, n_obs, survival_per_action=per_action)
    best = best_deterministic(model, horizon)
    values = []
    for actions in itertools.product(range(n_actions), repeat=horizon * n_states):
        policy = deterministic_policy(model, np.reshape(actions, (horizon, n_states)))
        r = brute_force(model, policy, horizon)
        values.append((r.expected_log_reward, r.log_survival, actions))
    j_max = max(v[0] for v in values)
    s_max = max(v[1] for v in values)
    assert_allclose(best.expected_log_reward, j_max, rtol=0, atol=ATOL)
    assert_allclose(best.log_survival, s_max, rtol=0, atol=ATOL)
    j_first = next(v[2] for v in values if v[0] >= j_max - 1e-12)
    s_first = next(v[2] for v in values if v[1] >= s_max - 1e-12)
    np.testing.assert_array_equal(best.expected_log_reward_policy.table.ravel(), j_first)
    np.testing.assert_array_equal(best.log_survival_policy.table.ravel(), s_first)


def test_best_deterministic_breaks_ties_to_the_lexicographically_first_policy():
    model = SurvivalModel(identity_transitions(3, 2), [0.5, 0.7], [0.5, 0.5])  # actions alike
    best = best_deterministic(model, 2)
    np.testing.assert_array_equal(best.expected_log_reward_policy.table, np.zeros((2, 2)))
    np.testing.assert_array_equal(best.log_survival_policy.table, np.zeros((2, 2)))


@given(model_and_policy(**MDP), st.data())
def test_no_policy_beats_the_best_deterministic_one(case, data):
    # Finite-horizon MDPs (survival is one with an absorbing death) have a
    # deterministic Markov optimum; observation policies induce Markov ones.
    model, policy, horizon = case
    n_policies = model.n_actions ** (model.n_states * horizon)
    if n_policies > 5000:
        horizon = 1
        policy = data.draw(policies(model, horizon))
    best = best_deterministic(model, horizon)
    r = brute_force(model, policy, horizon)
    slack = ATOL + RTOL * abs(r.expected_log_reward)
    assert r.expected_log_reward <= best.expected_log_reward + slack
    assert r.log_survival <= best.log_survival + ATOL + RTOL * abs(r.log_survival)
    at_best = brute_force(model, best.log_survival_policy, horizon)
    assert_allclose(at_best.log_survival, best.log_survival, rtol=RTOL, atol=ATOL)


# -- the strategies themselves --------------------------------------------------------------


def test_random_model_is_reproducible_from_its_seed():
    a = random_model(42, 3, 2, 2, sparse=True, extreme_survival=True)
    b = random_model(42, 3, 2, 2, sparse=True, extreme_survival=True)
    np.testing.assert_array_equal(a.dense_transitions(), b.dense_transitions())
    np.testing.assert_array_equal(a.survival, b.survival)
    np.testing.assert_array_equal(a.observations.toarray(), b.observations.toarray())


@given(models(max_states=4, max_actions=3, max_observations=3))
def test_drawn_models_have_rows_summing_to_one_within_1e_15(model):
    assert_allclose(model.dense_transitions().sum(axis=2), 1.0, rtol=0, atol=ROW_SUM_TOLERANCE)
    assert_allclose(model.initial.sum(), 1.0, rtol=0, atol=ROW_SUM_TOLERANCE)
    if model.observations is not None:
        assert_allclose(model.observations.sum(axis=1), 1.0, rtol=0, atol=ROW_SUM_TOLERANCE)
    assert np.all((model.survival > 0) & (model.survival <= 1))


@given(model_and_policy())
def test_default_model_and_policy_draws_fit_the_oracle(case):
    model, policy, horizon = case
    assert n_trajectories(model, horizon) <= MAX_TRAJECTORIES or horizon == 1
    assert policy.horizon in (None, horizon)


def test_n_trajectories_counts_every_variable_of_tau():
    assert n_trajectories(random_model(0, 3, 2), 2) == 3**3 * 2**2
    assert n_trajectories(random_model(0, 3, 2, 4), 2) == 3**3 * 2**2 * 4**3
