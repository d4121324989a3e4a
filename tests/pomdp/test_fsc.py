"""Finite-state controllers (survival_em/pomdp/fsc.py): exact value, −F and its gradient against the
product chain (evaluate, free_energy, the brute-force sums), N = 1 against the memoryless
policies, claims C4 and C5 for controller EM, and a world where memory helps."""

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.optimize._numdiff import approx_derivative  # behind scipy.optimize.check_grad

from survival_em import PolicyError, SurvivalModel, deterministic_policy, evaluate, free_energy
from survival_em.pomdp.fsc import (
    Controller,
    controller,
    controller_policy,
    fsc_e_step,
    fsc_evaluate,
    fsc_neg_free_energy_and_grad,
    product_chain,
)
from survival_em.pomdp.gradient import neg_free_energy_and_grad
from survival_em.pomdp.gradient_em import gradient_em
from survival_em.verify.oracle import brute_force
from survival_em.verify.testing import horizons, models, random_model

TOL = {"atol": 1e-10, "rtol": 1e-12}
pomdps = models(max_states=3, max_actions=2, max_observations=2, observed=False)
seeds = st.integers(0, 2**32 - 1)


def _logits(seed, model, n_nodes, scale=1.0):
    shape = (n_nodes, model.n_observations, model.n_actions, n_nodes)
    return scale * np.random.default_rng(seed).standard_normal(shape)


def _close(actual, desired):
    assert_allclose(actual, desired, atol=1e-10 * max(1.0, abs(desired)), rtol=0)


def cue_corridor() -> SurvivalModel:
    """A cue at t = 0 says which of two aliased corridor states follows; in the corridor
    the action must match the cue (else survival 1/2). Memoryless policies cannot do
    better than chance there; a 2-node controller can remember the cue."""
    transitions = np.zeros((2, 4, 4))
    transitions[:, 0, 2] = transitions[:, 1, 3] = transitions[:, 2, 2] = transitions[:, 3, 3] = 1.0
    survival = np.ones((4, 2))
    survival[2, 1] = survival[3, 0] = 0.5
    observations = np.zeros((4, 3))
    observations[0, 0] = observations[1, 1] = observations[2, 2] = observations[3, 2] = 1.0
    return SurvivalModel(transitions, survival, [0.5, 0.5, 0.0, 0.0], observations,
                         metadata={"name": "cue-corridor"})


# -- the product chain and the exact value ------------------------------------------------


@given(pomdps, seeds, horizons(5), st.integers(1, 3))
def test_fsc_evaluate_equals_evaluate_on_the_product_chain(model, seed, horizon, n_nodes):
    ctrl = controller(model, _logits(seed, model, n_nodes, 2.0))
    ours = fsc_evaluate(model, ctrl, horizon)
    ref = evaluate(product_chain(model, n_nodes), controller_policy(model, ctrl), horizon)
    _close(ours.log_survival, ref.log_survival)
    _close(ours.expected_log_reward, ref.expected_log_reward)


@pytest.mark.parametrize("seed", range(4))
def test_fsc_values_equal_the_sums_over_augmented_trajectories(seed):
    # oracle.brute_force on the product chain: τ = ((s,n)ₜ, (o,n)ₜ, (a,n')ₜ) literally.
    model = random_model(seed, 2, 2, 2, survival_per_action=seed % 2 == 0)
    horizon, n_nodes = 2, 2
    phi, theta = _logits(seed, model, n_nodes), _logits(seed + 50, model, n_nodes)
    chain = product_chain(model, n_nodes)
    q, p = controller_policy(model, controller(model, phi)), controller_policy(model, controller(
        model, theta))
    bf = brute_force(chain, p, horizon, q_policy=q)
    ours = fsc_neg_free_energy_and_grad(model, phi, theta, horizon)
    assert_allclose(ours.value, bf.neg_free_energy, **TOL)
    ev = fsc_evaluate(model, controller(model, theta), horizon)
    assert_allclose(ev.log_survival, bf.log_survival, **TOL)
    assert_allclose(ev.expected_log_reward, bf.expected_log_reward, **TOL)


@given(pomdps, seeds, horizons(5), st.integers(1, 3))
def test_fsc_neg_free_energy_equals_free_energy_on_the_product_chain(model, seed, horizon, n_nodes):
    phi, theta = _logits(seed, model, n_nodes, 2.0), _logits(seed + 1, model, n_nodes, 2.0)
    fe = free_energy(product_chain(model, n_nodes), controller_policy(model, controller(model, phi)),
                     controller_policy(model, controller(model, theta)), horizon)
    _close(fsc_neg_free_energy_and_grad(model, phi, theta, horizon).value, fe.neg_free_energy)


