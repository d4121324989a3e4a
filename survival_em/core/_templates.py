"""Row templates: a matrix whose rows repeat up to a shift, stored once per distinct row (private).

In a world built from local moves (the paper grid, queues, counters) most rows of the
(S·A, S) transition matrix are the same row translated: row s·A + a of the grid reaches
s + o₁, …, s + o₈ with the same eight probabilities for almost every s. Such a row is the
pair (offsets, values) relative to its *anchor* (the state s of a backward row; s'·A for
a row s' of the transpose), and the paper grid's 981,720 rows take 1,368 distinct pairs.

:func:`row_templates` finds them: each row becomes a template number (one or two bytes),
and the templates are stored once, as offsets and float64 values in the row's own storage
order. The kernels then stream 2 bytes per row instead of 5 bytes per non-zero (a 1-byte
codebook code and a 4-byte column index), and they read the templates from cache. The
column of entry k of row i is ``anchor(i)·mul + offset[k]``, its value the stored number
bit for bit, and the sums run in the row's storage order: every product and every sum is
the one the CSR walk makes.

Found by hashing each row's (position, offset, value bits) and checked exactly after: a
row is given the template of the first row with its hash only when the two are equal entry
for entry, so a hash collision can cost the compression, never an answer.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

__all__ = ["RowTemplates", "row_templates", "pays", "TEMPLATES_MAX", "MIN_SHRINK"]

#: At most this many templates (the template number is then a uint16).
TEMPLATES_MAX = 65535
#: Templates are used only when they hold at most 1/MIN_SHRINK of the matrix's non-zeros.
MIN_SHRINK = 8

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


class RowTemplates(NamedTuple):
    """A matrix as template numbers per row and the templates.

    tid: (m,) uint8 or uint16, the template of each row.
    tptr: (n_templates + 1,) int64, template t's entries are tptr[t]:tptr[t+1].
    offsets: (n_entries,) uint64, the column minus anchor·mul, two's complement.
    values: (n_entries,) float64, the stored coefficients.
    mul: the anchor's multiplier (1 for the backward matrix, A for its transpose).
    """

    tid: np.ndarray
    tptr: np.ndarray
    offsets: np.ndarray
    values: np.ndarray
    mul: int


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser, elementwise on uint64 (wrapping)."""
    x = (x ^ (x >> np.uint64(30))) * _M2
    x = (x ^ (x >> np.uint64(27))) * _M3
    return x ^ (x >> np.uint64(31))


def pays(templates: RowTemplates | None, nnz: int, min_shrink: int = MIN_SHRINK) -> bool:
    """Whether the templates hold at most ``nnz / min_shrink`` entries."""
    return templates is not None and int(templates.tptr[-1]) * min_shrink <= nnz


def row_templates(matrix: sp.csr_array, anchor_div: int, mul: int) -> RowTemplates | None:
    """The rows of ``matrix`` as templates relative to the anchor ``(i // anchor_div)·mul``
    of row i, or None when there are more than :data:`TEMPLATES_MAX` (see :func:`pays` for
    whether they are worth reading).

    ``anchor_div, mul`` = ``(A, 1)`` for the (S·A, S) matrix (anchor: the row's state),
    ``(1, A)`` for its (S, S·A) transpose.
    """
    n_rows = matrix.shape[0]
    nnz = matrix.nnz
    if n_rows == 0 or nnz == 0:
        return None
    indptr = matrix.indptr.astype(np.int64)
    lens = np.diff(indptr)
    row_of = np.repeat(np.arange(n_rows, dtype=np.int64), lens)
    offsets = matrix.indices.astype(np.int64) - (row_of // anchor_div) * mul
    del row_of
    bits = matrix.data.view(np.uint64)
    pos = np.arange(nnz, dtype=np.int64) - np.repeat(indptr[:-1], lens)
    with np.errstate(over="ignore"):
        h = _mix(offsets.view(np.uint64) * _M1 + pos.view(np.uint64)) ^ _mix(bits + _M2)
        h = _mix(h + pos.view(np.uint64) * _M3)
        row_hash = np.zeros(n_rows, dtype=np.uint64)
        full = lens > 0
        row_hash[full] = np.add.reduceat(h, indptr[:-1][full])
        row_hash = _mix(row_hash ^ (lens.view(np.uint64) * _M1))
    del h
    keys, first, inverse = np.unique(row_hash, return_index=True, return_inverse=True)
    n_templates = keys.size
    if n_templates > TEMPLATES_MAX:
        return None
    inverse = inverse.reshape(-1)
    rep = first[inverse]                      # the representative row of each row
    if not np.array_equal(lens[rep], lens):   # a collision between lengths
        return None
    src = np.repeat(indptr[rep], lens) + pos  # the representative's entry for each entry
    if not (np.array_equal(offsets[src], offsets) and np.array_equal(bits[src], bits)):
        return None                           # a collision between rows: keep the CSR
    tlens = lens[first]
    tptr = np.zeros(n_templates + 1, dtype=np.int64)
    np.cumsum(tlens, out=tptr[1:])
    take = np.repeat(indptr[first], tlens) + (np.arange(tptr[-1]) - np.repeat(tptr[:-1], tlens))
    tid = inverse.astype(np.uint8 if n_templates <= 256 else np.uint16)
    return RowTemplates(tid, tptr, np.ascontiguousarray(offsets[take]).view(np.uint64),
                        np.ascontiguousarray(matrix.data[take]), int(mul))
