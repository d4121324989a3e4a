"""Monte Carlo sampling from a model's own arrays (never a second copy of the dynamics).

Every draw reads ``model.transition_matrix``, ``model.survival``,
``model.observations`` and ``model.initial`` directly, so a simulated episode
follows exactly the process whose exact values :mod:`survival_em.mdp.inference`
computes. All functions take an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import as_policy, check_horizon

__all__ = ["sample_initial", "sample_next", "sample_observations", "sample_survives",
           "simulate_lifetimes", "Lifetimes", "dkw_band"]


def _categorical_rows(row_cum, indptr, indices, rows, rng) -> np.ndarray:
    """One draw from each CSR row in ``rows`` by inverse CDF; ``row_cum`` holds each row's
    own running sum, and the uniform is scaled by the row's total (no renormalised copy)."""
    start, stop = indptr[rows], indptr[rows + 1]
    target = rng.random(len(rows)) * row_cum[stop - 1]
    if len(rows) == 1:  # one step of one episode (the Gymnasium environment)
        r0, r1 = int(start[0]), int(stop[0])
        k = min(r0 + int(np.searchsorted(row_cum[r0:r1], target[0], side="right")), r1 - 1)
        return indices[k : k + 1].astype(np.int64)
    # First k in [start, stop) with row_cum[k] > target: count the entries ≤ target.
    k = start.astype(np.int64).copy()
    width = int(np.max(stop - start)) if len(rows) else 0
    for j in range(width - 1):
        pos = np.minimum(start + j, stop - 1)
        k += (row_cum[pos] <= target) & (start + j < stop - 1)
    return indices[k].astype(np.int64)


def sample_initial(model: SurvivalModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` draws of s₀ ~ P(s₀)."""
    return rng.choice(model.n_states, size=n, p=model.initial)


def sample_next(model: SurvivalModel, states: np.ndarray, actions: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """s' ~ P(· | s, a) for each pair, from the rows ``s*A + a`` of the transition matrix."""
    tm = model.transition_matrix
    rows = np.asarray(states, dtype=np.int64) * model.n_actions + np.asarray(actions)
    return _categorical_rows(model._transition_cumsum, tm.indptr, tm.indices, rows, rng)


def sample_observations(model: SurvivalModel, states: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
    """o ~ P(o | s) (o = s for a fully observed model)."""
    if model.observations is None:
        return np.asarray(states, dtype=np.int64)
    obs = model.observations
    return _categorical_rows(model._observation_cumsum, obs.indptr, obs.indices,
                             np.asarray(states, dtype=np.int64), rng)


def sample_survives(model: SurvivalModel, states: np.ndarray, actions: np.ndarray,
                    rng: np.random.Generator) -> np.ndarray:
    """A_{t+1} ~ Bernoulli(p(s_t[, a_t])), as booleans."""
    p = model.survival
    prob = p[states, actions] if p.ndim == 2 else p[states]
    return rng.random(len(prob)) < prob


class Lifetimes(NamedTuple):
    """Simulated lifetimes, capped at the horizon.

    lifetimes: L per episode, the number of survival draws passed before the first
        failure, capped at T (episodes alive after T draws report T).
    survived: whether each episode passed all T draws.
    survival_curve: the empirical Ŝ(t) = mean(L ≥ t), t = 0 .. T.
    """

    lifetimes: np.ndarray
    survived: np.ndarray
    survival_curve: np.ndarray


def simulate_lifetimes(model: SurvivalModel, policy, horizon: int, n_episodes: int,
                       rng: np.random.Generator) -> Lifetimes:
    """Run ``n_episodes`` episodes of at most ``horizon`` steps under ``policy``.

    A step from sₜ: the action aₜ ~ πₜ(·|sₜ) (an observation policy acts through
    P(o|s), sampled), A_{t+1} ~ p(sₜ, aₜ), and if alive s_{t+1} ~ P(·|sₜ, aₜ).
    """
    pol = as_policy(model, policy)
    check_horizon(pol, horizon)
    states = sample_initial(model, n_episodes, rng)
    alive = np.ones(n_episodes, dtype=bool)
    lifetimes = np.zeros(n_episodes, dtype=np.int64)
    for t in range(horizon):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        s = states[idx]
        actions = _sample_actions(model, pol, t, s, rng)
        lives = sample_survives(model, s, actions, rng)
        lifetimes[idx[lives]] += 1
        alive[idx[~lives]] = False
        keep = idx[lives]
        states[keep] = sample_next(model, s[lives], actions[lives], rng)
    curve = np.array([(lifetimes >= t).mean() for t in range(horizon + 1)])
    return Lifetimes(lifetimes, alive, curve)


def _sample_actions(model, pol, t, states, rng) -> np.ndarray:
    if pol.over == "observation" and model.observations is not None:
        x = sample_observations(model, states, rng)
    else:
        x = states
    table = pol.table[t] if pol.time_varying else pol.table
    if pol.deterministic:
        return table[x].astype(np.int64)
    probs = table[x]
    cum = np.cumsum(probs, axis=1)
    u = rng.random(len(x))[:, None] * cum[:, -1:]
    return np.minimum((u >= cum).sum(axis=1), model.n_actions - 1)


def dkw_band(n: int, alpha: float) -> float:
    """Half-width ε of the Dvoretzky–Kiefer–Wolfowitz band: with probability ≥ 1 − α,
    sup_t |Ŝ(t) − S(t)| ≤ ε = sqrt(log(2/α) / (2n)) (Massart's constant)."""
    return float(np.sqrt(np.log(2.0 / alpha) / (2.0 * n)))
