"""Cassandra's ``.POMDP`` files (pomdp-solve) as survival models.

The mapping (exact; proofs in the docstring of :func:`from_cassandra`):

* **Rewards → survival.** R(s, a) = Σ_{s'} T(s'|s,a) Σ_o O(o|s',a) R(a, s, s', o) is the
  expected reward of a step (over the outcomes of positive probability); the survival is
  p(s, a) = exp(R(s, a) − max R) (claim C12,
  :func:`survival_em.mdp.reward_mdp.survival_from_rewards`), and ``metadata["reward_offset"]``
  = max R (over the finite R), so a value plus T·offset is the file's expected total reward
  over T steps. A reward of −inf on a reachable outcome is sure death: survival exactly 0.
* **Observation timing.** The file's observation follows the action, O(o | s', a), and there
  is none at t = 0; a survival model observes its current state, P(o | s). The model's states
  are the pairs (s, o) of the file's state and the observation just received, plus (s, start)
  for the first step: P((s', o') | (s, k), a) = T(s'|s,a) O(o'|s',a), the observation of
  (s, k) is k, and the start states are observed as the extra observation ``start``.
  ``state_labels`` is a structured array with fields ``state`` (the file's state index) and
  ``observation`` (the file's observation index, −1 for start); pairs that no action can
  produce are left out.

Everything is sparse: the joint T(s'|s,a) O(o'|s',a) is built per action as a sparse product,
its rows copied to the pairs, the rewards looked up at its non-zeros only; the size of the
model is computed from the sparse structure and checked against the memory budget before it
is built.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.core.resources import BYTES_PER_NONZERO
from survival_em.formats._cassandra_parse import CassandraPOMDP, CassandraRewards, parse_cassandra
from survival_em.formats._errors import FormatError
from survival_em.formats._validate import (
    ROUNDING_ATOL,
    check_budget,
    estimate,
    expected_reward,
    probabilities,
    stochastic_rows,
    survival_model,
)
from survival_em.mdp.reward_mdp import survival_from_rewards

__all__ = ["CassandraPOMDP", "CassandraRewards", "parse_cassandra", "read_cassandra",
           "from_cassandra", "expected_rewards", "ROUNDING_ATOL"]

#: Peak bytes per reachable (s, a, s', o) while the rewards are looked up there.
BYTES_PER_OUTCOME = 96


def _checked(where: str, mats: tuple, row_name, renormalize: bool, atol: float,
             rounding_atol: float) -> tuple[tuple, float]:
    """Check (and with ``renormalize`` rescale) the rows of one CSR per action."""
    n_rows = mats[0].shape[0]
    for a, m in enumerate(mats):
        rows = np.repeat(np.arange(n_rows), np.diff(m.indptr))
        probabilities(where, m.data, lambda k, a=a, m=m, rows=rows: (
            f"{row_name(a * n_rows + rows[k])} at column {int(m.indices[k])}"))
    with np.errstate(over="ignore"):  # a sum that overflows is refused below, as inf
        sums = np.concatenate([np.asarray(m.sum(axis=1)).ravel() for m in mats])
    fix = stochastic_rows(where, sums, row_name, atol=atol, renormalize=renormalize,
                          rounding_atol=rounding_atol)
    if fix:
        mats = tuple(sp.csr_array((m.data / np.repeat(sums[a * n_rows:(a + 1) * n_rows],
                                                      np.diff(m.indptr)), m.indices, m.indptr),
                                  shape=m.shape) for a, m in enumerate(mats))
    return mats, fix


def _pairs(omat: tuple, n_o: int) -> np.ndarray:
    """The produced (s', o) as sorted keys s'·O + o: O(o|s',a) > 0 for some a."""
    keys = [np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr)) * n_o + m.indices
            for m in omat]
    return np.unique(np.concatenate(keys))


def _joint(trans: tuple, omat: tuple, keys: np.ndarray, n_o: int) -> list[sp.csr_array]:
    """Per action the (S, pairs) CSR of T(s'|s,a) O(o|s',a), column = the pair (s', o)."""
    out = []
    for t_a, o_a in zip(trans, omat, strict=True):
        rows = np.repeat(np.arange(o_a.shape[0], dtype=np.int64), np.diff(o_a.indptr))
        cols = np.searchsorted(keys, rows * n_o + o_a.indices)
        spread = sp.csr_array((o_a.data, cols, o_a.indptr), shape=(o_a.shape[0], keys.size))
        j = sp.csr_array(t_a @ spread)
        j.sum_duplicates()
        j.sort_indices()
        out.append(j)
    return out


