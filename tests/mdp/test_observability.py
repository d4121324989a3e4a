"""POMDP or MDP, never by accident: the MDP planners refuse a model with observations."""

from __future__ import annotations

import numpy as np
import pytest

import survival_em as se
from survival_em.core.errors import ModelError, ObservabilityError
from survival_em.mdp.convex import convex_e_step, convex_e_step_discounted
from survival_em.mdp.discounted import discounted_optimum
from survival_em.worlds.random_models import random_model

POMDP = random_model(0, 3, 2, n_observations=2)

REFUSED = {
    "value_iteration": lambda m: se.value_iteration(m, 3),
    "value_iteration(discount)": lambda m: se.value_iteration(m, discount=0.9),
    "survival_dp": lambda m: se.survival_dp(m, 3),
    "run_em": lambda m: se.run_em(m, 3, 2, progress=False),
    "run_em(posterior)": lambda m: se.run_em(m, 3, 2, e_step="posterior", progress=False),
    "soft_bellman_e_step": lambda m: se.soft_bellman_e_step(m, se.uniform_policy(m), 3),
    "posterior_e_step": lambda m: se.posterior_e_step(m, se.uniform_policy(m), 3),
    "soft_bellman_e_step_discounted": lambda m: se.soft_bellman_e_step_discounted(
        m, se.uniform_policy(m), 0.9),
    "convex_e_step": lambda m: convex_e_step(m, se.uniform_policy(m), 2),
    "convex_e_step_discounted": lambda m: convex_e_step_discounted(m, se.uniform_policy(m), 0.9),
    "discounted_optimum": lambda m: discounted_optimum(m, 0.9),
}


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_an_mdp_solver_refuses_a_pomdp_and_names_the_pomdp_functions(name):
    with pytest.raises(ObservabilityError, match="is a POMDP .*belief_survival_dp.*"
                                                  "model.fully_observed") as err:
        REFUSED[name](POMDP)
    assert isinstance(err.value, ModelError) and isinstance(err.value, ValueError)


@pytest.mark.parametrize("name", sorted(REFUSED))
def test_the_fully_observed_view_is_planned_on_purpose(name):
    REFUSED[name](POMDP.fully_observed())  # no error


def test_the_view_shares_the_arrays_and_equals_a_rebuilt_mdp():
    view = POMDP.fully_observed()
    assert view is POMDP.fully_observed()                    # one view per model
    assert view.is_fully_observed and view.n_observations == POMDP.n_states
    assert view.observations is None and not POMDP.is_fully_observed
    assert view.transition_matrix.data is POMDP.transition_matrix.data  # nothing copied
    rebuilt = se.SurvivalModel(POMDP.dense_transitions(), POMDP.survival, POMDP.initial)
    assert rebuilt.fully_observed() is rebuilt
    a, b = se.survival_dp(view, 5), se.survival_dp(rebuilt, 5)
    assert a.log_survival == b.log_survival
    assert np.array_equal(a.policy.table, b.policy.table)
    assert se.value_iteration(view, 5).value == se.value_iteration(rebuilt, 5).value


def test_gradient_em_and_evaluation_still_take_the_pomdp():
    res = se.run_em(POMDP, 3, 2, e_step="gradient", progress=False)
    assert res.policy.over == "observation"
    assert np.isfinite(se.evaluate(POMDP, se.uniform_policy(POMDP), 3).log_survival)
