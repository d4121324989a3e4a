"""The arrays the kernels read, derived once per model and cached (private).

* :func:`codebook` / :func:`matrix_operands`: the (S·A, S) matrix or its transpose as the kernels walk
  it: ``indptr``, the column indices as an unsigned view, and the coefficients either as
  stored or as one- or two-byte codes into a table of the distinct values (bitwise the same);
* :func:`row_excess`: δ = Σ_{s'} P(s'|s,a) − 1 of the stored rows, correctly rounded (and
  :func:`row_excess_operand`, the same through a codebook: the paper grid's 981,720 rows
  have 4 distinct δ, so a step reads 1 byte per row for it instead of 8);
* :func:`survival_table`: P(A = 1 | s, a) as one (S·A,) array.
"""

from __future__ import annotations

import contextlib
import weakref
from typing import NamedTuple

import numpy as np

from survival_em.core._templates import MIN_SHRINK, pays, row_templates

__all__ = ["Rows", "PerRow", "Message", "Correction", "Record", "Policy", "EStepOut", "Weights",
           "CODEBOOK_MAX", "codebook", "use_codebook", "use_templates", "matrix_operands",
           "row_excess", "row_excess_operand", "survival_table", "reward_operand",
           "survival_operand"]

#: Matrices with at most this many distinct coefficients are read through a codebook.
CODEBOOK_MAX = 65536
_USE_CODEBOOK = True
_USE_TEMPLATES = True
_MIN_SHRINK = MIN_SHRINK
_VALUES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def codebook(data: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(codes, table)`` with ``table[codes]`` equal to ``data`` bit for bit, or None when
    ``data`` has more than :data:`CODEBOOK_MAX` distinct values.

    Most models have few distinct transition probabilities (the paper grid: 6 among 8.9
    million non-zeros), so one byte per non-zero replaces eight: the matrix a step streams
    shrinks from 12 to 5 bytes per non-zero (with its 4-byte column index), and the
    coefficient is looked up in a table that stays in L1. The values are compared as bit
    patterns, so the products are those of ``data`` exactly.
    """
    if data.size == 0:
        return None
    bits = data.view(np.uint64)
    # a sample first: a matrix with many distinct values is not sorted in full for nothing
    if np.unique(bits[:: max(1, bits.size // 65536)]).size > CODEBOOK_MAX // 4:
        return None
    table, codes = np.unique(bits, return_inverse=True)
    if table.size > CODEBOOK_MAX:
        return None
    codes = codes.reshape(-1).astype(np.uint8 if table.size <= 256 else np.uint16)
    return codes, table.view(np.float64)


@contextlib.contextmanager
def use_codebook(flag: bool):
    """Read the matrices through their codebook (True, the default) or as stored (tests and
    benchmarks; process-wide, not thread-safe)."""
    global _USE_CODEBOOK
    old, _USE_CODEBOOK = _USE_CODEBOOK, bool(flag)
    try:
        yield
    finally:
        _USE_CODEBOOK = old


def _cached(model, key: str, make):
    """``make()`` under ``key`` in the model's one cache of derived arrays (built on the first
    call; None is a value too)."""
    cache = _VALUES.get(model)
    if cache is None:
        cache = _VALUES.setdefault(model, {})
    if key not in cache:
        cache[key] = make()
    return cache[key]


def _book(model, key: str, data: np.ndarray):
    """The codebook of ``data`` under ``key`` in the model's cache (None: no codebook)."""
    return _cached(model, key, lambda: codebook(data))


@contextlib.contextmanager
def use_templates(flag: bool, min_shrink: int = MIN_SHRINK):
    """Read the matrices through their row templates when they pay (True, the default) or
    row by row (tests and benchmarks; process-wide, not thread-safe). ``min_shrink``: the
    templates are read when they hold at most 1/min_shrink of the non-zeros (1: whenever
    the matrix has them, as the tests do on small models)."""
    global _USE_TEMPLATES, _MIN_SHRINK
    old = _USE_TEMPLATES, _MIN_SHRINK
    _USE_TEMPLATES, _MIN_SHRINK = bool(flag), int(min_shrink)
    try:
        yield
    finally:
        _USE_TEMPLATES, _MIN_SHRINK = old


def _templates(model, which: str, matrix):
    n_a = model.n_actions
    anchor = (n_a, 1) if which == "backward" else (1, n_a)  # (anchor_div, mul)
    return _cached(model, "templates-" + which, lambda: row_templates(matrix, *anchor))


def matrix_operands(model, which: str = "backward"):
    """The model's (S·A, S) matrix (``"backward"``) or its transpose (``"forward"``) as the
    numba kernels walk it: its row templates ``(tid, tptr, offsets, values, mul)`` when it has
    them (:mod:`survival_em.core._templates`) and they are in use, else the CSR
    ``(indptr, indices, values)`` with the indices as an unsigned view and the values through
    the codebook when there is one and the codebook is in use."""
    op = model.backward_operator if which == "backward" else model.forward_operator
    m = op.matrix
    if _USE_TEMPLATES:
        t = _templates(model, which, m)
        if pays(t, m.nnz, _MIN_SHRINK):
            return t
    idx = m.indices.view(np.uint32 if m.indices.dtype == np.int32 else np.uint64)
    book = _book(model, which, m.data) if _USE_CODEBOOK else None
    return m.indptr, idx, (m.data if book is None else book)


