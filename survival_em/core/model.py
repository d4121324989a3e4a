"""The finite survival POMDP: validated, immutable data and no algorithms.

Axis conventions (used by every module of the package)
------------------------------------------------------
========================  ====================================================
``transitions[a, s, s']``  P(s' | s, a) (input form; dense ``(A, S, S)`` or a
                           sequence of ``A`` sparse ``(S, S)`` matrices)
``transition_matrix``      the same numbers as one CSR matrix of shape
                           ``(S*A, S)``, row ``s*A + a`` holding P(· | s, a)
``survival[s]``            P(A_{t+1} = 1 | s_t = s)      (or ``survival[s, a]``
                           for the paper's footnote, P(A_{t+1} = 1 | s_t, a_t))
``reward[s, a]``           log survival[s(, a)]: the paper's r_t, always (S, A)
``observations[s, o]``     P(o | s); absent means fully observed
``initial[s]``             P(s_0 = s)
``policy[t, s, a]``        π_t(a | s), time-varying; ``policy[s, a]`` stationary;
                           ``policy[o, a]`` / ``policy[t, o, a]`` observation-based
========================  ====================================================

Nothing here is renormalised or clamped: input that is not a distribution
within ``atol`` raises :class:`~survival_em.core.errors.ModelError`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp

from survival_em.core import sparse as _sparse
from survival_em.core.checks import check_tolerance, real_array
from survival_em.core.csr import adopt_canonical as _adopt_canonical
from survival_em.core.csr import canonical_csr as _canonical_csr
from survival_em.core.csr import interleave_rows as _interleave_rows
from survival_em.core.csr import safe_sparse as _safe_sparse
from survival_em.core.errors import ModelError

__all__ = ["SurvivalModel", "ROW_SUM_ATOL"]

#: Default tolerance on |Σ row - 1| for every distribution a model holds.
ROW_SUM_ATOL = 1e-12


def _fmt_index(idx: tuple) -> str:
    return ", ".join(str(int(i)) for i in idx)


def _check_finite_nonneg(name: str, values: np.ndarray, index_of) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ModelError(f"`{name}[{_fmt_index(index_of(k))}]` is {float(values[k])!r}: not finite")
    neg = values < 0
    if neg.any():
        k = int(np.flatnonzero(neg)[0])
        raise ModelError(
            f"`{name}[{_fmt_index(index_of(k))}]` is {float(values[k])!r}: probabilities are >= 0"
        )


def _check_rows_sum_to_one(name: str, sums: np.ndarray, index_of, atol: float) -> None:
    err = np.abs(sums - 1.0)
    worst = int(np.argmax(err)) if err.size else 0
    if err.size and err[worst] > atol:
        raise ModelError(
            f"`{name}[{_fmt_index(index_of(worst))}]` sums to {float(sums[worst])!r}, not 1 "
            f"(|error| {err[worst]:.3g} > atol {atol:g}; the worst row; nothing is renormalised)"
        )


def validated_transition_matrix(transitions, atol: float, copy: bool = True) -> tuple[sp.csr_array, int, int]:
    """Validate ``transitions`` and stack it into the ``(S*A, S)`` CSR matrix.

    Accepted: a dense ``(A, S, S)`` array; a sequence of ``A`` (sparse or dense)
    ``(S, S)`` matrices; or one sparse ``(S*A, S)`` matrix already in the stacked
    layout (row ``s*A + a``), which is used as it is (no reordering), and with ``copy=False``
    adopted without a copy when it is already canonical (:func:`~survival_em.core.csr.adopt_canonical`).
    The checks need no temporary of the matrix's length beyond a byte per entry.
    """
    if sp.issparse(transitions) and transitions.ndim == 2:
        rows_total, n_states = transitions.shape
        if n_states == 0 or rows_total % n_states:
            raise ModelError(
                f"`transitions` has shape {transitions.shape}: a stacked matrix must be (S*A, S)"
            )
        n_actions = rows_total // n_states
        stacked = (_safe_sparse if copy else _adopt_canonical)("transitions", transitions)
    else:
        stacked, n_states, n_actions = _stack(transitions)

    def entry(k):  # stacked non-zero k -> (a, s, s')
        row = int(np.searchsorted(stacked.indptr, k, side="right")) - 1
        return (row % n_actions, row // n_actions, stacked.indices[k])

    _check_finite_nonneg("transitions", stacked.data, entry)
    lengths = np.diff(stacked.indptr)
    sums = np.zeros(stacked.shape[0])
    filled = lengths > 0
    if filled.any():  # per-row sums in storage order (reduceat: one pass, no row array)
        sums[filled] = np.add.reduceat(stacked.data, stacked.indptr[:-1][filled])
    _check_rows_sum_to_one(
        "transitions", sums, lambda r: (r % n_actions, r // n_actions), atol)
    return stacked, n_states, n_actions


def _stack(transitions) -> tuple[sp.csr_array, int, int]:
    if isinstance(transitions, str | bytes):
        raise ModelError(f"`transitions` is a {type(transitions).__name__}: expected numbers")
    if isinstance(transitions, np.ndarray) or not isinstance(transitions, Sequence):
        dense = real_array("transitions", transitions, ModelError)
        if dense.ndim != 3 or dense.shape[1] != dense.shape[2]:
            raise ModelError(
                f"`transitions` has shape {dense.shape}: expected (A, S, S), a sequence "
                "of A sparse (S, S) matrices, or a stacked sparse (S*A, S) matrix"
            )
        mats = [dense[a] for a in range(dense.shape[0])]
    else:
        mats = [_safe_sparse(f"transitions[{a}]", m) if sp.issparse(m)
                else real_array(f"transitions[{a}]", m, ModelError)
                for a, m in enumerate(transitions)]
    if not mats:
        raise ModelError("`transitions` is empty: need at least one action")
    n_actions = len(mats)
    n_states = mats[0].shape[0] if mats[0].ndim == 2 else 0
    if n_states == 0:
        raise ModelError("`transitions` has 0 states")
    for a, mat in enumerate(mats):
        if mat.ndim != 2 or mat.shape != (n_states, n_states):
            raise ModelError(
                f"`transitions[{a}]` has shape {mat.shape}: expected ({n_states}, {n_states})"
            )
    # Interleave: row s*A + a of the result is row s of action a.
    canonical = [_canonical_csr(m, (n_states, n_states)) for m in mats]
    return _interleave_rows(canonical, n_states), n_states, n_actions


def _row_cumsum(matrix: sp.csr_array) -> np.ndarray:
    """The running sum of each CSR row's data, restarted at every row (so a small
    probability late in the matrix keeps its full precision), by row-length groups."""
    lengths = np.diff(matrix.indptr)
    out = np.empty_like(matrix.data)
    for length in np.unique(lengths):
        if length == 0:
            continue
        rows = np.flatnonzero(lengths == length)
        idx = matrix.indptr[rows][:, None] + np.arange(length)[None, :]
        out[idx] = np.cumsum(matrix.data[idx], axis=1)
    return out


def _readonly(x: np.ndarray) -> np.ndarray:
    x = np.array(x, copy=True)
    x.flags.writeable = False
    return x


def _labels(name: str, labels, n: int) -> np.ndarray | None:
    if labels is None:
        return None
    try:
        arr = np.asarray(labels)
        if arr.dtype == object:
            arr = np.asarray([str(x) for x in labels])
    except (ValueError, TypeError) as exc:
        raise ModelError(f"`{name}` is not a rectangular array ({exc})") from None
    if arr.dtype.hasobject:  # a structured dtype with an object field: pickled, unreadable
        raise ModelError(f"`{name}` has dtype {arr.dtype} with an object field: use strings or "
                         "numbers (a saved model is read with allow_pickle=False)")
    if arr.shape[:1] != (n,):
        raise ModelError(f"`{name}` has {arr.shape[:1] or 'no'} entries: expected {n}")
    return _readonly(arr)


def _metadata(metadata) -> dict:
    if metadata is None:
        return {}
    if not isinstance(metadata, Mapping):
        raise ModelError(f"`metadata` is a {type(metadata).__name__}: expected a mapping")
    try:
        json.dumps(metadata, sort_keys=True)  # as save_model writes it
    except (TypeError, ValueError) as exc:  # ValueError: a circular reference
        raise ModelError(f"`metadata` is not JSON-serialisable: {exc}") from None
    return dict(metadata)


class SurvivalModel:
    """A finite survival POMDP (an MDP when ``observations`` is None).

    Parameters
    ----------
    transitions : array (A, S, S) or sequence of A sparse (S, S) matrices
        ``transitions[a][s, s'] = P(s' | s, a)``; every row sums to 1 within ``atol``.
    survival : array (S,) or (S, A)
        ``P(A_{t+1} = 1 | s_t)`` (or ``| s_t, a_t``), each in [0, 1]: the
        reward is ``log survival``, and 0 (sure death) has reward ``log 0 = -inf``
        (every recursion is exact in the extended reals: proofs/recursions.md §8).
    initial : array (S,)
        ``P(s_0)``, on the simplex within ``atol``.
    observations : array or sparse (S, O), optional
        ``P(o | s)``; None means fully observed (then ``n_observations == S``
        and the observation of ``s`` is ``s``).
    state_labels, action_labels, observation_labels : array-like, optional
        One entry per state / action / observation (any non-object dtype, e.g.
        a structured array whose fields decode a state); an object field is refused.
    metadata : mapping, optional
        JSON-serialisable facts about the model (builder parameters, ...): checked here, so
        :func:`~survival_em.formats.npz.save_model` can always write it.
    atol : float
        Tolerance on every row sum (default :data:`ROW_SUM_ATOL` = 1e-12): finite and >= 0.
    copy : bool
        True (default): the model keeps copies of the arrays it is given. False: a stacked
        ``(S·A, S)`` CSR that is already canonical (float64, sorted, summed, no stored zero,
        one index dtype) is adopted as it is, its arrays made read-only and shared with the
        caller, so a large model is never held twice; any other input is still copied.

    Raises
    ------
    ModelError
        Naming the argument, the index and the value of the first defect.

    Notes
    -----
    Every numeric argument must hold real numbers: integer or float dtypes (converted to
    float64). Booleans, complex numbers, strings, objects and ragged nesting raise
    :class:`ModelError`. A sparse argument's raw arrays are checked before scipy touches them:
    integer ``indices``/``indptr``, ``indptr`` of length rows + 1, from 0, non-decreasing,
    ending at ``nnz``, and every index inside the shape.
    """

    def __init__(
        self,
        transitions,
        survival,
        initial,
        observations=None,
        *,
        state_labels=None,
        action_labels=None,
        observation_labels=None,
        metadata: Mapping[str, Any] | None = None,
        atol: float = ROW_SUM_ATOL,
        copy: bool = True,
    ):
        atol = check_tolerance("atol", atol, ModelError)
        metadata = _metadata(metadata)
        matrix, n_states, n_actions = validated_transition_matrix(transitions, atol, bool(copy))
        survival = self._validate_survival(survival, n_states, n_actions)
        initial = self._validate_initial(initial, n_states, atol)
        obs = self._validate_observations(observations, n_states, atol)
        self._matrix = matrix
        self._n_states, self._n_actions = n_states, n_actions
        self._survival = _readonly(survival)
        self._initial = _readonly(initial)
        self._observations = obs
        self._n_observations = n_states if obs is None else obs.shape[1]
        self._state_labels = _labels("state_labels", state_labels, n_states)
        self._action_labels = _labels("action_labels", action_labels, n_actions)
        self._observation_labels = _labels(
            "observation_labels", observation_labels, self._n_observations
        )
        self._metadata = metadata
        for arr in (matrix.data, matrix.indices, matrix.indptr):
            arr.flags.writeable = False

    # -- validation -----------------------------------------------------------------
    @staticmethod
    def _validate_survival(survival, n_states: int, n_actions: int) -> np.ndarray:
        p = real_array("survival", survival, ModelError)
        if p.shape not in ((n_states,), (n_states, n_actions)):
            raise ModelError(
                f"`survival` has shape {p.shape}: expected ({n_states},) or "
                f"({n_states}, {n_actions})"
            )
        flat = p.ravel()
        bad = ~np.isfinite(flat) | (flat < 0) | (flat > 1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            idx = np.unravel_index(k, p.shape)
            raise ModelError(
                f"`survival[{_fmt_index(idx)}]` is {float(flat[k])!r}: must lie in [0, 1] "
                "(the reward is log survival; 0 is sure death, reward log 0 = -inf)"
            )
        return p

    @staticmethod
    def _validate_initial(initial, n_states: int, atol: float) -> np.ndarray:
        x = real_array("initial", initial, ModelError)
        if x.shape != (n_states,):
            raise ModelError(f"`initial` has shape {x.shape}: expected ({n_states},)")
        _check_finite_nonneg("initial", x, lambda k: (k,))
        total = x.sum()
        if abs(total - 1.0) > atol:
            raise ModelError(
                f"`initial` sums to {float(total)!r}, not 1 (|error| {abs(total - 1):.3g} > atol "
                f"{atol:g}; nothing is renormalised)"
            )
        return x

    @staticmethod
    def _validate_observations(observations, n_states: int, atol: float):
        if observations is None:
            return None
        if not sp.issparse(observations):
            observations = real_array("observations", observations, ModelError)
        shape = observations.shape
        if len(shape) != 2 or shape[0] != n_states or shape[1] == 0:
            raise ModelError(f"`observations` has shape {shape}: expected ({n_states}, O)")
        obs = (_safe_sparse("observations", observations) if sp.issparse(observations)
               else _canonical_csr(observations, tuple(shape)))
        rows = np.repeat(np.arange(n_states), np.diff(obs.indptr))
        _check_finite_nonneg("observations", obs.data, lambda k: (rows[k], obs.indices[k]))
        sums = np.asarray(obs.sum(axis=1)).ravel()
        _check_rows_sum_to_one("observations", sums, lambda k: (k,), atol)
        for arr in (obs.data, obs.indices, obs.indptr):
            arr.flags.writeable = False
        return obs

    # -- sizes ----------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return self._n_states

    @property
    def n_actions(self) -> int:
        return self._n_actions

    @property
    def n_observations(self) -> int:
        """O; equals S for a fully observed model."""
        return self._n_observations

    @property
    def is_fully_observed(self) -> bool:
        return self._observations is None

    def fully_observed(self) -> SurvivalModel:
        """This model with its observations dropped: the MDP whose agent sees the hidden state.

        The MDP planners (value iteration, the survival DP, the MDP E-steps) refuse a model
        with observations, since their policies read the hidden state; pass this view to ask
        for the fully observed problem on purpose (an upper bound on every observation-based
        policy's value). The view shares every array with this model (nothing is copied or
        re-validated) and is the same object on every call. A fully observed model returns
        itself.
        """
        return self if self._observations is None else self._fully_observed_view

    @cached_property
    def _fully_observed_view(self) -> SurvivalModel:
        view = object.__new__(SurvivalModel)
        view.__dict__.update({k: v for k, v in self.__dict__.items()
                              if k not in ("observation_cdf", "_fully_observed_view")})
        view._observations = None
        view._n_observations = self._n_states
        view._observation_labels = None
        view._metadata = dict(self._metadata, fully_observed_view=True)
        return view

    @property
    def survival_depends_on_action(self) -> bool:
        return self._survival.ndim == 2

    # -- data -----------------------------------------------------------------------
    @property
    def transition_matrix(self) -> sp.csr_array:
        """CSR ``(S*A, S)``; row ``s*A + a`` is P(· | s, a). Read-only."""
        return self._matrix

    def transitions(self, action: int) -> sp.csr_array:
        """P(s' | s, a) for one action as a CSR ``(S, S)`` matrix (a copy)."""
        if isinstance(action, bool) or not isinstance(action, int | np.integer) or not (
                0 <= action < self._n_actions):
            raise ModelError(f"`action` is {action!r}: expected 0 .. {self._n_actions - 1}")
        return sp.csr_array(self._matrix[action :: self._n_actions])

    def dense_transitions(self) -> np.ndarray:
        """``(A, S, S)`` dense array; for small models only."""
        dense = self._matrix.toarray().reshape(self._n_states, self._n_actions, self._n_states)
        return dense.transpose(1, 0, 2).copy()

    @property
    def survival(self) -> np.ndarray:
        """As given: ``(S,)`` or ``(S, A)``."""
        return self._survival

    @cached_property
    def reward(self) -> np.ndarray:
        """``reward[s, a] = log P(A_{t+1} = 1 | s_t = s[, a_t = a])``, always (S, A)."""
        p = self._survival if self._survival.ndim == 2 else self._survival[:, None]
        with np.errstate(divide="ignore"):  # survival 0 (sure death): reward log 0 = -inf
            r = np.broadcast_to(np.log(p), (self._n_states, self._n_actions)).copy()
        r.flags.writeable = False
        return r

    @property
    def initial(self) -> np.ndarray:
        return self._initial

    @cached_property
    def log_initial(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            x = np.log(self._initial)
        x.flags.writeable = False
        return x

    @property
    def observations(self) -> sp.csr_array | None:
        """CSR ``(S, O)`` with P(o | s), or None when fully observed."""
        return self._observations

    @property
    def state_labels(self):
        return self._state_labels

    @property
    def action_labels(self):
        return self._action_labels

    @property
    def observation_labels(self):
        return self._observation_labels

    @property
    def metadata(self) -> dict:
        return dict(self._metadata)

    # -- what the recursions and samplers read (built on first use, then cached) ---------
    @cached_property
    def backward_operator(self) -> _sparse.BlockedCSR:
        """``transition_matrix`` cut into row blocks (one per worker thread) for the backward
        products ``(P v)[s*A + a] = Σ_{s'} P(s'|s,a) v(s')``; the same arrays, no copy."""
        return _sparse.blocked(self._matrix, align=self._n_actions)

    @cached_property
    def forward_operator(self) -> _sparse.BlockedCSR:
        """The transpose, ``(S, S*A)``, in row blocks, for the forward products
        ``d'(s') = Σ_{s,a} P(s'|s,a) w(s,a)`` (built once: a copy of the matrix's size)."""
        t = _canonical_csr(self._matrix.T, (self._n_states, self._n_states * self._n_actions))
        return _sparse.blocked(t)

    @cached_property
    def transition_cdf(self) -> np.ndarray:
        """Per-row running sums of ``transition_matrix.data``, aligned with it: the inverse CDF
        of each row (s, a) for sampling s', without a renormalised copy."""
        return _row_cumsum(self._matrix)

    @cached_property
    def observation_cdf(self) -> np.ndarray | None:
        """Per-row running sums of ``observations.data`` (sampling o given s); None when the
        model is fully observed."""
        return None if self._observations is None else _row_cumsum(self._observations)

    def __repr__(self) -> str:
        kind = "MDP" if self.is_fully_observed else f"POMDP, O={self._n_observations}"
        name = self._metadata.get("name", "SurvivalModel")
        return (
            f"<{name}: S={self._n_states}, A={self._n_actions}, {kind}, "
            f"nnz={self._matrix.nnz}>"
        )
