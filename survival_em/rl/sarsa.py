"""Tabular Sarsa(λ) over observations: the agent of the paper's experiment.

The paper's agent sees the observation ``o = (x, a, b, c, Ê)``, not the state,
receives ``rₜ = log P(A_{t+1} = 1 | sₜ)`` on every step and learns with
Sarsa(λ), α = 0.1, γ = 0.95, λ = 0.1, ε-greedy with ε = 0.01; an episode ends
when a survival draw fails. Backward view, per step t (Sutton & Barto 2018, §12.7):

    δₜ = rₜ + γ Q(o_{t+1}, a_{t+1}) − Q(oₜ, aₜ)      (alive: A_{t+1} = 1)
    δₜ = rₜ − Q(oₜ, aₜ)                               (death: A_{t+1} = 0, no bootstrap)
    e(oₜ, aₜ) ← 1 (replacing)  or  e(oₜ, aₜ) + 1 (accumulating)
    Q ← Q + α δₜ e,   e ← γλ e

Choices the paper leaves open, fixed here:

* **Replacing traces** by default (``e(oₜ, aₜ) ← 1``, the other actions' traces
  kept): an agent that walks into a wall repeats the same (o, a) for several
  steps, and replacing traces keep every trace in [0, 1] (Singh & Sutton 1996).
  With γλ = 0.095 the two variants differ by at most a factor 1/(1 − γλ) ≈ 1.105
  on a trace; ``trace="accumulating"`` is available.
* **Greedy ties go to the lowest action index** (``argmax`` order UP, DOWN,
  RIGHT, LEFT, EAT), during training and in the frozen policy alike, so the
  behaviour policy of the learner is exactly the policy that
  ``scoring.q_table_policy`` scores. ε-exploration draws uniformly from all A
  actions, so π(greedy | o) = 1 − ε + ε/A.
* **Q starts at 0.** Every reward is ≤ 0, so 0 is optimistic: untried actions
  win the argmax, which explores systematically.
* **Sparse traces**: every trace decays by the same γλ, so the traces are a
  window of the pairs set in the last K steps, the one set i steps ago holding
  (γλ)ⁱ; K counts the powers (γλ)ⁱ ≥ ``trace_threshold`` (1e-12), so a trace is
  dropped once below 1e-12: K = 12 with the defaults ((0.095)¹² ≈ 5.4e-13).
* **Truncation**: an episode that reaches ``max_episode_steps`` (10,000, the
  ``TimeLimit`` of the registered environments) survival draws stops with a
  bootstrapped update (it is cut, not ended).

Sampling reads the model's own arrays only (``transition_matrix`` and its row
CDFs, ``survival``, ``observations``, ``initial``) with the inverse-CDF rule of
:mod:`survival_em.rl.simulate`; with ``sampler="simulate"`` the same loop calls
``simulate.sample_*`` one draw at a time and gives the identical episode for
the same seed (tested), 3× slower per step on long episodes and up to 20× on short ones
(``simulate.sample_initial`` is O(S) per call); driving a
:class:`~survival_em.rl.env.SurvivalEnv` (``sampler=env``) is about 3× slower
(``benchmarks/bench_sarsa.py``).
"""

from __future__ import annotations

import weakref
from bisect import bisect_right
from numbers import Real
from typing import Literal, NamedTuple

import numpy as np

from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.rl import simulate as sim
from survival_em.rl.draws import draw_row

__all__ = [
    "SarsaConfig",
    "SarsaState",
    "Episode",
    "init_state",
    "train_episode",
    "run_episode_frozen",
    "simulated_stats",
    "SimulatedStats",
    "DEFAULT_EXACT_HORIZON",
]


#: The horizon T of the exact scoring. Its cost on the paper grid is linear in T (and in the
#: counters' cap of ``scoring.grid_lifetime_stats``); the survival-DP optimum's median
#: lifetime (about 350 steps) lies beyond T = 200, so its line is drawn at T as "> T".
DEFAULT_EXACT_HORIZON = 200

