"""``ground_truth``'s references are ``evaluate`` of their policies, and its discounted optimum
is certified to ``tol`` (within the bound of value iteration's); a deterministic policy read
as its actions gives the values of the same policy as one-hot probability rows."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import deterministic_policy, markov_policy
from survival_em.mdp.discounted import discounted_value
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import value_iteration
from survival_em.rl.reference import ground_truth
from survival_em.worlds.random_models import random_model


def _sure_death(seed):
    base = random_model(seed, 12, 3, 4, survival_per_action=True)
    survival = np.array(base.survival)
    survival[2] = 0.0  # state 2 dies for sure under every action
    return SurvivalModel(base.transition_matrix, survival, base.initial, base.observations)


@pytest.mark.parametrize("make", [
    lambda: random_model(0, 30, 4, 6, survival_per_action=True),
    lambda: random_model(1, 25, 3, sparse=True),
    lambda: random_model(2, 20, 3, 5, extreme_survival=True),
    lambda: _sure_death(3),
])
def test_the_greedy_reference_is_evaluate_of_its_policy(make):
    model, horizon, gamma = make(), 40, 0.9
    gt = ground_truth(model, horizon, gamma)
    ref = gt.discounted_value_iteration
    ev = evaluate(model, ref.policy, horizon)
    assert_allclose(ref.log_survival_curve, ev.log_survival_curve, rtol=1e-13, atol=1e-300)
    assert_allclose(ref.survival_curve, ev.survival_curve, rtol=1e-13, atol=0)
    assert ref.expected_log_reward == pytest.approx(ev.expected_log_reward, rel=1e-13)
    assert ref.median_lifetime == ev.median_lifetime
    vi = value_iteration(model.fully_observed(), discount=gamma, tol=1e-10)
    assert gt.max_discounted_error_bound <= 1e-10
    finite = np.isfinite(vi.state_values)
    gap = np.max(np.abs(gt.discounted_state_values[finite] - vi.state_values[finite]), initial=0.0)
    assert gap <= gt.max_discounted_error_bound + vi.error_bound + 1e-13
    assert_array_equal(np.isneginf(gt.discounted_state_values), np.isneginf(vi.state_values))
    if np.isneginf(model.reward).any():
        return  # discounted_value's linear solve cannot carry −inf (value iteration's bound can)
    dv = discounted_value(model, ref.policy, gamma)
    assert abs(ref.discounted_value - dv.value) <= ref.discounted_error_bound + dv.error_bound


def test_the_planners_references_are_evaluate_of_their_policies():
    model = random_model(4, 10, 3, 4)
    gt = ground_truth(model, 15, 0.9)
    for ref in (gt.value_iteration, gt.survival_dp):
        ev = evaluate(model, ref.policy, 15)
        assert_allclose(ref.log_survival_curve, ev.log_survival_curve, rtol=1e-13, atol=0)
        assert ref.expected_log_reward == pytest.approx(ev.expected_log_reward, rel=1e-13)
    direct = evaluate(model, gt.uniform.policy, 15)  # a stochastic policy: evaluate itself
    assert_array_equal(gt.uniform.log_survival_curve, direct.log_survival_curve)
    assert gt.uniform.expected_log_reward == direct.expected_log_reward


@pytest.mark.parametrize("width", [1, 2, 3, 4])
@pytest.mark.parametrize("seed", range(3))
def test_a_deterministic_policy_read_as_its_actions(kernel_backend, seed, width):
    """Time-varying aₜ(s) drawn from ``width`` of the 4 actions per state: evaluate reads the
    actions themselves (both backends); the same policy as a Markov table of one-hot float
    rows goes through π and log π instead."""
    model = _sure_death(seed) if seed == 2 else random_model(seed, 12, 4, 3,
                                                               survival_per_action=seed == 1)
    n_a = model.n_actions
    rng = np.random.default_rng(seed)
    horizon = 25
    allowed = np.array([rng.permutation(n_a)[:rng.integers(1, width + 1)] for _ in range(12)],
                       dtype=object)
    actions = np.array([[rng.choice(allowed[s]) for s in range(12)] for _ in range(horizon)])
    for acts in (actions, actions[0]):
        ev = evaluate(model, deterministic_policy(model, acts), horizon)
        direct = evaluate(model, markov_policy(model, np.eye(n_a)[acts]), horizon)
        assert_allclose(ev.log_survival_curve, direct.log_survival_curve, rtol=1e-13, atol=0)
        assert_array_equal(np.isneginf(ev.log_survival_curve),
                           np.isneginf(direct.log_survival_curve))
        assert ev.expected_log_reward == pytest.approx(direct.expected_log_reward, rel=1e-13)
        assert ev.median_lifetime == direct.median_lifetime
