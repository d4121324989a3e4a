"""Claim C6: the soft-Bellman π_Q maximises −F(Q_{π_Q}, P_{π^k}) over Markov policies.

Two independent checks of :func:`survival_em.mdp.em.soft_bellman_e_step`:

* the same E-step posed as an exponential-cone program in occupancy measures
  (:mod:`survival_em.mdp.convex`, CLARABEL) reaches the same optimum with the same
  maximiser;
* no random perturbation of π_Q has a larger −F (by the free-energy recursion,
  which is exact).

Tolerances. CLARABEL runs with tol_gap_abs = tol_gap_rel = tol_feas = 1e-10
(tighter settings end in "optimal_inaccurate" on some of these models, see
survival_em/mdp/convex.py). The optimum then agrees with the backward pass to
≤ 2.8e-10 on these seeds (≤ 3.4e-10 over seeds 0..199) in finite horizon and
≤ 4.1e-10 relative discounted (|value| up to ~100); the tests allow
VALUE_ATOL = 3e-9, absolute and relative (about 10x). The maximiser is
determined only to about the square root of that: −F is flat to second order
at its maximum (curvature νₜ(s)/π per coordinate), so a gap δ leaves
|Δπₜ(a|s)| ~ √(δ/νₜ(s)) and |Δμ| ~ √δ. Observed here: max |Δμ| 2.4e-6 and
max √νₜ(s)·|Δπₜ(·|s)| 3.6e-6 (≤ 4.9e-6 over seeds 0..199); allowed
OCCUPANCY_ATOL = 5e-5.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em.core.errors import HorizonError, ObservabilityError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import markov_policy, observation_policy, policy_table
from survival_em.mdp.convex import ProblemSizeError, convex_e_step, convex_e_step_discounted
from survival_em.mdp.em import soft_bellman_e_step, soft_bellman_e_step_discounted
from survival_em.mdp.inference import free_energy, state_marginals
from survival_em.worlds.random_models import random_model, random_policy

#: |convex optimum − soft-Bellman value| (finite horizon; rtol as well, discounted).
VALUE_ATOL = 3e-9
#: |Δμ| and √ν·|Δπ| between the convex maximiser and the soft-Bellman one (see module docstring).
OCCUPANCY_ATOL = 5e-5
#: −F by the free-energy recursion vs the backward pass's value (both exact).
EXACT_ATOL = 1e-10
#: Slack for "no perturbation improves −F" (rounding of two exact recursions).
IMPROVE_ATOL = 1e-12

SEEDS = range(40)
EPSILONS = (1e-3, 1e-1, 1.0)
N_PERTURBATIONS = 200


def _case(seed: int):
    """A tiny random model (S ≤ 5, A ≤ 3, T ≤ 4) and prior; flags vary with the seed."""
    rng = np.random.default_rng(seed)
    n_states, n_actions, horizon = int(rng.integers(1, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 5))
    model = random_model(seed, n_states, n_actions, survival_per_action=bool(seed % 2),
                         sparse=seed % 3 == 0, near_deterministic=seed % 5 == 0)
    prior = random_policy(seed + 1000, model, horizon, zeros=seed % 4 == 0)
    return model, prior, horizon


@functools.cache
def _solved(seed: int):
    model, prior, horizon = _case(seed)
    return model, prior, horizon, soft_bellman_e_step(model, prior, horizon), \
        convex_e_step(model, prior, horizon)


def _occupancy(model, policy, horizon) -> np.ndarray:
    """μₜ(s,a) = Q(sₜ = s, aₜ = a) of a Markov policy, (T, S, A)."""
    return state_marginals(model, policy, horizon)[:-1, :, None] * policy_table(model, policy, horizon)


def _perturbed(rng, table: np.ndarray, epsilon: float) -> np.ndarray:
    """normalised(π · exp(ε·noise)), noise standard normal; the zeros of π stay 0."""
    new = table * np.exp(epsilon * rng.standard_normal(table.shape))
    return new / new.sum(axis=-1, keepdims=True)


# -- finite horizon ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_convex_optimum_equals_soft_bellman_value(seed):
    *_, e_step, convex = _solved(seed)
    assert convex.status == "optimal"
    assert convex.solver == "CLARABEL"
    assert_allclose(convex.value, e_step.value, rtol=0, atol=VALUE_ATOL)


@pytest.mark.parametrize("seed", SEEDS)
def test_convex_maximiser_is_the_soft_bellman_policy_on_reachable_states(seed):
    model, prior, horizon, e_step, convex = _solved(seed)
    mu_q = _occupancy(model, e_step.policy, horizon)
    assert_allclose(convex.occupancy, mu_q, rtol=0, atol=OCCUPANCY_ATOL)
    nu_q = mu_q.sum(axis=-1)
    gap = np.abs(convex.policy.table - e_step.policy.table).max(axis=-1)
    reachable = nu_q > 0
    assert_allclose(np.sqrt(nu_q[reachable]) * gap[reachable], 0.0, atol=OCCUPANCY_ATOL)


@pytest.mark.parametrize("seed", SEEDS)
def test_convex_occupancy_is_feasible_and_zero_where_the_prior_is(seed):
    model, prior, horizon, _, convex = _solved(seed)
    mu = convex.occupancy
    assert mu.min() >= 0.0
    nu = mu.sum(axis=-1)
    assert_allclose(nu[0], model.initial, rtol=0, atol=1e-9)
    for t in range(horizon - 1):
        pushed = model.transition_matrix.T @ mu[t].ravel()
        assert_allclose(nu[t + 1], pushed, rtol=0, atol=1e-9)
    assert np.all(mu[policy_table(model, prior, horizon) == 0] == 0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_free_energy_of_soft_bellman_policy_equals_e_step_value(seed):
    model, prior, horizon, e_step, convex = _solved(seed)
    neg_f = free_energy(model, e_step.policy, prior, horizon).neg_free_energy
    assert_allclose(neg_f, e_step.value, rtol=0, atol=EXACT_ATOL)
    # The convex program's maximiser is a feasible Markov policy: never better, and close.
    neg_f_convex = free_energy(model, convex.policy, prior, horizon).neg_free_energy
    assert neg_f_convex <= e_step.value + IMPROVE_ATOL
    assert_allclose(neg_f_convex, e_step.value, rtol=0, atol=VALUE_ATOL)


@pytest.mark.parametrize("seed", range(0, 40, 5))
def test_no_random_perturbation_improves_neg_free_energy(seed):
    model, prior, horizon, e_step, _ = _solved(seed)
    rng = np.random.default_rng(10_000 + seed)
    worst = -np.inf
    for epsilon in EPSILONS:
        for _ in range(N_PERTURBATIONS):
            table = _perturbed(rng, e_step.policy.table, epsilon)
            neg_f = free_energy(model, markov_policy(model, table), prior, horizon).neg_free_energy
            worst = max(worst, neg_f - e_step.value)
    assert worst <= IMPROVE_ATOL


def test_unreachable_states_get_the_prior_row():
    # State 2 is never entered and P(s₀ = 2) = 0: ν_t(2) = 0 for every t.
    transitions = np.array([[[0.5, 0.5, 0.0], [0.2, 0.8, 0.0], [0.0, 0.0, 1.0]],
                            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, 0.3, 0.4]]])
    model = SurvivalModel(transitions, [0.9, 0.5, 0.7], [0.4, 0.6, 0.0])
    prior = random_policy(7, model, 3)
    convex = convex_e_step(model, prior, 3)
    assert np.all(convex.occupancy[:, 2] == 0.0)
    assert_allclose(convex.policy.table[:, 2], prior.table[:, 2], rtol=0, atol=0)
    assert_allclose(convex.value, soft_bellman_e_step(model, prior, 3).value, rtol=0, atol=VALUE_ATOL)


def test_stationary_prior_and_scs_solver():
    model = random_model(3, 4, 3, survival_per_action=True)
    prior = random_policy(4, model)  # stationary (S, A)
    e_step = soft_bellman_e_step(model, prior, 3)
    convex = convex_e_step(model, prior, 3, solver="SCS")
    assert convex.solver == "SCS"
    assert convex.policy.table.shape == (3, 4, 3)
    assert_allclose(convex.value, e_step.value, rtol=0, atol=1e-6)


# -- discounted, stationary -------------------------------------------------------------------


def _discounted_neg_free_energy(model, policy: np.ndarray, prior: np.ndarray, gamma: float) -> float:
    """E_Q Σₜ γᵗ [r − log π_Q/π] of a stationary π_Q, by one linear solve (dense oracle).

    V = c + γ P_{π_Q} V with c(s) = Σ_a π_Q(a|s) [r(s,a) − log π_Q(a|s)/π(a|s)].
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        log_ratio = np.where(policy > 0, np.log(policy) - np.log(prior), 0.0)
    c = np.sum(policy * (model.reward - log_ratio), axis=1)
    p_pi = np.einsum("sa,ast->st", policy, model.dense_transitions())
    v = np.linalg.solve(np.eye(model.n_states) - gamma * p_pi, c)
    return float(model.initial @ v)