def test_initial_node_distribution_is_respected():
    model = random_model(4, 3, 2, 2)
    nu = np.array([0.25, 0.5, 0.25])
    phi, theta = _logits(0, model, 3), _logits(1, model, 3)
    chain = product_chain(model, 3, nu)
    ctrl = controller(model, phi, nu)
    ref = free_energy(chain, controller_policy(model, ctrl),
                      controller_policy(model, controller(model, theta, nu)), 4)
    assert_allclose(fsc_neg_free_energy_and_grad(model, phi, theta, 4, initial_node=nu).value,
                    ref.neg_free_energy, **TOL)
    assert_allclose(fsc_evaluate(model, ctrl, 4).log_survival,
                    evaluate(chain, controller_policy(model, ctrl), 4).log_survival, **TOL)


def test_fsc_evaluate_stays_finite_where_survival_underflows():
    # Survival ≈ 1e-20 a step: log P(Ā_T) ≈ −2700 at T = 60; S(T) underflows to 0 in linear
    # space, not in the log-space filter.
    base = random_model(2, 3, 2, 2)
    survival = 1e-20 * np.array([[1.0, 0.5], [0.2, 1.0], [1.0, 1.0]])
    model = SurvivalModel(base.dense_transitions(), survival, base.initial, base.observations)
    ctrl = controller(model, _logits(0, model, 2))
    ours = fsc_evaluate(model, ctrl, 60)
    ref = evaluate(product_chain(model, 2), controller_policy(model, ctrl), 60)
    assert np.isfinite(ours.log_survival) and ours.log_survival < -745
    _close(ours.log_survival, ref.log_survival)


def test_fully_observed_model_reads_o_as_s():
    model = random_model(1, 3, 2)
    ctrl = controller(model, _logits(0, model, 2))
    ref = evaluate(product_chain(model, 2), controller_policy(model, ctrl), 5)
    assert_allclose(fsc_evaluate(model, ctrl, 5).expected_log_reward, ref.expected_log_reward, **TOL)


# -- N = 1 is the memoryless class ----------------------------------------------------------


@given(pomdps, seeds, horizons(6))
def test_one_node_controller_is_the_memoryless_policy(model, seed, horizon):
    rng = np.random.default_rng(seed)
    phi = rng.standard_normal((model.n_observations, model.n_actions))
    theta = rng.standard_normal(phi.shape)
    memoryless = neg_free_energy_and_grad(model, phi, theta, horizon)
    one_node = fsc_neg_free_energy_and_grad(model, phi[None, :, :, None], theta[None, :, :, None],
                                            horizon)
    _close(one_node.value, memoryless.value)
    assert_allclose(one_node.grad[0, :, :, 0], memoryless.grad,
                    atol=1e-12 * max(1.0, np.max(np.abs(memoryless.grad))), rtol=0)


def test_one_node_controller_em_is_memoryless_em():
    model = random_model(3, 3, 2, 2)
    initial = np.random.default_rng(0).standard_normal((2, 2))
    a = gradient_em(model, 4, 3, initial=initial, progress=False)
    b = gradient_em(model, 4, 3, policy_class="fsc:1", initial=initial[None, :, :, None],
                    progress=False)
    for ra, rb in zip(a.history, b.history, strict=True):
        assert_allclose(rb[1:6], ra[1:6], atol=1e-9)


# -- the gradient ----------------------------------------------------------------------------


def _fd_case(seed):
    model = random_model(seed, 3, 2, 2, survival_per_action=seed % 2 == 1)
    phi, theta = _logits(seed, model, 2), _logits(seed + 9, model, 2)

    def f(x):
        return fsc_neg_free_energy_and_grad(model, x.reshape(phi.shape), theta, 4,
                                            want_grad=False).value

    return f, phi, fsc_neg_free_energy_and_grad(model, phi, theta, 4)


@pytest.mark.parametrize("seed", range(3))
def test_fsc_gradient_matches_two_point_differences(seed):
    f, phi, res = _fd_case(seed)
    fd = approx_derivative(f, phi.ravel(), method="2-point")
    assert_allclose(fd, res.grad.ravel(), rtol=1e-6, atol=1e-6 * np.max(np.abs(res.grad)))


@pytest.mark.parametrize("seed", range(3))
def test_fsc_gradient_matches_three_point_differences(seed):
    f, phi, res = _fd_case(seed)
    fd = approx_derivative(f, phi.ravel(), method="3-point")
    assert_allclose(fd, res.grad.ravel(), rtol=1e-9, atol=1e-9 * np.max(np.abs(res.grad)))


def test_fsc_gradient_is_orthogonal_to_the_softmax_gauge():
    _, _, res = _fd_case(0)
    assert_allclose(res.grad.sum(axis=(2, 3)), 0.0, atol=1e-13)


