"""Claim C12: every reward MDP is a survival problem, p(s, a) = exp(R(s, a) − max R).

The conversion is exact and validated where the rewards enter: a reward that is
not finite, or so far below max R that exp(R − max R) is not a normal float,
raises :class:`~survival_em.core.errors.ModelError` (nothing is clamped).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from survival_em.core.errors import ModelError
from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel, _transition_matrix

__all__ = ["RewardConversion", "from_reward_mdp", "MIN_LOG_SURVIVAL"]

#: The smallest R − max R accepted: log of the smallest normal float64 (≈ −708.40).
#: Below it exp(R − max R) is subnormal (log p no longer recovers R − max R to
#: double precision) and below ≈ −745.13 it is 0, which no survival model holds.
MIN_LOG_SURVIVAL = float(np.log(np.finfo(np.float64).tiny))


class RewardConversion(NamedTuple):
    """A reward MDP written as a survival model.

    model: the SurvivalModel with ``survival = exp(R − offset)``, shape (S,) or
        (S, A) as R, so ``model.reward = R − offset`` (to rounding).
    offset: max R over all entries; for every policy π and horizon T,
        T·J_T^{survival}(π) = E_π[Σ_{t<T} R(sₜ, aₜ)] − T·offset, and the
        discounted value is E_π[Σₜ γᵗ R(sₜ, aₜ)] − offset/(1 − γ).
    """

    model: SurvivalModel
    offset: float

    def __repr__(self) -> str:
        return f"RewardConversion(model={self.model!r}, offset={self.offset!r})"


def _fmt(idx: tuple) -> str:
    return ", ".join(str(int(i)) for i in idx)


def _validate_rewards(rewards, n_states: int, n_actions: int) -> np.ndarray:
    raw = np.asarray(rewards)
    if (not np.issubdtype(raw.dtype, np.number) and raw.dtype != np.bool_) or np.iscomplexobj(raw):
        raise ModelError(f"`rewards` has dtype {raw.dtype}: expected real numbers")
    r = raw.astype(np.float64)
    if r.shape not in ((n_states,), (n_states, n_actions)):
        raise ModelError(
            f"`rewards` has shape {r.shape}: expected ({n_states},) or ({n_states}, {n_actions})"
        )
    bad = ~np.isfinite(r)
    if bad.any():
        idx = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), r.shape)
        raise ModelError(
            f"`rewards[{_fmt(idx)}]` is {float(r[idx])!r}: rewards must be finite (a reward of "
            "−inf would be survival 0, and a survival model needs p > 0)"
        )
    return r


def from_reward_mdp(transitions, rewards, initial, *, observations=None, state_labels=None,
                    action_labels=None, observation_labels=None,
                    metadata: Mapping[str, Any] | None = None,
                    atol: float = ROW_SUM_ATOL) -> RewardConversion:
    """Write the reward MDP (P, R, P(s₀)) as the survival model p = exp(R − max R).

    Implements claim C12. With offset c = max_{s,a} R(s, a), set

        p(s, a) = exp(R(s, a) − c) ∈ (0, 1],   so   r(s, a) = log p(s, a) = R(s, a) − c.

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

    Parameters
    ----------
    transitions : array (A, S, S) or sequence of A sparse (S, S) matrices
        P(s' | s, a), as for :class:`~survival_em.core.model.SurvivalModel`.
    rewards : array (S,) or (S, A)
        R(s) or R(s, a), finite reals.
    initial : array (S,)
        P(s₀).
    observations : array or sparse (S, O), optional
        P(o | s) for a POMDP.
    state_labels, action_labels, observation_labels, atol
        Passed to :class:`~survival_em.core.model.SurvivalModel`.
    metadata : mapping, optional
        Stored with the model, after ``{"name": "from_reward_mdp",
        "reward_offset": c}`` (which it may override).

    Returns
    -------
    RewardConversion
        ``model`` and ``offset`` = c = max R.

    Raises
    ------
    ModelError
        For a reward that is not finite or not real, a wrong shape, and for
        R − max R < :data:`MIN_LOG_SURVIVAL` ≈ −708.40, where exp(R − max R)
        would be subnormal or 0 (naming the index, the value and R − max R);
        and as :class:`~survival_em.core.model.SurvivalModel` for the other arrays.
    """
    stacked, n_states, n_actions = _transition_matrix(transitions, atol)
    r = _validate_rewards(rewards, n_states, n_actions)
    offset = float(np.max(r))
    shifted = r - offset
    low = shifted < MIN_LOG_SURVIVAL
    if low.any():
        idx = np.unravel_index(int(np.flatnonzero(low.ravel())[0]), r.shape)
        raise ModelError(
            f"`rewards[{_fmt(idx)}]` is {float(r[idx])!r}: R − max R = {float(shifted[idx]):.6g} "
            f"< {MIN_LOG_SURVIVAL:.6g} (max R = {offset!r}), so exp(R − max R) is subnormal or "
            "underflows to 0 and the survival model could not represent it exactly; rescale the "
            "rewards (nothing is clamped)"
        )
    meta = {"name": "from_reward_mdp", "reward_offset": offset, **dict(metadata or {})}
    model = SurvivalModel(
        stacked, np.exp(shifted), initial, observations,
        state_labels=state_labels, action_labels=action_labels,
        observation_labels=observation_labels, metadata=meta, atol=atol,
    )
    return RewardConversion(model, offset)
