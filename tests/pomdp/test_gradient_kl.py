"""The POMDP bound −F(φ, θ) of ``neg_free_energy_and_grad`` against the trajectory sums.

κ(s) = Σ_o P(o|s) KL(π_φ(·|o) ‖ π_θ(·|o)) weights each observation's KL by P(o|s); with
deterministic observations every weight is 0 or 1, so only a model with a *stochastic*
P(o|s) sees the weights. The oracle enumerates (s, o, a) trajectories literally.
"""

from __future__ import annotations

import numpy as np
import pytest

from survival_em.pomdp.gradient import neg_free_energy_and_grad, softmax_policy
from survival_em.verify.oracle import brute_force
from survival_em.worlds.random_models import random_model


@pytest.mark.parametrize("time_varying", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_value_equals_the_trajectory_sum_with_stochastic_observations(seed, time_varying):
    model = random_model(seed, 3, 2, 3, survival_per_action=seed % 2 == 1)
    obs = model.observations.toarray() if hasattr(model.observations, "toarray") \
        else np.asarray(model.observations)
    assert ((obs > 0) & (obs < 1)).any()  # P(o|s) is not deterministic
    rng = np.random.default_rng(10 + seed)
    horizon = 3
    shape = ((horizon,) if time_varying else ()) + (model.n_observations, model.n_actions)
    phi = rng.normal(size=shape)
    theta = rng.normal(size=shape)
    res = neg_free_energy_and_grad(model, phi, theta, horizon, want_grad=False)
    bf = brute_force(model, softmax_policy(model, theta), horizon,
                     q_policy=softmax_policy(model, phi))
    assert res.value == pytest.approx(bf.neg_free_energy, rel=0, abs=1e-12)
    with_grad = neg_free_energy_and_grad(model, phi, theta, horizon)
    assert with_grad.value == pytest.approx(bf.neg_free_energy, rel=0, abs=1e-12)
