"""Sparse kernels shared by inference and planning (private).

Two operations carry every recursion of the package:

* ``matvec(op, x)``: ``y = M x`` for a CSR matrix split into row blocks, the
  blocks multiplied on a thread pool (scipy's CSR kernel releases the GIL, so
  two cores read the matrix at once).
* ``log_matvec(op, log_x)``: ``log(M exp(log_x))`` exactly in log space.  The
  fast path shifts by ``max(log_x)`` and uses ``matvec``; rows whose shifted
  result falls below ``EXACT_BELOW`` (so that underflowed or subnormal terms
  could matter) are recomputed by a per-row logsumexp over their non-zeros.
  No value is clamped: a row whose every successor has ``log_x = -inf`` is
  ``-inf``.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

__all__ = ["BlockedCSR", "blocked", "map_blocks", "map_ranges", "matvec", "log_matvec", "log_finish",
           "exact_rows"]

# Rows whose shifted sum is below this are recomputed exactly: every term that
# underflowed is < 2.3e-308, so above the threshold their total relative weight
# is < 1e-50 and the fast result is exact to double precision.
EXACT_BELOW = 1e-250
# Below this many non-zeros a single scipy call beats the thread hand-off.
_PARALLEL_MIN_NNZ = 200_000

_POOL: ThreadPoolExecutor | None = None


def _n_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def thread_pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=_n_threads(), thread_name_prefix="survival_em")
    return _POOL


class BlockedCSR(NamedTuple):
    """A CSR matrix and row blocks that view its arrays (no copy).

    matrix: the whole ``(m, n)`` CSR matrix.
    blocks: CSR matrices over consecutive row ranges, balanced by non-zeros.
    starts: first row of each block, length ``len(blocks) + 1``.
    log_min_coefficient: log of the smallest stored entry (0 when there is none).
    """

    matrix: sp.csr_array
    blocks: tuple
    starts: tuple
    log_min_coefficient: float


def blocked(matrix: sp.csr_array, n_blocks: int | None = None, align: int = 1) -> BlockedCSR:
    """Split a canonical CSR matrix into row blocks of about equal non-zeros.

    Block boundaries fall on multiples of ``align`` (``A`` for the ``(S*A, S)``
    transition matrix, so that each block holds whole states).
    """
    m, n = matrix.shape
    if n_blocks is None:
        n_blocks = _n_threads() if matrix.nnz >= _PARALLEL_MIN_NNZ else 1
    indptr = matrix.indptr
    targets = np.linspace(0, matrix.nnz, n_blocks + 1)
    starts = np.searchsorted(indptr, targets[1:-1], side="left")
    starts = (starts // align) * align
    starts = np.unique(np.concatenate([[0], starts, [m]])).astype(np.int64)
    blocks = []
    for r0, r1 in zip(starts[:-1], starts[1:], strict=True):
        p0, p1 = int(indptr[r0]), int(indptr[r1])
        block = sp.csr_array(
            (matrix.data[p0:p1], matrix.indices[p0:p1], indptr[r0 : r1 + 1] - p0),
            shape=(int(r1 - r0), n),
            copy=False,
        )
        blocks.append(block)
    log_min = float(np.log(matrix.data.min())) if matrix.nnz else 0.0
    return BlockedCSR(matrix, tuple(blocks), tuple(int(s) for s in starts), log_min)


def map_blocks(op: BlockedCSR, x: np.ndarray, fn) -> list:
    """``[fn(r0, r1, M[r0:r1] @ x) for each block]``, the blocks on the thread pool.

    ``fn`` runs in the worker thread, so element-wise work after the product
    (numpy releases the GIL) is split across the cores with it.
    """
    pairs = list(zip(op.starts[:-1], op.starts[1:], strict=True))
    if len(op.blocks) == 1:
        return [fn(0, pairs[0][1], op.blocks[0] @ x)]

    def work(k):
        r0, r1 = pairs[k]
        return fn(r0, r1, op.blocks[k] @ x)

    return [f.result() for f in [thread_pool().submit(work, k) for k in range(len(op.blocks))]]


def map_ranges(n: int, fn, min_size: int = 50_000) -> list:
    """``[fn(lo, hi) for consecutive ranges covering 0 .. n]`` on the thread pool: the
    element-wise work of a step split across the cores (numpy releases the GIL)."""
    k = _n_threads() if n >= min_size else 1
    edges = np.linspace(0, n, k + 1).astype(np.int64)
    if k == 1:
        return [fn(0, n)]
    futures = [thread_pool().submit(fn, int(lo), int(hi)) for lo, hi in zip(edges[:-1], edges[1:],
                                                                       strict=True)]
    return [f.result() for f in futures]


def matvec(op: BlockedCSR, x: np.ndarray) -> np.ndarray:
    """``M @ x`` over the row blocks of ``op``, in parallel when worth it (``x``: (n,) or
    (n, k), k columns from one read of the matrix)."""
    if len(op.blocks) == 1:
        return op.blocks[0] @ x
    out = np.empty((op.matrix.shape[0], *x.shape[1:]), dtype=np.result_type(op.matrix.dtype, x.dtype))

    def store(r0, r1, y):
        out[r0:r1] = y

    map_blocks(op, x, store)
    return out


def exact_rows(matrix: sp.csr_array, rows: np.ndarray, log_x: np.ndarray) -> np.ndarray:
    """Per-row logsumexp of ``log M[r, j] + log_x[j]`` over the non-zeros of ``rows``."""
    sub = matrix[rows]
    counts = np.diff(sub.indptr)
    out = np.full(len(rows), -np.inf)
    nonempty = counts > 0
    if not nonempty.any():
        return out
    with np.errstate(divide="ignore"):
        terms = np.log(sub.data) + log_x[sub.indices]
    offsets = sub.indptr[:-1][nonempty]
    row_max = np.maximum.reduceat(terms, offsets)
    finite = np.isfinite(row_max)
    shift = np.where(finite, row_max, 0.0)
    rep = np.repeat(shift, counts[nonempty])
    sums = np.add.reduceat(np.exp(terms - rep), offsets)
    with np.errstate(divide="ignore"):
        out[nonempty] = np.where(finite, np.log(sums) + shift, row_max)
    return out


def log_matvec(op: BlockedCSR, log_x: np.ndarray, top: float | None = None,
               scaled: np.ndarray | None = None) -> np.ndarray:
    """``log(M @ exp(log_x))``, exact in log space (see the module docstring).

    ``top = max(log_x)`` and ``scaled = exp(log_x − top)`` may be passed when the
    caller has them already.
    """
    if top is None:
        top = float(np.max(log_x))
    if not np.isfinite(top):
        if top == -np.inf:
            return np.full(op.matrix.shape[0], -np.inf)
        raise FloatingPointError("log_matvec: log_x contains +inf or NaN")
    if scaled is None:
        scaled = np.exp(log_x - top)
    return log_finish(op, matvec(op, scaled), log_x, top)


def log_finish(op: BlockedCSR, y: np.ndarray, log_x: np.ndarray, top: float) -> np.ndarray:
    """``log y + top`` for ``y = M exp(log_x − top)``, the rows below ``EXACT_BELOW``
    recomputed exactly (the second half of :func:`log_matvec`; ``top`` finite)."""
    with np.errstate(divide="ignore"):
        out = np.log(y)
    out += top
    low = np.flatnonzero(y < EXACT_BELOW)
    if low.size:
        finite = np.isfinite(log_x)
        if finite.all():
            pass  # y = 0 can only be underflow: every low row gets the exact sum
        elif not finite.any():
            low = low[:0]  # every input is −inf: every row is exactly −inf (log 0 + top)
        elif float(log_x[finite].min()) - top + op.log_min_coefficient > -700.0:
            # No product M[i, j]·exp(log_x[j] − top) with a finite input underflows,
            # so a row with y = 0 has only -inf inputs and is exactly -inf.
            low = low[y[low] > 0]
        else:
            reach = matvec(op, finite.astype(np.float64))
            low = low[reach[low] > 0]
    if low.size:
        out[low] = exact_rows(op.matrix, low, log_x)
    return out