def _discounted_case(seed: int):
    model, _, _ = _case(seed)
    gamma = float(np.random.default_rng(seed).choice([0.5, 0.9, 0.99]))
    prior = random_policy(seed + 2000, model, zeros=seed % 4 == 0)
    return model, prior, gamma


@pytest.mark.parametrize("seed", range(0, 40, 2))
def test_discounted_convex_optimum_equals_soft_bellman_value(seed):
    model, prior, gamma = _discounted_case(seed)
    e_step = soft_bellman_e_step_discounted(model, prior, gamma)
    convex = convex_e_step_discounted(model, prior, gamma)
    assert convex.status == "optimal"
    assert_allclose(convex.value, e_step.value, rtol=VALUE_ATOL, atol=VALUE_ATOL)
    # Unnormalised discounted occupancy: total mass 1/(1−γ).
    assert_allclose(convex.occupancy.sum(), 1 / (1 - gamma), rtol=1e-9)
    exact = _discounted_neg_free_energy(model, e_step.policy.table, prior.table, gamma)
    assert_allclose(exact, e_step.value, rtol=1e-10, atol=1e-10)
    nu = convex.occupancy.sum(axis=1)
    gap = np.abs(convex.policy.table - e_step.policy.table).max(axis=1)
    assert_allclose(np.sqrt(nu) * gap, 0.0, atol=OCCUPANCY_ATOL / (1 - gamma))


