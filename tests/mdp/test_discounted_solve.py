"""``discounted_value``'s a-posteriori bound: the solve must reach ‖r − (I − γP)V‖_∞ ≤ tol·(1 − γρ)
so that ‖V − V_exact‖_∞ ≤ ‖residual‖_∞ / (1 − γρ) ≤ tol. A solve stopped at ‖residual‖ ≤ tol
is up to 1/(1 − γ) times less accurate; with γ = 0.995 that is a factor of 200, which a dense
solve (numpy.linalg.solve, an independent path) shows and the returned ``error_bound`` says.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from survival_em.core.policy import policy_table
from survival_em.mdp.discounted import discounted_value
from survival_em.worlds.random_models import random_model, random_policy


@pytest.mark.parametrize("method", ["iterative", "direct"])
@pytest.mark.parametrize("seed", range(3))
def test_value_is_within_tol_of_a_dense_solve(seed, method):
    gamma, tol = 0.995, 1e-6
    model = random_model(seed, 40, 3)
    policy = random_policy(np.random.default_rng(seed), model)
    probs = policy_table(model, policy, 1)[0]
    p_pi = np.einsum("sa,ast->st", probs, model.dense_transitions())
    r_pi = np.einsum("sa,sa->s", probs, model.reward)
    exact = np.linalg.solve(np.eye(model.n_states) - gamma * p_pi, r_pi)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the solve must not fall short of `tol`
        res = discounted_value(model, policy, gamma, tol=tol, method=method)
    assert res.error_bound <= tol
    err = float(np.max(np.abs(res.state_values - exact)))
    assert err <= res.error_bound + 1e-12 * float(np.max(np.abs(exact)))
