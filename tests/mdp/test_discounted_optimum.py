"""``discounted_optimum``: every method's V is within its certified ``error_bound`` of V*, the
optimum of an independent oracle (the best of all A^S deterministic stationary policies, each
solved densely with numpy.linalg.solve); the greedy policy is near-optimal as the bound says;
a deterministic policy's discounted value (the rows s·A + a(s) alone) is the one-hot policy's.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from survival_em.core.errors import HorizonError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import deterministic_policy, markov_policy
from survival_em.mdp.discounted import discounted_optimum, discounted_value
from survival_em.mdp.planning import value_iteration
from survival_em.worlds.random_models import random_model

METHODS = ["modified_policy_iteration", "policy_iteration", "value_iteration"]


def _dense_value(model, actions, gamma):
    s = np.arange(model.n_states)
    p = model.dense_transitions()[actions, s]  # (S, S): row s is P(· | s, a(s))
    return np.linalg.solve(np.eye(model.n_states) - gamma * p, model.reward[s, actions])


def _oracle(model, gamma):
    """V*(s) = max over the deterministic stationary policies of V_π(s) (an optimal one exists)."""
    values = [_dense_value(model, np.array(a), gamma)
              for a in itertools.product(range(model.n_actions), repeat=model.n_states)]
    return np.max(values, axis=0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize(("seed", "gamma"), [(0, 0.9), (1, 0.95), (2, 0.995)])
def test_the_value_is_within_its_bound_of_the_brute_force_optimum(seed, gamma, method):
    model = random_model(seed, 5, 3, survival_per_action=True)
    tol = 1e-9
    res = discounted_optimum(model, gamma, tol=tol, method=method, sweeps=3)
    exact = _oracle(model, gamma)
    scale = float(np.max(np.abs(exact)))
    assert res.error_bound <= tol
    assert np.max(np.abs(res.state_values - exact)) <= res.error_bound + 1e-13 * scale
    assert res.value == pytest.approx(float(model.initial @ exact), abs=tol + 1e-13 * scale)
    # the policy is greedy for V, so ‖V_π − V*‖ ≤ 2γ‖TV − V‖/(1 − γ) = 2γ·error_bound
    own = _dense_value(model, res.policy.table, gamma)
    assert np.max(exact - own) <= 2 * gamma * res.error_bound + 1e-13 * scale
    assert res.discount == gamma and res.horizon is None and res.iterations >= 1


def test_the_methods_agree_to_their_bounds_on_a_larger_model():
    model = random_model(3, 60, 4, 5, sparse=True).fully_observed()
    results = [discounted_optimum(model, 0.95, tol=1e-10, method=m) for m in METHODS]
    for a, b in itertools.combinations(results, 2):
        gap = np.max(np.abs(a.state_values - b.state_values))
        assert gap <= a.error_bound + b.error_bound + 1e-13


def test_a_sure_death_model_uses_value_iteration():
    base = random_model(4, 5, 2, survival_per_action=True)
    survival = np.array(base.survival)
    survival[1, 0] = 0.0  # reward −inf there: the linear steps cannot carry it
    model = SurvivalModel(base.transition_matrix, survival, base.initial)
    res = discounted_optimum(model, 0.9, tol=1e-10)
    vi = value_iteration(model, discount=0.9, tol=1e-10)
    assert_array_equal(res.state_values, vi.state_values)
    assert res.iterations == vi.iterations


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"method": "howard"}, "`method`"), ({"sweeps": 0}, "`sweeps`"), ({"sweeps": 2.0}, "`sweeps`"),
    ({"max_iterations": True}, "`max_iterations`"), ({"tol": 0.0}, "`tol`"),
    ({"discount": 1.0}, "`discount`"),
])
def test_bad_arguments_raise_naming_them(kwargs, message):
    model = random_model(0, 4, 2)
    with pytest.raises(HorizonError, match=message):
        discounted_optimum(model, **kwargs)


def test_too_few_iterations_raise():
    model = random_model(0, 30, 3)
    with pytest.raises(HorizonError, match="`max_iterations`"):
        discounted_optimum(model, 0.99, tol=1e-12, max_iterations=2, sweeps=1)


@pytest.mark.parametrize("seed", range(3))
def test_a_deterministic_policy_reads_its_rows_only_with_the_same_sums(seed):
    """Rows s·A + a(s) (the fast path) against the one-hot float table (the full pass)."""
    model = random_model(seed, 30, 3, 4, sparse=True)
    rng = np.random.default_rng(seed)
    horizon = 12
    actions = rng.integers(3, size=(horizon, 30))
    actions[5:9] = actions[4]  # a run of equal steps selects its rows once
    one_hot = np.eye(3)[actions]
    finite = discounted_value(model, deterministic_policy(model, actions), 0.9, horizon=horizon)
    full = discounted_value(model, markov_policy(model, one_hot), 0.9, horizon=horizon)
    assert_array_equal(finite.state_values, full.state_values)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fast = discounted_value(model, deterministic_policy(model, actions[0]), 0.9, tol=1e-11)
        slow = discounted_value(model, markov_policy(model, one_hot[0]), 0.9, tol=1e-11)
    exact = _dense_value(model, actions[0], 0.9)
    for res in (fast, slow):
        assert res.error_bound <= 1e-11
        assert np.max(np.abs(res.state_values - exact)) <= res.error_bound + 1e-13
