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

Everything is sparse: each T/O entry is expanded to its non-zeros and a point keeps the value of
the last entry covering it (:mod:`survival_em.formats._cassandra_parse`); the joint
T(s'|s,a) O(o'|s',a) is built per action as a sparse product, its rows copied to the pairs, the
rewards looked up at its non-zeros only; the size of the model is computed from the sparse
structure and checked against the memory budget before it is built.
"""

from __future__ import annotations

import os
from math import prod
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.core.resources import BYTES_PER_NONZERO
from survival_em.formats._cassandra_parse import IDENTITY, UNIFORM, VALUES, parse_entries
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
#: Bytes per byte of a file while it is read: its bytes, its text, a chunk of tokens and the
#: entries as written (about 60 bytes per entry of 20 characters).
TEXT_BYTES_PER_BYTE = 5


def _expand(entries, k: int) -> tuple[list[np.ndarray], np.ndarray]:
    """The non-zeros of T/O entry k of ``entries``, its wildcards and block expanded."""
    fixed, given_all, kind_all, offset, pool, free_all, _ = entries.columns()
    dims, given, kind = entries.dims, int(given_all[k]), int(kind_all[k])
    lead = len(dims) - given
    gdims = dims[lead:]
    if kind == UNIFORM:
        local = list(np.unravel_index(np.arange(prod(gdims)), gdims))
        vals = np.full(local[0].size, 1.0 / gdims[-1])
    elif kind == IDENTITY:
        diagonal = np.arange(gdims[0])
        local, vals = [diagonal, diagonal], np.ones(diagonal.size)
    else:
        block = pool[offset[k]: offset[k] + prod(gdims)]
        nz = np.flatnonzero(block)
        local = list(np.unravel_index(nz, gdims)) if given else []
        vals = block[nz]
    free = np.flatnonzero(free_all[k]).tolist()
    n_w = prod(dims[c] for c in free)
    wild = np.unravel_index(np.arange(n_w), [dims[c] for c in free]) if free else ()
    m = vals.size
    coords = []
    for c in range(len(dims)):
        if c >= lead:
            coords.append(np.tile(local[c - lead].astype(np.int64), n_w))
        elif c in free:
            coords.append(np.repeat(wild[free.index(c)].astype(np.int64), m))
        else:
            coords.append(np.full(n_w * m, fixed[k, c], dtype=np.int64))
    return coords, np.tile(vals, n_w)


def _resolve(entries) -> tuple[list[np.ndarray], np.ndarray]:
    """(coordinates, values) of the T/O non-zeros that the last covering entry wrote."""
    d = len(entries.dims)
    if not len(entries):
        return [np.zeros(0, dtype=np.int64) for _ in range(d)], np.zeros(0)
    fixed, given, kind, offset, pool, free, _ = entries.columns()
    # Single values at fixed indices (the bulk of a large file), all at once.
    point = (given == 0) & (kind == VALUES) & ~free.any(axis=1)
    nonzero = np.flatnonzero(point)
    nonzero = nonzero[pool[offset[nonzero]] != 0]
    coords = [fixed[nonzero, c] for c in range(d)]
    keep = entries.covering(coords) == nonzero
    parts = [([c[keep] for c in coords], pool[offset[nonzero[keep]]])]
    for k in np.flatnonzero(~point):
        coords, vals = _expand(entries, int(k))
        keep = entries.covering(coords, after=int(k)) == k
        parts.append(([c[keep] for c in coords], vals[keep]))
    if len(parts) == 1:
        return parts[0]
    return ([np.concatenate([p[0][c] for p in parts]) for c in range(d)],
            np.concatenate([p[1] for p in parts]))


def _value_at(entries, coords: list[np.ndarray]) -> np.ndarray:
    """R at each point: the value of the last covering entry (0 where none covers it)."""
    best = entries.covering(coords)
    out = np.zeros(best.size)
    hit = best >= 0
    if not hit.any():
        return out
    _, given, _, offset, pool, *_ = entries.columns()
    k = best[hit]
    last = coords[-1][hit]
    local = np.where(given[k] == 2, coords[-2][hit] * entries.dims[-1] + last,
                     np.where(given[k] == 1, last, 0))
    out[hit] = pool[offset[k] + local]
    return out


class CassandraRewards:
    """The ``R:`` entries of a file as written, looked up at points (never expanded).

    An entry fixes some of (a, s, s', o) and leaves the others free (``*``, or given by its
    row over o or matrix over (s', o)); its value at a point is its scalar, row[o] or
    matrix[s', o]. The value of R(a, s, s', o) is the last entry's whose footprint holds the
    point, 0 where none does (pomdp-solve's default). Costs are already negated.
    """

    def __init__(self, entries):
        self._entries = entries

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(A, S, S, O)."""
        return tuple(self._entries.dims)

    def at(self, a, s, s2, o) -> np.ndarray:
        """R(a, s, s', o) at the points given by four integer arrays of one shape."""
        coords = [np.asarray(x, dtype=np.int64).ravel() for x in (a, s, s2, o)]
        return _value_at(self._entries, coords).reshape(np.shape(a))

    def dense(self) -> np.ndarray:
        """The (A, S, S, O) array, for small files only."""
        grid = np.indices(self.shape).reshape(4, -1)
        return self.at(*grid).reshape(self.shape)

    def __repr__(self) -> str:
        return f"CassandraRewards(shape={self.shape}, entries={len(self._entries)})"


class CassandraPOMDP(NamedTuple):
    """A ``.POMDP`` file as written, in sparse arrays (file indices and names).

    discount: the file's γ (None when absent).
    values: ``"reward"`` or ``"cost"`` (as written; ``rewards`` below are rewards either way).
    states, actions, observations: names (``"0" .. "n−1"`` for a count).
    start: b₀(s), shape (S,) (uniform when the file has no ``start:``).
    transitions: T(s' | s, a) as one CSR of shape (A·S, S), row a·S + s (the actions stacked, as
        the file writes them; ``transitions[a*S:(a+1)*S]`` is action a's matrix).
    observation_probs: O(o | s', a) as one CSR of shape (A·S, O), row a·S + s': the observation
        after action a lands in s'.
    rewards: R(a, s, s', o) as :class:`CassandraRewards`; a ``values: cost`` file's costs negated.
    """

    discount: float | None
    values: str
    states: tuple
    actions: tuple
    observations: tuple
    start: np.ndarray
    transitions: sp.csr_array
    observation_probs: sp.csr_array
    rewards: CassandraRewards

    def dense_transitions(self) -> np.ndarray:
        """T as an (A, S, S) array, for small files only."""
        return self.transitions.toarray().reshape(len(self.actions), len(self.states), -1)

    def dense_observations(self) -> np.ndarray:
        """O as an (A, S, O) array, for small files only."""
        return self.observation_probs.toarray().reshape(len(self.actions), len(self.states), -1)

    def __repr__(self) -> str:
        return (f"CassandraPOMDP(S={len(self.states)}, A={len(self.actions)}, "
                f"O={len(self.observations)}, discount={self.discount}, values={self.values!r})")


def _stacked(resolved, n_a: int, n_rows: int, n_cols: int) -> sp.csr_array:
    """The canonical (A·rows, cols) CSR, row a·rows + r, of the resolved (a, r, c) non-zeros."""
    (a, r, c), values = resolved
    stacked = sp.csr_array((values, (a * n_rows + r, c)), shape=(n_a * n_rows, n_cols))
    stacked.sum_duplicates()
    stacked.sort_indices()
    return stacked


def parse_cassandra(text: str, *, source: str = "<string>",
                    max_bytes: float | None = None) -> CassandraPOMDP:
    """Parse the text of a ``.POMDP`` file (no check of the row sums: see ``from_cassandra``).

    Parameters
    ----------
    text : str
    source : str
        How messages name the file.
    max_bytes : float, optional
        The memory budget for the declared sizes and the entries (default: the memory
        available, :func:`survival_em.core.resources.available_memory`; inf: none).

    Raises
    ------
    FormatError
        Naming ``source``, the line, the entry, the offending token and its column;
        :class:`~survival_em.formats._errors.FileTooLargeError` (a FormatError and a
        ``MemoryLimitError``) when the declared sizes or the entries do not fit the budget.
    """
    parsed = parse_entries(text, source, max_bytes)
    n_s, n_a, n_o = (len(x) for x in (parsed.states, parsed.actions, parsed.observations))
    entries = parsed.entries
    return CassandraPOMDP(parsed.discount, parsed.values, parsed.states, parsed.actions,
                          parsed.observations, parsed.start,
                          _stacked(_resolve(entries["T"]), n_a, n_s, n_s),
                          _stacked(_resolve(entries["O"]), n_a, n_s, n_o),
                          CassandraRewards(entries["R"]))


def _rows_of(m: sp.csr_array) -> np.ndarray:
    return np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))


def _checked(where: str, m: sp.csr_array, row_name, renormalize: bool, atol: float,
             rounding_atol: float) -> tuple[sp.csr_array, float]:
    """Check (and with ``renormalize`` rescale) the rows of a stacked (A·S, ·) CSR."""
    rows = _rows_of(m)
    probabilities(where, m.data, lambda k: f"{row_name(rows[k])} at column {int(m.indices[k])}")
    with np.errstate(over="ignore"):  # a sum that overflows is refused below, as inf
        sums = np.bincount(rows, weights=m.data, minlength=m.shape[0])
    fix = stochastic_rows(where, sums, row_name, atol=atol, renormalize=renormalize,
                          rounding_atol=rounding_atol)
    if fix:
        m = sp.csr_array((m.data / sums[rows], m.indices, m.indptr), shape=m.shape)
    return m, fix


def _pairs(omat: sp.csr_array, n_s: int, n_o: int) -> np.ndarray:
    """The produced (s', o) as sorted keys s'·O + o: O(o|s',a) > 0 for some a."""
    return np.unique(_rows_of(omat) % n_s * n_o + omat.indices)


def _joint(trans: sp.csr_array, omat: sp.csr_array, keys: np.ndarray, n_s: int,
           n_o: int) -> sp.csr_array:
    """The (A·S, pairs) CSR of T(s'|s,a) O(o|s',a), row a·S + s, column the pair (s', o): one
    sparse product of T with each action's block shifted to that action's O rows."""
    o_rows = _rows_of(omat)
    spread = sp.csr_array((omat.data, np.searchsorted(keys, o_rows % n_s * n_o + omat.indices),
                           omat.indptr), shape=(omat.shape[0], keys.size))
    shifted = sp.csr_array((trans.data, trans.indices + _rows_of(trans) // n_s * n_s,
                            trans.indptr), shape=(trans.shape[0], trans.shape[0]))
    joint = sp.csr_array(shifted @ spread)
    joint.sum_duplicates()
    joint.sort_indices()
    return joint


def _joint_rows(trans: sp.csr_array, omat: sp.csr_array, n_s: int) -> np.ndarray:
    """(A·S,): the non-zeros of each row of the joint, from the sparse patterns alone."""
    shifted = trans.indices + _rows_of(trans) // n_s * n_s
    return np.bincount(_rows_of(trans), weights=np.diff(omat.indptr)[shifted],
                       minlength=trans.shape[0]).astype(np.int64)


def _rewards_on(where: str, pomdp: CassandraPOMDP, joint: sp.csr_array, keys: np.ndarray,
                atol: float, renormalize: bool | None) -> np.ndarray:
    """R(s, a) over the joint's non-zeros, and the joint's rows checked (they sum to 1)."""
    states, actions = pomdp.states, pomdp.actions
    n_s, n_a, n_o = len(states), len(actions), len(pomdp.observations)
    rows = _rows_of(joint)
    s2, o = np.divmod(keys[joint.indices], n_o)
    values = pomdp.rewards.at(rows // n_s, rows % n_s, s2, o)
    reward = expected_reward(where, rows, joint.data, values, n_a * n_s,
                             lambda k: f"`R: {actions[k // n_s]} : {states[k % n_s]}`")
    sums = np.bincount(rows, weights=joint.data, minlength=n_a * n_s)
    stochastic_rows(where, sums, lambda k: (
        f"the joint row T(·|{states[k % n_s]}, {actions[k // n_s]})·O(·|·, {actions[k // n_s]})"),
        atol=atol, renormalize=renormalize)
    return reward.reshape(n_a, n_s).T


def expected_rewards(pomdp: CassandraPOMDP) -> np.ndarray:
    """R(s, a) = Σ_{s'} T(s'|s,a) Σ_o O(o|s',a) R(a, s, s', o), shape (S, A), over the outcomes
    of positive probability (−inf where one of them has the reward −inf)."""
    n_s, n_o = len(pomdp.states), len(pomdp.observations)
    keys = _pairs(pomdp.observation_probs, n_s, n_o)
    joint = _joint(pomdp.transitions, pomdp.observation_probs, keys, n_s, n_o)
    return _rewards_on("`<pomdp>`", pomdp, joint, keys, np.inf, None)


def _augmented(joint: sp.csr_array, aug_s: np.ndarray, n_a: int, n_s: int,
               n_cols: int) -> sp.csr_array:
    """The (n·A, n_cols) CSR whose row x·A + a is row a·S + ``aug_s[x]`` of ``joint`` (scipy's
    compiled row gather, linear in the non-zeros)."""
    gathered = joint[(np.arange(n_a)[None, :] * n_s + aug_s[:, None]).ravel()]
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
    keys = _pairs(omat, n_s, n_o)
    pair_s, pair_o = np.divmod(keys, n_o)
    start_s = np.flatnonzero(start > 0)
    aug_s = np.r_[pair_s, start_s]
    aug_o = np.r_[pair_o, np.full(start_s.size, n_o)]
    n_aug = aug_s.size
    per_state = _joint_rows(trans, omat, n_s).reshape(n_a, n_s).sum(axis=0)   # (s, every a)
    outcomes = int(per_state.sum())
    nnz = int(per_state @ np.bincount(aug_s, minlength=n_s))
    check_budget(where, f"its model ({n_aug} states (s, k), {nnz} transitions)", estimate(
        transitions=nnz * BYTES_PER_NONZERO, rewards_on_reachable_outcomes=outcomes * BYTES_PER_OUTCOME,
        per_state_tables=n_aug * (40 * n_a + 64)), max_bytes)
    joint = _joint(trans, omat, keys, n_s, n_o)
    reward = _rewards_on(where, pomdp, joint, keys, atol, False if not renormalize else None)
    survival, offset = survival_from_rewards(
        reward, entry=lambda idx: (f"the expected reward of `{actions[idx[1]]}` in "
                                   f"`{states[idx[0]]}` (Σ T·O·R)"),
        error=lambda message: FormatError(f"{where}: {message}"))
    matrix = _augmented(joint, aug_s, n_a, n_s, n_aug)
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
        check_budget(f"`{path}`", "its text", estimate(**{
            "the text and the entries read from it": TEXT_BYTES_PER_BYTE * size}), max_bytes)
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"`path` {str(path)!r}: cannot be read as text ({err})") from None
    return from_cassandra(parse_cassandra(text, source=str(path), max_bytes=max_bytes),
                          renormalize=renormalize, rounding_atol=rounding_atol, source=str(path),
                          max_bytes=max_bytes)
