"""Every recursion of survival_em.mdp.inference against the brute-force sums over τ."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from survival_em import (
    HorizonError,
    PolicyError,
    SurvivalModel,
    backward_messages,
    evaluate,
    forward_messages,
    free_energy,
    markov_policy,
    observation_policy,
    posterior_marginals,
    state_marginals,
    uniform_policy,
)
from survival_em.verify.oracle import brute_force
from survival_em.verify.testing import model_and_policy, models, policies, random_model, random_policy

# Log-domain values reach T·log(1e-300) ≈ -2800, so a relative term covers rounding there.
TOL = {"atol": 1e-10, "rtol": 1e-12}


@given(model_and_policy())
def test_evaluate_matches_trajectory_sums(mp):
    exact = evaluate(mp.model, mp.policy, mp.horizon)
    oracle = brute_force(mp.model, mp.policy, mp.horizon)
    assert_allclose(exact.log_survival, oracle.log_survival, **TOL)
    assert_allclose(exact.expected_log_reward, oracle.expected_log_reward, **TOL)
    assert exact.log_survival_curve[0] == 0.0
    assert_allclose(exact.log_survival_curve[-1], exact.log_survival, **TOL)


@given(model_and_policy())
def test_state_marginals_match_trajectory_sums(mp):
    assert_allclose(state_marginals(mp.model, mp.policy, mp.horizon),
                    brute_force(mp.model, mp.policy, mp.horizon).state_marginals, **TOL)


@given(model_and_policy())
def test_posterior_marginals_match_trajectory_sums(mp):
    gamma = posterior_marginals(mp.model, mp.policy, mp.horizon)
    assert_allclose(gamma, brute_force(mp.model, mp.policy, mp.horizon).posterior_marginals,
                    **TOL)
    assert_allclose(gamma.sum(axis=(1, 2)), 1.0, atol=1e-12)


@given(st.data())
def test_free_energy_and_both_kls_match_trajectory_sums(data):
    mp = data.draw(model_and_policy())
    q = data.draw(policies(mp.model, mp.horizon, time_varying=data.draw(st.booleans())))
    exact = free_energy(mp.model, q, mp.policy, mp.horizon)
    oracle = brute_force(mp.model, mp.policy, mp.horizon, q_policy=q)
    assert_allclose(exact.neg_free_energy, oracle.neg_free_energy, **TOL)
    assert_allclose(exact.kl_prior, oracle.kl_prior, **TOL)
    assert_allclose(exact.kl_posterior, oracle.kl_posterior, **TOL)
    assert_allclose(exact.q_expected_log_reward, oracle.q_expected_log_reward, **TOL)
    assert_allclose(exact.log_survival, oracle.log_survival, **TOL)


@given(model_and_policy(max_states=6, max_horizon=8, max_trajectories=None))
def test_backward_messages_give_the_same_log_survival_as_the_forward_pass(mp):
    log_beta = backward_messages(mp.model, mp.policy, mp.horizon)
    from scipy.special import logsumexp

    assert_allclose(logsumexp(mp.model.log_initial + log_beta[0]),
                    evaluate(mp.model, mp.policy, mp.horizon).log_survival, **TOL)
    assert np.all(log_beta[-1] == 0.0)


@given(model_and_policy(max_states=6, max_horizon=8, max_trajectories=None))
def test_filtered_messages_are_distributions(mp):
    fwd = forward_messages(mp.model, mp.policy, mp.horizon)
    assert_allclose(np.exp(fwd.log_filtered).sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.diff(fwd.log_survival_curve) <= 1e-15)


# -- the identities of the variational argument, on models too large to enumerate -------

@given(st.data())
def test_decomposition_log_survival_equals_neg_free_energy_plus_kl(data):
    mp = data.draw(model_and_policy(max_states=8, max_horizon=12, max_trajectories=None))
    q = data.draw(policies(mp.model, mp.horizon, time_varying=True, deterministic=False))
    fe = free_energy(mp.model, q, mp.policy, mp.horizon)
    assert_allclose(fe.log_survival, evaluate(mp.model, mp.policy, mp.horizon).log_survival,
                    **TOL)
    if np.isfinite(fe.kl_posterior):
        assert_allclose(fe.neg_free_energy + fe.kl_posterior, fe.log_survival, **TOL)
        assert fe.neg_free_energy <= fe.log_survival + 1e-10
    else:  # Q leaves the support of P_π: -F = -inf, still a lower bound
        assert fe.neg_free_energy == -np.inf


@given(model_and_policy(max_states=8, max_horizon=12, max_trajectories=None))
def test_jensen_gap_is_the_kl_of_the_prior_to_its_posterior(mp):
    ev = evaluate(mp.model, mp.policy, mp.horizon)
    fe = free_energy(mp.model, mp.policy, mp.policy, mp.horizon)
    assert_allclose(fe.kl_prior, 0.0, atol=1e-15)
    assert_allclose(fe.neg_free_energy, ev.expected_log_reward, **TOL)
    assert_allclose(ev.log_survival - ev.expected_log_reward, fe.kl_posterior, **TOL)
    assert fe.kl_posterior >= -1e-12


# -- closed forms and numerical range -------------------------------------------------

def _one_state(p: float, n_actions: int = 1) -> SurvivalModel:
    return SurvivalModel(np.ones((n_actions, 1, 1)), [p], [1.0])


@pytest.mark.parametrize("p", [0.9, 0.5, 1e-300])
def test_one_state_survival_is_p_to_the_t(p):
    horizon = 50
    ev = evaluate(_one_state(p), uniform_policy(_one_state(p)), horizon)
    assert_allclose(ev.log_survival_curve, np.arange(horizon + 1) * np.log(p), rtol=1e-14)
    assert_allclose(ev.expected_log_reward, horizon * np.log(p), rtol=1e-14)
    expected_median = next((m for m in range(horizon) if p ** (m + 1) <= 0.5), None)
    assert ev.median_lifetime == expected_median
    assert_allclose(ev.mean_lifetime, sum(p**t for t in range(1, horizon + 1)), rtol=1e-12)


@pytest.mark.slow
def test_horizon_1e5_and_survival_1e300_stay_finite_and_exact():
    # Two states swapping deterministically, one nearly lethal: the closed form is
    # log S(T) = ceil(T/2) log p₀ + floor(T/2) log p₁ from s₀ = 0.
    p = np.array([1e-300, 0.5])
    model = SurvivalModel(np.array([[[0.0, 1.0], [1.0, 0.0]]]), p, [1.0, 0.0])
    horizon = 100_000
    ev = evaluate(model, uniform_policy(model), horizon)
    expected = (horizon // 2) * (np.log(p[0]) + np.log(p[1]))
    assert np.all(np.isfinite(ev.log_survival_curve))
    assert_allclose(ev.log_survival, expected, rtol=1e-12)
    assert_allclose(ev.expected_log_reward, expected, rtol=1e-12)
    log_beta = backward_messages(model, uniform_policy(model), horizon)
    assert np.all(np.isfinite(log_beta))
    assert_allclose(log_beta[0, 0], expected, rtol=1e-12)


def test_log_space_matvec_keeps_precision_across_a_wide_spread_of_values():
    # From state 0, half to a safe absorbing state and half to a deadly one; the
    # backward messages differ by ~T·690 nats, far past exp's range.
    p = np.array([1.0, 1.0, 1e-300])
    transitions = np.array([[[0.0, 0.5, 0.5], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    model = SurvivalModel(transitions, p, [1.0, 0.0, 0.0])
    horizon = 10
    log_beta = backward_messages(model, uniform_policy(model), horizon)
    assert_allclose(log_beta[1], [np.log(0.5), 0.0, (horizon - 1) * np.log(1e-300)], rtol=1e-14)
    # log(0.5 + 0.5·1e-2700) = log 0.5 to double precision.
    assert_allclose(log_beta[0, 0], np.log(0.5), rtol=1e-14)
    # Starting in the deadly state only: everything lives in the low range.
    model_low = SurvivalModel(transitions, p, [0.0, 0.0, 1.0])
    assert_allclose(evaluate(model_low, uniform_policy(model_low), horizon).log_survival,
                    horizon * np.log(1e-300), rtol=1e-14)


def test_observation_policy_acts_through_p_o_given_s():
    model = random_model(7, 4, 2, 3)
    obs_pol = random_policy(8, model, over="observation")
    state_table = np.asarray(model.observations @ obs_pol.table)
    ev_obs = evaluate(model, obs_pol, 5)
    ev_state = evaluate(model, markov_policy(model, state_table), 5)
    assert_allclose(ev_obs.log_survival, ev_state.log_survival, **TOL)
    assert_allclose(ev_obs.expected_log_reward, ev_state.expected_log_reward, **TOL)


def test_time_varying_policy_must_match_the_horizon():
    model = random_model(1, 3, 2)
    pol = random_policy(2, model, 4)
    with pytest.raises(PolicyError, match="T=4 steps but `horizon` is 5"):
        evaluate(model, pol, 5)


@pytest.mark.parametrize("horizon", [0, -3, 2.5, True])
def test_bad_horizon(horizon):
    model = random_model(1, 3, 2)
    with pytest.raises(HorizonError, match="`horizon`"):
        evaluate(model, uniform_policy(model), horizon)


def test_bad_policy_tables():
    model = random_model(1, 3, 2)
    with pytest.raises(PolicyError, match=r"`policy` has shape \(3, 3\)"):
        evaluate(model, np.full((3, 3), 1 / 3), 2)
    with pytest.raises(PolicyError, match=r"`policy\[1\]` sums to 0\.9"):
        evaluate(model, np.array([[0.5, 0.5], [0.5, 0.4], [1.0, 0.0]]), 2)
    with pytest.raises(PolicyError, match=r"`actions\[2\]` is 2"):
        evaluate(model, np.array([0, 1, 2]), 2)
    with pytest.raises(PolicyError, match=r"`policy\[1, 0\]` is -0\.5"):
        observation_policy(model, np.array([[1.0, 0.0], [-0.5, 1.5], [0.5, 0.5]]))


@given(models(max_states=5))
def test_uniform_policy_survival_curve_is_nonincreasing_from_one(model):
    ev = evaluate(model, uniform_policy(model), 6)
    assert ev.survival_curve[0] == 1.0
    assert np.all(np.diff(ev.survival_curve) <= 1e-15)
