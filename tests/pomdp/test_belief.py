"""The belief space against an independent brute force over history-dependent policies.

The oracle here enumerates every deterministic history-dependent policy of a
tiny POMDP (a map from observation sequences (o₀, …, o_t) to actions: given
the policy, the actions of a history are functions of its observations) and
evaluates each by unnormalised sums over action-observation histories, with no
beliefs, no normalisation and no merging.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.special import logsumexp

from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp.belief_planning import (
    belief_em,
    belief_neg_free_energy,
    belief_soft_bellman_e_step,
    belief_survival_dp,
    belief_value_iteration,
    evaluate_belief_policy,
    uniform_belief_policy,
)
from survival_em.pomdp.belief_space import MERGE_RTOL, BeliefSpaceTooLarge, belief_space
from survival_em.pomdp.memoryless import aliased_pomdp, best_deterministic_memoryless
from survival_em.verify.testing import horizons, models
from survival_em.worlds.random_models import random_model

ATOL = 1e-10
RTOL = 1e-12


def history_optima(model: SurvivalModel, horizon: int) -> tuple[float, float, int]:
    """max T·J_T and max log P(Ā_T) over ALL deterministic history-dependent policies, by enumeration.

    α_h(s) = P(s_t = s, o₀ a₀ … o_t) for every action-observation history h (no death)
    and α̃_h with the survival factors; the value of a policy is the sum of the
    contributions of the histories it follows.
    """
    n_s, n_a = model.n_states, model.n_actions
    obs = np.eye(n_s) if model.observations is None else model.observations.toarray()
    n_o = obs.shape[1]
    trans = model.dense_transitions()  # [a, s, s']
    r = np.asarray(model.reward)  # log p [s, a]
    with np.errstate(divide="ignore"):
        log_trans, log_obs_t = np.log(trans), np.log(obs.T)  # [a, s, s'], [o, s]
        log_init = np.log(model.initial)
    # α over action-observation histories of depth t, h = (o₀, a₀, …, a_{t−1}, o_t) in mixed
    # radix; α̃ (with the survival factors) in log space, so p = 1e-300 does not underflow.
    alpha = [model.initial[None, :] * obs.T]  # [h, s]
    log_alpha_t = log_init[None, :] + log_obs_t
    for _ in range(horizon - 1):
        nxt = np.einsum("hs,ast->hat", alpha[-1], trans)  # [h, a, s']
        alpha.append((nxt[:, :, None, :] * obs.T[None, None]).reshape(-1, n_s))  # h' = (h, a, o)
        x = log_alpha_t[:, None, :, None] + r.T[None, :, :, None] + log_trans[None]  # [h, a, s, s']
        nxt_t = logsumexp(x, axis=2)  # [h, a, s']
        log_alpha_t = (nxt_t[:, :, None, :] + log_obs_t[None, None]).reshape(-1, n_s)
    c_j = [x @ r for x in alpha]  # [h, a]: contribution to T·J_T of taking a at h
    c_s = logsumexp(log_alpha_t[:, :, None] + r[None], axis=1)  # [h, a] at depth T−1, log
    # observation sequences per depth and their slot in the policy vector
    seqs = [list(itertools.product(range(n_o), repeat=t + 1)) for t in range(horizon)]
    slot = {}
    for t in range(horizon):
        for seq in seqs[t]:
            slot[seq] = len(slot)
    n_pol = n_a ** len(slot)
    pols = np.array(list(itertools.product(range(n_a), repeat=len(slot))))  # [k, slot]
    j_val = np.zeros(n_pol)
    s_val = np.full(n_pol, -np.inf)
    for t in range(horizon):
        for seq in seqs[t]:
            h = np.zeros(n_pol, dtype=np.int64)
            for u in range(t + 1):
                h = h * n_o + seq[u]
                if u < t:
                    h = h * n_a + pols[:, slot[seq[: u + 1]]]
            a_t = pols[:, slot[seq]]
            j_val += c_j[t][h, a_t]
            if t == horizon - 1:
                s_val = np.logaddexp(s_val, c_s[h, a_t])
    return float(j_val.max()), float(s_val.max()), n_pol


def _tiny_pomdp(seed, n_states=3, n_actions=2, n_obs=2, **kw) -> SurvivalModel:
    return random_model(seed, n_states, n_actions, n_obs, **kw)


# -- the oracle ------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(4))
def test_belief_optima_equal_history_brute_force_at_horizon_3(seed):
    model = _tiny_pomdp(seed, sparse=seed % 2 == 1, survival_per_action=seed >= 2)
    j_best, s_best, n_pol = history_optima(model, 3)
    assert n_pol == 2**14
    assert_allclose(belief_value_iteration(model, 3).value, j_best, atol=ATOL, rtol=RTOL)
    assert_allclose(belief_survival_dp(model, 3).log_survival, s_best, atol=ATOL, rtol=RTOL)


@given(model=models(max_states=3, max_actions=2, max_observations=3, observed=False),
       horizon=horizons(2))
def test_belief_optima_equal_history_brute_force(model, horizon):
    j_best, s_best, _ = history_optima(model, horizon)
    assert_allclose(belief_value_iteration(model, horizon).value, j_best, atol=ATOL, rtol=RTOL)
    assert_allclose(belief_survival_dp(model, horizon).log_survival, s_best, atol=ATOL, rtol=1e-12)


@given(model=models(max_states=3, max_actions=2, max_observations=3, observed=False),
       horizon=horizons(4))
def test_planner_policies_evaluate_to_their_values_in_state_space(model, horizon):
    vi = belief_value_iteration(model, horizon)
    dp = belief_survival_dp(model, horizon)
    ev_vi = evaluate_belief_policy(model, vi.space, vi.policy)
    ev_dp = evaluate_belief_policy(model, dp.space, dp.policy)
    assert_allclose(ev_vi.expected_log_reward, vi.value, atol=ATOL, rtol=RTOL)
    assert_allclose(ev_dp.log_survival, dp.log_survival, atol=ATOL, rtol=1e-12)
    # each objective's optimum is at least the other planner's policy's value
    assert ev_dp.expected_log_reward <= vi.value + ATOL
    assert ev_vi.log_survival <= dp.log_survival + ATOL + 1e-12 * abs(dp.log_survival)


@given(model=models(max_states=4, max_actions=3, observed=True), horizon=horizons(4))
def test_fully_observed_belief_optima_equal_mdp_optima(model, horizon):
    vi = belief_value_iteration(model, horizon)
    dp = belief_survival_dp(model, horizon)
    assert_allclose(vi.value, value_iteration(model, horizon).value, atol=ATOL, rtol=RTOL)
    assert_allclose(dp.log_survival, survival_dp(model, horizon).log_survival, atol=ATOL, rtol=1e-12)
    assert max(int(np.diff(layer.indptr).max()) for layer in vi.space.layers) == 1


def test_observations_that_identify_the_state_give_the_mdp_optimum():
    base = random_model(7, 4, 3, None)
    perm = np.array([2, 0, 3, 1])
    obs = np.zeros((4, 5))
    obs[np.arange(4), perm] = 1.0  # injective: o identifies s (o = 4 is never emitted)
    model = SurvivalModel(base.transition_matrix, base.survival, base.initial, obs)
    for horizon in (1, 3, 5):
        assert_allclose(belief_value_iteration(model, horizon).value,
                        value_iteration(model.fully_observed(), horizon).value, atol=ATOL,
                        rtol=RTOL)
        assert_allclose(belief_survival_dp(model, horizon).log_survival,
                        survival_dp(model.fully_observed(), horizon).log_survival, atol=ATOL,
                        rtol=RTOL)


@given(model=models(max_states=3, max_actions=2, max_observations=3, observed=False),
       horizon=horizons(3))
def test_ordering_memoryless_belief_mdp(model, horizon):
    best = best_deterministic_memoryless(model, horizon)
    vi = belief_value_iteration(model, horizon)
    dp = belief_survival_dp(model, horizon)
    assert best.expected_log_reward <= vi.value + ATOL
    assert vi.value <= value_iteration(model.fully_observed(), horizon).value + ATOL
    tol = ATOL + 1e-12 * abs(dp.log_survival)
    assert best.log_survival <= dp.log_survival + tol
    assert dp.log_survival <= survival_dp(model.fully_observed(), horizon).log_survival + tol


def test_extreme_survival_stays_exact_in_log_space():
    """p = 1e-300 in some states: log P(Ā_T) ≈ −2000 is still the brute-force value."""
    n_s = 3
    trans = np.array([[[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]],
                      [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    obs = np.array([[0.7, 0.3], [0.3, 0.7], [0.5, 0.5]])
    model = SurvivalModel(trans, np.array([1e-300, 1e-300, 1e-250]), np.full(n_s, 1 / n_s), obs)
    _, s_best, _ = history_optima(model, 3)
    dp = belief_survival_dp(model, 3)
    assert dp.log_survival < -1700
    assert_allclose(dp.log_survival, s_best, rtol=1e-13)
    assert_allclose(evaluate_belief_policy(model, dp.space, dp.policy).log_survival, s_best, rtol=1e-13)


# -- the belief space itself ----------------------------------------------------------


@given(model=models(max_states=4, max_actions=3, max_observations=3, observed=False),
       horizon=horizons(4))
@settings(max_examples=20)
def test_beliefs_are_normalised_and_edge_probabilities_sum_to_one(model, horizon):
    for process in ("no-death", "survival"):
        space = belief_space(model, horizon, process=process)
        assert_allclose(np.exp(space.root_log_prob).sum(), 1.0, atol=1e-12)
        for layer in space.layers:
            mass = np.add.reduceat(np.exp(layer.log_belief), layer.indptr[:-1])
            assert_allclose(mass, 1.0, atol=1e-12)
            if layer.edge_node.size == 0:
                continue
            seg = layer.edge_node * space.n_actions + layer.edge_action
            total = np.bincount(seg, weights=np.exp(layer.edge_log_prob),
                                minlength=layer.n_nodes * space.n_actions)
            expected = 1.0 if process == "no-death" else np.exp(layer.step).ravel()
            assert_allclose(total, expected, rtol=1e-12, atol=1e-300)


def test_the_aliased_rooms_belief_tree():
    """Root (0.6 X, 0.4 Y); depth 1: G (merged from EAST-in-X and WEST-in-Y), X, Y."""
    model = aliased_pomdp()
    space = belief_space(model, 4)
    assert space.n_nodes == (1, 3, 3, 3)
    beliefs = space.layers[1].beliefs(3).toarray()
    assert_allclose(sorted(map(tuple, beliefs)), [(0, 0, 1), (0, 1, 0), (1, 0, 0)])
    vi = belief_value_iteration(model, 4, space=space)
    # WEST first (X stays, Y leaves), then EAST if still inside: 0.6·2·log 0.9 + 0.4·log 0.6
    assert_allclose(vi.value, 0.6 * 2 * np.log(0.9) + 0.4 * np.log(0.6), rtol=1e-14)
    dp = belief_survival_dp(model, 4)
    assert_allclose(dp.log_survival, np.log(0.6 * 0.9 * 0.9 + 0.4 * 0.6), rtol=1e-14)


def _near_duplicate_model(eps: float) -> SurvivalModel:
    """Two static states; o₀ = 0 and o₀ = 1 give beliefs ∝ (1, 1 ± 2ε): ~2ε apart in log."""
    trans = np.broadcast_to(np.eye(2), (2, 2, 2)).copy()
    obs = np.array([[0.5, 0.5], [0.5 + eps, 0.5 - eps]])
    return SurvivalModel(trans, np.array([0.9, 0.5]), np.array([0.5, 0.5]), obs)


def test_merging_tolerance():
    model = _near_duplicate_model(1e-7)
    assert belief_space(model, 1).n_nodes == (2,)  # default rtol 1e-12 keeps them apart
    assert belief_space(model, 1, rtol=1e-3).n_nodes == (1,)  # merged: |Δ log b| ≈ 4e-7 < 1e-3
    merged = belief_space(model, 1, rtol=1e-3)
    assert_allclose(np.exp(merged.root_log_prob), [0.5 + 0.5e-7, 0.5 - 0.5e-7], rtol=1e-12)
    assert list(merged.root_node) == [0, 0]
    # equal beliefs up to rounding merge at the default: exact duplicates (eps = 0)
    assert belief_space(_near_duplicate_model(0.0), 3).n_nodes == (1, 1, 1)
    # merging changes the optimum by no more than rtol·T·max|r| (here V is linear in b)
    loose = belief_value_iteration(model, 3, rtol=1e-3).value
    exact = belief_value_iteration(model, 3).value
    assert abs(loose - exact) <= 1e-3 * 3 * abs(np.log(0.5))
    assert MERGE_RTOL == 1e-12


def test_different_supports_never_merge():
    """(1 − 2e-15, 2e-15) and (1, 0) agree to 2e-15 in max-abs but are never one node."""
    trans = np.broadcast_to(np.eye(2), (1, 2, 2)).copy()
    obs = np.array([[0.5, 0.5, 0.0], [1e-15, 0.0, 1.0 - 1e-15]])
    model = SurvivalModel(trans, np.array([1e-300, 1.0]), np.array([0.5, 0.5]), obs)
    space = belief_space(model, 2, rtol=0.5)  # a huge tolerance on the log-entries
    assert space.n_nodes == (3, 3)
    assert sorted(np.diff(space.layers[0].indptr).tolist()) == [1, 1, 2]
    # the 2e-15 of state 1 (p = 1) dominates the survival of the o₀ = 0 branch
    _, s_best, _ = history_optima(model, 2)
    assert_allclose(belief_survival_dp(model, 2, space=belief_space(model, 2, process="survival")
                                       ).log_survival, s_best, rtol=1e-13)


def test_size_limit_raises():
    model = _tiny_pomdp(3, n_states=4, n_actions=3, n_obs=3)
    with pytest.raises(BeliefSpaceTooLarge, match="max_nodes"):
        belief_space(model, 6, max_nodes=100)
    assert issubclass(BeliefSpaceTooLarge, ValueError)
    with pytest.raises(ValueError, match="process"):
        belief_space(model, 2, process="dead")


# -- Algorithm 1 on beliefs -----------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_belief_em_c4_and_c5(seed):
    model = _tiny_pomdp(seed + 10, n_states=4, n_actions=3, n_obs=2, survival_per_action=seed == 1)
    horizon = 4
    result = belief_em(model, horizon, iterations=25)
    f = np.array([r.neg_free_energy for r in result.history])
    e = np.array([r.e_step_value for r in result.history])
    j = np.array([r.expected_log_reward for r in result.history])
    assert result.c4_residual <= 1e-10  # −F after the M-step = T·J_T(π^{k+1}), state-space pass
    assert_allclose(f, j, atol=1e-10)
    assert result.c5_worst_decrease <= 1e-12  # non-decreasing
    assert np.all(np.diff(f) >= -1e-12)
    assert np.all(e[1:] >= f[:-1] - 1e-12)  # e_{k+1} ≥ f_k ≥ e_k (the chain of C5)
    assert np.all(f >= e - 1e-12)
    assert result.e_step_residual <= 1e-10
    best = belief_value_iteration(model, horizon, space=result.space).value
    assert np.all(f <= best + 1e-10)
    assert best - f[-1] < best - f[0]  # climbing to the history-dependent optimum


def test_e_step_value_is_the_bound_of_its_policy_and_beats_perturbations():
    model = _tiny_pomdp(5, n_states=3, n_actions=2, n_obs=2)
    space = belief_space(model, 3)
    prior = uniform_belief_policy(space)
    est = belief_soft_bellman_e_step(space, prior)
    neg_f, reward, kl = belief_neg_free_energy(space, est.policy, prior)
    assert_allclose(neg_f, est.value, atol=1e-12)
    assert kl > 0
    rng = np.random.default_rng(0)
    for _ in range(10):
        other = tuple(np.clip(p + 0.05 * rng.standard_normal(p.shape), 1e-3, None) for p in est.policy)
        other = tuple(p / p.sum(axis=1, keepdims=True) for p in other)
        assert belief_neg_free_energy(space, other, prior)[0] <= est.value + 1e-12


def test_belief_em_needs_the_no_death_space():
    model = _tiny_pomdp(1)
    with pytest.raises(ValueError, match="no-death"):
        belief_em(model, 2, 1, space=belief_space(model, 2, process="survival"))
    space = belief_space(model, 2)
    with pytest.raises(PolicyError, match="depths"):
        belief_soft_bellman_e_step(space, uniform_belief_policy(space)[:1])


@given(seed=st.integers(0, 2**32 - 1))
@settings(max_examples=10)
def test_state_space_pass_agrees_with_tree_pass_for_stochastic_policies(seed):
    model = _tiny_pomdp(seed, n_states=3, n_actions=2, n_obs=3)
    space = belief_space(model, 3)
    rng = np.random.default_rng(seed)
    policy = tuple(rng.dirichlet(np.ones(2), size=n) for n in space.n_nodes)
    _, reward, _ = belief_neg_free_energy(space, policy, policy)
    assert_allclose(evaluate_belief_policy(model, space, policy).expected_log_reward, reward,
                    atol=1e-12, rtol=1e-12)


def test_fingerprint_collisions_fall_back_to_exact_grouping(monkeypatch):
    """With every fingerprint equal, the exact check sends the merge to the dictionary path."""
    import survival_em.pomdp.belief_space as belief

    model = aliased_pomdp()  # G is reached from X and from Y: merges happen
    normal = belief_space(model, 4)
    monkeypatch.setattr(belief, "_mix", lambda x: np.zeros_like(x))
    collided = belief_space(model, 4)
    assert collided.n_nodes == normal.n_nodes == (1, 3, 3, 3)
    for a, b in zip(collided.layers, normal.layers, strict=True):
        assert np.array_equal(a.edge_child, b.edge_child)
        assert np.array_equal(a.log_belief, b.log_belief)
    assert belief_value_iteration(model, 4, space=collided).value == \
        belief_value_iteration(model, 4, space=normal).value


@pytest.mark.parametrize("seed", range(6))
def test_sure_death_beliefs_stay_exact_no_nan(seed):
    """A state with survival 0: the survival-conditioned enumeration equals the alpha vectors
    (an independent planner) and never gives NaN (a run of −inf terms sums to −inf)."""
    base = random_model(seed, 4, 2, 3)
    survival = np.array(base.survival, dtype=float)
    survival[seed % 4] = 0.0
    model = SurvivalModel(base.transition_matrix, survival, base.initial, base.observations)
    for horizon in (1, 2, 4):
        enum = belief_survival_dp(model, horizon).log_survival
        alpha = belief_survival_dp(model, horizon, method="alpha").log_survival
        assert not np.isnan(enum)
        assert enum == alpha or abs(enum - alpha) <= 1e-10