def _joint_rows(trans: tuple, omat: tuple) -> np.ndarray:
    """(A, S): the non-zeros of each row of the joint, from the sparse patterns alone."""
    out = []
    for t_a, o_a in zip(trans, omat, strict=True):
        rows = np.repeat(np.arange(t_a.shape[0]), np.diff(t_a.indptr))
        out.append(np.bincount(rows, weights=np.diff(o_a.indptr)[t_a.indices],
                               minlength=t_a.shape[0]).astype(np.int64))
    return np.stack(out)


def _rewards_on(where: str, pomdp: CassandraPOMDP, joint: list, keys: np.ndarray, atol: float,
                renormalize: bool | None) -> np.ndarray:
    """R(s, a) over the joint's non-zeros, and the joint's rows checked (they sum to 1)."""
    states, actions = pomdp.states, pomdp.actions
    n_s, n_o = len(states), len(pomdp.observations)
    reward = np.empty((n_s, len(actions)))
    sums = np.empty((len(actions), n_s))
    for a, j in enumerate(joint):
        s = np.repeat(np.arange(n_s, dtype=np.int64), np.diff(j.indptr))
        s2, o = np.divmod(keys[j.indices], n_o)
        values = pomdp.rewards.at(np.full(s.size, a), s, s2, o)
        reward[:, a] = expected_reward(where, s, j.data, values, n_s,
                                       lambda k, a=a: f"`R: {actions[a]} : {states[k]}`")
        sums[a] = np.bincount(s, weights=j.data, minlength=n_s)
    stochastic_rows(where, sums, lambda k: (
        f"the joint row T(·|{states[k % n_s]}, {actions[k // n_s]})·O(·|·, {actions[k // n_s]})"),
        atol=atol, renormalize=renormalize)
    return reward


def expected_rewards(pomdp: CassandraPOMDP) -> np.ndarray:
    """R(s, a) = Σ_{s'} T(s'|s,a) Σ_o O(o|s',a) R(a, s, s', o), shape (S, A), over the outcomes
    of positive probability (−inf where one of them has the reward −inf)."""
    n_o = len(pomdp.observations)
    keys = _pairs(pomdp.observation_probs, n_o)
    joint = _joint(pomdp.transitions, pomdp.observation_probs, keys, n_o)
    return _rewards_on("`<pomdp>`", pomdp, joint, keys, np.inf, None)


def _augmented(joint: list, aug_s: np.ndarray, n_cols: int) -> sp.csr_array:
    """The (n·A, n_cols) CSR whose row x·A + a is row ``aug_s[x]`` of ``joint[a]`` (scipy's
    compiled row gather, linear in the non-zeros)."""
    n_a, n_s = len(joint), joint[0].shape[0]
    stacked = sp.csr_array(sp.vstack(joint, format="csr"))           # row a·S + s
    rows = (np.arange(n_a)[None, :] * n_s + aug_s[:, None]).ravel()   # row x·A + a
    gathered = stacked[rows]
    return sp.csr_array((gathered.data, gathered.indices, gathered.indptr),
                        shape=(aug_s.size * n_a, n_cols))


