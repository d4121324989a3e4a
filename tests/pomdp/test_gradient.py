"""Parametric Algorithm 1, memoryless softmax policies: exact −F(φ, θ), its gradient, the
L-BFGS E-step, and claims C4, C5 for gradient EM (survival_em/pomdp/gradient.py)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.differentiate import jacobian
from scipy.optimize import OptimizeResult
from scipy.optimize._numdiff import approx_derivative  # behind scipy.optimize.check_grad

from survival_em import EMResult, PolicyError, evaluate, free_energy, markov_policy, state_marginals
from survival_em.mdp.em import soft_bellman_e_step
from survival_em.pomdp import ascent
from survival_em.pomdp.gradient import neg_free_energy_and_grad, softmax_policy
from survival_em.pomdp.gradient_em import gradient_e_step, gradient_em
from survival_em.verify.oracle import brute_force
from survival_em.verify.testing import horizons, models, random_model

TOL = {"atol": 1e-10, "rtol": 1e-12}
pomdps = models(max_states=4, max_actions=3, max_observations=3, observed=False)
seeds = st.integers(0, 2**32 - 1)


def _logits(seed, shape, scale=1.0):
    return scale * np.random.default_rng(seed).standard_normal(shape)


def _shape(model, horizon=None):
    base = (model.n_observations, model.n_actions)
    return base if horizon is None else (horizon, *base)


# -- the value -----------------------------------------------------------------------------


@given(pomdps, seeds, horizons(6), st.booleans())
def test_neg_free_energy_equals_free_energy_recursion(model, seed, horizon, time_varying):
    shape = _shape(model, horizon if time_varying else None)
    phi, theta = _logits(seed, shape, 2.0), _logits(seed + 1, shape, 2.0)
    value = neg_free_energy_and_grad(model, phi, theta, horizon).value
    fe = free_energy(model, softmax_policy(model, phi), softmax_policy(model, theta), horizon)
    assert_allclose(value, fe.neg_free_energy, atol=1e-10 * max(1.0, abs(fe.neg_free_energy)),
                    rtol=0)
    alone = neg_free_energy_and_grad(model, phi, theta, horizon, want_grad=False)
    assert alone.grad is None
    assert_allclose(alone.value, value, **TOL)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("time_varying", [False, True])
def test_neg_free_energy_equals_sum_over_trajectories(seed, time_varying):
    # The literal Σ_τ over (s, o, a) paths of oracle.brute_force, observations included.
    model = random_model(seed, 3, 2, 2, survival_per_action=seed % 2 == 0, sparse=seed % 3 == 0)
    horizon = 3
    shape = _shape(model, horizon if time_varying else None)
    phi, theta = _logits(seed, shape), _logits(seed + 100, shape)
    bf = brute_force(model, softmax_policy(model, theta), horizon, softmax_policy(model, phi))
    assert_allclose(neg_free_energy_and_grad(model, phi, theta, horizon).value,
                    bf.neg_free_energy, **TOL)


@given(pomdps, seeds, horizons(6))
def test_bound_at_the_prior_equals_expected_log_reward(model, seed, horizon):
    # C4 on the diagonal: −F(θ, θ) = T·J_T(θ).
    theta = _logits(seed, _shape(model))
    value = neg_free_energy_and_grad(model, theta, theta, horizon).value
    ev = evaluate(model, softmax_policy(model, theta), horizon)
    assert_allclose(value, ev.expected_log_reward,
                    atol=1e-10 * max(1.0, abs(ev.expected_log_reward)), rtol=0)


def test_fully_observed_model_reads_o_as_s():
    model = random_model(3, 3, 2)
    phi, theta = _logits(0, (3, 2)), _logits(1, (3, 2))
    fe = free_energy(model, markov_policy(model, np.exp(phi) / np.exp(phi).sum(1, keepdims=True)),
                     markov_policy(model, np.exp(theta) / np.exp(theta).sum(1, keepdims=True)), 4)
    assert_allclose(neg_free_energy_and_grad(model, phi, theta, 4).value, fe.neg_free_energy, **TOL)


# -- the gradient --------------------------------------------------------------------------

GRAD_CASES = [(seed, tv) for seed in range(4) for tv in (False, True)]


def _fd_case(seed, time_varying):
    model = random_model(seed, 3, 3, 2, survival_per_action=seed % 2 == 1)
    horizon = 4
    shape = _shape(model, horizon if time_varying else None)
    phi, theta = _logits(seed, shape), _logits(seed + 7, shape)

    def f(x):
        return neg_free_energy_and_grad(model, x.reshape(shape), theta, horizon, want_grad=False).value

    res = neg_free_energy_and_grad(model, phi, theta, horizon)
    return f, phi, res


@pytest.mark.parametrize(("seed", "time_varying"), GRAD_CASES)
def test_gradient_matches_two_point_differences(seed, time_varying):
    # Forward differences, h ≈ √ε: error O(h) ≈ 1e-8 relative; scipy's tests use rtol 1e-6.
    f, phi, res = _fd_case(seed, time_varying)
    fd = approx_derivative(f, phi.ravel(), method="2-point")
    scale = np.max(np.abs(res.grad))
    assert_allclose(fd, res.grad.ravel(), rtol=1e-6, atol=1e-6 * scale)


@pytest.mark.parametrize(("seed", "time_varying"), GRAD_CASES)
def test_gradient_matches_three_point_differences(seed, time_varying):
    # Central differences, h ≈ ε^(1/3): error O(h²) ≈ 1e-10 relative; scipy's tests use 1e-9.
    f, phi, res = _fd_case(seed, time_varying)
    fd = approx_derivative(f, phi.ravel(), method="3-point")
    scale = np.max(np.abs(res.grad))
    assert_allclose(fd, res.grad.ravel(), rtol=1e-9, atol=1e-9 * scale)


@pytest.mark.parametrize("seed", range(3))
def test_gradient_matches_adaptive_richardson_differences(seed):
    # scipy.differentiate.jacobian: adaptive high-order central differences with an error
    # estimate; the exact gradient lies within it (plus rounding of the value, ~1e-13).
    f, phi, res = _fd_case(seed, False)
    n = phi.size

    def batched(x):  # x of shape (n, ...) -> f at each trailing index
        flat = x.reshape(n, -1)
        return np.array([f(flat[:, j]) for j in range(flat.shape[1])]).reshape(x.shape[1:])

    out = jacobian(batched, phi.ravel())
    assert np.all(out.success)
    assert np.all(np.abs(out.df - res.grad.ravel()) <= 10 * out.error + 1e-12)
    assert_allclose(out.df, res.grad.ravel(), rtol=0, atol=1e-11)


@given(pomdps, seeds, horizons(5), st.booleans())
def test_gradient_is_orthogonal_to_the_softmax_gauge(model, seed, horizon, time_varying):
    # softmax(φ[o] + c) = softmax(φ[o]): Σ_b ∂(−F)/∂φ[o,b] = 0, and the value is unchanged.
    shape = _shape(model, horizon if time_varying else None)
    phi, theta = _logits(seed, shape), _logits(seed + 1, shape)
    res = neg_free_energy_and_grad(model, phi, theta, horizon)
    assert_allclose(res.grad.sum(axis=-1), 0.0, atol=1e-12 * max(1.0, np.max(np.abs(res.grad))))
    shifted = neg_free_energy_and_grad(model, phi + 3.0, theta - 2.0, horizon)
    assert_allclose(shifted.value, res.value, atol=1e-12 * max(1.0, abs(res.value)), rtol=0)


def test_gradient_of_an_unreachable_observation_is_zero():
    # Observation 2 is emitted by no state: ρ(2) = 0 and its logits never move.
    model = random_model(5, 3, 2, 2)
    obs = np.hstack([model.observations.toarray(), np.zeros((3, 1))])
    from survival_em import SurvivalModel

    padded = SurvivalModel(model.dense_transitions(), model.survival, model.initial, obs)
    theta = _logits(0, (3, 2))
    res = neg_free_energy_and_grad(padded, _logits(1, (3, 2)), theta, 5)
    assert np.all(res.grad[2] == 0.0)
    est = gradient_e_step(padded, theta, 5)
    assert np.all(est.phi[2] == theta[2])


# -- the E-step ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_e_step_ends_at_a_stationary_point_above_its_warm_start(seed):
    model = random_model(seed, 4, 3, 3)
    theta = _logits(seed, (3, 3))
    est = gradient_e_step(model, theta, 8)
    assert est.converged, est.message
    assert not est.ended_below_start
    assert est.value >= est.start_value
    assert est.max_abs_grad <= 1e-6
    assert_allclose(est.start_value,
                    evaluate(model, softmax_policy(model, theta), 8).expected_log_reward, **TOL)
    assert_allclose(est.value, neg_free_energy_and_grad(model, est.phi, theta, 8).value, **TOL)
    assert len(est.trace) == est.iterations
    assert np.all(np.diff(np.concatenate([[est.start_value], est.trace])) >= 0)
    assert_allclose(est.trace[-1], est.value, **TOL)
    # the gauge stays where the warm start put it (module docstring, "Gauge")
    assert_allclose(est.phi.sum(axis=-1), theta.sum(axis=-1), atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_time_varying_e_step_on_an_mdp_attains_the_soft_bellman_optimum(seed):
    # Fully observed and time-varying, the class is every Markov π_Q: the analytic
    # soft-Bellman E-step (C6) is the optimum the gradient ascent must reach.
    model = random_model(seed, 3, 2)
    horizon = 5
    theta = _logits(seed, (horizon, 3, 2))
    est = gradient_e_step(model, theta, horizon)
    prior = markov_policy(model, np.exp(theta) / np.exp(theta).sum(-1, keepdims=True))
    analytic = soft_bellman_e_step(model, prior, horizon)
    assert est.value <= analytic.value + 1e-12
    assert_allclose(est.value, analytic.value, atol=1e-9, rtol=0)
    pi = np.exp(est.phi) / np.exp(est.phi).sum(-1, keepdims=True)
    assert_allclose(pi, analytic.policy.table, atol=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_preconditioned_and_plain_ascents_reach_the_same_optimum(seed):
    # The √ρ row scaling changes the path, not the problem.
    model = random_model(seed, 4, 3, 3)
    theta = _logits(seed, (3, 3))
    pre = gradient_e_step(model, theta, 8, precondition=True)
    plain = gradient_e_step(model, theta, 8, precondition=False)
    assert pre.converged and plain.converged
    assert_allclose(pre.value, plain.value, atol=1e-10, rtol=0)
    assert_allclose(pre.phi, plain.phi, atol=1e-5)


@pytest.mark.parametrize("time_varying", [False, True])
def test_visits_are_the_expected_observation_counts(time_varying):
    # ρ(o) = Σₜ P_φ(oₜ = o) (time-varying: per t), from the state marginals.
    model = random_model(8, 4, 2, 3)
    horizon = 5
    phi = _logits(0, _shape(model, horizon if time_varying else None))
    res = neg_free_energy_and_grad(model, phi, np.zeros_like(phi), horizon)
    d = state_marginals(model, softmax_policy(model, phi), horizon)[:-1]
    per_t = d @ model.observations.toarray()
    assert_allclose(res.visits, per_t if time_varying else per_t.sum(axis=0), **TOL)


def test_e_step_stopping_rules_are_passed_to_scipy():
    model = random_model(2, 4, 3, 3)
    est = gradient_e_step(model, _logits(0, (3, 3)), 8, maxiter=1)
    assert est.iterations == 1 and not est.converged
    assert "LIMIT" in est.message.upper()


# -- gradient EM: C4 and C5 ----------------------------------------------------------------


@pytest.mark.parametrize("policy_class", ["memoryless", "memoryless-time-varying"])
@pytest.mark.parametrize("seed", range(4))
def test_bound_after_m_step_equals_expected_log_reward(seed, policy_class):
    # C4: −F(φ^k, θ^{k+1}) = −F(θ^{k+1}, θ^{k+1}) (free_energy) = T·J_T(θ^{k+1}) (evaluate).
    model = random_model(seed, 3, 2, 2)
    horizon = 3
    result = gradient_em(model, horizon, 4, policy_class=policy_class,
                         initial=_logits(seed, _shape(model, horizon if "time" in policy_class
                                                      else None)), progress=False)
    for record in result.history:
        assert_allclose(record.neg_free_energy, record.expected_log_reward, **TOL)
        assert_allclose(record.kl_to_posterior, record.log_survival - record.expected_log_reward,
                        atol=1e-10)
    pol = result.policy
    bf = brute_force(model, pol, horizon, q_policy=pol)
    assert_allclose(bf.neg_free_energy, result.history[-1].neg_free_energy, **TOL)
    assert_allclose(bf.log_survival, result.history[-1].log_survival, **TOL)


@pytest.mark.parametrize("seed", range(6))
def test_bound_after_m_step_is_non_decreasing_when_no_ascent_ends_below_its_start(seed):
    # C5, parametric: f_{k-1} = −F(θ^k, θ^k) ≤ e_k = −F(φ^k, θ^k) ≤ f_k = T·J_T(θ^{k+1}),
    # certified at every k whose inner ascent did not end below its warm start.
    model = random_model(seed, 4, 3, 3, survival_per_action=True)
    result = gradient_em(model, 6, 6, initial=_logits(seed, (3, 3)), progress=False)
    assert len(result.inner) == len(result.history)
    assert result.c5_certified == (not any(r.ended_below_start for r in result.inner))
    previous = None
    for record, inner in zip(result.history, result.inner, strict=True):
        assert inner.value == record.e_step_value
        if previous is not None:
            assert_allclose(inner.start_value, previous.neg_free_energy, **TOL)
        if not inner.ended_below_start:
            assert record.e_step_value >= inner.start_value
            if previous is not None:
                assert record.neg_free_energy >= previous.neg_free_energy - 1e-12
        assert record.neg_free_energy >= record.e_step_value - 1e-12
        previous = record
    assert result.c5_certified


def test_ascent_ending_below_its_warm_start_is_flagged(monkeypatch):
    # A failed inner ascent (here: an optimiser that returns a worse point) is reported,
    # never hidden, and gradient_em says C5 is not certified.
    model = random_model(1, 3, 2, 2)

    def worse(fun, x0, **kwargs):  # the worse of two far points (−F falls by O(10) nats)
        step = np.tile([5.0, -5.0], x0.size // 2)
        x = max(x0 + step, x0 - step, key=lambda y: fun(y)[0])
        return OptimizeResult(x=x, nit=1, nfev=3, success=False, message="ABNORMAL (test)")

    monkeypatch.setattr(ascent, "minimize", worse)
    est = gradient_e_step(model, np.zeros((2, 2)), 4)
    assert est.ended_below_start and est.value < est.start_value
    result = gradient_em(model, 4, 2, progress=False)
    assert not result.c5_certified
    assert all(r.ended_below_start for r in result.inner)


def test_gradient_em_result_converts_to_em_result():
    model = random_model(0, 3, 2, 2)
    result = gradient_em(model, 4, 3, inner={"gtol": 1e-10}, progress=False)
    em = EMResult(*result[:3])
    assert em.policy.over == "observation" and em.policy.table.shape == (2, 2)
    assert [r.iteration for r in em.history] == list(range(len(em.history)))
    assert result.parameters.shape == (2, 2)


def test_gradient_em_stops_when_the_policy_stops_changing():
    model = random_model(0, 3, 2, 2)
    result = gradient_em(model, 4, 50, tol=1e-2, progress=False)
    assert result.converged and len(result.history) < 50
    assert result.history[-1].max_policy_change <= 1e-2


# -- errors --------------------------------------------------------------------------------


def test_bad_logits_are_rejected():
    model = random_model(0, 3, 2, 2)
    with pytest.raises(PolicyError, match="`phi` has shape"):
        neg_free_energy_and_grad(model, np.zeros((3, 2)), np.zeros((2, 2)), 3)
    with pytest.raises(PolicyError, match=r"`theta\[1, 0\]` is inf"):
        neg_free_energy_and_grad(model, np.zeros((2, 2)), np.array([[0, 0], [np.inf, 0]]), 3)
    with pytest.raises(PolicyError, match="`phi` has shape"):
        neg_free_energy_and_grad(model, np.zeros((4, 2, 2)), np.zeros((2, 2)), 3)
    with pytest.raises(PolicyError, match="time-varying but `phi` is stationary"):
        neg_free_energy_and_grad(model, np.zeros((2, 2)), np.zeros((3, 2, 2)), 3)


def test_bad_em_arguments_are_rejected():
    model = random_model(0, 3, 2, 2)
    with pytest.raises(ValueError, match="`policy_class` is 'fsc:0'"):
        gradient_em(model, 3, 2, policy_class="fsc:0")
    with pytest.raises(ValueError, match="`inner` has unknown keys"):
        gradient_em(model, 3, 2, inner={"tolerance": 1})
    with pytest.raises(PolicyError, match="`initial` has shape"):
        gradient_em(model, 3, 2, policy_class="memoryless-time-varying", initial=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="`iterations`"):
        gradient_em(model, 3, 0)
