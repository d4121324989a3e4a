"""Sure death as a state (proofs/C13_sure_death.md): the degenerate RL objective, absorb_death."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import survival_em as se
from survival_em.core.errors import ModelError
from survival_em.mdp.death import (
    DegenerateObjectiveWarning,
    absorb_death,
    rl_objective_reach,
    sure_death_states,
)
from survival_em.verify.oracle import best_deterministic, brute_force
from survival_em.worlds.counterexamples import degenerate_example
from survival_em.worlds.random_models import random_policy


def _with_dead_state(seed: int, n_live: int = 4, n_actions: int = 2, *, hazard_only: bool,
                     enter: float = 0.2, survival_per_action: bool = False) -> se.SurvivalModel:
    """Live states 0 … n_live − 1 and an absorbing dead state n_live (survival 0)."""
    rng = np.random.default_rng(seed)
    n = n_live + 1
    trans = np.zeros((n_actions, n, n))
    for a in range(n_actions):
        for s in range(n_live):
            into_dead = enter * rng.uniform(0.2, 1.0)
            trans[a, s, :n_live] = rng.dirichlet(np.ones(n_live)) * (1 - into_dead)
            trans[a, s, n_live] = into_dead
        trans[a, n_live, n_live] = 1.0
    shape = (n, n_actions) if survival_per_action else (n,)
    survival = np.ones(shape) if hazard_only else rng.uniform(0.6, 1.0, size=shape)
    survival[n_live] = 0.0
    initial = np.r_[rng.dirichlet(np.ones(n_live)), 0.0]
    return se.SurvivalModel(trans, survival, initial)


def test_the_example_matches_its_closed_form_and_brute_force():
    ex = degenerate_example(5)
    assert ex.vi_log_survival == pytest.approx(4 * np.log(0.5), abs=1e-14)
    assert ex.optimal_log_survival == pytest.approx(4 * np.log(0.9), abs=1e-14)
    assert ex.gap == pytest.approx(4 * np.log(1.8), abs=1e-13)
    best = best_deterministic(ex.model, ex.horizon)
    assert best.log_survival == pytest.approx(ex.optimal_log_survival, abs=1e-12)
    assert best.expected_log_reward == -np.inf          # every deterministic policy: −inf
    for actions in (0, 1):
        pol = se.deterministic_policy(ex.model, np.full(2, actions))
        assert brute_force(ex.model, pol, ex.horizon).expected_log_reward == -np.inf


def test_reach_agrees_with_value_iteration_on_random_models():
    """The support recursion and VI's extended-real backup are independent: same verdict."""
    seen = set()
    for seed in range(40):
        rng = np.random.default_rng(seed)
        model = _with_dead_state(seed, enter=rng.choice([0.0, 0.3]), hazard_only=seed % 2 == 0,
                                 survival_per_action=seed % 3 == 0)
        if seed % 5 == 0:  # some live states that never enter D: degeneracy depends on start
            trans = model.dense_transitions()
            trans[:, 0, :] = 0.0
            trans[:, 0, 0] = 1.0
            model = se.SurvivalModel(trans, model.survival, model.initial)
        for horizon in (1, 2, 4):
            reach = rl_objective_reach(model, horizon)
            vi = se.value_iteration(model, horizon)
            assert reach.degenerate == (vi.value == -np.inf), (seed, horizon)
            unavoidable = np.flatnonzero((vi.state_values == -np.inf) & (model.initial > 0))
            assert reach.unavoidable_starts.tolist() == unavoidable.tolist()
            seen.add(reach.degenerate)
    assert seen == {True, False}


def test_soft_bellman_em_says_degenerate_and_warns_posterior_em_still_climbs():
    ex = degenerate_example(5)
    with pytest.warns(DegenerateObjectiveWarning, match=r"states \[1\].*e_step='posterior'"):
        soft = se.run_em(ex.model, ex.horizon, 5)
    assert soft.degenerate and not soft.converged
    assert soft.unavoidable_starts == (0,)
    assert all(r.neg_free_energy == -np.inf for r in soft.history)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        post = se.run_em(ex.model, ex.horizon, 30, e_step="posterior")
    assert post.degenerate
    log_p = [r.log_survival for r in post.history]
    assert np.all(np.diff(log_p) >= -1e-12)                      # C10 still holds
    assert log_p[-1] == pytest.approx(ex.optimal_log_survival, abs=1e-6)
    assert not any(np.isnan(x) for r in post.history for x in r[1:])


def test_a_finite_model_is_not_degenerate_and_does_not_warn():
    model = _with_dead_state(3, enter=0.0, hazard_only=False)  # D unreachable: only the start
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = se.run_em(model, 6, 3)
    assert not res.degenerate and np.isfinite(res.history[-1].neg_free_energy)


