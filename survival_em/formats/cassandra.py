"""Cassandra's ``.POMDP`` files (pomdp-solve) as survival models.

The mapping (exact; proofs in the docstring of :func:`from_cassandra`):

* **Rewards → survival.** R(s, a) = Σ_{s'} T(s'|s,a) Σ_o O(o|s',a) R(a, s, s', o) is the
  expected reward of a step; the survival is p(s, a) = exp(R(s, a) − max R) (claim C12,
  :func:`survival_em.mdp.reward_mdp.from_reward_mdp`), and ``metadata["reward_offset"]`` =
  max R, so a value plus T·offset is the file's expected total reward over T steps.
* **Observation timing.** The file's observation follows the action, O(o | s', a), and there
  is none at t = 0; a survival model observes its current state, P(o | s). The model's states
  are the pairs (s, o) of the file's state and the observation just received, plus (s, start)
  for the first step: P((s', o') | (s, k), a) = T(s'|s,a) O(o'|s',a), the observation of
  (s, k) is k, and the start states are observed as the extra observation ``start``.
  ``state_labels`` is a structured array with fields ``state`` (the file's state index) and
  ``observation`` (the file's observation index, −1 for start); pairs that no action can
  produce are left out.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.formats._cassandra_parse import CassandraPOMDP, parse_cassandra
from survival_em.formats._errors import FormatError
from survival_em.mdp.reward_mdp import MIN_LOG_SURVIVAL

__all__ = ["CassandraPOMDP", "parse_cassandra", "read_cassandra", "from_cassandra",
           "expected_rewards", "ROUNDING_ATOL"]

#: The largest |row sum − 1| that ``renormalize=True`` rescales (public files round to 6 digits).
ROUNDING_ATOL = 1e-4


def expected_rewards(pomdp: CassandraPOMDP) -> np.ndarray:
    """R(s, a) = Σ_{s'} T(s'|s,a) Σ_o O(o|s',a) R(a, s, s', o), shape (S, A)."""
    per_next = np.einsum("aso,axso->axs", pomdp.observation_probs, pomdp.rewards)
    return np.einsum("axs,axs->xa", pomdp.transitions, per_next)


def _rows(source: str, name: str, rows: np.ndarray, label, renormalize: bool,
          atol: float, rounding_atol: float) -> tuple[np.ndarray, float]:
    """Check (and with ``renormalize`` rescale) distributions along the last axis."""
    neg = rows < 0
    if neg.any():
        idx = np.unravel_index(int(np.flatnonzero(neg)[0]), rows.shape)
        raise FormatError(f"`{source}`: {name}{label(idx[:-1])} has the entry {rows[idx]!r} < 0")
    sums = rows.sum(axis=-1)
    err = np.abs(sums - 1.0)
    worst = np.unravel_index(int(np.argmax(err)), err.shape) if err.ndim else ()
    if err[worst] <= atol:
        return rows, 0.0
    where = f"{name}{label(worst)} sums to {float(sums[worst])!r}, not 1 (|error| {err[worst]:.3g})"
    if not renormalize:
        raise FormatError(
            f"`{source}`: {where}; the file's rows look rounded: pass `renormalize=True` "
            f"(--renormalize) to rescale every row by its sum, if |error| <= {rounding_atol:g}")
    if err[worst] > rounding_atol:
        raise FormatError(f"`{source}`: {where} > {rounding_atol:g}: too far from 1 to be "
                          "rounding; `renormalize=True` does not rescale it")
    return rows / sums[..., None], float(err[worst])


def from_cassandra(pomdp: CassandraPOMDP, *, renormalize: bool = False,
                   rounding_atol: float = ROUNDING_ATOL, source: str = "<pomdp>",
                   atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """The survival POMDP of a parsed ``.POMDP`` file.

    For every policy acting on the observation history, the process on pairs (sₜ, kₜ) (kₜ the
    observation received when entering sₜ, ``start`` at t = 0) has the file's joint law of
    states, actions and observations: P(s₀ = s, k₀ = start) = b₀(s), and
    P(sₜ₊₁ = s', kₜ₊₁ = o' | sₜ = s, aₜ = a) = T(s'|s,a) O(o'|s',a), whatever kₜ was. The
    model's observation of (s, k) is k, so its observation history is the file's
    (start, o₁, …, oₜ). Its per-step reward log p = R(s, a) − max R differs from the file's
    expected step reward by the constant max R, so every value equals the file's expected
    total reward minus T·max R (discounted: minus max R/(1 − γ)), and the optimal policies
    are the file's. ``metadata``: ``reward_offset``, ``discount``, the file's names, and
    ``renormalized`` (the largest |row sum − 1| corrected per kind; 0 when none was).

    Parameters
    ----------
    pomdp : CassandraPOMDP
        From :func:`parse_cassandra`.
    renormalize : bool
        Never the default: rescale the rows of T, O and start by their sums when they are
        off by at most ``rounding_atol`` (else :class:`FormatError` names the worst row).
    """
    states, actions, obs = pomdp.states, pomdp.actions, pomdp.observations
    n_s, n_a, n_o = len(states), len(actions), len(obs)

    def sa(idx):
        return f"[{actions[idx[0]]}, {states[idx[1]]}]"

    corrections = {}
    trans, corrections["T"] = _rows(source, "T", pomdp.transitions, sa, renormalize, atol,
                                    rounding_atol)
    omat, corrections["O"] = _rows(source, "O", pomdp.observation_probs, sa, renormalize, atol,
                                   rounding_atol)
    start, corrections["start"] = _rows(source, "start", pomdp.start, lambda i: "", renormalize,
                                        atol, rounding_atol)
    pomdp = pomdp._replace(transitions=trans, observation_probs=omat, start=start)
    reward = expected_rewards(pomdp)
    offset = float(reward.max())
    low = reward - offset < MIN_LOG_SURVIVAL
    if low.any():
        s_low, a_low = np.unravel_index(int(np.flatnonzero(low)[0]), low.shape)
        raise FormatError(
            f"`{source}`: R[{actions[a_low]}, {states[s_low]}] = {reward[s_low, a_low]!r} is "
            f"{reward[s_low, a_low] - offset:.6g} below max R, beyond {MIN_LOG_SURVIVAL:.6g}: "
            "exp(R − max R) would underflow (nothing is clamped); rescale the rewards")
    # Pairs (s', o) that some action produces, then the start pairs (s, start) with b₀(s) > 0.
    produced = (omat > 0).any(axis=0)                       # (S, O)
    pair_s, pair_o = np.nonzero(produced)
    start_s = np.flatnonzero(start > 0)
    aug_s = np.r_[pair_s, start_s]
    aug_o = np.r_[pair_o, np.full(start_s.size, n_o)]
    n_aug = aug_s.size
    column = -np.ones((n_s, n_o), dtype=np.int64)
    column[pair_s, pair_o] = np.arange(pair_s.size)
    # P((s', o') | (s, k), a) = T(s'|s,a) O(o'|s',a) on the produced pairs.
    joint = trans[:, :, pair_s] * omat[:, pair_s, pair_o][:, None, :]   # (A, S, pairs)
    dense = np.zeros((n_a, n_aug, n_aug))
    dense[:, :, : pair_s.size] = joint[:, aug_s, :]
    labels = np.zeros(n_aug, dtype=[("state", np.int64), ("observation", np.int64)])
    labels["state"], labels["observation"] = aug_s, np.where(aug_o == n_o, -1, aug_o)
    observations = np.zeros((n_aug, n_o + 1))
    observations[np.arange(n_aug), aug_o] = 1.0
    initial = np.zeros(n_aug)
    initial[pair_s.size:] = start[start_s]
    survival = np.exp(reward - offset)[aug_s]
    metadata = {
        "name": Path(source).name, "format": "cassandra", "source": str(source),
        "reward_offset": offset, "discount": pomdp.discount, "values": pomdp.values,
        "file_states": list(states), "file_actions": list(actions),
        "file_observations": list(obs),
        "renormalized": corrections if renormalize else None,
        "mapping": "state (s, k): the file's state s and the observation k received on "
                   "entering it (-1: start, t = 0); survival exp(R(s,a) - reward_offset)",
    }
    return SurvivalModel(dense, survival, initial, observations, state_labels=labels,
                         action_labels=list(actions), observation_labels=[*obs, "start"],
                         metadata=metadata, atol=atol)


def read_cassandra(path: str | os.PathLike, *, renormalize: bool = False,
                   rounding_atol: float = ROUNDING_ATOL) -> SurvivalModel:
    """Read a ``.POMDP`` file: :func:`parse_cassandra` then :func:`from_cassandra`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"`path` {str(path)!r}: cannot be read as text ({err})") from None
    return from_cassandra(parse_cassandra(text, source=str(path)), renormalize=renormalize,
                          rounding_atol=rounding_atol, source=str(path))