Trace = Literal["replacing", "accumulating"]
Sampler = Literal["arrays", "simulate"]  # or a SurvivalEnv of the model


class SarsaConfig(NamedTuple):
    """Hyper-parameters of tabular Sarsa(λ); the defaults are the paper's.

    alpha: step size α.
    gamma: discount γ.
    lambda_: trace decay λ.
    epsilon: ε of the ε-greedy behaviour (uniform over all actions with probability ε).
    trace: ``"replacing"`` (e ← 1, default) or ``"accumulating"`` (e ← e + 1).
    max_episode_steps: cap on the survival draws of one episode (truncation, not death).
    trace_threshold: traces below this are dropped.
    """

    alpha: float = 0.1
    gamma: float = 0.95
    lambda_: float = 0.1
    epsilon: float = 0.01
    trace: Trace = "replacing"
    max_episode_steps: int = 10_000
    trace_threshold: float = 1e-12


class SarsaState(NamedTuple):
    """The learner's tables, updated in place by :func:`train_episode`.

    q_table: Q(o, a), float64 ``(O, A)``, C-contiguous.
    visits: number of updates whose trace was set at (o, a), int64 ``(O, A)``.
    """

    q_table: np.ndarray
    visits: np.ndarray


class Episode(NamedTuple):
    """One episode.

    lifetime: L, the survival draws passed (A₁ = … = A_L = 1), at most ``max_episode_steps``.
    died: whether A_{L+1} = 0 was drawn (False: truncated at the cap).
    total_reward: Σₜ log p(sₜ, aₜ) over every step taken, the fatal one included.
    final_state: s_L, whose survival draw failed (or the last state at truncation).
    battery_at_death: E(s_L) when the model's ``state_labels`` have a field ``E``, else None.
    eaten_a, eaten_b: the number of s₁ … s_L with c = 2 (A eaten) and c = 3 (B eaten), when
        ``state_labels`` have a field ``c``, else None.
    """

    lifetime: int
    died: bool
    total_reward: float
    final_state: int
    battery_at_death: int | None
    eaten_a: int | None
    eaten_b: int | None


def _check_config(config: SarsaConfig) -> SarsaConfig:
    if not isinstance(config, SarsaConfig):
        raise PolicyError(f"`config` is {type(config).__name__}: expected a SarsaConfig")
    for name, low, high in (("alpha", 0.0, 1.0), ("gamma", 0.0, 1.0), ("lambda_", 0.0, 1.0),
                            ("epsilon", 0.0, 1.0)):
        v = getattr(config, name)
        if isinstance(v, bool) or not (isinstance(v, Real) and low <= v <= high):
            raise PolicyError(f"`config.{name}` is {v!r}: expected a number in [{low}, {high}]")
    if config.trace not in ("replacing", "accumulating"):
        raise PolicyError(f"`config.trace` is {config.trace!r}: expected 'replacing' or 'accumulating'")
    m = config.max_episode_steps
    if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
        raise PolicyError(f"`config.max_episode_steps` is {m!r}: expected an integer >= 1")
    if not config.trace_threshold > 0:
        raise PolicyError(f"`config.trace_threshold` is {config.trace_threshold!r}: expected > 0")
    return config


def init_state(model: SurvivalModel) -> SarsaState:
    """Q = 0 and no visits, shape ``(O, A)``."""
    shape = (model.n_observations, model.n_actions)
    return SarsaState(np.zeros(shape), np.zeros(shape, dtype=np.int64))


def _check_state(model: SurvivalModel, state: SarsaState) -> None:
    shape = (model.n_observations, model.n_actions)
    q = state.q_table
    if q.shape != shape or q.dtype != np.float64 or not q.flags.c_contiguous or not q.flags.writeable:
        raise PolicyError(f"`state.q_table` is {q.dtype} {q.shape}: expected a writeable "
                          f"C-contiguous float64 {shape}")
    v = state.visits
    if v.shape != shape or v.dtype != np.int64 or not v.flags.c_contiguous:
        raise PolicyError(f"`state.visits` is {v.dtype} {v.shape}: expected C-contiguous int64 {shape}")


