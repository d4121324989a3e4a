"""The paper grid's lifetime statistics of a policy, exactly, from the absorbing chain.

:func:`grid_lifetime_stats` gives the quantities the paper plots: the battery at death and
the numbers of A and B eaten (expectations, distributions and medians, the latter by a
bounded counter carried in the state).

Conventions (``docs/paper-grid.md``; as in :mod:`survival_em.mdp.inference`)
---------------------------------------------------------------------------
The draw A_{t+1} depends on s_t (and a_t), t = 0 .. T−1.  The lifetime L is the
number of draws passed before the first failure, P(L ≥ t) = S(t); the median
lifetime is the smallest m with S(m+1) ≤ 1/2.  In a step from s_t the draw
A_{t+1} comes first; if it fails the agent dies in s_t and the step's
transition (and what it would eat) does not happen.  So s_t for t ≤ L are the
states visited alive, the battery at death is E(s_L), and "A eaten at step t"
means the agent passed draw t+1 and s_{t+1} has c = 2.  Over a horizon T the
counts are truncated: N_A = #{t = 1 .. min(L, T) : c(s_t) = 2}, and likewise
N_B with c = 3.

Writing α_t(s) = P(s_t = s, A₁ = … = A_t = 1) = S(t) f_t(s) (f_t the filter of
:func:`~survival_em.mdp.inference.forward_messages`), q_t(s) = Σ_a π_t(a|s) p(s,a)
and δ_t(s) = Σ_a π_t(a|s) (1 − p(s,a)):

    P(L = t, s_L = s) = α_t(s) δ_t(s),   t = 0 .. T−1,
    α_{t+1}(s') = Σ_{s,a} α_t(s) π_t(a|s) p(s,a) P(s'|s,a),
    S(t+1) = Σ_s α_t(s) q_t(s),   Σ_{t<T} Σ_s α_t(s) δ_t(s) + S(T) = 1.

The derivations are in the docstrings below (not under ``proofs/``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_horizon
from survival_em.core.errors import HorizonError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    as_policy,
    check_policy_horizon,
    state_policy_at,
)
from survival_em.core.progress import progress as progress_reporter
from survival_em.worlds.grid import GridLayout

__all__ = [
    "DEFAULT_MAX_COUNT",
    "CountDistribution",
    "GridLifetimeStats",
    "grid_lifetime_stats",
]

#: Default cap of the eaten-object counters of :func:`grid_lifetime_stats`.
DEFAULT_MAX_COUNT = 50

class CountDistribution(NamedTuple):
    """The number N of one object eaten over a lifetime truncated at T.

    N = #{t = 1 .. min(L, T) : c(s_t) = k} (k = 2 for A, 3 for B).

    pmf: P(N = n) for n = 0 .. max_count − 1, and pmf[max_count] = P(N ≥ max_count).
    expected: E[N] = Σ_{t=1}^{T} Σ_s α_t(s) 1[c(s) = k], exact whatever the cap.
    median: the smallest m with P(N ≤ m) ≥ 1/2; None when that m ≥ max_count (the median
        falls in the top bin: raise ``max_count``).
    mass_at_cap: P(N ≥ max_count) = pmf[max_count], the mass the cap lumps together.
    """

    pmf: np.ndarray
    expected: float
    median: int | None
    mass_at_cap: float


class GridLifetimeStats(NamedTuple):
    """The paper grid's lifetime statistics of a policy, exact (:func:`grid_lifetime_stats`).

    horizon, max_count: T and the counters' cap.
    alive_probability: P(L ≥ T) = S(T).
    death_probability: P(L < T) = Σ_{t<T} Σ_s α_t(s) δ_t(s) (= 1 − S(T) up to rounding).
    battery_at_death: P(E(s_L) = e | L < T), e = 0 .. E_max (zeros when P(L < T) = 0).
    battery_at_death_mean, battery_at_death_std: its mean and standard deviation
        (nan when P(L < T) = 0).
    eaten_a, eaten_b: the numbers of A and of B eaten (:class:`CountDistribution`).
    """

    horizon: int
    max_count: int
    alive_probability: float
    death_probability: float
    battery_at_death: np.ndarray
    battery_at_death_mean: float
    battery_at_death_std: float
    eaten_a: CountDistribution
    eaten_b: CountDistribution


class _PushStructure(NamedTuple):
    """The sparsity of Mᵀ, M[s, s'] = Σ_a w(s,a) P(s'|s,a), in the permuted state order.

    nnz_row: the transition-matrix row ``s·A + a`` of each of its non-zeros.
    slot: the entry of Mᵀ each non-zero of the transition matrix adds to.
    indices, indptr: CSR structure of Mᵀ (S, S): row s', columns s.
    """

    nnz_row: np.ndarray
    slot: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray


def _push_structure(model: SurvivalModel, inverse: np.ndarray) -> _PushStructure:
    tm = model.transition_matrix
    n_s = model.n_states
    nnz_row = np.repeat(np.arange(tm.shape[0], dtype=np.int64), np.diff(tm.indptr))
    key = inverse[tm.indices].astype(np.int64) * n_s + inverse[nnz_row // model.n_actions]
    unique, slot = np.unique(key, return_inverse=True)
    dst, src = np.divmod(unique, n_s)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=n_s))])
    dtype = np.int32 if unique.size < np.iinfo(np.int32).max else np.int64
    return _PushStructure(nnz_row, slot.reshape(-1), src.astype(dtype), indptr.astype(dtype))


def _push_matrix(model: SurvivalModel, structure: _PushStructure, weights: np.ndarray
                 ) -> sp.csr_array:
    """Mᵀ with M[s, s'] = Σ_a w(s,a) P(s'|s,a), w = π·p, in the permuted order."""
    tm = model.transition_matrix
    values = np.bincount(structure.slot, weights=tm.data * weights.reshape(-1)[structure.nnz_row],
                         minlength=structure.indices.size)
    n_s = model.n_states
    return sp.csr_array((values, structure.indices, structure.indptr), shape=(n_s, n_s))


def _shift_counter(block: np.ndarray) -> None:
    """In place: the counter column n → n + 1, the top column keeping n ≥ max_count."""
    k = block.shape[1]
    if k == 1:
        return
    block[:, k - 1] += block[:, k - 2]
    block[:, 1:k - 1] = block[:, 0:k - 2]  # numpy copies overlapping slices correctly
    block[:, 0] = 0.0


def _median(pmf: np.ndarray) -> int | None:
    below = np.flatnonzero(np.cumsum(pmf[:-1]) >= 0.5)
    return int(below[0]) if below.size else None


def _count_distribution(pmf: np.ndarray, expected: float) -> CountDistribution:
    return CountDistribution(pmf, float(expected), _median(pmf), float(pmf[-1]))


def _lifetime_pass(model: SurvivalModel, pol, horizon: int, max_count: int, bar):
    """The scaled pass of :func:`grid_lifetime_stats` over t = 0 .. T, one ``bar`` step per t < T.

    Returns the last scaled columns x = β_T / S(T) (counters of A, of B, the filter), log S(T),
    the unscaled death masses per (permuted) state and per counter bin, E[N_A] and E[N_B] by
    object code {2, 3}, and E(s) in the permuted order.
    """
    labels = model.state_labels
    n_s, k = model.n_states, max_count + 1
    order = np.lexsort((labels["b"], labels["a"], labels["x"], labels["E"], labels["c"]))
    inverse = np.empty(n_s, dtype=np.int64)
    inverse[order] = np.arange(n_s)
    c_sorted = labels["c"][order]
    e_sorted = labels["E"][order]
    blocks = {c: slice(int(np.searchsorted(c_sorted, c)), int(np.searchsorted(c_sorted, c, "right")))
              for c in (2, 3)}
    structure = _push_structure(model, inverse)
    p_sa = np.broadcast_to(model.survival if model.survival.ndim == 2 else model.survival[:, None],
                           (n_s, model.n_actions))

    filt = 2 * k  # column of the filter f_t
    x = np.zeros((n_s, 2 * k + 1))
    x[:, 0] = x[:, k] = x[:, filt] = model.initial[order]
    log_s = 0.0
    death_state = np.zeros(n_s)
    death_counts = np.zeros(2 * k)
    expected = {2: 0.0, 3: 0.0}
    cached = None
    for t in range(horizon + 1):
        s_t = math.exp(log_s)
        if t >= 1:
            for c, blk in blocks.items():
                expected[c] += s_t * float(x[blk, filt].sum())
        if t == horizon:
            break
        if pol.time_varying or cached is None:
            probs = state_policy_at(model, pol, t)
            w = probs * p_sa
            cached = (_push_matrix(model, structure, w),
                      np.einsum("sa,sa->s", probs, p_sa)[order],
                      np.einsum("sa,sa->s", probs, 1.0 - p_sa)[order])
        push, q, delta = cached
        f = x[:, filt]
        dying = f * delta
        death_state += s_t * dying
        death_counts += s_t * (delta @ x[:, :2 * k])
        c_t = float(f @ q)
        y = push @ x
        _shift_counter(y[blocks[2], 0:k])
        _shift_counter(y[blocks[3], k:2 * k])
        y *= 1.0 / c_t
        x = y
        log_s += math.log(c_t)
        bar.update(1)
    return x, log_s, death_state, death_counts, expected, e_sorted


def grid_lifetime_stats(model: SurvivalModel, policy, horizon: int, *,
                        max_count: int = DEFAULT_MAX_COUNT,
                        progress: bool | None = None) -> GridLifetimeStats:
    """The battery at death and the numbers of A and B eaten, exactly, for the paper grid.

    From the absorbing chain, not by simulation.  With α_t = S(t) f_t, q_t and δ_t
    as in the module docstring, E(s) and c(s) read from ``model.state_labels``:

        P(E(s_L) = e, L < T) = Σ_{t=0}^{T−1} Σ_{s : E(s) = e} α_t(s) δ_t(s)
        E[N_A]               = Σ_{t=1}^{T} Σ_s α_t(s) 1[c(s) = 2]     (N_B: c(s) = 3)

    The distributions of N_A and N_B: carry a counter in the state.  With
    β_t(s, n) = P(s_t = s, A₁ = … = A_t = 1, N_t = n), N_t = #{1 ≤ u ≤ t : c(s_u) = 2},

        β₀(s, n) = P(s₀ = s) 1[n = 0],
        β_{t+1}(s', n') = Σ_n 1[n' = n + 1[c(s') = 2]] Σ_{s,a} β_t(s, n) π_t(a|s) p(s,a) P(s'|s,a),
        P(N_A = n) = Σ_{t<T} Σ_s β_t(s, n) δ_t(s) + Σ_s β_T(s, n),

    (death at draw t+1 with N_t eaten, or alive at T with N_T), the counter capped at
    ``max_count``: n' = min(max_count, ·), so the top bin is "≥ max_count" and every
    bin below it is exact.  The counters of A and of B and the filter are the
    2·(max_count + 1) + 1 columns of one dense (S, ·) array, pushed at once by one
    sparse (S, S) × dense product per step, the counters of successors with c = 2
    (resp. 3) then shifted by one.

    Exactness.  The pass runs on scaled probabilities, β_t / S(t) (so the columns
    stay O(1) however small S(t) becomes), dividing by c_t = S(t+1)/S(t) =
    Σ_s f_t(s) q_t(s) each step; the unscaled masses added to the results are
    S(t)·(·), with log S(t) = Σ_{u<t} log c_u.  Every term is a product or sum of
    non-negative numbers, so there is no cancellation: the relative error is a few
    ulp per step (~1e-13 after 500 steps), and a term is lost only where S(t)·(·)
    underflows below 1e-308, far under any reported digit.  Logs are not needed.

    Parameters
    ----------
    model : SurvivalModel
        Built by :func:`~survival_em.worlds.grid.paper_grid` (any parameters).
    policy : Policy or array
        Any policy of the package (observation policies act through P(o|s)).
    horizon : int
        T ≥ 1.
    max_count : int
        The counters' cap, ≥ 1 (default :data:`DEFAULT_MAX_COUNT` = 50).  On the grid an
        object is eaten at most every second step, so ``max_count > T // 2 + 1`` is never
        hit; a good agent eats A about every fifth step.
    progress : bool, optional
        None (default): a bar when stderr is a terminal, else a line on stderr every 10 s
        while the run lasts, ``grid_lifetime_stats: t/T steps (p %), s s``; False: silent.
        The result does not depend on it.

    Returns
    -------
    GridLifetimeStats

    Notes
    -----
    Cost.  The states are reordered (c, E, x, a, b) so that a state's predecessors lie in
    a few nearby blocks, which makes the product about 3 times faster on the grid.
    Set-up: a sort of the nnz(P) transition non-zeros and, per policy (per step for a
    time-varying one), one ``bincount`` into the nnz(P_π) entries of the pushed matrix.
    Per step: one sparse × dense product, nnz(P_π)·(2K + 1) multiply-adds with
    K = max_count + 1, and O(S·K) element-wise work.  Memory: two (S, 2K + 1) float64 arrays
    and the matrix.  The product is memory-bound; the cost is linear in T and in max_count
    (``benchmarks/bench_scoring.py`` times it on the paper grid).

    Raises
    ------
    ModelError
        ``model`` was not built by ``paper_grid``.
    HorizonError, PolicyError
        A bad horizon, ``max_count`` or policy.
    """
    layout = GridLayout.of(model)  # raises ModelError unless paper_grid built the model
    horizon = check_horizon(horizon)
    if isinstance(max_count, bool) or not isinstance(max_count, int | np.integer) or max_count < 1:
        raise HorizonError(f"`max_count` is {max_count!r}: expected an integer >= 1")
    pol = as_policy(model, policy)
    check_policy_horizon(pol, horizon)
    with progress_reporter(horizon, "grid_lifetime_stats", "steps", progress) as bar:
        x, log_s, death_state, death_counts, expected, e_sorted = _lifetime_pass(
            model, pol, horizon, int(max_count), bar)
    k = int(max_count) + 1
    s_T = math.exp(log_s)
    counts = death_counts + s_T * x[:, :2 * k].sum(axis=0)

    battery_mass = np.bincount(e_sorted, weights=death_state, minlength=layout.n_battery)
    p_death = float(death_state.sum())
    if p_death > 0:
        pmf = battery_mass / p_death
        levels = np.arange(pmf.size)
        mean = float(pmf @ levels)
        std = math.sqrt(float(pmf @ (levels - mean) ** 2))
    else:
        pmf, mean, std = np.zeros_like(battery_mass), math.nan, math.nan
    return GridLifetimeStats(
        horizon=horizon, max_count=int(max_count), alive_probability=s_T,
        death_probability=p_death, battery_at_death=pmf, battery_at_death_mean=mean,
        battery_at_death_std=std,
        eaten_a=_count_distribution(counts[:k], expected[2]),
        eaten_b=_count_distribution(counts[k:], expected[3]),
    )
