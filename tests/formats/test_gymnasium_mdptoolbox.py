"""Gymnasium toy-text P tables and pymdptoolbox (P, R) arrays, against independent computations."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from survival_em.formats import FormatError, from_gymnasium, from_mdptoolbox
from survival_em.formats.gymnasium import from_transition_table
from survival_em.mdp.planning import survival_dp, value_iteration

gym = pytest.importorskip("gymnasium")


def _enumerate_survival(table, n_actions, dead, s, horizon):
    """max over history-dependent policies of P(no death in `horizon` steps | s₀ = s), by
    enumerating the whole expectimax tree of Gymnasium's own table (no memo, no model)."""
    if horizon == 0:
        return 1.0
    return max(sum(prob * (0.0 if dead(s, a, s2, r, term) else
                           _enumerate_survival(table, n_actions, dead, s2, horizon - 1))
                   for prob, s2, r, term in table[s][a]) for a in range(n_actions))


def test_frozenlake_slippery_holes_are_death_and_dp_equals_enumeration():
    env = gym.make("FrozenLake-v1", map_name="4x4", is_slippery=True)
    desc = env.unwrapped.desc.ravel()
    holes = np.flatnonzero(desc == b"H")
    model = from_gymnasium(env, death=holes)
    table = env.unwrapped.P
    def dead(s, a, s2, r, t):
        return (s2 in set(holes.tolist()))
    # Entering a hole kills: p(s, a) is the table's mass on the other next states.
    for s in range(16):
        for a in range(4):
            alive = sum(prob for prob, s2, _, _ in table[s][a] if s2 not in set(holes.tolist()))
            assert model.survival[s, a] == pytest.approx(alive, rel=0, abs=1e-15)
    assert np.all(model.survival[holes] == 0)  # a hole loops into itself: sure death
    horizon = 4
    dp = survival_dp(model, horizon)
    for s in range(model.n_states):
        expected = _enumerate_survival(table, 4, dead, s, horizon)
        assert math.exp(dp.state_log_survival[s]) == pytest.approx(expected, rel=0, abs=1e-13)
    np.testing.assert_array_equal(model.initial, env.unwrapped.initial_state_distrib)


def test_frozenlake_long_horizon_matches_memoised_recursion():
    env = gym.make("FrozenLake-v1", map_name="4x4", is_slippery=True)
    holes = set(np.flatnonzero(env.unwrapped.desc.ravel() == b"H").tolist())
    model = from_gymnasium(env, death=holes)
    table = env.unwrapped.P

    @cache
    def w(s, t):
        return 1.0 if t == 0 else max(sum(p * (0.0 if s2 in holes else w(s2, t - 1))
                                          for p, s2, _, _ in table[s][a]) for a in range(4))

    dp = survival_dp(model, 40)
    expected = np.array([w(s, 40) for s in range(16)])
    np.testing.assert_allclose(np.exp(dp.state_log_survival), expected, rtol=1e-12, atol=1e-300)


def test_cliffwalking_with_a_callable_death():
    env = gym.make("CliffWalking-v1")
    model = from_gymnasium(env, death=lambda s, a, s2, r, term: r == -100)
    assert model.metadata["environment"] == "CliffWalking-v1"
    assert np.any(model.survival == 0)          # stepping into the cliff is sure death
    table = env.unwrapped.P
    def dead(s, a, s2, r, t):
        return (r == -100)
    start = int(np.flatnonzero(env.unwrapped.initial_state_distrib)[0])
    dp = survival_dp(model, 3)
    assert math.exp(dp.state_log_survival[start]) == _enumerate_survival(table, 4, dead, start, 3)


def test_taxi_loads_and_survival_callable():
    env = gym.make("Taxi-v4")
    model = from_gymnasium(env, death=lambda s, a, s2, r, t: r == -10,
                           survival=lambda s, a, s2, r, t: 0.99)
    assert model.n_states == 500 and model.n_actions == 6
    assert set(np.unique(model.survival).tolist()) <= {0.0, 0.99}


def test_table_errors_name_the_entry():
    table = {0: {0: [(1.0, 0, 0.0, False)]}, 1: {0: [(0.5, 1, 0.0, False)]}}
    with pytest.raises(FormatError, match=r"`P\[1\]\[0\]` sums to 0\.5"):
        from_transition_table(table, 2, 1, death=())
    with pytest.raises(FormatError, match=r"`P\[0\]\[0\]\[0\]` goes to state 5"):
        from_transition_table({0: {0: [(1.0, 5, 0.0, False)]}}, 1, 1, death=())
    with pytest.raises(FormatError, match=r"`death` is 'holes'"):
        from_transition_table(table, 2, 1, death="holes")
    with pytest.raises(FormatError, match=r"no `P` table"):
        from_gymnasium(gym.make("CartPole-v1"), death=())


mdptoolbox = pytest.importorskip("mdptoolbox")


@pytest.mark.parametrize("shape", ["SA", "ASS"])
def test_mdptoolbox_forest_finite_horizon_matches_the_toolbox(shape):
    import mdptoolbox.example
    import mdptoolbox.mdp

    P, R = mdptoolbox.example.forest(S=4, r1=4, r2=2, p=0.1)
    if shape == "ASS":  # the same expected rewards, written per (a, s, s')
        R = np.stack([np.repeat(R[:, a:a + 1], 4, axis=1) for a in range(2)])
    model = from_mdptoolbox(P, R)
    assert model.metadata["reward_offset"] == np.max(R)
    horizon = 6
    fh = mdptoolbox.mdp.FiniteHorizon(P, R, 1.0, horizon)
    fh.run()
    ours = (value_iteration(model, horizon).state_values
            + horizon * model.metadata["reward_offset"])
    np.testing.assert_allclose(ours, fh.V[:, 0], rtol=1e-12)


def test_mdptoolbox_bad_reward_shape():
    import mdptoolbox.example

    P, R = mdptoolbox.example.forest(S=3)
    with pytest.raises(FormatError, match=r"`R` has shape \(2, 2\)"):
        from_mdptoolbox(P, np.zeros((2, 2)))