@pytest.mark.parametrize("seed", range(0, 40, 8))
def test_discounted_no_random_perturbation_improves(seed):
    model, prior, gamma = _discounted_case(seed)
    e_step = soft_bellman_e_step_discounted(model, prior, gamma)
    best = _discounted_neg_free_energy(model, e_step.policy.table, prior.table, gamma)
    rng = np.random.default_rng(20_000 + seed)
    worst = max(
        _discounted_neg_free_energy(model, _perturbed(rng, e_step.policy.table, eps), prior.table, gamma)
        - best
        for eps in EPSILONS for _ in range(N_PERTURBATIONS)
    )
    assert worst <= 1e-11 * max(1.0, abs(best))


# -- errors -----------------------------------------------------------------------------------


def test_too_large_program_is_refused():
    model = random_model(0, 5, 3)
    with pytest.raises(ProblemSizeError, match=r"T·S·A = 60 .* `max_size` = 50"):
        convex_e_step(model, random_policy(1, model), 4, max_size=50)
    with pytest.raises(ProblemSizeError, match=r"S·A = 15"):
        convex_e_step_discounted(model, random_policy(1, model), 0.9, max_size=10)


def test_bad_arguments_are_refused():
    model = random_model(0, 3, 2)
    with pytest.raises(PolicyError, match="time-varying over T=2 .* `horizon` is 3"):
        convex_e_step(model, random_policy(1, model, 2), 3)
    with pytest.raises(HorizonError, match="`horizon` is 0"):
        convex_e_step(model, random_policy(1, model), 0)
    with pytest.raises(PolicyError, match="`prior` is time-varying"):
        convex_e_step_discounted(model, random_policy(1, model, 2), 0.9)
    for bad in (0.0, 1.0, 1.5, True):
        with pytest.raises(HorizonError, match="`discount`"):
            convex_e_step_discounted(model, random_policy(1, model), bad)
    pomdp = random_model(0, 3, 2, n_observations=2)
    with pytest.raises(ObservabilityError, match="convex_e_step plans on the hidden state"):
        convex_e_step(pomdp, observation_policy(pomdp, np.full((2, 2), 0.5)), 2)
    with pytest.raises(HorizonError, match="`mass_tol`"):
        convex_e_step(model, random_policy(1, model), 2, mass_tol=-1.0)
