"""pymdptoolbox's ``(P, R)`` arrays as survival models (claim C12, as ``from_reward_mdp``).

pymdptoolbox's shapes: ``P`` is (A, S, S) (or a sequence of A (S, S) matrices, sparse or
dense, or pymdptoolbox's own 1-D object array of them) with ``P[a][s, s'] = P(s'|s,a)``; ``R``
is (S,), (S, A), (A, S, S) with ``R[a][s, s']``, or a sequence of A (S, S) matrices. The step
reward is its expectation R(s, a) = Σ_{s'} P(s'|s,a) R[a][s, s'] (over the s' with
P(s'|s,a) > 0), and the survival p = exp(R − max R)
(:func:`~survival_em.mdp.reward_mdp.survival_from_rewards`): a reward of −inf is sure death,
survival 0. Every array is checked as :class:`~survival_em.core.model.SurvivalModel` checks
its own (real dtypes only: complex, string, bool and object arrays are refused, not coerced;
one shape for all matrices; probabilities finite and ``>= 0``, rows summing to 1); a refusal is
a :class:`~survival_em.formats.FormatError` naming ``P[a][s, s']``, ``P[a][s]`` or ``R[…]``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.formats._errors import FormatError
from survival_em.formats._validate import (
    expected_reward,
    matrices,
    probabilities,
    real_array,
    stochastic_rows,
    survival_model,
)
from survival_em.mdp.reward_mdp import survival_from_rewards

__all__ = ["from_mdptoolbox", "mdptoolbox_rewards"]

_WHERE = "from_mdptoolbox"


def _nonzeros(m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, columns, values) of the non-zero entries of a dense array or a canonical CSR."""
    if sp.issparse(m):
        rows = np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))
        return rows, m.indices.astype(np.int64), m.data
    rows, cols = np.nonzero(m)
    return rows, cols, m[rows, cols]


def _transitions(where: str, P, atol: float = ROW_SUM_ATOL) -> list:
    mats = matrices(where, "P", P)
    n_s = mats[0].shape[0]
    if mats[0].shape != (n_s, n_s) or n_s == 0:
        raise FormatError(f"{where}: `P[0]` has shape {mats[0].shape}: expected (S, S), S >= 1")
    for a, m in enumerate(mats):
        rows, cols, vals = _nonzeros(m) if sp.issparse(m) else (None, None, m.ravel())
        if rows is None:
            def entry(k, a=a):
                return f"`P[{a}][{k // n_s}, {k % n_s}]`"
        else:
            def entry(k, a=a, rows=rows, cols=cols):
                return f"`P[{a}][{rows[k]}, {cols[k]}]`"
        probabilities(where, vals, entry)
        sums = np.asarray(m.sum(axis=1)).ravel()
        stochastic_rows(where, sums, lambda s, a=a: f"`P[{a}][{s}]`", atol=atol)
    return mats


def _check_reward_values(where: str, values: np.ndarray, entry) -> None:
    for bad, why in ((np.isnan(values), "not a number"),
                     (np.isposinf(values), "a reward of +inf has no survival probability "
                                           "exp(R − max R); −inf is sure death (survival 0)")):
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise FormatError(f"{where}: {entry(k)} is {float(values[k])!r}: {why}")


