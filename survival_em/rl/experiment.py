"""The paper's experiment: Sarsa(λ) on the grid, frozen and scored exactly every N episodes.

:func:`run_experiment` trains the agent of :mod:`survival_em.rl.sarsa`, and every
``eval_every`` episodes freezes its Q-table, runs test episodes with the frozen ε-greedy
policy and scores that policy exactly (:func:`~survival_em.rl.scoring.score_policy`,
:func:`~survival_em.rl.lifetime.grid_lifetime_stats`) beside the simulated figures, with the
optima of :func:`~survival_em.rl.reference.ground_truth` drawn as lines (the paper's
Figures 4 and 5). The command line is ``python -m survival_em.rl.bench sarsa``.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.progress import progress as progress_reporter
from survival_em.rl.lifetime import grid_lifetime_stats
from survival_em.rl.reference import ground_truth
from survival_em.rl.sarsa import (
    DEFAULT_EXACT_HORIZON,
    Episode,
    SarsaConfig,
    SarsaState,
    SimulatedStats,
    _check_config,
    _lower_median,
    init_state,
    run_episode_frozen,
    simulated_stats,
    train_episode,
)
from survival_em.rl.scoring import q_table_policy, score_policy

__all__ = [
    "run_experiment",
    "ExactStats",
    "Optimum",
    "Checkpoint",
    "Baseline",
    "ExperimentResult",
]

class ExactStats(NamedTuple):
    """Exact values of a frozen policy over the horizon T (``scoring``; no sampling).

    The lifetime is cut at T: the battery at death is conditional on L < T and the counts run
    over t = 1 .. min(L, T) (``scoring.grid_lifetime_stats``); ``alive_probability`` = S(T) is
    the mass the cut leaves out.

    median_lifetime: min{m : S(m+1) ≤ 1/2}; None when S(T) > 1/2.
    mean_lifetime: E[min(L, T)] = Σ_{t=1}^{T} S(t).
    log_survival: log P(Ā_T | π) = log S(T).
    alive_probability: S(T).
    expected_log_reward: T·J_T(π), on the process without death.
    discounted_value: E[Σ_{t≥0} γᵗ log p(sₜ, aₜ)] on the process without death.
    battery_mean, battery_std: mean and standard deviation of E(s_L) given L < T.
    median_a, median_b: medians of the numbers of A and B eaten over min(L, T) steps (exact
        below the counters' cap; see ``max_count``).
    mean_a, mean_b: their expectations.
    regret_log_survival: max_π log P(Ā_T | π) − log_survival (the survival-DP optimum), nats.
    regret_expected_log_reward: max_π T·J_T(π) − expected_log_reward (value iteration), nats.
    max_count: the counters' cap ``grid_lifetime_stats`` ran with.
    """

    median_lifetime: int | None
    mean_lifetime: float
    log_survival: float
    alive_probability: float
    expected_log_reward: float
    discounted_value: float
    battery_mean: float
    battery_std: float
    median_a: int | None
    median_b: int | None
    mean_a: float
    mean_b: float
    regret_log_survival: float
    regret_expected_log_reward: float
    max_count: int


class Optimum(NamedTuple):
    """The exact optima over the horizon T (``scoring.ground_truth``), drawn as lines.

    log_survival: max_π log P(Ā_T | π) (the survival DP over Markov state policies).
    median_lifetime, mean_lifetime: of the survival-DP policy (median None when S(T) > 1/2).
    expected_log_reward: max_π T·J_T(π) (finite-horizon value iteration).
    vi_log_survival, vi_median_lifetime: log P(Ā_T | π_VI) and the median of the VI policy.
    discounted_value: max_π E[Σ γᵗ log p] (discounted value iteration).
    dvi_log_survival, dvi_median_lifetime: of the stationary discounted-VI policy.
    """

    log_survival: float
    median_lifetime: int | None
    mean_lifetime: float
    expected_log_reward: float
    vi_log_survival: float
    vi_median_lifetime: int | None
    discounted_value: float
    dvi_log_survival: float
    dvi_median_lifetime: int | None


class Checkpoint(NamedTuple):
    """The frozen agent after ``episodes`` training episodes.

    episodes: training episodes so far (0: the untrained agent, Q = 0).
    train_steps: survival draws of those episodes, summed.
    visited_observations: observations with at least one update.
    simulated: :class:`SimulatedStats` over the test episodes (ε-greedy, no learning).
    exact: :class:`ExactStats` of the same ε-greedy policy (None where not scored).
    q_table: a copy of Q when ``keep_q_tables``, else None.
    """

    episodes: int
    train_steps: int
    visited_observations: int
    simulated: SimulatedStats
    exact: ExactStats | None
    q_table: np.ndarray | None


class Baseline(NamedTuple):
    """The uniformly random agent: ``simulated`` over the test episodes and ``exact``."""

    simulated: SimulatedStats
    exact: ExactStats


class ExperimentResult(NamedTuple):
    """The paper's experiment (``run_experiment``).

    checkpoints: one :class:`Checkpoint` per evaluation, the first at 0 episodes.
    random: the uniform random agent (:class:`Baseline`), the paper's dashed line.
    optimum: the exact optima (:class:`Optimum`).
    state: the final :class:`SarsaState`.
    train_lifetimes: L of every training episode, int64 ``(episodes,)``.
    config, seed, exact_horizon, eval_every, eval_episodes, exact_every: the run's settings.
    timings: seconds spent training, testing, scoring and on the ground truth.
    """

    checkpoints: tuple
    random: Baseline
    optimum: Optimum
    state: SarsaState
    train_lifetimes: np.ndarray
    config: SarsaConfig
    seed: int
    exact_horizon: int
    eval_every: int
    eval_episodes: int
    exact_every: int
    timings: dict


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise PolicyError(f"`{name}` is {value!r}: expected an integer >= 1")
    return int(value)


def _test_agent(model, q_table, config, n: int, rng) -> list[Episode]:
    return [run_episode_frozen(model, q_table, config, rng) for _ in range(n)]


_DEFAULT_CONFIG = SarsaConfig()


def _exact_stats(model, policy, horizon: int, gamma: float, truth, max_count: int) -> ExactStats:
    """Score ``policy`` exactly; when a count's median falls in the counters' top bin, double
    the cap (up to T + 1, which no count reaches) and recount."""

    # parts of the experiment's run, whose bar says "exact scoring": silent themselves
    score = score_policy(model, policy, horizon, discount=gamma, ground_truth=truth, progress=False)
    cap = max(1, min(int(max_count), horizon + 1))
    while True:
        life = grid_lifetime_stats(model, policy, horizon, max_count=cap, progress=False)
        if (life.eaten_a.median is not None and life.eaten_b.median is not None) or cap > horizon:
            break
        cap = min(2 * cap, horizon + 1)
    return ExactStats(
        score.median_lifetime, score.mean_lifetime, score.log_survival, life.alive_probability,
        score.expected_log_reward, score.discounted_value,
        life.battery_at_death_mean, life.battery_at_death_std,
        life.eaten_a.median, life.eaten_b.median, life.eaten_a.expected, life.eaten_b.expected,
        score.regret.log_survival, score.regret.expected_log_reward, cap)


def _optimum(truth) -> Optimum:
    dp, vi, dvi = truth.survival_dp, truth.value_iteration, truth.discounted_value_iteration
    return Optimum(truth.max_log_survival, dp.median_lifetime, dp.mean_lifetime,
                   truth.max_expected_log_reward, vi.log_survival, vi.median_lifetime,
                   truth.max_discounted_value, dvi.log_survival, dvi.median_lifetime)


def _count_cap(episodes: list[Episode], horizon: int) -> int:
    """A first cap for the exact counters from the test episodes: 1.25 times the larger simulated
    median of the counts taken pro rata over min(L, T) steps, plus 4. An estimate only (the
    exact pass doubles the cap until both medians fall below it); the cost of the exact pass
    is linear in the cap."""
    scale = np.array([min(1.0, horizon / e.lifetime) if e.lifetime else 1.0 for e in episodes])
    a = np.array([e.eaten_a for e in episodes]) * scale
    b = np.array([e.eaten_b for e in episodes]) * scale
    return int(1.25 * max(_lower_median(a), _lower_median(b))) + 4


def run_experiment(model: SurvivalModel, episodes: int, seed: int, *, eval_every: int = 1000,
                   eval_episodes: int = 1000, config: SarsaConfig = _DEFAULT_CONFIG,
                   exact_horizon: int = DEFAULT_EXACT_HORIZON, exact_every: int = 1,
                   keep_q_tables: bool = False, max_count: int | None = None,
                   progress: bool | None = None, on_checkpoint=None) -> ExperimentResult:
    """The paper's experiment: train Sarsa(λ), and every ``eval_every`` episodes freeze the
    agent, test it on ``eval_episodes`` episodes without learning and score it exactly.

    Parameters
    ----------
    model : SurvivalModel
        A grid model (``state_labels`` with fields ``E`` and ``c``, as ``paper_grid`` builds).
    episodes : int
        Training episodes; each starts from ``model.initial`` (the spec's start).
    seed : int
        Seeds everything: ``SeedSequence(seed).spawn(3)`` gives the training stream, the test
        streams (one child per checkpoint) and the random agent's test stream.
    eval_every, eval_episodes : int
        Checkpoints at 0, ``eval_every``, 2·``eval_every``, … and at ``episodes``.
    config : SarsaConfig
        The learner (the paper's values by default); the frozen agent keeps ``config.epsilon``.
    exact_horizon : int
        T of the exact scoring: ``scoring.score_policy`` and ``scoring.grid_lifetime_stats``
        of ``q_table_policy(model, Q, ε)``, and ``scoring.ground_truth`` for the optima.
    exact_every : int
        Score every ``exact_every``-th checkpoint (the first and the last always).
    keep_q_tables : bool
        Keep a copy of Q in every :class:`Checkpoint`.
    max_count : int, optional
        The first cap of ``scoring.grid_lifetime_stats``'s eaten counters (its cost is linear
        in the cap); None: estimated from the test episodes. Either way the cap is doubled
        until the exact medians of the counts fall below it.
    progress : bool, optional
        None (default): a tqdm bar over the training episodes when stderr is a terminal, else
        a line on stderr every 10 s naming the phase (ground truth, training, testing, exact
        scoring) and the episodes done; False: silent.
    on_checkpoint : callable, optional
        Called with each :class:`Checkpoint` as soon as it is complete (``bench sarsa`` writes
        its CSV row there, so an interrupted run keeps what it did).

    Returns
    -------
    ExperimentResult

    Notes
    -----
    The test episodes run until death (or ``config.max_episode_steps``), as the paper's; the
    exact values are over the horizon T (:class:`ExactStats`), so the two agree where
    S(T) is small and the exact lifetime statistics are those of min(L, T) otherwise.
    The random agent is tested as the frozen agent with ε = 1 and scored as
    ``uniform_policy(model)`` (the same policy). Cost on the default paper grid (2 cores, T = 200):
    the ground truth about 1.5–3 minutes, one exact checkpoint from about 20 s (an agent that
    eats nothing) to 2 minutes (a cap of 20–40 on the counters), a simulated checkpoint of
    1000 test episodes well under a second to a few seconds; training runs at about 80,000
    steps per second (``benchmarks/bench_sarsa.py``).
    """
    from survival_em.core.policy import uniform_policy

    episodes = _positive_int("episodes", episodes)
    eval_every = _positive_int("eval_every", eval_every)
    eval_episodes = _positive_int("eval_episodes", eval_episodes)
    exact_horizon = _positive_int("exact_horizon", exact_horizon)
    exact_every = _positive_int("exact_every", exact_every)
    config = _check_config(config)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise PolicyError(f"`seed` is {seed!r}: expected an integer >= 0")
    labels = model.state_labels
    if labels is None or not {"E", "c"} <= set(labels.dtype.names or ()):
        raise PolicyError("`model` has no `state_labels` with fields E and c: the experiment needs "
                          "a grid model (paper_grid)")
    timings = {"ground_truth": 0.0, "train": 0.0, "test": 0.0, "exact": 0.0}
    train_seq, test_seq, random_seq = np.random.SeedSequence(int(seed)).spawn(3)
    stops = list(range(0, episodes + 1, eval_every))
    if stops[-1] != episodes:
        stops.append(episodes)
    test_rngs = [np.random.default_rng(s) for s in test_seq.spawn(len(stops))]

    bar = progress_reporter(episodes, "Sarsa(λ)", "ep", progress)
    try:
        bar.set_description("Sarsa(λ): ground truth")
        t0 = time.perf_counter()
        truth = ground_truth(model, exact_horizon, config.gamma, progress=False)  # our bar's stage
        optimum = _optimum(truth)
        timings["ground_truth"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        zeros = np.zeros((model.n_observations, model.n_actions))
        random_eps = _test_agent(model, zeros, config._replace(epsilon=1.0), eval_episodes,
                                 np.random.default_rng(random_seq))
        timings["test"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        cap = _count_cap(random_eps, exact_horizon) if max_count is None else max_count
        random_exact = _exact_stats(model, uniform_policy(model), exact_horizon, config.gamma, truth, cap)
        timings["exact"] += time.perf_counter() - t0

        state = init_state(model)
        rng = np.random.default_rng(train_seq)
        lifetimes = np.zeros(episodes, dtype=np.int64)
        checkpoints, steps, done = [], 0, 0
        for k, stop in enumerate(stops):
            bar.set_description("Sarsa(λ): training")
            t0 = time.perf_counter()
            for i in range(done, stop):
                ep = train_episode(model, state, config, rng)
                lifetimes[i] = ep.lifetime
                steps += ep.lifetime + ep.died
                bar.update(1)
            done = stop
            timings["train"] += time.perf_counter() - t0
            frozen = state.q_table.copy()
            bar.set_description(f"Sarsa(λ): testing at {stop} episodes")
            t0 = time.perf_counter()
            test_eps = _test_agent(model, frozen, config, eval_episodes, test_rngs[k])
            timings["test"] += time.perf_counter() - t0
            exact = None
            if k % exact_every == 0 or k == len(stops) - 1:
                bar.set_description(f"Sarsa(λ): exact scoring at {stop} episodes")
                t0 = time.perf_counter()
                policy = q_table_policy(model, frozen, config.epsilon)
                cap = _count_cap(test_eps, exact_horizon) if max_count is None else max_count
                exact = _exact_stats(model, policy, exact_horizon, config.gamma, truth, cap)
                timings["exact"] += time.perf_counter() - t0
            visited = int(np.count_nonzero(state.visits.sum(axis=1)))
            sim_stats = simulated_stats(test_eps)
            checkpoints.append(Checkpoint(stop, steps, visited, sim_stats, exact,
                                          frozen if keep_q_tables else None))
            if on_checkpoint is not None:
                on_checkpoint(checkpoints[-1])
            bar.set_postfix(median=sim_stats.median_lifetime, refresh=False)
    finally:
        bar.close()
    return ExperimentResult(tuple(checkpoints), Baseline(simulated_stats(random_eps), random_exact),
                            optimum, state,
                            lifetimes, config, int(seed), exact_horizon, eval_every, eval_episodes,
                            exact_every, timings)