def row_excess(model) -> np.ndarray | None:
    """δ(s,a) = Σ_{s'} P(s'|s,a) − 1 of the stored rows, correctly rounded (extended-precision
    row sums); None when every row sums to 1 exactly. Cached per model.

    A backward message shifted by a scalar M, z = V − M, needs P V = P z + M(1 + δ): dropping
    M·δ (|δ| ≤ ~1e-15 for rows normalised in float64) drifts by T²·|r|·|δ|/2 over T steps.
    """
    return _cached(model, "excess", lambda: _row_excess(model))


#: Non-zeros whose extended-precision copy :func:`row_excess` holds at once (64 MiB of long
#: doubles): a copy of the whole ``data`` would be 1.3 times the matrix, at the peak of a run.
EXCESS_CHUNK = 1 << 22


def _row_excess(model) -> np.ndarray | None:
    m = model.transition_matrix
    if np.finfo(np.longdouble).eps < 1e-18:
        # each row reduced alone, in its own order: the rows of one chunk at a time give the
        # same sums as the whole matrix at once
        indptr, n_rows = m.indptr, m.shape[0]
        excess = np.empty(n_rows)
        start = 0
        while start < n_rows:
            stop = int(np.searchsorted(indptr, indptr[start] + EXCESS_CHUNK, side="right")) - 1
            stop = min(max(stop, start + 1), n_rows)
            lo, hi = int(indptr[start]), int(indptr[stop])
            rho = np.add.reduceat(m.data[lo:hi].astype(np.longdouble),
                                  (indptr[start:stop] - lo).astype(np.intp))
            excess[start:stop] = rho - 1
            start = stop
    else:  # pragma: no cover - platforms whose long double is a double
        import math

        excess = np.array([math.fsum(m.data[a:b]) - 1.0
                           for a, b in zip(m.indptr[:-1], m.indptr[1:], strict=True)])
    return excess if np.any(excess != 0) else None


def survival_table(model) -> np.ndarray:
    """P(A = 1 | s, a) as one contiguous (S·A,) array (the model's own numbers, broadcast over
    the actions when survival is per state). Cached per model."""
    p = model.survival if model.survival.ndim == 2 else model.survival[:, None]
    return _cached(model, "survival-table", lambda: np.ascontiguousarray(
        np.broadcast_to(p, (model.n_states, model.n_actions)), dtype=np.float64).reshape(-1))


def row_excess_operand(model):
    """:func:`row_excess` as the numba kernels read it: its codebook when it has one (and the
    codebook is in use), else the array. Not None: call it only when the excess is."""
    excess = row_excess(model)
    book = _book(model, "excess-codes", excess) if _USE_CODEBOOK else None
    return excess if book is None else book


def _per_state(model, key: str, table: np.ndarray):
    """``(table[:, 0],)`` (contiguous) when every column of the (S, A) ``table`` equals the
    first bit for bit (survival per state), else the (S·A,) table. Cached per model."""
    def make():
        first = np.ascontiguousarray(table[:, 0])
        bits = np.ascontiguousarray(table).view(np.uint64)
        same = bool(np.all(bits == first.view(np.uint64)[:, None]))
        return (first,) if same else np.ascontiguousarray(table).reshape(-1)

    return _cached(model, key, make)


def reward_operand(model):
    """r(s, a) = log P(A = 1 | s, a) as the numba kernels read it: the (S,)
    array in a 1-tuple when survival is per state, else the (S·A,) table."""
    return _per_state(model, "reward", model.reward)


def survival_operand(model):
    """P(A = 1 | s, a) as the numba kernels read it, like :func:`reward_operand`."""
    return _per_state(model, "survival", survival_table(model).reshape(model.n_states,
                                                                      model.n_actions))


# --- the argument bundles: what a kernel reads, in small named groups ------------------------
class Rows(NamedTuple):
    """The rows one call walks: the matrix operands (``mat`` below), A, and the states
    ``[lo, hi)`` (rows s·A + a; A = 1 for the transpose's rows)."""
    matrix: tuple
    n_actions: int
    lo: int
    hi: int


class PerRow(NamedTuple):
    """The per-(s, a) operands: the reward log p and the survival p (each an (S·A,) array,
    or a 1-tuple of the (S,) array when it depends on the state only)."""
    reward: object
    survival: object


class Message(NamedTuple):
    """A log-space message z with ``scaled`` = e^{z − top} and ``top`` = max z (in linear
    scale: z, z and 0)."""
    log: np.ndarray
    scaled: np.ndarray
    top: float


class Correction(NamedTuple):
    """The row-sum correction (``survival_em.core.kernels.row_excess``): the rows' excess δ
    (a placeholder when there is none), the shifts of the value and the J column, and
    whether this call applies it."""
    excess: object
    offset: float
    offset_j: float
    applied: bool


class Record(NamedTuple):
    """The E-step's record of the new policy: whether it is kept, its shifted log βₜ₊₁
    with that shift, and the (S, 3) columns (the message, e^{log β − top}, Jₜ₊₁) packed
    for one walk of each row."""
    kept: bool
    log_beta: np.ndarray
    top: float
    columns: np.ndarray


class Policy(NamedTuple):
    """π as (S, A) with log π, or a deterministic policy's actions (S,) with a placeholder."""
    probs: np.ndarray
    log_probs: np.ndarray


class EStepOut(NamedTuple):
    """Where the E-step writes: π_Q and log π_Q (flat (S·A,), the latter only when
    ``write_log``), V, and the record's log β and J (S,)."""
    probs: np.ndarray
    log_probs: np.ndarray
    write_log: bool
    value: np.ndarray
    log_beta: np.ndarray
    j: np.ndarray


class Weights(NamedTuple):
    """evaluate's forward weights: (S·A, 2) columns w and e^{log w − top}, log w, top."""
    pair: np.ndarray
    log: np.ndarray
    top: float