# -- the model's arrays as memoryviews (pure-Python indexing is ~2× faster than numpy's) ---------
class _Arrays(NamedTuple):
    n_actions: int
    survival: memoryview            # p(s) or p(s·A + a), flat
    survival_by_action: bool
    reward: memoryview              # log p(s, a), flat (s·A + a)
    t_indptr: memoryview
    t_indices: memoryview
    t_cum: memoryview               # per-row running sums (simulate's inverse-CDF table)
    o_indptr: memoryview | None     # None: fully observed (o = s)
    o_indices: memoryview | None
    o_cum: memoryview | None
    init_support: memoryview        # states with P(s₀) > 0
    init_cdf: memoryview            # cumsum / total over the support, as numpy's Generator.choice
    battery: memoryview | None      # E(s) from state_labels
    c: memoryview | None            # c(s) from state_labels


_ARRAYS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _mv(x: np.ndarray) -> memoryview:
    return memoryview(np.ascontiguousarray(x).ravel())


def _arrays(model: SurvivalModel) -> _Arrays:
    got = _ARRAYS.get(model)
    if got is not None:
        return got
    tm = model.transition_matrix
    obs = model.observations
    support = np.flatnonzero(model.initial > 0)
    cdf = np.cumsum(model.initial)
    cdf /= cdf[-1]
    labels = model.state_labels
    fields = labels.dtype.names or () if labels is not None else ()
    out = _Arrays(
        model.n_actions, _mv(model.survival.ravel()), model.survival.ndim == 2,
        _mv(model.reward.ravel()),
        _mv(tm.indptr), _mv(tm.indices), _mv(model.transition_cdf),
        None if obs is None else _mv(obs.indptr), None if obs is None else _mv(obs.indices),
        None if obs is None else _mv(model.observation_cdf),
        _mv(support.astype(np.int64)), _mv(cdf[support]),
        _mv(labels["E"].astype(np.int64)) if "E" in fields else None,
        _mv(labels["c"].astype(np.int64)) if "c" in fields else None,
    )
    _ARRAYS[model] = out
    return out


class _Sim:
    """The same draws through :mod:`survival_em.rl.simulate`'s public functions, one at a time."""

    def __init__(self, model: SurvivalModel):
        self.model = model

    def initial(self, rng) -> int:
        return int(sim.sample_initial(self.model, 1, rng)[0])

    def observation(self, s: int, rng) -> int:
        return int(sim.sample_observations(self.model, np.array([s]), rng)[0])

    def survives(self, s: int, a: int, rng) -> bool:
        return bool(sim.sample_survives(self.model, np.array([s]), np.array([a]), rng)[0])

    def next(self, s: int, a: int, rng) -> int:
        return int(sim.sample_next(self.model, np.array([s]), np.array([a]), rng)[0])


class _Env:
    """The draws through a :class:`~survival_em.rl.env.SurvivalEnv` (its own ``np_random``):
    ``initial`` is ``reset()``, ``survives`` is ``step(a)``, whose next state and observation
    ``next`` and ``observation`` then return."""

    def __init__(self, env):
        self.env = env.unwrapped
        self.s = self.o = -1

    def initial(self, rng) -> int:
        self.o, info = self.env.reset()
        self.s = int(info["state"])
        return self.s

    def observation(self, s: int, rng) -> int:
        return self.o

    def survives(self, s: int, a: int, rng) -> bool:
        self.o, _, terminated, _, info = self.env.step(a)
        self.s = int(info["state"])
        return not terminated

    def next(self, s: int, a: int, rng) -> int:
        return self.s


def _sampler(model, sampler):
    if sampler == "simulate":
        return _Sim(model)
    env = getattr(sampler, "unwrapped", None)
    if getattr(env, "model", None) is not model or getattr(env, "observation_mode", None) != "index":
        raise PolicyError("`sampler` is an environment that is not a SurvivalEnv of `model` with "
                          "observation='index'")
    return _Env(sampler)


