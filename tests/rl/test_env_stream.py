"""The Gymnasium environment's random stream is pinned: per step, the survival draw
A_{t+1} first, then (only if alive) s_{t+1} ~ P(·|s, a), then o_{t+1} ~ P(·|s_{t+1}),
all from ``np_random`` (the order ``rl.simulate`` documents). The environment draws its
uniforms from ``np_random`` in blocks (``reset`` first draws a block of start states), so the
replica is a fresh generator seeded as Gymnasium seeds ``reset(seed=k)``, drawing in that
order with ``rl.simulate``'s functions: it must reproduce every state, observation and death.
"""

from __future__ import annotations

import pickle

import numpy as np
from gymnasium.utils import seeding

from survival_em.core.model import SurvivalModel
from survival_em.rl.env import _INITIAL_BATCH, _UNIFORM_BATCH, SurvivalEnv
from survival_em.rl.simulate import sample_initial, sample_next, sample_observations, sample_survives
from survival_em.worlds.random_models import random_model


def test_step_draws_survival_then_next_state_then_observation():
    model = random_model(4, 5, 3, 4, survival_per_action=True)
    env = SurvivalEnv(model)
    actions = np.random.default_rng(1)
    deaths = steps = 0
    for episode in range(150):
        obs, info = env.reset(seed=episode)
        rng = seeding.np_random(episode)[0]
        s = int(sample_initial(model, _INITIAL_BATCH, rng)[0])
        assert (info["state"], obs) == (s, int(sample_observations(model, np.array([s]), rng)[0]))
        for _ in range(60):
            a = int(actions.integers(model.n_actions))
            obs, reward, terminated, _, info = env.step(a)
            alive = bool(sample_survives(model, np.array([s]), np.array([a]), rng)[0])
            assert terminated == (not alive)
            assert reward == model.reward[s, a]
            steps += 1
            if not alive:
                deaths += 1
                break
            s_next = int(sample_next(model, np.array([s]), np.array([a]), rng)[0])
            o_next = int(sample_observations(model, np.array([s_next]), rng)[0])
            assert (info["state"], obs) == (s_next, o_next)
            s = s_next
    assert deaths >= 10 and steps - deaths >= 50  # both branches were exercised


def _replay(model, env, seed: int, n_steps: int, actions) -> tuple[int, int]:
    """Step ``env`` from ``reset(seed=seed)`` against the replica; return (steps, deaths)."""
    obs, info = env.reset(seed=seed)
    rng = seeding.np_random(seed)[0]
    s = int(sample_initial(model, _INITIAL_BATCH, rng)[0])
    assert (info["state"], obs) == (s, int(sample_observations(model, np.array([s]), rng)[0]))
    for step in range(n_steps):
        a = int(actions.integers(model.n_actions))
        obs, reward, terminated, _, info = env.step(a)
        alive = bool(sample_survives(model, np.array([s]), np.array([a]), rng)[0])
        assert terminated == (not alive), step
        assert reward == model.reward[s, a]
        if not alive:
            return step + 1, 1
        s = int(sample_next(model, np.array([s]), np.array([a]), rng)[0])
        o = int(sample_observations(model, np.array([s]), rng)[0])
        assert (info["state"], obs) == (s, o), step
    return n_steps, 0


def test_stream_is_pinned_across_uniform_blocks():
    """Long episodes (survival ≥ 0.99995) use thousands of uniforms: every block boundary, at
    every offset within a step (survival, s', o'), must continue the same stream."""
    base = random_model(7, 6, 3, 5)
    survival = 0.99995 + 0.00005 * np.random.default_rng(0).random((6, 3))
    model = SurvivalModel(base.transition_matrix, survival, base.initial,
                          base.observations)
    env = SurvivalEnv(model)
    actions = np.random.default_rng(2)
    total = 0
    for seed in range(3):
        steps, _ = _replay(model, env, seed, 1500, actions)
        total += steps
    assert total >= 2 * _UNIFORM_BATCH  # about 3 uniforms a step: some 9 blocks, split anywhere


def test_stream_is_pinned_on_a_fully_observed_model():
    """o = s draws nothing: two uniforms a step (the blocks split differently)."""
    base = random_model(3, 5, 2)
    survival = 0.998 + 0.002 * np.random.default_rng(1).random(5)
    model = SurvivalModel(base.transition_matrix, survival, base.initial)
    env = SurvivalEnv(model)
    steps, _ = _replay(model, env, 11, 2000, np.random.default_rng(3))
    assert steps > _UNIFORM_BATCH


def test_a_pickled_env_continues_the_same_stream():
    model = random_model(5, 6, 3, 4, survival_per_action=True)
    env = SurvivalEnv(model)
    env.reset(seed=4)
    twin = pickle.loads(pickle.dumps(env))
    actions = np.random.default_rng(0).integers(3, size=200).tolist()
    for a in actions:
        out, twin_out = env.step(a), twin.step(a)
        assert out == twin_out
        if out[2]:
            env.reset()
            twin.reset()
