"""The Gymnasium environment: API conformance, seeding, and agreement with the exact model.

The statistical tests run episodes through ``env.reset`` / ``env.step`` only and
compare frequencies and survival curves with the model's own numbers
(:func:`survival_em.evaluate`); every test is seeded, so a pass is reproducible.
"""

from __future__ import annotations

import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from numpy.testing import assert_array_equal

import survival_em as se
import survival_em.rl.env as senv
from survival_em.rl.env import MAX_EPISODE_STEPS, PAPER_GRID_ID, SURVIVAL_ID, InvalidActionError, SurvivalEnv
from survival_em.rl.simulate import dkw_band
from survival_em.worlds.grid import EAT, GridLayout
from survival_em.worlds.random_models import random_model, random_policy

#: Significance of every DKW band below: each statistical test fails by chance with
#: probability at most 1e-3 (the seeds are fixed, so a pass is reproducible).
ALPHA = 1e-3
#: Per-entry tolerance of frequency tests: 5 binomial standard deviations.
N_SIGMA = 5.0


@pytest.fixture(scope="module")
def grid():
    """The paper grid, through the registered id's cache (built once for the module)."""
    return gymnasium.make(PAPER_GRID_ID).unwrapped.model


def small_pomdp(seed=3):
    return random_model(seed, 6, 3, 4)


# -- API conformance ------------------------------------------------------------------------
@pytest.mark.parametrize("observation", ["index", "tuple"])
def test_check_env_passes_on_paper_grid(grid, observation):
    env = gymnasium.make(PAPER_GRID_ID, observation=observation).unwrapped
    assert env.model is grid  # the registered id reuses the cached build
    check_env(env)  # also re-makes the env through its spec for each render mode


@pytest.mark.parametrize("kwargs", [
    {"n_states": 4, "n_actions": 3, "n_observations": 5},
    {"n_states": 5, "n_actions": 2},
    {"n_states": 3, "n_actions": 4, "n_observations": 2, "survival_per_action": True, "sparse": True},
])
@pytest.mark.parametrize("seed", [0, 1])
def test_check_env_passes_on_random_models(seed, kwargs):
    model = random_model(seed, **kwargs)
    check_env(gymnasium.make(SURVIVAL_ID, model=model).unwrapped)
    check_env(SurvivalEnv(model), skip_render_check=True)


def test_spaces_of_paper_grid(grid):
    layout = GridLayout.of(grid)
    index = SurvivalEnv(grid)
    assert index.observation_space == gymnasium.spaces.Discrete(grid.n_observations)
    assert index.action_space == gymnasium.spaces.Discrete(5)
    tup = SurvivalEnv(grid, observation="tuple")
    n, bins = layout.n_cells, layout.battery_bins
    D = gymnasium.spaces.Discrete
    assert tup.observation_space == gymnasium.spaces.Tuple(
        (D(n), D(n), D(n), D(3, start=1), D(bins)))
    assert tup.observation_fields == ("x", "a", "b", "c", "E_hat")


def test_fully_observed_model_emits_its_state():
    env = SurvivalEnv(random_model(4, 5, 2))
    obs, info = env.reset(seed=0)
    for _ in range(200):
        assert obs == info["state"]
        obs, _, terminated, _, info = env.step(int(env.np_random.integers(2)))
        if terminated:
            obs, info = env.reset()


def test_tuple_observation_is_the_decoded_index(grid):
    layout = GridLayout.of(grid)
    env_i, env_t = SurvivalEnv(grid), SurvivalEnv(grid, observation="tuple")
    o_i, info_i = env_i.reset(seed=7)
    o_t, info_t = env_t.reset(seed=7)
    actions = np.random.default_rng(7).integers(5, size=300)
    for a in actions:
        rec = layout.decode_observation(o_i)
        assert o_t == tuple(int(rec[k]) for k in ("x", "a", "b", "c", "E_hat"))
        assert info_i["state"] == info_t["state"]
        assert layout.observation_of_state(info_i["state"]) == o_i
        o_i, _, term, _, info_i = env_i.step(a)
        o_t, _, _, _, info_t = env_t.step(a)
        if term:
            o_i, info_i = env_i.reset()
            o_t, info_t = env_t.reset()


