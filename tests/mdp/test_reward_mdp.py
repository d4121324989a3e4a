"""Claim C12: a reward MDP R is the survival problem p = exp(R − max R), same optimal policies."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from survival_em import ModelError, SurvivalModel, evaluate, policy_table, value_iteration
from survival_em.mdp.reward_mdp import MIN_LOG_SURVIVAL, from_reward_mdp
from survival_em.worlds.random_models import random_model, random_policy

TOL = {"rtol": 0, "atol": 1e-10}


class RewardMDP:
    """P (A, S, S), R (S,) or (S, A), P(s₀), drawn from one seed."""

    def __init__(self, seed: int, n_states: int, n_actions: int, per_action: bool, ties: bool,
                 sparse: bool):
        rng = np.random.default_rng(seed)
        base = random_model(rng, n_states, n_actions, sparse=sparse)
        self.transitions = base.dense_transitions()
        self.initial = np.array(base.initial)
        shape = (n_states, n_actions) if per_action else (n_states,)
        rewards = rng.uniform(-5.0, 3.0, size=shape)
        self.rewards = np.round(rewards) if ties else rewards  # integers: many exact ties
        self.r_sa = np.broadcast_to(
            self.rewards if per_action else self.rewards[:, None], (n_states, n_actions))


@st.composite
def reward_mdps(draw, max_states: int = 5, max_actions: int = 3) -> RewardMDP:
    return RewardMDP(
        draw(st.integers(0, 2**32 - 1)),
        draw(st.integers(1, max_states)),
        draw(st.integers(1, max_actions)),
        draw(st.booleans()),
        draw(st.booleans()),
        draw(st.booleans()),
    )


# -- plain reward-MDP oracles, numpy only -------------------------------------------------
def _q(mdp: RewardMDP, v_tp1: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """Q(s, a) = R(s, a) + γ Σ_{s'} P(s'|s, a) v(s')."""
    return mdp.r_sa + gamma * np.einsum("ast,t->sa", mdp.transitions, v_tp1)


def _reward_vi(mdp: RewardMDP, horizon: int) -> float:
    v = np.zeros(len(mdp.initial))
    for _ in range(horizon):
        v = _q(mdp, v).max(axis=1)
    return float(mdp.initial @ v)


def _reward_return(mdp: RewardMDP, table: np.ndarray) -> float:
    """E_π Σ_{t<T} R(sₜ, aₜ) for a (T, S, A) policy table, by backward recursion."""
    v = np.zeros(len(mdp.initial))
    for t in range(table.shape[0] - 1, -1, -1):
        v = np.sum(table[t] * _q(mdp, v), axis=1)
    return float(mdp.initial @ v)


def _discounted_reward_vi(mdp: RewardMDP, gamma: float, sweeps: int = 2000) -> np.ndarray:
    """V* by a fixed number of sweeps: error ≤ γ^sweeps · 5/(1 − γ) < 1e-80 for γ ≤ 0.9."""
    v = np.zeros(len(mdp.initial))
    for _ in range(sweeps):
        v = _q(mdp, v, gamma).max(axis=1)
    return v


def _discounted_reward_return(mdp: RewardMDP, actions: np.ndarray, gamma: float) -> np.ndarray:
    """V^π = (I − γ P_π)⁻¹ R_π for a stationary deterministic policy, by a linear solve."""
    states = np.arange(len(mdp.initial))
    p_pi = mdp.transitions[actions, states, :]
    return np.linalg.solve(np.eye(len(states)) - gamma * p_pi, mdp.r_sa[states, actions])


def _convert(mdp: RewardMDP):
    return from_reward_mdp(mdp.transitions, mdp.rewards, mdp.initial)


# -- the conversion --------------------------------------------------------------------------
@given(reward_mdps())
def test_survival_is_exp_of_reward_minus_its_max(mdp):
    model = _convert(mdp)
    offset = model.metadata["reward_offset"]
    assert isinstance(model, SurvivalModel)       # the same kind of object as every reader's
    assert offset == np.max(mdp.rewards)
    assert model.survival.shape == mdp.rewards.shape
    assert np.max(model.survival) == 1.0
    assert_allclose(model.reward, mdp.r_sa - offset, rtol=0, atol=1e-14)


@given(reward_mdps(), st.integers(1, 8), st.integers(0, 2**32 - 1))
def test_expected_log_reward_is_the_return_minus_horizon_times_offset_for_every_policy(
        mdp, horizon, seed):
    model = _convert(mdp)
    policy = random_policy(seed, model, horizon if seed % 2 else None)
    table = policy_table(model, policy, horizon)
    assert_allclose(evaluate(model, policy, horizon).expected_log_reward,
                    _reward_return(mdp, table) - horizon * model.metadata["reward_offset"], **TOL)


@given(reward_mdps(), st.integers(1, 8))
def test_value_iteration_on_the_survival_model_is_reward_vi_minus_horizon_times_offset(mdp, horizon):
    model = _convert(mdp)
    vi = value_iteration(model, horizon)
    best = _reward_vi(mdp, horizon)
    assert_allclose(vi.value, best - horizon * model.metadata["reward_offset"], **TOL)
    # Its policy is optimal for R (ties allowed: compare the policy's exact return under R).
    table = policy_table(model, vi.policy, horizon)
    assert_allclose(_reward_return(mdp, table), best, **TOL)


@given(reward_mdps(), st.sampled_from([0.5, 0.8, 0.9]))
def test_discounted_value_iteration_is_the_reward_value_minus_offset_over_one_minus_gamma(
        mdp, gamma):
    model = _convert(mdp)
    vi = value_iteration(model, discount=gamma, tol=1e-12)
    v_star = _discounted_reward_vi(mdp, gamma)
    shift = model.metadata["reward_offset"] / (1 - gamma)
    assert_allclose(vi.state_values, v_star - shift, rtol=0, atol=1e-9)
    assert_allclose(vi.value, float(mdp.initial @ v_star) - shift, rtol=0, atol=1e-9)
    # The greedy policy of the survival model is optimal for R, state by state.
    v_pi = _discounted_reward_return(mdp, np.asarray(vi.policy.table, dtype=np.intp), gamma)
    assert_allclose(v_pi, v_star, rtol=0, atol=1e-9)


def test_a_two_state_reward_mdp_by_hand():
    # Stay (a=0) or switch (a=1); R(0) = 2, R(1) = −1: p = (1, e^{−3}), offset 2.
    transitions = np.array([np.eye(2), np.eye(2)[::-1]])
    model = from_reward_mdp(transitions, [2.0, -1.0], [0.0, 1.0])
    assert model.metadata["reward_offset"] == 2.0
    assert_allclose(model.survival, [1.0, np.exp(-3.0)], rtol=1e-15)
    vi = value_iteration(model, 3)
    # Best: switch at t=0 from state 1, then stay: R = −1 + 2 + 2 = 3; shifted 3 − 3·2 = −3.
    assert_allclose(vi.value, -3.0, rtol=0, atol=1e-14)
    assert vi.policy.table[0, 1] == 1 and vi.policy.table[1, 0] == 0


def test_observations_and_labels_are_passed_on():
    transitions = np.array([np.eye(2), np.eye(2)[::-1]])
    obs = np.array([[0.5, 0.5], [0.0, 1.0]])
    model = from_reward_mdp(transitions, [[0.0, 1.0], [3.0, -2.0]], [0.5, 0.5], observations=obs,
                            state_labels=["x", "y"], action_labels=["stay", "go"],
                            metadata={"name": "toy", "reward_offset": -1.0})
    assert not model.is_fully_observed
    assert list(model.action_labels) == ["stay", "go"]
    # the caller's metadata cannot overwrite the offset the values depend on
    assert model.metadata == {"name": "toy", "reward_offset": 3.0}


# -- error paths -----------------------------------------------------------------------------
_P = np.array([np.eye(2), np.eye(2)])


@pytest.mark.parametrize(("bad", "why"), [(np.nan, "not a number"),
                                         (np.inf, "a reward of \\+inf has no survival probability")])
def test_nan_and_plus_inf_rewards_are_rejected_with_their_index(bad, why):
    with pytest.raises(ModelError, match=rf"^`rewards\[1, 0\]` is {bad!r}: {why}"):
        from_reward_mdp(_P, [[0.0, 1.0], [bad, 0.0]], [1.0, 0.0])


def test_a_reward_of_minus_inf_is_sure_death_survival_exactly_zero():
    # Survival 0 is allowed everywhere in the library: R = −inf is p = 0, reward log 0 = −inf.
    model = from_reward_mdp(_P, [[0.0, 1.0], [-np.inf, 0.0]], [1.0, 0.0])
    assert model.survival[1, 0] == 0.0 and model.reward[1, 0] == -np.inf
    assert model.metadata["reward_offset"] == 1.0
    assert_allclose(model.survival[0], [np.exp(-1.0), 1.0], rtol=1e-15)
    # every reward −inf: the offset is 0 and every step is sure death
    doomed = from_reward_mdp(_P, [-np.inf, -np.inf], [1.0, 0.0])
    assert doomed.metadata["reward_offset"] == 0.0 and np.all(doomed.survival == 0)
    assert evaluate(doomed, value_iteration(doomed, 2).policy, 2).log_survival == -np.inf


def test_plus_inf_is_named_itself_not_as_another_entrys_underflow():
    with pytest.raises(ModelError, match=r"^`rewards\[0\]` is inf"):
        from_reward_mdp(_P, [np.inf, 0.0], [1.0, 0.0])


def test_a_reward_whose_survival_would_underflow_is_rejected_not_clamped():
    with pytest.raises(ModelError, match=r"`rewards\[1\]` is -800.0: R − max R = -800.*underflows to 0"):
        from_reward_mdp(_P, [0.0, -800.0], [1.0, 0.0])
    # Subnormal survival (exp(−720) ≈ 1e−313) would lose digits of R − max R: also rejected.
    with pytest.raises(ModelError, match=r"`rewards\[0, 1\]` is -710.0.*subnormal"):
        from_reward_mdp(_P, [[10.0, -710.0], [0.0, 0.0]], [1.0, 0.0])
    # Just above the limit it is exact.
    model = from_reward_mdp(_P, [0.0, MIN_LOG_SURVIVAL + 1.0], [1.0, 0.0])
    assert_allclose(model.reward[1, 0], MIN_LOG_SURVIVAL + 1.0, rtol=1e-15)


@pytest.mark.parametrize(("rewards", "match"), [
    (np.zeros(3), r"`rewards` has shape \(3,\): expected \(2,\) or \(2, 2\)"),
    (np.zeros((2, 3)), r"`rewards` has shape \(2, 3\)"),
    (np.array([1 + 1j, 0]), r"`rewards` has dtype complex128"),
    (np.array(["a", "b"]), r"`rewards` has dtype <U1"),
    (np.array([True, False]), r"`rewards` has dtype bool"),   # as SurvivalModel refuses it
])
def test_rewards_of_the_wrong_shape_or_type_are_rejected(rewards, match):
    with pytest.raises(ModelError, match=match):
        from_reward_mdp(_P, rewards, [1.0, 0.0])


def test_bad_transitions_and_initial_are_rejected_by_the_model_checks():
    with pytest.raises(ModelError, match=r"`transitions\[0, 1\]` sums to"):
        from_reward_mdp(np.array([[[1.0, 0.0], [0.5, 0.4]]]), [0.0, 0.0], [1.0, 0.0])
    with pytest.raises(ModelError, match=r"`initial` sums to"):
        from_reward_mdp(_P, [0.0, 0.0], [0.5, 0.4])
