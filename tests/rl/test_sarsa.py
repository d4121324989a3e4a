"""Tabular Sarsa(λ) over observations, the paper's experiment and its command line."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from survival_em import SurvivalModel
from survival_em.core.errors import PolicyError
from survival_em.rl.sarsa import SarsaConfig, init_state, run_episode_frozen, simulated_stats, train_episode
from survival_em.worlds.grid import paper_grid

ALPHA, GAMMA, LAMBDA = 0.1, 0.95, 0.1
P0, P1 = 0.9, 0.7


def _chain_model() -> SurvivalModel:
    """Two states, both actions go 0 → 1 → 1 …; p(0) = 0.9, p(1) = 0.7; starts in 0."""
    t = np.array([[[0.0, 1.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]])
    return SurvivalModel(t, [P0, P1], [1.0, 0.0])


def _seed_for(pattern: list[bool]) -> int:
    """A seed whose survival draws follow ``pattern`` on the chain model with ε = 0.

    The episode's uniforms, in order: s₀, then per step the survival draw and (if alive) the
    next-state draw (fully observed: no observation draw; ε = 0: no exploration draw)."""
    probs = [P0] + [P1] * (len(pattern) - 1)
    for seed in range(10_000):
        rng = np.random.default_rng(seed)
        rng.random()
        got = []
        for p in probs:
            alive = rng.random() < p
            got.append(alive)
            if not alive:
                break
            rng.random()
        if got == pattern:
            return seed
    raise AssertionError("no seed found")  # pragma: no cover


@pytest.fixture(scope="module")
def small_grid():
    return paper_grid(width=2, height=2, battery_max=20, battery_start=12, optimum=12, scale=60)


# -- the update, by hand ---------------------------------------------------------------------------
@pytest.mark.parametrize("trace", ["replacing", "accumulating"])
def test_sarsa_update_equals_hand_computation_on_a_three_step_episode(trace):
    # Path s = 0, 1, 1 with A₁ = A₂ = 1, A₃ = 0; ε = 0 and Q = 0, so aₜ = 0 (lowest index).
    model = _chain_model()
    cfg = SarsaConfig(alpha=ALPHA, gamma=GAMMA, lambda_=LAMBDA, epsilon=0.0, trace=trace)
    state = init_state(model)
    ep = train_episode(model, state, cfg, np.random.default_rng(_seed_for([True, True, False])))
    assert (ep.lifetime, ep.died, ep.final_state) == (2, True, 1)
    gl = GAMMA * LAMBDA
    r0, r1 = math.log(P0), math.log(P1)
    # t = 0: δ₀ = r₀ + γ·0 − 0; e(0,0) = 1.
    q00 = ALPHA * r0
    # t = 1: δ₁ = r₁ + γ Q(1,0) − Q(1,0) = r₁; e(1,0) = 1, e(0,0) = γλ.
    q10 = ALPHA * r1
    q00 += ALPHA * r1 * gl
    # t = 2, death: δ₂ = r₁ − Q(1,0), no bootstrap; e(1,0) = 1 (replacing) or 1 + γλ.
    d2 = r1 - q10
    q10 += ALPHA * d2 * (1.0 if trace == "replacing" else 1.0 + gl)
    q00 += ALPHA * d2 * gl**2
    expected = np.array([[q00, 0.0], [q10, 0.0]])
    assert_allclose(state.q_table, expected, rtol=1e-14, atol=1e-16)
    assert_array_equal(state.visits, [[1, 0], [2, 0]])
    assert_allclose(ep.total_reward, r0 + 2 * r1, rtol=1e-14)


def test_death_on_the_first_step_updates_without_bootstrap():
    model = _chain_model()
    cfg = SarsaConfig(epsilon=0.0)
    state = init_state(model)
    state.q_table[1, 0] = 123.0  # would enter a bootstrap target
    ep = train_episode(model, state, cfg, np.random.default_rng(_seed_for([False])))
    assert (ep.lifetime, ep.died) == (0, True)
    assert_allclose(state.q_table[0, 0], cfg.alpha * math.log(P0), rtol=1e-14)
    assert state.q_table[1, 0] == 123.0


def test_truncation_at_max_episode_steps_is_not_a_death():
    t = np.array([[[1.0]], [[1.0]]])
    model = SurvivalModel(t, [1.0], [1.0])  # immortal
    ep = train_episode(model, init_state(model), SarsaConfig(max_episode_steps=7),
                       np.random.default_rng(0))
    assert (ep.lifetime, ep.died) == (7, False)


def test_traces_older_than_the_threshold_are_dropped():
    # γλ = 0.5 and threshold 0.2: traces 1, 0.5, 0.25 live, 0.125 is dropped, so on an
    # immortal chain of distinct observations only the last three pairs move.
    n = 6
    t = np.zeros((1, n, n))
    for s in range(n):
        t[0, s, min(s + 1, n - 1)] = 1.0
    survival = np.ones(n)
    survival[-1] = 0.5
    model = SurvivalModel(t, survival, np.eye(n)[0])
    cfg = SarsaConfig(alpha=1.0, gamma=1.0, lambda_=0.5, epsilon=0.0, trace_threshold=0.2,
                      max_episode_steps=n - 1)
    # Every reward on the way is log 1 = 0, so with Q(5, 0) = −8 only step 4 (s = 4 → 5) has
    # δ ≠ 0: δ₄ = 0 + 1·(−8) − 0, reaching pairs 4, 3, 2 with traces 1, 0.5, 0.25.
    state = init_state(model)
    state.q_table[5, 0] = -8.0
    train_episode(model, state, cfg, np.random.default_rng(0))
    assert_allclose(state.q_table[:5, 0], [0.0, 0.0, -2.0, -4.0, -8.0], rtol=0, atol=1e-15)


# -- samplers and reproducibility ------------------------------------------------------------------
def test_array_sampler_draws_exactly_what_simulate_draws(small_grid):
    cfg = SarsaConfig(epsilon=0.2)
    runs = []
    for sampler in ("arrays", "simulate"):
        state, rng = init_state(small_grid), np.random.default_rng(7)
        eps = [train_episode(small_grid, state, cfg, rng, sampler=sampler) for _ in range(40)]
        runs.append((state, eps))
    (s1, e1), (s2, e2) = runs
    assert e1 == e2
    assert_array_equal(s1.q_table, s2.q_table)
    assert_array_equal(s1.visits, s2.visits)


def test_env_sampler_learns_and_is_reproducible_from_the_env_seed(small_grid):
    from survival_em.rl.env import SurvivalEnv

    tables = []
    for _ in range(2):
        env = SurvivalEnv(small_grid)
        env.reset(seed=3)
        state, rng = init_state(small_grid), np.random.default_rng(3)
        eps = [train_episode(small_grid, state, SarsaConfig(), rng, sampler=env) for _ in range(30)]
        tables.append(state.q_table)
    assert_array_equal(tables[0], tables[1])
    assert np.count_nonzero(tables[0]) > 0
    assert all(e.battery_at_death is not None for e in eps)


def test_training_is_reproducible_with_a_seed(small_grid):
    out = []
    for seed in (5, 5, 6):
        state, rng = init_state(small_grid), np.random.default_rng(seed)
        for _ in range(50):
            train_episode(small_grid, state, SarsaConfig(), rng)
        out.append(state.q_table)
    assert_array_equal(out[0], out[1])
    assert not np.array_equal(out[0], out[2])


def test_frozen_episodes_do_not_change_q(small_grid):
    state, rng = init_state(small_grid), np.random.default_rng(1)
    for _ in range(50):
        train_episode(small_grid, state, SarsaConfig(), rng)
    before = state.q_table.copy()
    eps = [run_episode_frozen(small_grid, state.q_table, SarsaConfig(), rng) for _ in range(50)]
    assert_array_equal(state.q_table, before)
    assert sum(e.lifetime for e in eps) > 0


def test_frozen_runs_with_the_same_seed_repeat(small_grid):
    q = np.random.default_rng(0).normal(size=(small_grid.n_observations, small_grid.n_actions))
    a = [run_episode_frozen(small_grid, q, SarsaConfig(), np.random.default_rng(4)) for _ in range(3)]
    b = [run_episode_frozen(small_grid, q, SarsaConfig(), np.random.default_rng(4)) for _ in range(3)]
    assert a == b


def test_greedy_frozen_agent_takes_the_lowest_index_among_ties():
    # Three actions; action 1 moves to the deadly state, 0 and 2 stay safe. Q ties 0 and 2.
    stay, die = np.eye(2), np.array([[0.0, 1.0], [0.0, 1.0]])
    model = SurvivalModel(np.stack([stay, die, stay]), [1.0, 1e-300], [1.0, 0.0])
    q = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 0.0]])
    ep = run_episode_frozen(model, q, SarsaConfig(epsilon=0.0, max_episode_steps=20),
                            np.random.default_rng(0))
    assert (ep.lifetime, ep.died, ep.final_state) == (20, False, 0)


def test_simulated_stats_use_lower_medians(small_grid):
    eps = [run_episode_frozen(small_grid, np.zeros((small_grid.n_observations, 5)),
                              SarsaConfig(epsilon=1.0), np.random.default_rng(i)) for i in range(4)]
    st = simulated_stats(eps)
    life = sorted(e.lifetime for e in eps)
    assert st.median_lifetime == life[1]
    assert st.n_episodes == 4
    assert_allclose(st.battery_mean, np.mean([e.battery_at_death for e in eps if e.died]))


# -- validation ------------------------------------------------------------------------------------
@pytest.mark.parametrize("field, value", [("alpha", -0.1), ("gamma", 1.5), ("epsilon", 2.0),
                                          ("trace", "dutch"), ("max_episode_steps", 0),
                                          ("trace_threshold", 0.0)])
def test_bad_config_raises_naming_the_field(field, value):
    model = _chain_model()
    with pytest.raises(PolicyError, match=f"config.{field}"):
        train_episode(model, init_state(model), SarsaConfig()._replace(**{field: value}),
                      np.random.default_rng(0))


def test_bad_state_and_sampler_raise():
    model = _chain_model()
    bad = init_state(model)._replace(q_table=np.zeros((3, 2)))
    with pytest.raises(PolicyError, match="state.q_table"):
        train_episode(model, bad, SarsaConfig(), np.random.default_rng(0))
    with pytest.raises(PolicyError, match="sampler"):
        train_episode(model, init_state(model), SarsaConfig(), np.random.default_rng(0), sampler="x")
    with pytest.raises(PolicyError, match="rng"):
        train_episode(model, init_state(model), SarsaConfig(), 0)


# -- the experiment --------------------------------------------------------------------------------
SMALL = dict(width=2, height=2, battery_max=20, battery_start=12, optimum=12, scale=60)


@pytest.fixture(scope="module")
def experiment(small_grid):
    from survival_em.rl.experiment import run_experiment

    return run_experiment(small_grid, 600, 11, eval_every=200, eval_episodes=100,
                          exact_horizon=40, keep_q_tables=True, progress=False)


def test_experiment_checkpoints_every_eval_every_episodes(experiment):
    assert [c.episodes for c in experiment.checkpoints] == [0, 200, 400, 600]
    assert experiment.train_lifetimes.shape == (600,)
    assert all(c.simulated.n_episodes == 100 for c in experiment.checkpoints)
    steps = [c.train_steps for c in experiment.checkpoints]
    assert steps[0] == 0 and steps == sorted(steps)


def test_experiment_exact_columns_equal_score_policy_of_the_frozen_q_tables(small_grid, experiment):
    from survival_em.rl import lifetime, reference, scoring

    truth = reference.ground_truth(small_grid, 40, 0.95)
    for c in experiment.checkpoints:
        pol = scoring.q_table_policy(small_grid, c.q_table, 0.01)
        score = scoring.score_policy(small_grid, pol, 40, ground_truth=truth)
        life = lifetime.grid_lifetime_stats(small_grid, pol, 40, max_count=41)
        ex = c.exact
        assert ex.median_lifetime == score.median_lifetime
        assert_allclose([ex.log_survival, ex.mean_lifetime, ex.expected_log_reward,
                         ex.discounted_value, ex.regret_log_survival],
                        [score.log_survival, score.mean_lifetime, score.expected_log_reward,
                         score.discounted_value, score.regret.log_survival], rtol=1e-12, atol=1e-12)
        assert_allclose([ex.battery_mean, ex.battery_std, ex.mean_a, ex.mean_b],
                        [life.battery_at_death_mean, life.battery_at_death_std,
                         life.eaten_a.expected, life.eaten_b.expected], rtol=1e-12)
        assert (ex.median_a, ex.median_b) == (life.eaten_a.median, life.eaten_b.median)


def test_experiment_random_baseline_and_optimum_are_exact(small_grid, experiment):
    from survival_em import evaluate, survival_dp, uniform_policy

    ev = evaluate(small_grid, uniform_policy(small_grid), 40)
    assert experiment.random.exact.median_lifetime == ev.median_lifetime
    assert_allclose(experiment.random.exact.log_survival, ev.log_survival, rtol=1e-12)
    assert_allclose(experiment.optimum.log_survival,
                    survival_dp(small_grid.fully_observed(), 40).log_survival, rtol=1e-12)
    # The frozen agents are memoryless observation policies: never above the Markov optimum.
    for c in experiment.checkpoints:
        assert c.exact.regret_log_survival >= -1e-9
    # ε = 1 in the test episodes is the uniform agent: the simulated median is near the exact one.
    assert abs(experiment.random.simulated.median_lifetime - ev.median_lifetime) <= 2


def test_experiment_is_reproducible(small_grid, experiment):
    from survival_em.rl.experiment import run_experiment

    again = run_experiment(small_grid, 600, 11, eval_every=200, eval_episodes=100,
                           exact_horizon=40, exact_every=3, progress=False)
    assert_array_equal(again.state.q_table, experiment.state.q_table)
    assert [c.simulated for c in again.checkpoints] == [c.simulated for c in experiment.checkpoints]
    assert [c.exact is None for c in again.checkpoints] == [False, True, True, False]


@pytest.mark.parametrize("kw, match", [({"episodes": 0}, "episodes"), ({"eval_every": 0}, "eval_every"),
                                       ({"seed": -1}, "seed"), ({"exact_horizon": 0}, "exact_horizon")])
def test_experiment_rejects_bad_arguments(small_grid, kw, match):
    from survival_em.rl.experiment import run_experiment

    args = {"episodes": 10, "seed": 0, **kw}
    with pytest.raises(PolicyError, match=match):
        run_experiment(small_grid, args.pop("episodes"), args.pop("seed"), **args)


def test_experiment_needs_a_grid_model():
    from survival_em.rl.experiment import run_experiment

    with pytest.raises(PolicyError, match="state_labels"):
        run_experiment(_chain_model(), 10, 0)


# -- the command line ------------------------------------------------------------------------------
def _grid_arg() -> str:
    return ",".join(f"{k}={v}" for k, v in SMALL.items())


@pytest.mark.slow
def test_cli_writes_the_table_and_the_figures(tmp_path, capsys):
    from survival_em.rl.bench import CSV_COLUMNS, main

    out = tmp_path / "run"
    code = main(["sarsa", "--episodes", "300", "--seed", "2", "--out", str(out), "--eval-every", "100",
                 "--eval-episodes", "50", "--exact-horizon", "30", "--grid", _grid_arg(), "--quiet"])
    assert code == 0
    with open(out / "sarsa.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["episodes"]) for r in rows] == [0, 100, 200, 300]
    assert tuple(rows[0]) == CSV_COLUMNS
    report = json.loads((out / "sarsa.json").read_text())
    assert report["seed"] == 2 and report["config"]["trace"] == "replacing"
    assert report["model"]["params"]["width"] == 2
    assert len(report["rows"]) == 4 and report["exact_horizon"] == 30
    assert set(report["random"]) == {"simulated", "exact"}
    assert "numpy" in report["versions"]
    for name in ("sarsa_lifetime.png", "sarsa_battery.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in out.iterdir() if p.suffix == ".tmp"]
    text = capsys.readouterr().out
    assert "random agent: exact median lifetime" in text


@pytest.mark.parametrize("argv", [
    ["sarsa", "--episodes", "0", "--seed", "1", "--out", "x"],
    ["sarsa", "--episodes", "10", "--seed", "-1", "--out", "x"],
    ["sarsa", "--episodes", "ten", "--seed", "1", "--out", "x"],
    ["sarsa", "--seed", "1", "--out", "x"],
    ["sarsa", "--episodes", "10", "--seed", "1", "--out", "x", "--trace", "dutch"],
    ["sarsa", "--episodes", "10", "--seed", "1", "--out", "x", "--grid", "width"],
    ["sarsa", "--episodes", "10", "--seed", "1", "--out", "x", "--grid", "width=1,height=1"],
    ["sarsa", "--episodes", "10", "--seed", "1", "--out", "x", "--grid", "colour=3"],
    ["nothing"],
    [],
])
def test_cli_exits_2_on_bad_arguments(argv, tmp_path, monkeypatch, capsys):
    from survival_em.rl.bench import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert not (tmp_path / "x").exists()


def test_module_entry_point_exits_2_on_bad_usage():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "survival_em.rl.bench", "sarsa", "--episodes", "0",
                           "--seed", "1", "--out", "x"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "--episodes" in proc.stderr


def test_frozen_episodes_follow_the_policy_that_scoring_scores(small_grid):
    # The simulated lifetimes of the ε-greedy agent lie in the DKW band around the exact S(t) of
    # scoring.q_table_policy, and its simulated means are within 5 standard errors of the exact ones.
    from survival_em.rl import lifetime, scoring
    from survival_em.rl.simulate import dkw_band

    q = np.random.default_rng(0).normal(size=(small_grid.n_observations, small_grid.n_actions))
    cfg, n, horizon = SarsaConfig(epsilon=0.1), 4000, 60
    rng = np.random.default_rng(1)
    eps = [run_episode_frozen(small_grid, q, cfg, rng) for _ in range(n)]
    pol = scoring.q_table_policy(small_grid, q, 0.1)
    score = scoring.score_policy(small_grid, pol, horizon)
    life = np.array([e.lifetime for e in eps])
    curve = np.array([(life >= t).mean() for t in range(horizon + 1)])
    assert np.max(np.abs(curve - score.survival_curve)) <= dkw_band(n, 1e-3)
    stats = lifetime.grid_lifetime_stats(small_grid, pol, horizon, max_count=30)
    for sim, exact in ((np.array([e.battery_at_death for e in eps]), stats.battery_at_death_mean),
                       (np.array([e.eaten_a for e in eps]), stats.eaten_a.expected),
                       (np.array([e.eaten_b for e in eps]), stats.eaten_b.expected)):
        assert abs(sim.mean() - exact) <= 5 * sim.std() / np.sqrt(n) + 1e-9