def test_reward_is_log_survival_of_the_step_and_death_keeps_the_observation():
    model = random_model(5, 4, 3, 3, survival_per_action=True)
    env = SurvivalEnv(model)
    obs, info = env.reset(seed=11)
    deaths = 0
    for a in np.random.default_rng(11).integers(3, size=3000):
        s = info["state"]
        obs_next, reward, terminated, truncated, info = env.step(a)
        assert reward == model.reward[s, a] == info["log_survival_probability"]
        assert not truncated and info["alive"] is (not terminated)
        if terminated:
            deaths += 1
            assert obs_next == obs and info["state"] == s
            with pytest.raises(gymnasium.error.ResetNeeded):
                env.step(0)
            obs, info = env.reset()
        else:
            obs = obs_next
    assert deaths > 100


# -- seeding --------------------------------------------------------------------------------
def _trajectory(env, seed, n_steps=500):
    obs, info = env.reset(seed=seed)
    out = [(obs, info["state"])]
    actions = np.random.default_rng(0).integers(env.action_space.n, size=n_steps)
    for a in actions:
        obs, reward, terminated, _, info = env.step(a)
        out.append((obs, info["state"], reward, terminated))
        if terminated:
            obs, info = env.reset()
            out.append((obs, info["state"]))
    return out


@pytest.mark.parametrize("which", ["grid", "pomdp"])
def test_same_seed_same_trajectory_different_seeds_differ(grid, which):
    model = grid if which == "grid" else small_pomdp()
    env_1, env_2 = SurvivalEnv(model), SurvivalEnv(model)
    assert _trajectory(env_1, 42) == _trajectory(env_2, 42)
    assert _trajectory(env_1, 42) == _trajectory(env_1, 42)  # a seeded reset restarts everything
    assert _trajectory(env_1, 42) != _trajectory(env_1, 43)


# -- frequencies against the model's rows ---------------------------------------------------
def _assert_frequencies(counts, probs, label):
    n = counts.sum()
    tol = N_SIGMA * np.sqrt(probs * (1 - probs) / n) + 1.0 / n
    err = np.abs(counts / n - probs)
    assert (err <= tol).all(), f"{label}: worst |freq - p| {err.max():.4g} (tol {tol[err.argmax()]:.4g})"


def test_transition_and_survival_frequencies_match_the_model_row():
    model = random_model(8, 5, 3, 4, survival_per_action=True)
    env = SurvivalEnv(model)
    env.reset(seed=8)
    dense = model.dense_transitions()
    n = 20_000
    for s, a in [(0, 0), (3, 2)]:
        counts, alive = np.zeros(model.n_states), 0
        for _ in range(n):
            env.reset(options={"state": s})
            _, _, terminated, _, info = env.step(a)
            if not terminated:
                alive += 1
                counts[info["state"]] += 1
        p = model.survival[s, a]
        assert abs(alive / n - p) <= N_SIGMA * np.sqrt(p * (1 - p) / n) + 1.0 / n
        _assert_frequencies(counts, dense[a, s], f"P(. | s={s}, a={a})")


def test_observation_frequencies_match_the_model_row():
    model = small_pomdp()
    env = SurvivalEnv(model)
    env.reset(seed=9)
    s, n = 2, 20_000
    counts = np.zeros(model.n_observations)
    for _ in range(n):
        obs, _ = env.reset(options={"state": s})
        counts[obs] += 1
    _assert_frequencies(counts, model.observations.toarray()[s], f"P(o | s={s})")


