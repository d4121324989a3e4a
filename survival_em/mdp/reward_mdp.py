"""Claim C12: every reward MDP is a survival problem, p(s, a) = exp(R(s, a) − max R).

The conversion is exact and validated where the rewards enter: a reward of −inf is sure death
(survival exactly 0, as everywhere in this library); a reward that is NaN or +inf, or finite but
so far below max R that exp(R − max R) is not a normal float, raises
:class:`~survival_em.core.errors.ModelError` naming it (nothing is clamped).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from survival_em.core.checks import real_array
from survival_em.core.errors import ModelError
from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel, validated_transition_matrix

__all__ = ["from_reward_mdp", "survival_from_rewards", "MIN_LOG_SURVIVAL"]

#: The smallest finite R − max R accepted: log of the smallest normal float64 (≈ −708.40).
#: Below it exp(R − max R) is subnormal (log p no longer recovers R − max R to
#: double precision) and below ≈ −745.13 it is 0, which only a reward of −inf may give.
MIN_LOG_SURVIVAL = float(np.log(np.finfo(np.float64).tiny))


def _fmt(idx: tuple) -> str:
    return ", ".join(str(int(i)) for i in idx)


def survival_from_rewards(rewards: np.ndarray, *, entry: Callable[[tuple], str] | None = None,
                          error: Callable[[str], Exception] = ModelError
                          ) -> tuple[np.ndarray, float]:
    """(p, c): p = exp(R − c) with c the largest finite reward (0.0 when none is finite).

    A reward of −inf gives p = 0 exactly (sure death). ``entry(idx)`` names the entry at index
    ``idx`` in messages (default ```rewards[i, j]```); ``error(message)`` is what is raised.

    Raises
    ------
    error
        For a NaN or +inf reward (there is no survival probability exp(+inf − c)), and for a
        finite R with R − c < :data:`MIN_LOG_SURVIVAL` (exp(R − c) would be subnormal or 0),
        naming the first such entry, its value, R − c and c.
    """
    r = np.asarray(rewards, dtype=np.float64)
    if entry is None:
        def entry(idx):
            return f"`rewards[{_fmt(idx)}]`"
    for bad, why in ((np.isnan(r), "not a number"),
                     (np.isposinf(r), "a reward of +inf has no survival probability "
                                      "exp(R − max R); −inf is sure death (survival 0)")):
        if bad.any():
            idx = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), r.shape)
            raise error(f"{entry(idx)} is {float(r[idx])!r}: {why}")
    finite = np.isfinite(r)
    offset = float(np.max(r[finite])) if finite.any() else 0.0
    shifted = r - offset
    low = finite & (shifted < MIN_LOG_SURVIVAL)
    if low.any():
        idx = np.unravel_index(int(np.flatnonzero(low.ravel())[0]), r.shape)
        raise error(
            f"{entry(idx)} is {float(r[idx])!r}: R − max R = {float(shifted[idx]):.6g} "
            f"< {MIN_LOG_SURVIVAL:.6g} (max R = {offset!r}), so exp(R − max R) is subnormal or "
            "underflows to 0 and the survival model could not represent it exactly; rescale the "
            "rewards (nothing is clamped; a reward of −inf is sure death, survival exactly 0)"
        )
    return np.exp(shifted), offset


def from_reward_mdp(transitions, rewards, initial, *, observations=None, state_labels=None,
                    action_labels=None, observation_labels=None,
                    metadata: Mapping[str, Any] | None = None,
                    atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """Write the reward MDP (P, R, P(s₀)) as the survival model p = exp(R − max R).

    Implements claim C12. With offset c = max_{s,a} R(s, a), set

        p(s, a) = exp(R(s, a) − c) ∈ [0, 1],   so   r(s, a) = log p(s, a) = R(s, a) − c.

    The survival model's reward differs from R by the constant −c at every
    step, so for every policy π (Markov, history-dependent, or acting on
    observations: the shift is per step, whatever the trajectory)

        T·J_T(π) = E_π[Σ_{t<T} log p(sₜ, aₜ)] = E_π[Σ_{t<T} R(sₜ, aₜ)] − T·c,

    and the discounted objective shifts by Σₜ γᵗ c = c/(1 − γ). A shift that is
    the same for every π changes no argmax over policies: the T·J_T-optimal
    (and discounted-optimal) policies of the survival model are exactly those
    of the reward MDP, and value iteration on the survival model returns
    V_R − T·c (resp. V_R − c/(1 − γ)). Subtracting max R is what makes every
    p ≤ 1 (any c ≥ max R would do; c = max R makes the best step certain
    survival). Note that this identifies the **bound** T·J_T with the reward
    objective, not log P(Ā_T | π) (claims C8, C9).

    A reward of −inf is sure death: p = exp(−inf) = 0 exactly, reward log 0 = −inf, which
    every recursion handles (proofs/recursions.md §8); c is then the largest finite reward
    (0.0 when every reward is −inf).

    Parameters
    ----------
    transitions : array (A, S, S) or sequence of A sparse (S, S) matrices
        P(s' | s, a), as for :class:`~survival_em.core.model.SurvivalModel`.
    rewards : array (S,) or (S, A)
        R(s) or R(s, a): real numbers, finite or −inf (integer or float dtype, as every
        numeric argument of SurvivalModel).
    initial : array (S,)
        P(s₀).
    observations : array or sparse (S, O), optional
        P(o | s) for a POMDP.
    state_labels, action_labels, observation_labels, atol
        Passed to :class:`~survival_em.core.model.SurvivalModel`.
    metadata : mapping, optional
        Stored with the model, after ``{"name": "from_reward_mdp"}`` (which it may override);
        ``"reward_offset"`` = c is always set last.

    Returns
    -------
    SurvivalModel
        With ``survival = exp(R − c)``, shape (S,) or (S, A) as R, and
        ``metadata["reward_offset"]`` = c: a finite-horizon value plus T·c is the reward
        MDP's expected total reward, a discounted value plus c/(1 − γ) its discounted value.

    Raises
    ------
    ModelError
        For a reward that is NaN, +inf or not real, a wrong shape, and for a finite
        R − max R < :data:`MIN_LOG_SURVIVAL` ≈ −708.40, where exp(R − max R) would be
        subnormal or 0 (naming the index, the value and R − max R); and as
        :class:`~survival_em.core.model.SurvivalModel` for the other arrays.
    """
    stacked, n_states, n_actions = validated_transition_matrix(transitions, atol)
    r = real_array("rewards", rewards, ModelError)
    if r.shape not in ((n_states,), (n_states, n_actions)):
        raise ModelError(
            f"`rewards` has shape {r.shape}: expected ({n_states},) or ({n_states}, {n_actions})"
        )
    survival, offset = survival_from_rewards(r)
    meta = {"name": "from_reward_mdp", **dict(metadata or {}), "reward_offset": offset}
    return SurvivalModel(
        stacked, survival, initial, observations,
        state_labels=state_labels, action_labels=action_labels,
        observation_labels=observation_labels, metadata=meta, atol=atol,
    )
