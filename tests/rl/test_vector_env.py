"""The native VectorEnv (survival_em/rl/vector_env.py): spaces and dtypes, seeding, Gymnasium
1.x next-step autoreset, bad input, and each copy's distribution against the model's exact
numbers (chi-square on one-step frequencies, DKW band on the survival curve), all seeded."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv
from numpy.testing import assert_array_equal
from scipy.stats import chisquare

import survival_em as se
from survival_em.rl.env import InvalidActionError
from survival_em.rl.simulate import dkw_band
from survival_em.rl.vector_env import SurvivalVectorEnv
from survival_em.worlds.random_models import random_model, random_policy

#: Significance of every statistical test (fixed seeds: a pass is reproducible).
ALPHA = 1e-3


def long_lived_pomdp(seed=13):
    """p(s, a) in (0.75, 1], so that S(t) spans (0, 1) over t ≤ 30."""
    m = random_model(seed, 6, 3, 4, survival_per_action=True)
    return se.SurvivalModel(m.dense_transitions(), 0.75 + 0.25 * m.survival, m.initial,
                            m.observations.toarray())


@pytest.mark.parametrize("kwargs", [
    {"n_states": 4, "n_actions": 3, "n_observations": 5},
    {"n_states": 5, "n_actions": 2},
    {"n_states": 3, "n_actions": 4, "n_observations": 2, "survival_per_action": True, "sparse": True},
])
def test_spaces_dtypes_and_shapes(kwargs):
    model = random_model(0, **kwargs)
    env = SurvivalVectorEnv(model, 7)
    assert isinstance(env, VectorEnv) and env.num_envs == 7
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.single_observation_space == gymnasium.spaces.Discrete(model.n_observations)
    assert env.single_action_space == gymnasium.spaces.Discrete(model.n_actions)
    assert env.observation_space == gymnasium.spaces.MultiDiscrete([model.n_observations] * 7)
    assert env.action_space == gymnasium.spaces.MultiDiscrete([model.n_actions] * 7)
    obs, info = env.reset(seed=1)
    assert obs.shape == (7,) and obs.dtype == np.int64 and obs in env.observation_space
    assert info["state"].shape == (7,) and info["_state"].all()
    env.action_space.seed(2)
    for _ in range(50):
        obs, rew, term, trunc, info = env.step(env.action_space.sample())
        assert obs in env.observation_space and obs.dtype == np.int64
        assert rew.shape == (7,) and rew.dtype == np.float64
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == trunc.shape == (7,)
        assert (rew <= 0).all()
        if model.is_fully_observed:  # o = s
            assert_array_equal(obs, info["state"])


def test_same_seed_same_batch_different_seeds_differ():
    model = long_lived_pomdp()

    def run(seed):
        env = SurvivalVectorEnv(model, 16)
        out = [env.reset(seed=seed)[0]]
        acts = np.random.default_rng(0).integers(3, size=(40, 16))
        for a in acts:
            out.append(env.step(a)[0])
        return np.array(out)

    assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_reward_termination_and_next_step_autoreset():
    model = long_lived_pomdp()
    env = SurvivalVectorEnv(model, 64)
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(4)
    seen_reset = 0
    for _ in range(200):
        states, prev_obs = info["state"], obs
        ended = env._autoreset.copy()
        acts = rng.integers(3, size=64)
        obs, rew, term, trunc, info = env.step(acts)
        going = ~ended
        # a running copy: the paper's reward of its own (s, a); death keeps s and o
        assert_array_equal(rew[going], model.reward[states[going], acts[going]])
        dead = going & term
        assert_array_equal(info["state"][dead], states[dead])
        assert_array_equal(obs[dead], prev_obs[dead])
        assert_array_equal(info["alive"][going], ~term[going])
        # a copy that ended on the previous step is reset: reward 0, not ended
        assert (rew[ended] == 0).all() and not term[ended].any() and not trunc[ended].any()
        seen_reset += int(ended.sum())
        assert not trunc.any()  # no max_episode_steps
    assert seen_reset > 0


def test_max_episode_steps_truncates_like_time_limit():
    model = se.SurvivalModel(np.array([[[1.0]]]), np.array([1.0]), np.array([1.0]))  # immortal
    env = SurvivalVectorEnv(model, 3, max_episode_steps=4)
    env.reset(seed=0)
    flags = [env.step(np.zeros(3, dtype=np.int64))[3].copy() for _ in range(10)]
    # steps 1..4 of an episode, truncated at the 4th; the 5th step is the autoreset
    assert [bool(f.all()) for f in flags] == [False, False, False, True, False] * 2


def test_per_copy_one_step_frequencies_match_the_model_row():
    model = random_model(8, 5, 3, 4, survival_per_action=True)
    dense = model.dense_transitions()
    n = 4000
    env = SurvivalVectorEnv(model, n)
    for seed, (s, a) in enumerate([(0, 0), (3, 2)]):
        obs, info = env.reset(seed=seed, options={"state": s})
        p_obs = model.observations.toarray()[s]
        counts = np.bincount(obs, minlength=model.n_observations)
        assert chisquare(counts[p_obs > 0], n * p_obs[p_obs > 0]).pvalue > ALPHA
        assert counts[p_obs == 0].sum() == 0
        _, _, term, _, info = env.step(np.full(n, a))
        alive = ~term
        p = model.survival[s, a]
        assert chisquare([alive.sum(), n - alive.sum()], [n * p, n * (1 - p)]).pvalue > ALPHA
        row = dense[a, s]
        nxt = np.bincount(info["state"][alive], minlength=model.n_states)
        assert nxt[row == 0].sum() == 0
        assert chisquare(nxt[row > 0], alive.sum() * row[row > 0]).pvalue > ALPHA


@pytest.mark.parametrize("which", ["uniform", "random"])
def test_each_copy_survival_curve_lies_in_dkw_band(which):
    model = long_lived_pomdp()
    policy = (se.observation_policy(model, np.full((model.n_observations, 3), 1 / 3))
              if which == "uniform" else random_policy(12, model, over="observation"))
    horizon, n_copies, per_copy = 30, 8, 500
    table = np.asarray(policy.table)
    cum = np.cumsum(table, axis=1)
    env = SurvivalVectorEnv(model, n_copies, max_episode_steps=horizon)
    rng = np.random.default_rng(7)
    obs, _ = env.reset(seed=70)
    life = np.zeros(n_copies, dtype=np.int64)
    lifetimes = [[] for _ in range(n_copies)]
    while min(map(len, lifetimes)) < per_copy:
        u = rng.random(n_copies)[:, None] * cum[obs, -1:]
        acts = np.minimum((u >= cum[obs]).sum(axis=1), 2)
        resetting = env._autoreset.copy()
        obs, _, term, trunc, _ = env.step(acts)
        life[~resetting & ~term] += 1
        for i in np.flatnonzero(~resetting & (term | trunc)):
            lifetimes[i].append(min(life[i], horizon))
        life[resetting] = 0
    exact = se.evaluate(model, policy, horizon).survival_curve
    eps = dkw_band(per_copy, ALPHA / n_copies)  # Bonferroni over the copies
    for i in range(n_copies):
        lt = np.array(lifetimes[i][:per_copy])
        empirical = (lt[None, :] >= np.arange(horizon + 1)[:, None]).mean(axis=1)
        gap = np.abs(empirical - exact)
        assert gap.max() <= eps, f"copy {i}: sup |Ŝ − S| = {gap.max():.4f} > {eps:.4f}"
    assert exact[1] < 0.95 and exact[-1] > 0.02  # the band constrains S(t)


def test_bad_input_raises():
    model = random_model(0, 4, 3, 2)
    with pytest.raises(ValueError, match="`num_envs` is 0"):
        SurvivalVectorEnv(model, 0)
    with pytest.raises(ValueError, match="`max_episode_steps` is 0"):
        SurvivalVectorEnv(model, 2, max_episode_steps=0)
    env = SurvivalVectorEnv(model, 3)
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(np.zeros(3, dtype=np.int64))
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=r"`actions\[1\]` is 3"):
        env.step(np.array([0, 3, 0]))
    with pytest.raises(InvalidActionError, match="shape"):
        env.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match=r"`options\['state'\]\[2\]` is 9"):
        env.reset(options={"state": np.array([0, 1, 9])})