def from_cassandra(pomdp: CassandraPOMDP, *, renormalize: bool = False,
                   rounding_atol: float = ROUNDING_ATOL, source: str = "<pomdp>",
                   atol: float = ROW_SUM_ATOL, max_bytes: float | None = None) -> SurvivalModel:
    """The survival POMDP of a parsed ``.POMDP`` file.

    For every policy acting on the observation history, the process on pairs (sₜ, kₜ) (kₜ the
    observation received when entering sₜ, ``start`` at t = 0) has the file's joint law of
    states, actions and observations: P(s₀ = s, k₀ = start) = b₀(s), and
    P(sₜ₊₁ = s', kₜ₊₁ = o' | sₜ = s, aₜ = a) = T(s'|s,a) O(o'|s',a), whatever kₜ was. The
    model's observation of (s, k) is k, so its observation history is the file's
    (start, o₁, …, oₜ). Its per-step reward log p = R(s, a) − max R differs from the file's
    expected step reward by the constant max R, so every value equals the file's expected
    total reward minus T·max R (discounted: minus max R/(1 − γ)), and the optimal policies
    are the file's. A step whose expected reward is −inf (an outcome of positive probability
    with the reward −inf) has survival 0, reward log 0 = −inf, exactly the file's value.
    ``metadata``: ``reward_offset``, ``discount``, the file's names, and ``renormalized``
    (the largest |row sum − 1| corrected per kind; 0 when none was).

    Parameters
    ----------
    pomdp : CassandraPOMDP
        From :func:`parse_cassandra`.
    renormalize : bool
        Never the default: rescale the rows of T, O and start by their sums when they are
        off by at most ``rounding_atol`` (else :class:`FormatError` names the worst row; only
        a row within ``rounding_atol`` of 1 is told to pass ``renormalize=True``).
    max_bytes : float, optional
        The memory budget for the model (default: the memory available); its size is computed
        from the sparse structure and checked before it is built.
    """
    where = f"`{source}`"
    states, actions, obs = pomdp.states, pomdp.actions, pomdp.observations
    n_s, n_a, n_o = len(states), len(actions), len(obs)

    def row(kind):
        return lambda k: f"the row `{kind}: {actions[k // n_s]} : {states[k % n_s]}`"

    corrections = {}
    trans, corrections["T"] = _checked(where, pomdp.transitions, row("T"), renormalize, atol,
                                       rounding_atol)
    omat, corrections["O"] = _checked(where, pomdp.observation_probs, row("O"), renormalize,
                                      atol, rounding_atol)
    start = np.asarray(pomdp.start, dtype=np.float64)
    probabilities(where, start, lambda k: f"`start:` entry {states[k]}")
    corrections["start"] = stochastic_rows(where, start.sum(), lambda k: "`start:`", atol=atol,
                                           renormalize=renormalize, rounding_atol=rounding_atol)
    if corrections["start"]:
        start = start / start.sum()
    pomdp = pomdp._replace(transitions=trans, observation_probs=omat, start=start)
    # Pairs (s', o) that some action produces, then the start pairs (s, start) with b₀(s) > 0.
    keys = _pairs(omat, n_o)
    pair_s, pair_o = np.divmod(keys, n_o)
    start_s = np.flatnonzero(start > 0)
    aug_s = np.r_[pair_s, start_s]
    aug_o = np.r_[pair_o, np.full(start_s.size, n_o)]
    n_aug = aug_s.size
    per_state = _joint_rows(trans, omat).sum(axis=0)          # joint non-zeros of (s, every a)
    outcomes = int(per_state.sum())
    nnz = int(per_state @ np.bincount(aug_s, minlength=n_s))
    check_budget(where, f"its model ({n_aug} states (s, k), {nnz} transitions)", estimate(
        transitions=nnz * BYTES_PER_NONZERO, rewards_on_reachable_outcomes=outcomes * BYTES_PER_OUTCOME,
        per_state_tables=n_aug * (40 * n_a + 64)), max_bytes)
    joint = _joint(trans, omat, keys, n_o)
    reward = _rewards_on(where, pomdp, joint, keys, atol, False if not renormalize else None)
    survival, offset = survival_from_rewards(
        reward, entry=lambda idx: (f"the expected reward of `{actions[idx[1]]}` in "
                                   f"`{states[idx[0]]}` (Σ T·O·R)"),
        error=lambda message: FormatError(f"{where}: {message}"))
    matrix = _augmented(joint, aug_s, n_aug)
    del joint
    labels = np.zeros(n_aug, dtype=[("state", np.int64), ("observation", np.int64)])
    labels["state"], labels["observation"] = aug_s, np.where(aug_o == n_o, -1, aug_o)
    observations = sp.csr_array((np.ones(n_aug), aug_o, np.arange(n_aug + 1)),
                                shape=(n_aug, n_o + 1))
    initial = np.zeros(n_aug)
    initial[pair_s.size:] = start[start_s]
    metadata = {
        "name": Path(source).name, "format": "cassandra", "source": str(source),
        "reward_offset": offset, "discount": pomdp.discount, "values": pomdp.values,
        "file_states": list(states), "file_actions": list(actions),
        "file_observations": list(obs),
        "renormalized": corrections if renormalize else None,
        "mapping": "state (s, k): the file's state s and the observation k received on "
                   "entering it (-1: start, t = 0); survival exp(R(s,a) - reward_offset)",
    }
    return survival_model(where, matrix, survival[aug_s], initial, observations,
                          state_labels=labels, action_labels=list(actions),
                          observation_labels=[*obs, "start"], metadata=metadata, atol=atol)


def read_cassandra(path: str | os.PathLike, *, renormalize: bool = False,
                   rounding_atol: float = ROUNDING_ATOL,
                   max_bytes: float | None = None) -> SurvivalModel:
    """Read a ``.POMDP`` file: :func:`parse_cassandra` then :func:`from_cassandra`.

    ``max_bytes``: the memory budget (default: the memory available, as the ``.npz`` reader's);
    the file's size, its declared sizes, its entries and the model are each checked against it
    before they are allocated
    (:class:`~survival_em.formats._errors.FileTooLargeError`, a FormatError).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        check_budget(f"`{path}`", "its text", estimate(text=2 * size), max_bytes)
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"`path` {str(path)!r}: cannot be read as text ({err})") from None
    return from_cassandra(parse_cassandra(text, source=str(path), max_bytes=max_bytes),
                          renormalize=renormalize, rounding_atol=rounding_atol, source=str(path),
                          max_bytes=max_bytes)
