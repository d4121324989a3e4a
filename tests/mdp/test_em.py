"""Algorithm 1 (MDP case): the E-steps, the M-step and the claims C3–C5, C7, C8, C10."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from survival_em import (
    HorizonError,
    PolicyError,
    evaluate,
    free_energy,
    markov_policy,
    survival_dp,
    uniform_policy,
    value_iteration,
)
from survival_em.mdp.em import posterior_e_step, run_em, soft_bellman_e_step, soft_bellman_e_step_discounted
from survival_em.mdp.inference import posterior_marginals
from survival_em.verify.oracle import brute_force
from survival_em.verify.testing import models, policies, random_model, random_policy

TOL = {"atol": 1e-10, "rtol": 1e-12}
mdps = models(max_states=5, max_actions=3, observed=True)
tiny_mdps = models(max_states=3, max_actions=2, observed=True)


@given(st.data())
def test_soft_bellman_value_is_the_free_energy_of_its_policy(data):
    model = data.draw(mdps)
    horizon = data.draw(st.integers(1, 6))
    prior = data.draw(policies(model, horizon, over="state", deterministic=False))
    est = soft_bellman_e_step(model, prior, horizon)
    fe = free_energy(model, est.policy, prior, horizon)
    assert_allclose(fe.neg_free_energy, est.value, **TOL)


@given(st.data())
def test_free_energy_after_m_step_equals_expected_log_reward(data):
    # C4 by three computations: the free-energy recursion, evaluate, the trajectory sums.
    model = data.draw(tiny_mdps)
    horizon = data.draw(st.integers(1, 3))
    result = run_em(model, horizon, 3, progress=False)
    for record in result.history:
        assert_allclose(record.neg_free_energy, record.expected_log_reward, **TOL)
    pol = result.policy
    bf = brute_force(model, pol, horizon, q_policy=pol)
    assert_allclose(bf.neg_free_energy, result.history[-1].neg_free_energy, **TOL)


@given(st.data())
def test_m_step_maximises_the_bound_at_pi_q(data):
    # C3: −F(Q_{π_Q}, P_π) ≤ −F(Q_{π_Q}, P_{π_Q}) for every π.
    model = data.draw(mdps)
    horizon = data.draw(st.integers(1, 5))
    prior = data.draw(policies(model, horizon, over="state", deterministic=False))
    q = soft_bellman_e_step(model, prior, horizon).policy
    at_q = free_energy(model, q, q, horizon).neg_free_energy
    other = data.draw(policies(model, horizon, time_varying=True, over="state"))
    assert free_energy(model, q, other, horizon).neg_free_energy <= at_q + 1e-12


@given(mdps, st.integers(1, 6))
def test_bound_after_m_step_is_non_decreasing(model, horizon):
    # C5, with the full chain e_k ≤ −F_k ≤ e_{k+1}.
    hist = run_em(model, horizon, 6, progress=False).history
    chain = np.ravel([[r.e_step_value, r.neg_free_energy] for r in hist])
    assert np.all(np.diff(chain) >= -1e-10 * np.maximum(1.0, np.abs(chain[1:])))


def _slack(*values):
    # Rewards reach log 1e-300 ≈ -690 per step: compare differences relative to their scale.
    return 1e-10 * max(1.0, *(abs(v) for v in values))


@given(mdps, st.integers(1, 6))
def test_soft_bellman_em_gap_within_proximal_point_bound(model, horizon):
    # C7: max T·J_T − T·J_T(π^k) ≤ KL(P_π*‖P_π⁰)/k = T log A / k from uniform π⁰.
    vi = value_iteration(model, horizon)
    d0 = free_energy(model, vi.policy, uniform_policy(model), horizon).kl_prior
    assert_allclose(d0, horizon * np.log(model.n_actions), rtol=1e-12, atol=1e-12)
    hist = run_em(model, horizon, 8, progress=False).history
    for k, record in enumerate(hist, start=1):
        gap = vi.value - record.expected_log_reward
        assert gap >= -_slack(vi.value)
        assert gap <= d0 / k + _slack(vi.value)


@given(st.data())
def test_proximal_point_three_point_identity_is_exact(data):
    # proofs/C7_convergence_rate.md: for every π, with π' the E-step's policy from π^k,
    # T·J_T(π) − KL(P_π‖P_k) = T·J_T(π') − KL(P_π'‖P_k) − KL(P_π‖P_π').
    model = data.draw(mdps)
    horizon = data.draw(st.integers(1, 5))
    prior = data.draw(policies(model, horizon, over="state", deterministic=False))
    other = data.draw(policies(model, horizon, time_varying=True, over="state"))
    new = soft_bellman_e_step(model, prior, horizon).policy
    lhs = free_energy(model, other, prior, horizon).neg_free_energy
    rhs = (free_energy(model, new, prior, horizon).neg_free_energy
           - free_energy(model, other, new, horizon).kl_prior)
    assert_allclose(lhs, rhs, atol=_slack(lhs, rhs), rtol=0)


@given(mdps, st.integers(1, 5))
def test_each_em_step_raises_the_bound_by_the_symmetrised_kl(model, horizon):
    # T·J_T(π^{k+1}) − T·J_T(π^k) = KL(P_{k+1}‖P_k) + KL(P_k‖P_{k+1}) (proofs/C7).
    history = run_em(model, horizon, 3, progress=False).history  # may stop early: tol = 0
    tables = [uniform_policy(model)]
    # Step by step to keep every iterate (run_em overwrites its table in place).
    for _ in range(3):
        tables.append(soft_bellman_e_step(model, tables[-1], horizon).policy)
    for k in range(3):
        p_k, p_k1 = tables[k], tables[k + 1]
        j_k = evaluate(model, p_k, horizon).expected_log_reward
        j_k1 = evaluate(model, p_k1, horizon).expected_log_reward
        sym = (free_energy(model, p_k1, p_k, horizon).kl_prior
               + free_energy(model, p_k, p_k1, horizon).kl_prior)
        assert_allclose(j_k1 - j_k, sym, atol=_slack(j_k, j_k1), rtol=0)
        if k < len(history):
            assert_allclose(j_k1, history[k].expected_log_reward, atol=_slack(j_k1), rtol=0)


def test_soft_bellman_em_converges_to_the_value_iteration_optimum():
    model = random_model(4, 4, 3)
    best = value_iteration(model, 5).value
    result = run_em(model, 5, 400, progress=False)
    assert best - result.history[-1].expected_log_reward <= 5 * np.log(3) / 400
    assert best - result.history[-1].expected_log_reward < 1e-3


@given(mdps, st.integers(1, 6))
def test_jensen_gap_along_the_em_path(model, horizon):
    # C8: log P − T·J_T = KL(P_π‖posterior) ≥ 0 at every iterate.
    for record in run_em(model, horizon, 4, progress=False).history:
        assert_allclose(record.log_survival - record.expected_log_reward,
                        record.kl_to_posterior, **TOL)
        assert record.kl_to_posterior >= -1e-12


@given(mdps, st.integers(1, 6))
def test_posterior_em_increases_log_survival_and_stays_below_survival_dp(model, horizon):
    # C10.
    result = run_em(model, horizon, 8, e_step="posterior", progress=False)
    seq = [evaluate(model, uniform_policy(model), horizon).log_survival]
    seq += [r.log_survival for r in result.history]
    assert np.all(np.diff(seq) >= -1e-10 * np.maximum(1.0, np.abs(seq[1:])))
    assert max(seq) <= survival_dp(model, horizon).log_survival + 1e-10
    # Its E-step value is the prior's log P(Ā_T): the bound is tight at the posterior.
    for prev, record in zip(seq, result.history, strict=False):
        assert_allclose(record.e_step_value, prev, **TOL)


@given(st.data())
def test_posterior_e_step_gives_the_posterior_action_conditionals(data):
    model = data.draw(mdps)
    horizon = data.draw(st.integers(1, 5))
    prior = data.draw(policies(model, horizon, over="state", deterministic=False))
    new = posterior_e_step(model, prior, horizon).policy.table
    gamma = posterior_marginals(model, prior, horizon)
    mass = gamma.sum(axis=2, keepdims=True)
    reach = mass[..., 0] > 1e-9
    assert_allclose((gamma / np.where(mass > 0, mass, 1))[reach], new[reach], atol=1e-8)


def test_e_step_can_overwrite_its_prior_in_place():
    model = random_model(3, 5, 3)
    prior = random_policy(4, model, 6)
    expected = soft_bellman_e_step(model, prior, 6)
    table = np.array(prior.table)
    in_place = soft_bellman_e_step(model, markov_policy(model, table), 6, out=table)
    assert_allclose(in_place.policy.table, expected.policy.table, rtol=0, atol=0)
    assert_allclose(in_place.value, expected.value, rtol=0, atol=0)


def test_discounted_e_step_is_a_fixed_point():
    model = random_model(5, 5, 3, survival_per_action=True)
    prior = random_policy(6, model)
    gamma = 0.9
    est = soft_bellman_e_step_discounted(model, prior, gamma, tol=1e-12)
    dense = model.dense_transitions()
    v = est.state_values
    psi = model.reward + gamma * np.einsum("ast,t->sa", dense, v)
    assert_allclose(np.log((prior.table * np.exp(psi)).sum(axis=1)), v, atol=1e-11)
    assert_allclose(est.policy.table.sum(axis=1), 1.0, atol=1e-12)


def test_run_em_arguments():
    model = random_model(0, 3, 2)
    with pytest.raises(HorizonError, match="`iterations`"):
        run_em(model, 3, 0)
    with pytest.raises(ValueError, match="`e_step`"):
        run_em(model, 3, 2, e_step="newton")
    with pytest.raises(PolicyError, match="T=4 steps but `horizon` is 3"):
        run_em(model, 3, 2, initial_policy=random_policy(1, model, 4))


def test_run_em_stops_when_the_policy_stops_changing():
    model = random_model(2, 3, 2)
    result = run_em(model, 3, 1000, tol=1e-6, progress=False)
    assert result.converged and len(result.history) < 1000
    assert result.history[-1].max_policy_change <= 1e-6


@given(st.data())
def test_change_in_log_survival_decomposes_exactly(data):
    # proofs/C11: log P(π^{k+1}) − log P(π^k)
    #   = G(π^{k+1}) + KL(P_{k+1}‖P_k) − KL(P_{k+1}‖P(·|Ā_T, π^k)), G the Jensen gap.
    model = data.draw(mdps)
    horizon = data.draw(st.integers(1, 5))
    prior = data.draw(policies(model, horizon, over="state", deterministic=False))
    new = soft_bellman_e_step(model, prior, horizon).policy
    before = evaluate(model, prior, horizon).log_survival
    after = evaluate(model, new, horizon).log_survival
    against_prior = free_energy(model, new, prior, horizon)
    gap_new = free_energy(model, new, new, horizon).kl_posterior
    rhs = gap_new + against_prior.kl_prior - against_prior.kl_posterior
    assert_allclose(after - before, rhs, atol=_slack(before, after), rtol=0)
    # ... and the drop is at most the E-step's variational gap.
    assert after >= before - against_prior.kl_posterior - _slack(before, after)
