"""Row templates: a matrix whose rows repeat up to a shift, stored once per distinct row (private).

In a world built from local moves (the paper grid, queues, counters) most rows of the
(S·A, S) transition matrix are the same row translated: row s·A + a of the grid reaches
s + o₁, …, s + o₈ with the same eight probabilities for almost every s. Such a row is the
pair (offsets, values) relative to its *anchor* (the state s of a backward row; s'·A for
a row s' of the transpose), and the paper grid's 981,720 rows take 1,368 distinct pairs.

:func:`row_templates` finds them: each row becomes a template number (two bytes),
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

    tid: (m,) uint16, the template of each row.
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


def _hashes_numpy(matrix, indptr, lens, offsets, bits, pos) -> np.ndarray:
    """Each row's hash of its (position, offset, value bits), wrapping uint64 arithmetic."""
    with np.errstate(over="ignore"):
        h = _mix(offsets.view(np.uint64) * _M1 + pos.view(np.uint64)) ^ _mix(bits + _M2)
        h = _mix(h + pos.view(np.uint64) * _M3)
        row_hash = np.zeros(matrix.shape[0], dtype=np.uint64)
        full = lens > 0
        row_hash[full] = np.add.reduceat(h, indptr[:-1][full])
        return _mix(row_hash ^ (lens.view(np.uint64) * _M1))


try:  # the same hash and the exact check in one pass each (numba is optional)
    from numba import njit as _njit
except ImportError:  # pragma: no cover - exercised only without numba
    _njit = None
else:
    @_njit(cache=True, nogil=True)
    def _nb_mix(x):
        x = (x ^ (x >> np.uint64(30))) * _M2
        x = (x ^ (x >> np.uint64(27))) * _M3
        return x ^ (x >> np.uint64(31))

    @_njit(cache=True, nogil=True)
    def _nb_offset(indices, k, anchor):
        return np.uint64(np.int64(indices[k]) - anchor)

    @_njit(cache=True, nogil=True)
    def _nb_hashes(indptr, indices, bits, anchor_div, mul, out):
        for i in range(out.size):
            lo, hi = indptr[i], indptr[i + 1]
            anchor = np.int64(i // anchor_div) * np.int64(mul)
            acc = np.uint64(0)
            for k in range(lo, hi):
                pos = np.uint64(k - lo)
                h = _nb_mix(_nb_offset(indices, k, anchor) * _M1 + pos) ^ _nb_mix(bits[k] + _M2)
                acc += _nb_mix(h + pos * _M3)
            out[i] = _nb_mix(acc ^ (np.uint64(hi - lo) * _M1))

    @_njit(cache=True, nogil=True)
    def _nb_rows_equal(indptr, indices, bits, anchor_div, mul, rep):
        """Whether every row i equals row rep[i] entry for entry (offsets and value bits)."""
        for i in range(rep.size):
            r = rep[i]
            lo, hi, rlo = indptr[i], indptr[i + 1], indptr[r]
            if hi - lo != indptr[r + 1] - rlo:
                return False
            a_i = np.int64(i // anchor_div) * np.int64(mul)
            a_r = np.int64(r // anchor_div) * np.int64(mul)
            for k in range(hi - lo):
                if (_nb_offset(indices, lo + k, a_i) != _nb_offset(indices, rlo + k, a_r)
                        or bits[lo + k] != bits[rlo + k]):
                    return False
        return True


def _read_only(a: np.ndarray) -> np.ndarray:
    view = a.view()
    view.flags.writeable = False
    return view


def row_templates(matrix: sp.csr_array, anchor_div: int, mul: int,
                  use_numba: bool | None = None) -> RowTemplates | None:
    """The rows of ``matrix`` as templates relative to the anchor ``(i // anchor_div)·mul``
    of row i, or None when there are more than :data:`TEMPLATES_MAX` (see :func:`pays` for
    whether they are worth reading).

    ``anchor_div, mul`` = ``(A, 1)`` for the (S·A, S) matrix (anchor: the row's state),
    ``(1, A)`` for its (S, S·A) transpose. ``use_numba``: hash and check in numba (the
    default when it is installed) or numpy; the same hash, so the same templates.
    """
    n_rows = matrix.shape[0]
    nnz = matrix.nnz
    if n_rows == 0 or nnz == 0:
        return None
    numba_path = (_njit is not None) if use_numba is None else bool(use_numba)
    indptr = matrix.indptr.astype(np.int64)
    lens = np.diff(indptr)
    bits = matrix.data.view(np.uint64)
    if numba_path:
        # read-only views: the (S·A, S) matrix's arrays are read-only, its transpose's are
        # not, and numba compiles a kernel per flag; one flag, one compile
        indices, bits = _read_only(matrix.indices), _read_only(bits)
        row_hash = np.empty(n_rows, dtype=np.uint64)
        _nb_hashes(indptr, indices, bits, anchor_div, mul, row_hash)
    else:
        row_of = np.repeat(np.arange(n_rows, dtype=np.int64), lens)
        offsets = matrix.indices.astype(np.int64) - (row_of // anchor_div) * mul
        del row_of
        pos = np.arange(nnz, dtype=np.int64) - np.repeat(indptr[:-1], lens)
        row_hash = _hashes_numpy(matrix, indptr, lens, offsets, bits, pos)
    keys, first, inverse = np.unique(row_hash, return_index=True, return_inverse=True)
    n_templates = keys.size
    if n_templates > TEMPLATES_MAX:
        return None
    inverse = inverse.reshape(-1)
    rep = first[inverse]                      # the representative row of each row
    if numba_path:
        if not _nb_rows_equal(indptr, indices, bits, anchor_div, mul, rep):
            return None                       # a collision between rows: keep the CSR
    else:
        if not np.array_equal(lens[rep], lens):   # a collision between lengths
            return None
        src = np.repeat(indptr[rep], lens) + pos  # the representative's entry for each entry
        if not (np.array_equal(offsets[src], offsets) and np.array_equal(bits[src], bits)):
            return None                           # a collision between rows: keep the CSR
    tlens = lens[first]
    tptr = np.zeros(n_templates + 1, dtype=np.int64)
    np.cumsum(tlens, out=tptr[1:])
    take = np.repeat(indptr[first], tlens) + (np.arange(tptr[-1]) - np.repeat(tptr[:-1], tlens))
    anchors = np.repeat((first.astype(np.int64) // anchor_div) * mul, tlens)
    t_offsets = matrix.indices[take].astype(np.int64) - anchors
    # always two bytes: one byte for ≤ 256 templates would save 1 byte per row of a step
    # that gathers 8 bytes per non-zero, and would compile every kernel a second time
    tid = inverse.astype(np.uint16)
    return RowTemplates(tid, tptr, t_offsets.view(np.uint64),
                        np.ascontiguousarray(matrix.data[take]), int(mul))