def _select(q, o: int, n_actions: int, epsilon: float, rng) -> int:
    """ε-greedy: with probability ε uniform over all actions, else argmax, ties to the lowest."""
    if epsilon > 0.0 and rng.random() < epsilon:
        return int(rng.integers(n_actions))
    base = o * n_actions
    best, a = q[base], 0
    for j in range(1, n_actions):
        v = q[base + j]
        if v > best:
            best, a = v, j
    return a


def _trace_weights(config: SarsaConfig) -> list[float]:
    """``[1, γλ, (γλ)², …]`` (by repeated multiplication) while ≥ ``trace_threshold``: the
    trace of a pair last set i steps ago is ``weights[i]`` (replacing traces)."""
    decay, weights = config.gamma * config.lambda_, [1.0]
    while len(weights) <= config.max_episode_steps:
        nxt = weights[-1] * decay
        if nxt < config.trace_threshold:
            break
        weights.append(nxt)
    return weights


def _trace_update(q, window: list, key: int, step: float, weights: list, replacing: bool) -> None:
    """Set the trace of ``key`` and apply ``Q ← Q + α δ e`` with ``step = α δ``.

    ``window[i]`` is the pair whose trace was set i steps ago (−1 for none), so its trace is
    ``weights[i]``, summed over repeats (accumulating); replacing traces blank the older
    occurrence, so e(key) = 1 exactly. Entries older than the window have traces below the
    threshold and are dropped.
    """
    if replacing and key in window:
        window[window.index(key)] = -1
    window.insert(0, key)
    if len(window) > len(weights):
        window.pop()
    for k, w in zip(window, weights, strict=False):
        if k >= 0:
            q[k] += step * w


def _episode(model, q_table, visits, config, rng, sampler) -> Episode:
    """One episode; learns (writes ``q_table`` and ``visits``) unless ``visits`` is None."""
    config = _check_config(config)
    if isinstance(sampler, str) and sampler not in ("arrays", "simulate"):
        raise PolicyError(f"`sampler` is {sampler!r}: expected 'arrays', 'simulate' or a SurvivalEnv")
    if not isinstance(rng, np.random.Generator):
        raise PolicyError(f"`rng` is {type(rng).__name__}: expected a numpy.random.Generator")
    ar = _arrays(model)
    q = memoryview(q_table.reshape(-1))
    visits = None if visits is None else memoryview(visits.reshape(-1))
    if sampler == "arrays":
        return _episode_arrays(ar, q, visits, config, rng)
    return _episode_generic(ar, _sampler(model, sampler), q, visits, config, rng)


def _episode_generic(ar: _Arrays, draw, q, visits, config, rng) -> Episode:
    """The episode loop over a sampler object (``_Sim``, ``_Env``); the reference for
    :func:`_episode_arrays`, which is the same loop with the draws inlined."""
    n_a, eps, gamma, alpha = ar.n_actions, float(config.epsilon), float(config.gamma), config.alpha
    learn, weights, replacing = visits is not None, _trace_weights(config), config.trace == "replacing"
    reward, battery, cs = ar.reward, ar.battery, ar.c
    window: list = []
    eaten = [0, 0, 0, 0]
    s = draw.initial(rng)
    o = draw.observation(s, rng)
    a = _select(q, o, n_a, eps, rng)
    total, t, died = 0.0, 0, False
    while True:
        r = reward[s * n_a + a]
        total += r
        key = o * n_a + a
        if not draw.survives(s, a, rng):
            died = True
            if learn:
                visits[key] += 1
                _trace_update(q, window, key, alpha * (r - q[key]), weights, replacing)
            break
        t += 1
        s1 = draw.next(s, a, rng)
        o1 = draw.observation(s1, rng)
        a1 = _select(q, o1, n_a, eps, rng)
        if cs is not None:
            eaten[cs[s1]] += 1
        if learn:
            visits[key] += 1
            _trace_update(q, window, key, alpha * (r + gamma * q[o1 * n_a + a1] - q[key]), weights,
                          replacing)
        s, o, a = s1, o1, a1
        if t >= config.max_episode_steps:
            break
    return Episode(t, died, total, s, None if battery is None else battery[s],
                   None if cs is None else eaten[2], None if cs is None else eaten[3])


