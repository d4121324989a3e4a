"""The Gymnasium environment's random stream is pinned: per step, the survival draw
A_{t+1} first, then (only if alive) s_{t+1} ~ P(·|s, a), then o_{t+1} ~ P(·|s_{t+1}),
all from ``np_random`` (the order ``rl.simulate`` documents). The environment draws its
uniforms from ``np_random`` in blocks (``reset`` first draws a block of start states), so the
replica is a fresh generator seeded as Gymnasium seeds ``reset(seed=k)``, drawing in that
order with ``rl.simulate``'s functions: it must reproduce every state, observation and death.
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding

from survival_em.rl.env import _INITIAL_BATCH, SurvivalEnv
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
