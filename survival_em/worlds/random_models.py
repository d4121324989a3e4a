"""Random survival models and policies from an explicit seed (no hypothesis needed).

Every random array comes from ``numpy.random.default_rng(seed)``. The models
reach the edges the exact code must handle:

* rows that are Dirichlet draws normalised so that |Σ row − 1| <= 1e-15;
* sparse rows with exact zeros (down to one-hot rows: deterministic moves);
* near-deterministic rows, like (1 − 1e-9, 1e-9);
* survival in (0, 1], sometimes exactly 1 and sometimes tiny (1e-300, 1e-150)
  or near 1 (1 − 1e-9), per state or per (state, action);
* an initial distribution that is sometimes a point mass.

:mod:`survival_em.verify.testing` builds hypothesis strategies on these functions.
"""

from __future__ import annotations

import numpy as np

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Over, Policy, deterministic_policy, markov_policy, observation_policy

__all__ = ["random_model", "random_policy", "ROW_SUM_TOLERANCE"]

#: Every row drawn here sums to 1 within this.
ROW_SUM_TOLERANCE = 1e-15

_TINY_SURVIVAL = (1e-300, 1e-150, 1e-30)


def _fix_sum(row: np.ndarray) -> np.ndarray:
    """Normalise a non-negative row with a positive sum; |Σ − 1| <= 1e-15 or raise."""
    row = row / row.sum()
    k = int(np.argmax(row))
    row[k] = 0.0
    row[k] = 1.0 - row.sum()  # the largest entry absorbs the rounding (it stays >= 1/n - eps)
    if abs(row.sum() - 1.0) > ROW_SUM_TOLERANCE or row[k] < 0:  # pragma: no cover
        raise RuntimeError(f"could not normalise {row!r} to 1 within {ROW_SUM_TOLERANCE}")
    return row


def _random_row(rng: np.random.Generator, n: int, *, sparse: bool, near_deterministic: bool):
    """One distribution over n outcomes."""
    if near_deterministic:
        eps = 10.0 ** -rng.uniform(6.0, 12.0)  # like 1e-9
        row = np.zeros(n)
        others = rng.permutation(n)
        if n > 1:
            row[others[1:]] = eps * rng.dirichlet(np.ones(n - 1))
        row[others[0]] = 1.0 - row.sum()
        return _fix_sum(row)
    row = rng.dirichlet(np.full(n, rng.choice([0.3, 1.0, 3.0])))
    if sparse and n > 1 and rng.random() < 0.6:
        keep = rng.random(n) < 0.5
        keep[rng.integers(n)] = True  # at least one outcome; sometimes a one-hot row
        row = np.where(keep, row, 0.0)
        if row.sum() == 0.0:  # every kept entry underflowed: put the mass on one
            row[np.flatnonzero(keep)[0]] = 1.0
    if row.sum() <= 0.0 or not np.all(np.isfinite(row)):  # pragma: no cover (dirichlet edge)
        row = np.full(n, 1.0)
    return _fix_sum(row)


def _random_stochastic(rng, shape, *, sparse: bool, near_deterministic: bool) -> np.ndarray:
    out = np.empty(shape)
    for idx in np.ndindex(shape[:-1]):
        out[idx] = _random_row(rng, shape[-1], sparse=sparse, near_deterministic=near_deterministic)
    return out


def _random_survival(rng, shape, *, extreme: bool, near_deterministic: bool) -> np.ndarray:
    """Values in (0, 1]: 1 − U with U ~ Uniform[0, 1), plus edge values."""
    p = 1.0 - rng.uniform(0.0, 0.95, size=shape)
    if near_deterministic:
        near = rng.random(shape) < 0.5
        p = np.where(near, 1.0 - 10.0 ** -rng.uniform(6.0, 12.0, size=shape), p)
    if extreme:
        u = rng.random(shape)
        p = np.where(u < 0.25, 1.0, p)
        p = np.where((u >= 0.25) & (u < 0.4), rng.choice(_TINY_SURVIVAL, size=shape), p)
    return p