# -- the E-step and controller EM: C4, C5 --------------------------------------------------


def test_fsc_e_step_ends_above_its_warm_start():
    model = random_model(6, 3, 2, 2)
    theta = _logits(0, model, 2)
    est = fsc_e_step(model, theta, 5)
    assert est.converged, est.message
    assert not est.ended_below_start and est.value >= est.start_value
    assert_allclose(est.start_value, fsc_evaluate(model, controller(model, theta), 5)
                    .expected_log_reward, **TOL)


@pytest.mark.parametrize("seed", range(3))
def test_controller_em_satisfies_c4_and_c5(seed):
    model = random_model(seed, 3, 2, 2)
    horizon = 4
    result = gradient_em(model, horizon, 5, policy_class="fsc:2", seed=seed, progress=False)
    assert isinstance(result.policy, Controller) and result.policy.n_nodes == 2
    previous = None
    for record, inner in zip(result.history, result.inner, strict=True):
        # C4: −F(θ^{k+1}, θ^{k+1}) by the (S, N) recursion = T·J_T(θ^{k+1}) by fsc_evaluate
        assert_allclose(record.neg_free_energy, record.expected_log_reward, **TOL)
        if not inner.ended_below_start and previous is not None:  # C5
            assert record.neg_free_energy >= previous.neg_free_energy - 1e-12
        previous = record
    assert result.c5_certified
    chain = product_chain(model, 2)
    pol = controller_policy(model, result.policy)
    assert_allclose(evaluate(chain, pol, horizon).expected_log_reward,
                    result.history[-1].expected_log_reward, **TOL)
    assert_allclose(free_energy(chain, pol, pol, horizon).kl_posterior,
                    result.history[-1].kl_to_posterior, atol=1e-10)


@pytest.mark.slow
def test_two_node_controller_beats_every_memoryless_policy_where_memory_helps():
    # Sanity, not a theorem (EM finds local optima): on the cue-corridor world the best
    # memoryless T·J_T (every deterministic memoryless policy, and memoryless gradient EM)
    # is (T−1)·log(1/2)/2, while a 2-node controller can reach 0.
    model = cue_corridor()
    horizon = 6
    best_deterministic = max(
        evaluate(model, deterministic_policy(model, np.array(acts), over="observation"),
                 horizon).expected_log_reward
        for acts in itertools.product(range(2), repeat=3))
    memoryless = gradient_em(model, horizon, 20, progress=False)
    best_memoryless = max(best_deterministic, memoryless.history[-1].expected_log_reward)
    assert_allclose(best_memoryless, (horizon - 1) * np.log(0.5) / 2, atol=1e-10)
    fsc = gradient_em(model, horizon, 30, policy_class="fsc:2", progress=False)
    assert fsc.c5_certified
    reached = fsc.history[-1].expected_log_reward
    assert reached >= best_memoryless
    assert reached > best_memoryless + 1.0  # memory is used
    assert reached <= 0.0  # the MDP optimum


# -- errors ----------------------------------------------------------------------------------


def test_bad_controllers_are_rejected():
    model = random_model(0, 3, 2, 2)
    with pytest.raises(PolicyError, match="`phi` has shape"):
        fsc_neg_free_energy_and_grad(model, np.zeros((2, 2, 2, 3)), np.zeros((2, 2, 2, 2)), 3)
    with pytest.raises(PolicyError, match="`theta` has shape"):
        fsc_neg_free_energy_and_grad(model, np.zeros((2, 2, 2, 2)), np.zeros((1, 2, 2, 1)), 3)
    with pytest.raises(PolicyError, match=r"`logits\[0, 1, 0, 0\]` is nan"):
        bad = np.zeros((1, 2, 2, 1))
        bad[0, 1, 0, 0] = np.nan
        controller(model, bad)
    with pytest.raises(PolicyError, match="`initial_node` sums to"):
        controller(model, np.zeros((2, 2, 2, 2)), [0.5, 0.6])
    with pytest.raises(PolicyError, match=r"`controller.table\[0, 1\]` sums to"):
        table = np.full((1, 2, 2, 1), 0.5)
        table[0, 1, 0, 0] = 0.6
        fsc_evaluate(model, Controller(table, np.ones(1)), 3)
    with pytest.raises(PolicyError, match=r"`controller.table\[0, 0, 1, 0\]` is -0.5"):
        table = np.full((1, 2, 2, 1), 0.5)
        table[0, 0, :, 0] = [1.5, -0.5]
        fsc_evaluate(model, Controller(table, np.ones(1)), 3)
    with pytest.raises(PolicyError, match="`n_nodes`"):
        product_chain(model, 0)