@pytest.mark.parametrize("seed", range(6))
def test_absorb_death_one_step_shift(seed):
    """S(t+1) = Σ_s α'_t(s) Σ_a π p (always) and S(t+1) = S'(t) when p = 1 on the live states."""
    hazard_only = seed % 2 == 0
    model = _with_dead_state(seed, hazard_only=hazard_only, survival_per_action=seed % 3 == 0)
    absorbed = absorb_death(model)
    n_live = model.n_states - 1
    assert absorbed.n_states == n_live and absorbed.metadata["absorbed_dead_states"] == [n_live]
    horizon = 6
    rng = np.random.default_rng(100 + seed)
    pol_live = random_policy(rng, absorbed, horizon)
    # the same policy on the original model, any row at the dead state, one more step (T + 1)
    full = np.concatenate([pol_live.table, np.full((horizon, 1, model.n_actions),
                                                   1.0 / model.n_actions)], axis=1)
    full = np.concatenate([full, full[-1:]], axis=0)
    pol_full = se.markov_policy(model, full)
    ev = se.evaluate(model, pol_full, horizon + 1)
    ev_abs = se.evaluate(absorbed, pol_live, horizon)
    fwd = se.forward_messages(absorbed, pol_live, horizon)
    p = model.survival[:n_live]
    p = np.broadcast_to(p[:, None], (n_live, model.n_actions)) if p.ndim == 1 else p
    for t in range(horizon):
        # α'_t = filter_t · S'(t): the unnormalised forward message of the absorbed model
        alpha = np.exp(fwd.log_filtered[t] + fwd.log_survival_curve[t])
        expected = float(np.sum(alpha * np.sum(pol_live.table[t] * p, axis=1)))
        assert np.exp(ev.log_survival_curve[t + 1]) == pytest.approx(expected, rel=1e-12, abs=0)
        assert ev.log_survival_curve[t + 1] <= ev_abs.log_survival_curve[t] + 1e-12
        assert ev_abs.log_survival_curve[t] <= ev.log_survival_curve[t] + 1e-12
        if hazard_only:
            assert ev.log_survival_curve[t + 1] == pytest.approx(ev_abs.log_survival_curve[t],
                                                                 abs=1e-12)
    assert ev.expected_log_reward == -np.inf
    assert np.isfinite(ev_abs.expected_log_reward) or np.any(absorbed.survival == 0)
    if hazard_only:
        dp = se.survival_dp(model, horizon + 1).log_survival
        assert dp == pytest.approx(se.survival_dp(absorbed, horizon).log_survival, abs=1e-12)


def test_absorb_death_certain_entry_and_labels():
    trans = np.zeros((2, 3, 3))
    trans[0, 0] = [0.5, 0.3, 0.2]
    trans[1, 0] = [0.0, 0.0, 1.0]       # action 1 at state 0 enters D surely
    trans[:, 1] = [0.1, 0.9, 0.0]
    trans[:, 2, 2] = 1.0
    model = se.SurvivalModel(trans, [1.0, 0.8, 0.0], [1.0, 0.0, 0.0],
                             state_labels=["a", "b", "dead"], action_labels=["x", "y"])
    out = absorb_death(model)
    assert out.survival.tolist() == [[0.8, 0.0], [0.8, 0.8]]
    assert out.state_labels.tolist() == ["a", "b"] and out.action_labels.tolist() == ["x", "y"]
    dense = out.dense_transitions()
    assert dense[1, 0].tolist() == [1.0, 0.0]                    # the unread self-loop
    assert dense[0, 0] == pytest.approx([0.625, 0.375], abs=1e-15)
    assert sure_death_states(model).tolist() == [2]


@pytest.mark.parametrize("dead, match", [
    ([0], r"`dead_states\[0\]` is state 0, whose survival is 1.0"),
    ([7], r"`dead_states\[0\]` is 7: expected a state in 0 … 2"),
    ([2, 2], "repeats a state"),
    ("2", "expected a sequence of state indices"),
])
def test_absorb_death_refuses_bad_states(dead, match):
    trans = np.zeros((1, 3, 3))
    trans[0, :, :] = [[0.5, 0.3, 0.2], [0.1, 0.9, 0.0], [0.0, 0.0, 1.0]]
    model = se.SurvivalModel(trans, [1.0, 0.8, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(ModelError, match=match):
        absorb_death(model, dead)


def test_absorb_death_refuses_initial_mass_on_the_dead():
    trans = np.array([[[0.5, 0.5], [0.0, 1.0]]])
    model = se.SurvivalModel(trans, [1.0, 0.0], [0.5, 0.5])
    with pytest.raises(ModelError, match=r"`initial\[1\]` is 0.5 on dead state 1"):
        absorb_death(model)
