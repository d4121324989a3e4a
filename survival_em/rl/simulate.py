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
from survival_em.core.policy import as_policy, check_policy_horizon
from survival_em.rl.draws import draw_rows

__all__ = ["sample_initial", "sample_next", "sample_observations", "sample_survives",
           "simulate_lifetimes", "Lifetimes", "dkw_band"]


def sample_initial(model: SurvivalModel, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` draws of s₀ ~ P(s₀)."""
    return rng.choice(model.n_states, size=n, p=model.initial)


def sample_next(model: SurvivalModel, states: np.ndarray, actions: np.ndarray,
                rng: np.random.Generator) -> np.ndarray:
    """s' ~ P(· | s, a) for each pair, from the rows ``s*A + a`` of the transition matrix."""
    tm = model.transition_matrix
    rows = np.asarray(states, dtype=np.int64) * model.n_actions + np.asarray(actions)
    return draw_rows(tm.indptr, tm.indices, model.transition_cdf, rows, rng.random(rows.size))


def sample_observations(model: SurvivalModel, states: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
    """o ~ P(o | s) (o = s for a fully observed model)."""
    if model.observations is None:
        return np.asarray(states, dtype=np.int64)
    obs = model.observations
    rows = np.asarray(states, dtype=np.int64)
    return draw_rows(obs.indptr, obs.indices, model.observation_cdf, rows, rng.random(rows.size))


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
    check_policy_horizon(pol, horizon)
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