def test_paper_grid_eat_on_a_frequencies_match_the_model_row(grid):
    layout = GridLayout.of(grid)
    s = int(layout.state_index(0, 0, 1, 60, 1))  # agent on A, E = 60
    row = grid.transition_matrix[[s * grid.n_actions + EAT]].toarray().ravel()
    env = SurvivalEnv(grid)
    env.reset(seed=10)
    counts, n = np.zeros(grid.n_states), 10_000
    for _ in range(n):
        env.reset(options={"state": s})
        _, _, terminated, _, info = env.step(EAT)
        assert not terminated  # p(E = 60, c = 1) = 1
        counts[info["state"]] += 1
    support = np.flatnonzero(row)
    assert counts[np.setdiff1d(np.arange(grid.n_states), support)].sum() == 0
    _assert_frequencies(counts[support], row[support], "paper grid EAT on A")


# -- survival curves against the exact S(t) ---------------------------------------------------
def _lifetimes(env, policy_table, horizon, n_episodes, seed):
    """Lifetimes (successful survival draws before termination, capped at ``horizon``)
    of ``n_episodes`` episodes of the observation policy π(a | o) = ``policy_table[o]``."""
    rng = np.random.default_rng(seed)
    cum = np.cumsum(policy_table, axis=1)
    n_actions = policy_table.shape[1]
    lifetimes = np.empty(n_episodes, dtype=np.int64)
    obs, _ = env.reset(seed=seed)
    for k in range(n_episodes):
        if k:
            obs, _ = env.reset()
        life = 0
        while life < horizon:
            a = min(int(np.searchsorted(cum[obs], rng.random() * cum[obs, -1], side="right")),
                    n_actions - 1)
            obs, _, terminated, _, _ = env.step(a)
            if terminated:
                break
            life += 1
        lifetimes[k] = life
    return lifetimes


def _assert_in_dkw_band(model, policy, env, horizon, n_episodes, seed):
    lifetimes = _lifetimes(env, np.asarray(policy.table), horizon, n_episodes, seed)
    empirical = (lifetimes[None, :] >= np.arange(horizon + 1)[:, None]).mean(axis=1)
    exact = se.evaluate(model, policy, horizon).survival_curve
    eps = dkw_band(n_episodes, ALPHA)
    gap = np.abs(empirical - exact)
    assert gap.max() <= eps, (
        f"sup_t |Ŝ(t) - S(t)| = {gap.max():.4f} at t = {gap.argmax()} exceeds the DKW "
        f"half-width {eps:.4f} (N = {n_episodes}, alpha = {ALPHA})")
    return exact


def long_lived_pomdp(seed=13):
    """A random POMDP with p(s, a) in (0.75, 1], so that S(t) spans (0, 1) over t ≤ 30."""
    m = random_model(seed, 6, 3, 4, survival_per_action=True)
    return se.SurvivalModel(m.dense_transitions(), 0.75 + 0.25 * m.survival, m.initial,
                            m.observations.toarray())


@pytest.mark.parametrize("which", ["uniform", "random"])
def test_simulated_survival_curve_of_pomdp_lies_in_dkw_band(which):
    model = long_lived_pomdp()
    policy = (se.observation_policy(model, np.full((model.n_observations, 3), 1 / 3))
              if which == "uniform" else random_policy(12, model, over="observation"))
    exact = _assert_in_dkw_band(model, policy, SurvivalEnv(model), horizon=30,
                                n_episodes=4000, seed=120)
    assert exact[1] < 0.95 and exact[-1] > 0.02  # S(t) spans (0, 1): the band constrains it


@pytest.mark.slow
def test_simulated_survival_curve_of_paper_grid_lies_in_dkw_band(grid):
    policy = se.observation_policy(grid, np.full((grid.n_observations, 5), 0.2))
    exact = _assert_in_dkw_band(grid, policy, SurvivalEnv(grid), horizon=60,
                                n_episodes=3000, seed=60)
    assert exact[14] <= 0.5 < exact[13]  # median lifetime 13 (README, check F3)


