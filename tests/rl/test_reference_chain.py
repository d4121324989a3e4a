"""``ground_truth`` evaluates its stationary greedy policy on the policy's own chain (the rows
s·A + a(s) alone): the same values as ``evaluate`` on the whole model, to rounding; and its
discounted optimum is certified to ``tol`` (within the bound of value iteration's)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from survival_em.core.model import SurvivalModel
from survival_em.mdp.discounted import discounted_value
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import value_iteration
from survival_em.rl.reference import _evaluate, ground_truth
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
    vi = value_iteration(model, discount=gamma, tol=1e-10)
    assert gt.max_discounted_error_bound <= 1e-10
    gap = np.max(np.abs(gt.discounted_state_values - vi.state_values), initial=0.0,
                 where=np.isfinite(vi.state_values))
    assert gap <= gt.max_discounted_error_bound + vi.error_bound + 1e-13
    assert_array_equal(np.isneginf(gt.discounted_state_values), np.isneginf(vi.state_values))
    if np.isneginf(model.reward).any():
        return  # discounted_value's linear solve cannot carry −inf (value iteration's bound can)
    dv = discounted_value(model, ref.policy, gamma)
    assert abs(ref.discounted_value - dv.value) <= ref.discounted_error_bound + dv.error_bound


def test_other_policies_are_evaluated_on_the_model_itself():
    """A stochastic or time-varying policy goes to ``evaluate`` unchanged (bit for bit)."""
    model = random_model(4, 10, 3, 4)
    gt = ground_truth(model, 15, 0.9)
    for ref in (gt.uniform, gt.value_iteration, gt.survival_dp):
        ev = _evaluate(model, ref.policy, 15)
        direct = evaluate(model, ref.policy, 15)
        assert (ev.log_survival, ev.expected_log_reward) == (direct.log_survival,
                                                             direct.expected_log_reward)
        assert_array_equal(ref.survival_curve, ev.survival_curve)
