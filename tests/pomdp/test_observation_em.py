"""Exact-posterior EM for memoryless observation policies and controllers
(survival_em/pomdp/observation_em.py): the expected counts against a literal sum over every
trajectory, monotonicity and the belief-space bound on random POMDPs, the aliased POMDP's
stochastic optimum, fixed points, controllers through the product chain, and bad input."""

import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_less
from scipy.special import logsumexp

from survival_em import HorizonError, PolicyError, deterministic_policy, evaluate, posterior_marginals
from survival_em.pomdp.belief_planning import belief_survival_dp
from survival_em.pomdp.fsc import Controller, fsc_evaluate
from survival_em.pomdp.memoryless import (
    aliased_memoryless_optimum,
    aliased_pomdp,
    best_deterministic_memoryless,
)
from survival_em.pomdp.observation_em import (
    controller_posterior_em,
    observation_posterior_em,
    posterior_observation_counts,
)
from survival_em.worlds.random_models import random_model, random_policy

# (seed, S, A, O, random_model keyword flags) for the property checks
CASES = [
    (0, 3, 2, 2, {}),
    (1, 4, 2, 3, {"sparse": True}),
    (2, 3, 3, 2, {"survival_per_action": True}),
    (3, 4, 2, 2, {"extreme_survival": True}),
    (4, 2, 2, 1, {"near_deterministic": True}),
    (5, 3, 2, 3, {"sparse": True, "point_initial": True}),
    (6, 4, 3, 2, {"survival_per_action": True, "extreme_survival": True}),
]


def _brute_force_counts(model, policy_table, horizon):
    """n(o,a) and log P(Ā_T) by a log-space sum over every (s₀, o₀, a₀, …, s_{T−1}, o_{T−1}, a_{T−1})."""
    trans = model.dense_transitions()  # [a, s, s']
    obs = np.eye(model.n_states) if model.observations is None else model.observations.toarray()
    probs = policy_table if policy_table.ndim == 3 else np.broadcast_to(policy_table, (horizon,)
                                                                         + policy_table.shape)
    with np.errstate(divide="ignore"):
        log_init, log_trans, log_obs, log_pi = (np.log(x) for x in (model.initial, trans, obs, probs))
    step = list(itertools.product(range(model.n_states), range(model.n_observations),
                                  range(model.n_actions)))
    log_w, visits = [], []
    for traj in itertools.product(step, repeat=horizon):
        lw = log_init[traj[0][0]]
        count = np.zeros((model.n_observations, model.n_actions))
        for t, (s, o, a) in enumerate(traj):
            lw += log_obs[s, o] + log_pi[t, o, a] + model.reward[s, a]
            if t + 1 < horizon:
                lw += log_trans[a, s, traj[t + 1][0]]
            count[o, a] += 1
        log_w.append(lw)
        visits.append(count)
    log_w = np.array(log_w)
    log_total = logsumexp(log_w)
    weights = np.exp(log_w - log_total)
    return np.einsum("k,koa->oa", weights, np.array(visits)), log_total