def _episode_arrays(ar: _Arrays, q, visits, config, rng) -> Episode:
    """:func:`_episode_generic` with the draws of :class:`_Sim` inlined on memoryviews of the
    same arrays (the same uniforms, in the same order, mapped by the same rules: the same
    episode for the same ``rng``). s₀ follows ``Generator.choice(S, p=initial)``: the first
    support state whose normalised running sum exceeds the uniform."""
    n_a, eps, gamma, alpha = ar.n_actions, float(config.epsilon), float(config.gamma), config.alpha
    learn, weights, replacing = visits is not None, _trace_weights(config), config.trace == "replacing"
    max_steps = config.max_episode_steps
    reward, battery, cs = ar.reward, ar.battery, ar.c
    surv, by_action = ar.survival, ar.survival_by_action
    t_indptr, t_indices, t_cum = ar.t_indptr, ar.t_indices, ar.t_cum
    observed = ar.o_indptr is not None
    o_indptr, o_indices, o_cum = ar.o_indptr, ar.o_indices, ar.o_cum
    rand = rng.random
    window: list = []
    eaten = [0, 0, 0, 0]
    s = ar.init_support[bisect_right(ar.init_cdf, rand())]
    o = draw_row(o_indptr, o_indices, o_cum, s, rand()) if observed else s
    a = _select(q, o, n_a, eps, rng)
    total, t, died = 0.0, 0, False
    while True:
        sa = s * n_a + a
        r = reward[sa]
        total += r
        key = o * n_a + a
        if rand() >= surv[sa if by_action else s]:
            died = True
            if learn:
                visits[key] += 1
                _trace_update(q, window, key, alpha * (r - q[key]), weights, replacing)
            break
        t += 1
        s1 = draw_row(t_indptr, t_indices, t_cum, sa, rand())
        o1 = draw_row(o_indptr, o_indices, o_cum, s1, rand()) if observed else s1
        a1 = _select(q, o1, n_a, eps, rng)
        if cs is not None:
            eaten[cs[s1]] += 1
        if learn:
            visits[key] += 1
            _trace_update(q, window, key, alpha * (r + gamma * q[o1 * n_a + a1] - q[key]), weights,
                          replacing)
        s, o, a = s1, o1, a1
        if t >= max_steps:
            break
    return Episode(t, died, total, s, None if battery is None else battery[s],
                   None if cs is None else eaten[2], None if cs is None else eaten[3])


def train_episode(model: SurvivalModel, state: SarsaState, config: SarsaConfig,
                  rng: np.random.Generator, *, sampler: Sampler = "arrays") -> Episode:
    """Run one learning episode of Sarsa(λ), updating ``state`` in place.

    Parameters
    ----------
    model : SurvivalModel
        The world; the agent acts on observations (states when fully observed).
    state : SarsaState
        Q-table and visit counts, ``(O, A)``; written in place.
    config : SarsaConfig
        Hyper-parameters (the module docstring fixes the choices the paper leaves open).
    rng : numpy.random.Generator
        Every draw of the episode: s₀, each oₜ, the ε-greedy choices, A_{t+1}, s_{t+1}.
    sampler : {"arrays", "simulate"} or SurvivalEnv
        ``"arrays"`` (default, the fastest) reads the model's arrays directly; ``"simulate"``
        calls :mod:`survival_em.rl.simulate` per draw; both give the identical episode. A
        :class:`~survival_em.rl.env.SurvivalEnv` of ``model`` (``observation="index"``; a
        wrapper is unwrapped, so ``config.max_episode_steps`` is the only cap) is stepped
        instead, with its own ``np_random`` (seed it with ``env.reset(seed=...)``);
        ``rng`` then only draws the ε-exploration.

    Returns
    -------
    Episode

    Notes
    -----
    Per step: reward rₜ = log p(sₜ, aₜ) = ``model.reward[sₜ, aₜ]``; A_{t+1} ~ Bernoulli(p);
    on death δₜ = rₜ − Q(oₜ, aₜ), else s_{t+1}, o_{t+1}, a_{t+1} are drawn and
    δₜ = rₜ + γ Q(o_{t+1}, a_{t+1}) − Q(oₜ, aₜ); then :func:`sarsa_update`.
    """
    _check_state(model, state)
    return _episode(model, state.q_table, state.visits, config, rng, sampler)