def _lookup(m, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``m[rows, cols]`` for a dense array or a canonical CSR (0 where nothing is stored)."""
    if not sp.issparse(m):
        return m[rows, cols]
    out = np.zeros(rows.size)
    if m.nnz:
        stored_rows = np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))
        keys = stored_rows * m.shape[1] + m.indices    # sorted: the CSR is canonical
        want = rows * m.shape[1] + cols
        pos = np.minimum(np.searchsorted(keys, want), keys.size - 1)
        hit = keys[pos] == want
        out[hit] = m.data[pos[hit]]
    return out


def mdptoolbox_rewards(P, R, *, where: str = _WHERE) -> np.ndarray:
    """R(s) (shape (S,)) or R(s, a) (shape (S, A)) from pymdptoolbox's ``R``.

    ``R`` of shape (S,) or (S, A) is returned as it is (checked); ``R`` of shape (A, S, S), or a
    sequence of A (S, S) matrices, is averaged over the next state,
    R(s, a) = Σ_{s' : P(s'|s,a) > 0} P(s'|s,a) R[a][s, s'] (a −inf where P = 0 is never read).

    Raises
    ------
    FormatError
        For a ``P`` that :func:`from_mdptoolbox` refuses (whatever its type: a list is checked
        as an array is), for an ``R`` of a shape that fits none of these, a non-real dtype, a
        NaN or +inf entry (naming it), and an expected reward that overflows float64.
    """
    return _rewards(where, _transitions(where, P), R)


def _rewards(where: str, mats: list, R) -> np.ndarray:
    """:func:`mdptoolbox_rewards` of transitions ``mats`` that :func:`_transitions` checked."""
    n_a, n_s = len(mats), mats[0].shape[0]
    if isinstance(R, np.ndarray) and R.dtype != object and R.ndim <= 2:
        r = real_array(where, "R", R)
        if r.shape not in ((n_s,), (n_s, n_a)):
            raise FormatError(f"{where}: `R` has shape {r.shape}: expected ({n_s},), ({n_s}, {n_a}) "
                              f"or ({n_a}, {n_s}, {n_s})")
        _check_reward_values(where, r.ravel(), lambda k: (
            f"`R[{k}]`" if r.ndim == 1 else f"`R[{k // n_a}, {k % n_a}]`"))
        return r
    rs = matrices(where, "R", R)
    if len(rs) != n_a or rs[0].shape != (n_s, n_s):
        raise FormatError(f"{where}: `R` holds {len(rs)} matrices of shape {rs[0].shape}: expected "
                          f"{n_a} of ({n_s}, {n_s}), or an array of shape ({n_s},) or ({n_s}, {n_a})")
    out = np.empty((n_s, n_a))
    for a, (p_a, r_a) in enumerate(zip(mats, rs, strict=True)):
        if sp.issparse(r_a):
            r_rows = np.repeat(np.arange(n_s), np.diff(r_a.indptr))
            _check_reward_values(where, r_a.data, lambda k, a=a, rr=r_rows, ra=r_a: (
                f"`R[{a}][{rr[k]}, {ra.indices[k]}]`"))
        else:
            _check_reward_values(where, r_a.ravel(), lambda k, a=a: (
                f"`R[{a}][{k // n_s}, {k % n_s}]`"))
        rows, cols, probs = _nonzeros(p_a)
        out[:, a] = expected_reward(where, rows, probs, _lookup(r_a, rows, cols), n_s,
                                    lambda s, a=a: f"`R[{a}][{s}]` under `P[{a}][{s}]`")
    return out


def from_mdptoolbox(P, R, initial=None, *, atol: float = ROW_SUM_ATOL) -> SurvivalModel:
    """The survival model p = exp(R(s,a) − max R) of pymdptoolbox's ``(P, R)``.

    ``initial``: P(s₀), default uniform (pymdptoolbox has none). Returns a
    :class:`~survival_em.core.model.SurvivalModel`, as every reader does, with
    ``metadata["reward_offset"]`` = c = max R (the largest finite expected reward): a
    finite-horizon value plus T·c is the toolbox's undiscounted total reward, and a discounted
    value plus c/(1 − γ) its discounted value. ``survival`` has the shape of the rewards: (S,)
    for an ``R`` of shape (S,), else (S, A).

    Raises
    ------
    FormatError
        Naming the entry of ``P`` or ``R`` (or ``initial``) for everything
        :class:`SurvivalModel` would refuse, and a finite R − max R below
        :data:`~survival_em.mdp.reward_mdp.MIN_LOG_SURVIVAL` (exp would underflow).
    """
    mats = _transitions(_WHERE, P, atol)
    rewards = _rewards(_WHERE, mats, R)

    def entry(idx):
        if len(idx) == 1:
            return f"`R[{idx[0]}]`"
        if isinstance(R, np.ndarray) and R.dtype != object and R.ndim == 2:
            return f"`R[{idx[0]}, {idx[1]}]`"
        return f"the expected reward R(s={idx[0]}, a={idx[1]}) = Σ_s' P R"

    survival, offset = survival_from_rewards(
        rewards, entry=entry, error=lambda message: FormatError(f"{_WHERE}: {message}"))
    n_s = mats[0].shape[0]
    if initial is None:
        initial = np.full(n_s, 1.0 / n_s)
    metadata = {"name": "pymdptoolbox", "format": "mdptoolbox", "reward_offset": offset,
                "mapping": "survival exp(R(s,a) - reward_offset), R(s,a) = sum over s' of "
                           "P[a][s, s'] R[a][s, s'] (or R as given, shape (S,) or (S, A))"}
    return survival_model(_WHERE, mats, survival, initial, metadata=metadata, atol=atol)