# -- the E-step ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed, n_s, n_a, n_o, flags", CASES)
def test_counts_equal_the_sum_over_every_trajectory(seed, n_s, n_a, n_o, flags):
    model = random_model(seed, n_s, n_a, n_o, **flags)
    horizon = 3 if n_s * n_a * n_o <= 12 else 2
    for policy in (random_policy(seed, model, over="observation"),
                   random_policy(seed + 1, model, over="observation", zeros=True),
                   random_policy(seed + 2, model, horizon, over="observation")):
        expected, log_total = _brute_force_counts(model, policy.table, horizon)
        assert_allclose(posterior_observation_counts(model, policy, horizon), expected,
                        rtol=1e-12, atol=1e-15)
        assert_allclose(evaluate(model, policy, horizon).log_survival, log_total,
                        rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed, n_s, n_a, n_o, flags", CASES)
def test_counts_sum_to_the_horizon(seed, n_s, n_a, n_o, flags):
    model = random_model(seed, n_s, n_a, n_o, **flags)
    for horizon in (1, 5, 40):
        counts = posterior_observation_counts(model, random_policy(seed, model, over="observation"),
                                              horizon)
        assert_allclose(counts.sum(), horizon, rtol=1e-12)
        assert np.all(counts >= 0)


@pytest.mark.parametrize("seed, n_s, n_a, n_o, flags", CASES)
def test_counts_equal_the_posterior_marginals_reweighted_by_the_observation(seed, n_s, n_a, n_o, flags):
    # an independent route at a horizon beyond enumeration: γₜ(s,a) P(o|s) π(a|o) / π(a|s)
    model = random_model(seed, n_s, n_a, n_o, **flags)
    horizon = 30
    policy = random_policy(seed, model, over="observation")  # every π(a|o) > 0
    gamma = posterior_marginals(model, policy, horizon).sum(axis=0)  # (S, A)
    obs = model.observations.toarray()
    pi_s = obs @ policy.table
    expected = np.einsum("sa,so,oa->oa", gamma / pi_s, obs, policy.table)
    assert_allclose(posterior_observation_counts(model, policy, horizon), expected, rtol=1e-10, atol=1e-14)


def test_counts_of_a_fully_observed_model_read_o_as_s():
    model = random_model(7, 3, 2)
    probs = random_policy(7, model).table  # (S, A) = (O, A)
    expected, _ = _brute_force_counts(model, probs, 3)
    assert_allclose(posterior_observation_counts(model, probs, 3), expected, rtol=1e-12, atol=1e-15)


# -- the EM loop ----------------------------------------------------------------------------


def _values(result):
    return np.array([result.history[0].e_step_value] + [r.log_survival for r in result.history])


@pytest.mark.parametrize("seed, n_s, n_a, n_o, flags", CASES)
def test_em_never_lowers_log_survival_and_stays_below_the_belief_optimum(seed, n_s, n_a, n_o, flags):
    model = random_model(seed, n_s, n_a, n_o, **flags)
    horizon = 4
    start = random_policy(seed + 10, model, over="observation").table
    result = observation_posterior_em(model, horizon, 30, initial=start)
    values = _values(result)
    scale = np.maximum(1.0, np.abs(values[:-1]))
    assert_array_less(values[:-1] - values[1:], 1e-12 * scale)
    assert result.monotone
    # the E-step's forward pass and evaluate give the same log P for each π^k
    assert_allclose([r.e_step_value for r in result.history[1:]],
                    [r.log_survival for r in result.history[:-1]], rtol=1e-12, atol=1e-12)
    best = belief_survival_dp(model, horizon).log_survival
    assert_array_less(values, best + 1e-12 * max(1.0, abs(best)))


def test_em_reaches_the_stochastic_optimum_of_the_aliased_pomdp():
    model, horizon = aliased_pomdp(), 10
    optimum = aliased_memoryless_optimum(horizon)
    result = observation_posterior_em(model, horizon, 60)  # 23 iterations reach 1e-8
    assert_allclose(result.history[-1].log_survival, optimum.log_survival, rtol=0, atol=1e-8)
    assert_allclose(result.probs[0, 0], optimum.log_survival_east, atol=1e-3)
    deterministic = best_deterministic_memoryless(model, horizon).log_survival
    assert result.history[-1].log_survival > deterministic + 0.1  # −0.4116 against −0.6117


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_deterministic_policy_is_a_fixed_point(seed):
    model = random_model(seed, 4, 3, 3)
    actions = np.random.default_rng(seed).integers(3, size=3)
    pol = deterministic_policy(model, actions, over="observation")
    one_hot = np.eye(3)[actions]
    counts = posterior_observation_counts(model, pol, 5)
    assert np.all(counts[one_hot == 0] == 0.0)
    result = observation_posterior_em(model, 5, 10, initial=pol)
    assert result.converged and len(result.history) == 1
    assert np.array_equal(result.probs, one_hot)


def test_an_observation_not_seen_before_the_horizon_keeps_its_row():
    # aliased_pomdp starts inside (P(s₀ = G) = 0): with T = 1 "outside" is never observed
    start = np.array([[0.5, 0.5], [0.3, 0.7]])
    counts = posterior_observation_counts(aliased_pomdp(), start, 1)
    assert np.all(counts[1] == 0.0)
    result = observation_posterior_em(aliased_pomdp(), 1, 3, initial=start)
    assert np.array_equal(result.probs[1], start[1])


# -- controllers ------------------------------------------------------------------------------


@pytest.mark.parametrize("seed, n_s, n_a, n_o, flags", CASES[:4])
def test_controller_em_is_monotone_and_its_value_is_fsc_evaluate(seed, n_s, n_a, n_o, flags):
    model = random_model(seed, n_s, n_a, n_o, **flags)
    horizon = 4
    result = controller_posterior_em(model, horizon, 2, 15, seed=seed)
    assert result.monotone
    values = _values(result)
    assert_array_less(values[:-1] - values[1:], 1e-12 * np.maximum(1.0, np.abs(values[:-1])))
    final = fsc_evaluate(model, result.controller, horizon).log_survival
    assert_allclose(final, result.history[-1].log_survival, rtol=1e-12, atol=1e-12)
    best = belief_survival_dp(model, horizon).log_survival
    assert_array_less(values, best + 1e-12 * max(1.0, abs(best)))


def test_one_node_controller_em_is_the_memoryless_em():
    model = random_model(11, 3, 2, 2)
    start = random_policy(11, model, over="observation").table
    memoryless = observation_posterior_em(model, 5, 20, initial=start)
    ctrl = controller_posterior_em(model, 5, 1, 20, initial=start[None, :, :, None])
    assert_allclose(ctrl.controller.table[0, :, :, 0], memoryless.probs, rtol=0, atol=1e-12)
    assert_allclose(_values(ctrl), _values(memoryless), rtol=0, atol=1e-12)


def test_two_node_controller_em_on_the_aliased_pomdp_stays_below_the_belief_optimum():
    model, horizon = aliased_pomdp(), 10
    best = belief_survival_dp(model, horizon).log_survival
    # a 2-node clock (node 0: WEST → node 1; node 1: EAST) attains it, and EM keeps it
    clock = np.zeros((2, 2, 2, 2))
    clock[0, :, 1, 1] = clock[1, :, 0, 1] = 1.0
    assert_allclose(fsc_evaluate(model, Controller(clock, np.eye(2)[0]), horizon).log_survival, best,
                    rtol=1e-12)
    fixed = controller_posterior_em(model, horizon, 2, 5, initial=clock)
    assert fixed.converged and np.array_equal(fixed.controller.table, clock)
    for seed in range(4):  # seeds 0, 1 reach ≈ −0.3701, seeds 2, 3 ≈ −0.32021 (200 iterations)
        result = controller_posterior_em(model, horizon, 2, 100, seed=seed)
        assert result.monotone
        assert_array_less(_values(result), best + 1e-12)


# -- bad input ---------------------------------------------------------------------------------


def test_bad_input_is_refused_with_the_argument_index_and_value():
    model = aliased_pomdp()
    with pytest.raises(PolicyError, match=r"`initial` has shape \(3, 2\)"):
        observation_posterior_em(model, 3, initial=np.full((3, 2), 0.5))
    with pytest.raises(PolicyError, match=r"`initial\[1\]` sums to 0\.9"):
        observation_posterior_em(model, 3, initial=[[0.5, 0.5], [0.4, 0.5]])
    with pytest.raises(PolicyError, match=r"`initial\[0, 1\]` is -0\.5"):
        observation_posterior_em(model, 3, initial=[[1.5, -0.5], [0.5, 0.5]])
    with pytest.raises(HorizonError, match="`iterations` is 0"):
        observation_posterior_em(model, 3, 0)
    with pytest.raises(HorizonError, match="`tol` is -1"):
        observation_posterior_em(model, 3, tol=-1.0)
    with pytest.raises(HorizonError, match="`horizon` is 0"):
        observation_posterior_em(model, 0)
    with pytest.raises(PolicyError, match="over states"):
        posterior_observation_counts(model, deterministic_policy(model, [0, 1, 0]), 3)
    with pytest.raises(PolicyError, match="`n_nodes` is 0"):
        controller_posterior_em(model, 3, 0)
    with pytest.raises(HorizonError, match="`iterations` is 0"):
        controller_posterior_em(model, 3, 2, 0)
    bad = np.full((2, 2, 2, 2), 0.25)
    bad[1, 0, 0, 0] = 0.5
    with pytest.raises(PolicyError, match=r"`initial\[1, 0\]` sums to 1\.25"):
        controller_posterior_em(model, 3, 2, initial=bad)
    with pytest.raises(PolicyError, match=r"`initial` has shape \(1, 2, 2, 1\)"):
        controller_posterior_em(model, 3, 2, initial=bad[:1, :, :, :1])