def random_model(
    rng,
    n_states: int,
    n_actions: int,
    n_observations: int | None = None,
    *,
    survival_per_action: bool = False,
    sparse: bool = False,
    near_deterministic: bool = False,
    extreme_survival: bool = False,
    point_initial: bool = False,
) -> SurvivalModel:
    """A random :class:`SurvivalModel`, reproducible from a seed.

    Parameters
    ----------
    rng : int or numpy.random.Generator
        The seed (or the generator) every draw comes from.
    n_states, n_actions : int
        S >= 1, A >= 1.
    n_observations : int, optional
        O >= 1 gives a POMDP with a random P(o|s) ``(S, O)``; None a fully
        observed model.
    survival_per_action : bool
        Survival ``(S, A)`` (the paper's footnote p(s, a)) instead of ``(S,)``.
    sparse : bool
        Rows of the transitions and observations sometimes have exact zeros
        (some are one-hot).
    near_deterministic : bool
        Rows like (1 − ε, ε·…) with ε in [1e-12, 1e-6], and survival values
        1 − ε about half the time.
    extreme_survival : bool
        About a quarter of the survival values exactly 1, and some tiny
        (1e-300, 1e-150, 1e-30).
    point_initial : bool
        P(s₀) is a point mass on a random state.

    Returns
    -------
    SurvivalModel
        Every row sums to 1 within :data:`ROW_SUM_TOLERANCE` = 1e-15.
    """
    if rng is None:
        raise TypeError("`rng` is None: pass an int seed or a numpy Generator (reproducibility)")
    rng = np.random.default_rng(rng)
    transitions = _random_stochastic(
        rng, (n_actions, n_states, n_states), sparse=sparse, near_deterministic=near_deterministic
    )
    shape = (n_states, n_actions) if survival_per_action else (n_states,)
    survival = _random_survival(
        rng, shape, extreme=extreme_survival, near_deterministic=near_deterministic
    )
    if point_initial:
        initial = np.zeros(n_states)
        initial[rng.integers(n_states)] = 1.0
    else:
        initial = _random_row(rng, n_states, sparse=sparse, near_deterministic=False)
    observations = None
    if n_observations is not None:
        observations = _random_stochastic(
            rng, (n_states, n_observations), sparse=sparse, near_deterministic=near_deterministic
        )
    return SurvivalModel(
        transitions,
        survival,
        initial,
        observations,
        metadata={
            "name": "random_model",
            "sparse": sparse,
            "near_deterministic": near_deterministic,
            "extreme_survival": extreme_survival,
            "point_initial": point_initial,
        },
    )


def random_policy(
    rng,
    model: SurvivalModel,
    horizon: int | None = None,
    *,
    over: Over = "state",
    deterministic: bool = False,
    zeros: bool = False,
) -> Policy:
    """A random policy for ``model``, reproducible from a seed.

    Parameters
    ----------
    rng : int or numpy.random.Generator
    model : SurvivalModel
    horizon : int, optional
        T for a time-varying table ``(T, X, …)``; None gives a stationary one.
    over : {"state", "observation"}
        x = s (X = S) or x = o (X = O).
    deterministic : bool
        Integer actions instead of probabilities.
    zeros : bool
        Probability rows sometimes have exact zeros (some one-hot); otherwise
        every probability is > 0.
    """
    if rng is None:
        raise TypeError("`rng` is None: pass an int seed or a numpy Generator (reproducibility)")
    rng = np.random.default_rng(rng)
    n_x = model.n_states if over == "state" else model.n_observations
    lead = () if horizon is None else (horizon,)
    if deterministic:
        actions = rng.integers(model.n_actions, size=lead + (n_x,))
        return deterministic_policy(model, actions, over=over)
    probs = _random_stochastic(
        rng, lead + (n_x, model.n_actions), sparse=zeros, near_deterministic=False
    )
    if not zeros:
        # Dirichlet draws can underflow to exactly 0; mix in the uniform row to be > 0.
        probs = 0.9 * probs + 0.1 / model.n_actions
        for idx in np.ndindex(probs.shape[:-1]):
            probs[idx] = _fix_sum(probs[idx])
    build = markov_policy if over == "state" else observation_policy
    return build(model, probs)


# -- hypothesis strategies ------------------------------------------------------------
