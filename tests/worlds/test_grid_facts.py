"""The spec's facts about the default paper grid, and Monte Carlo against the exact curve."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em import evaluate, uniform_policy
from survival_em.rl.simulate import dkw_band, simulate_lifetimes
from survival_em.worlds.grid import paper_grid
from survival_em.worlds.random_models import random_model, random_policy

HORIZON = 60


@pytest.fixture(scope="module")
def grid():
    return paper_grid()


@pytest.fixture(scope="module")
def uniform_eval(grid):
    return evaluate(grid, uniform_policy(grid), HORIZON)


@pytest.mark.slow
def test_uniform_policy_median_lifetime_is_13(uniform_eval):
    # The spec's fact (and errata E6: the paper's "not longer than 25 steps").
    assert uniform_eval.median_lifetime == 13
    assert uniform_eval.survival_curve[14] <= 0.5 < uniform_eval.survival_curve[13]
    assert uniform_eval.survival_curve[26] > 0


@pytest.mark.slow  # the full paper grid and its uniform evaluation (the module fixture)
def test_survival_after_the_first_draw_is_one(uniform_eval):
    # f(60) = 1 and c = 1 at every start state: S(1) = 1 up to rounding.
    assert_allclose(uniform_eval.survival_curve[1], 1.0, rtol=0, atol=1e-14)


@pytest.mark.slow  # the full paper grid and its uniform evaluation (the module fixture)
def test_simulated_survival_curve_lies_in_the_dkw_band(grid, uniform_eval):
    n, alpha = 4000, 1e-3
    sim = simulate_lifetimes(grid, uniform_policy(grid), HORIZON, n, np.random.default_rng(2026))
    eps = dkw_band(n, alpha)
    assert np.max(np.abs(sim.survival_curve - uniform_eval.survival_curve)) <= eps
    sim_median = int(np.flatnonzero(sim.survival_curve[1:] <= 0.5)[0])
    assert abs(sim_median - 13) <= 1


@pytest.mark.parametrize("seed", range(3))
def test_simulated_curve_of_random_models_and_time_varying_policies(seed):
    model = random_model(seed, 6, 3, 2, survival_per_action=True)
    pol = random_policy(seed + 10, model, 12, over="observation")
    exact = evaluate(model, pol, 12)
    n, alpha = 20_000, 1e-3
    sim = simulate_lifetimes(model, pol, 12, n, np.random.default_rng(seed))
    assert np.max(np.abs(sim.survival_curve - exact.survival_curve)) <= dkw_band(n, alpha)


def test_single_row_and_batched_sampling_draw_the_same_distribution():
    # Both paths of the inverse-CDF sampler against the exact row, by a chi-square-free
    # check: empirical frequencies within 5 standard errors of P(·|s, a).
    from survival_em.rl.simulate import sample_next

    model = random_model(11, 5, 2)
    row = model.transition_matrix[[3 * 2 + 1]].toarray()[0]
    n = 20_000
    batched = sample_next(model, np.full(n, 3), np.full(n, 1), np.random.default_rng(1))
    rng = np.random.default_rng(2)
    single = np.array([sample_next(model, [3], [1], rng)[0] for _ in range(n)])
    se = np.sqrt(row * (1 - row) / n) + 1e-12
    for draws in (batched, single):
        freq = np.bincount(draws, minlength=5) / n
        assert np.all(np.abs(freq - row) <= 5 * se)