def run_episode_frozen(model: SurvivalModel, q_table: np.ndarray, config: SarsaConfig,
                       rng: np.random.Generator, *, sampler: Sampler = "arrays") -> Episode:
    """One episode of the ε-greedy policy of ``q_table`` (ε = ``config.epsilon``), no learning.

    The policy is ``scoring.q_table_policy(model, q_table, config.epsilon)``: greedy with ties
    to the lowest index, uniform with probability ε; ``epsilon = 1`` is the uniform random agent.
    ``q_table`` is only read.
    """
    q = np.ascontiguousarray(q_table, dtype=np.float64)
    shape = (model.n_observations, model.n_actions)
    if q.shape != shape:
        raise PolicyError(f"`q_table` has shape {q.shape}: expected {shape}")
    return _episode(model, q, None, config, rng, sampler)


# -- the paper's experiment ----------------------------------------------------------------------
class SimulatedStats(NamedTuple):
    """Monte Carlo statistics of a frozen agent over ``n_episodes`` test episodes.

    median_lifetime: the lower median of L, min{m : F̂(m) ≥ 1/2} (the exact definition,
        smallest m with S(m+1) ≤ 1/2, on the empirical distribution).
    mean_lifetime: the mean of L (truncated episodes count their capped L).
    battery_mean, battery_std: mean and standard deviation (ddof 0) of E at death, over the
        episodes that died (NaN when none did).
    median_a, median_b: lower medians of the numbers of A and B eaten per episode.
    mean_a, mean_b: their means.
    n_episodes: the number of test episodes.
    n_truncated: how many reached ``max_episode_steps`` alive.
    """

    median_lifetime: float
    mean_lifetime: float
    battery_mean: float
    battery_std: float
    median_a: float
    median_b: float
    mean_a: float
    mean_b: float
    n_episodes: int
    n_truncated: int


def _lower_median(x) -> float:
    return float(np.quantile(np.asarray(x, dtype=np.float64), 0.5, method="inverted_cdf"))


def simulated_stats(episodes: list[Episode]) -> SimulatedStats:
    """:class:`SimulatedStats` of a list of episodes of a grid model."""
    if not episodes:
        raise PolicyError("`episodes` is empty: need at least one episode")
    if episodes[0].battery_at_death is None or episodes[0].eaten_a is None:
        raise PolicyError("`episodes` carry no battery or eaten counts: the model's `state_labels` "
                          "need the fields E and c (as paper_grid builds)")
    life = np.array([e.lifetime for e in episodes], dtype=np.float64)
    died = np.array([e.died for e in episodes])
    battery = np.array([e.battery_at_death for e in episodes], dtype=np.float64)[died]
    n_a = np.array([e.eaten_a for e in episodes], dtype=np.float64)
    n_b = np.array([e.eaten_b for e in episodes], dtype=np.float64)
    nan = float("nan")
    return SimulatedStats(
        _lower_median(life), float(life.mean()),
        float(battery.mean()) if battery.size else nan, float(battery.std()) if battery.size else nan,
        _lower_median(n_a), _lower_median(n_b), float(n_a.mean()), float(n_b.mean()),
        len(episodes), int((~died).sum()))