# -- registration ---------------------------------------------------------------------------
def test_registered_ids_make_time_limited_envs(grid):
    env = gymnasium.make(PAPER_GRID_ID, observation="tuple")
    assert env.spec.max_episode_steps == MAX_EPISODE_STEPS
    assert env.unwrapped.observation_mode == "tuple"
    env.reset(seed=0)
    model = small_pomdp()
    env = gymnasium.make(SURVIVAL_ID, model=model)
    assert env.unwrapped.model is model
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space


def test_registration_is_idempotent():
    before = gymnasium.spec(PAPER_GRID_ID)
    senv.register_envs()
    assert gymnasium.spec(PAPER_GRID_ID) is before


def test_paper_grid_id_passes_keywords_to_paper_grid():
    env = gymnasium.make(PAPER_GRID_ID, width=3, height=1, battery_max=10, battery_start=5,
                         optimum=5, scale=50)
    model = env.unwrapped.model
    assert model.metadata["params"]["battery_max"] == 10
    assert model is gymnasium.make(PAPER_GRID_ID, width=3, height=1, battery_max=10,
                                   battery_start=5, optimum=5, scale=50).unwrapped.model


def test_time_limit_truncates_an_immortal_agent():
    model = se.SurvivalModel(np.full((2, 3, 3), 1 / 3), np.ones(3), np.full(3, 1 / 3))
    env = gymnasium.make(SURVIVAL_ID, model=model, max_episode_steps=5)
    env.reset(seed=0)
    for t in range(5):
        _, reward, terminated, truncated, _ = env.step(1)
        assert reward == 0.0 and not terminated and truncated is (t == 4)


def test_module_qualified_id_registers_without_a_prior_import():
    code = ("import gymnasium, sys; "
            "assert 'survival_em.rl.env' not in sys.modules; "
            "env = gymnasium.make('survival_em.rl.env:survival_em/PaperGrid-v0', width=3, height=1, "
            "battery_max=10, battery_start=5, optimum=5, scale=50); "
            "print(env.reset(seed=0)[0] in env.observation_space)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"


def test_survival_id_without_model_raises():
    with pytest.raises(TypeError, match="`model` is required"):
        gymnasium.make(SURVIVAL_ID)


# -- errors ---------------------------------------------------------------------------------
@pytest.mark.parametrize("action", [-1, 3, 2.0, "1", True, None, np.int64(7)])
def test_bad_action_raises(action):
    env = SurvivalEnv(random_model(0, 3, 3))
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="`action` is"):
        env.step(action)
    with pytest.raises(ValueError):  # InvalidActionError is a ValueError too
        env.step(action)


def test_numpy_and_zero_dimensional_actions_are_accepted():
    env = SurvivalEnv(se.SurvivalModel(np.full((3, 2, 2), 0.5), np.ones(2), [1.0, 0.0]))
    env.reset(seed=0)
    for a in (np.int32(2), np.array(1), np.uint8(0)):
        env.step(a)


def test_bad_observation_mode_raises(grid):
    with pytest.raises(ValueError, match="`observation` is 'pixels'"):
        SurvivalEnv(grid, observation="pixels")
    with pytest.raises(ValueError, match="`observation` is 'tuple'.*observation_labels"):
        SurvivalEnv(small_pomdp(), observation="tuple")
    with pytest.raises(ValueError, match="`render_mode`"):
        SurvivalEnv(grid, render_mode="human")
    with pytest.raises(TypeError, match="`model`"):
        SurvivalEnv(np.eye(3))


def test_step_before_reset_and_bad_start_state_raise():
    env = SurvivalEnv(random_model(0, 3, 2))
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(0)
    for bad in (3, -1, 1.5, True):
        with pytest.raises(ValueError, match=r"`options\['state'\]`"):
            env.reset(seed=0, options={"state": bad})


def test_ansi_render_draws_the_grid(grid):
    env = gymnasium.make(PAPER_GRID_ID, render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert "@" in text and "A" in text and "B" in text and "E = 60" in text
    env.step(EAT)
    assert "last action EAT" in env.render()
    assert_array_equal(SurvivalEnv(grid).reset(seed=0)[0], env.reset(seed=0)[0])
