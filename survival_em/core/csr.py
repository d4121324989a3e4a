"""Sparse input made safe (private): the raw CSR/CSC/COO/BSR arrays checked before scipy runs.

scipy's compiled kernels (``sum_duplicates``, ``tocsr``, products) trust ``indices`` and
``indptr``: an index of -1 or 10⁸ reads or writes outside the buffers, giving a plausible
wrong number or a segfault. Every sparse matrix that enters survival_em passes
:func:`safe_sparse` (or :func:`check_compressed` for arrays read from a file) first.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_real_dtype
from survival_em.core.errors import ModelError

__all__ = ["adopt_canonical", "canonical_csr", "check_compressed", "interleave_rows",
           "safe_sparse"]


def canonical_csr(matrix, shape: tuple[int, int]) -> sp.csr_array:
    """A float64 CSR copy with sorted, summed, non-zero entries; ``matrix`` must already have
    passed :func:`safe_sparse` (scipy's C++ kernels trust the index arrays)."""
    m = sp.csr_array(matrix, dtype=np.float64, copy=True)  # never modify the caller's arrays
    m.sum_duplicates()
    m.sort_indices()
    m.eliminate_zeros()
    index_dtype = _index_dtype(m.nnz, *shape)
    return sp.csr_array(
        (m.data, m.indices.astype(index_dtype), m.indptr.astype(index_dtype)), shape=shape
    )


def interleave_rows(mats: list[sp.csr_array], n_states: int) -> sp.csr_array:
    """The (S·A, S) matrix whose row s·A + a is row s of ``mats[a]``, each of ``mats`` a
    canonical (S, S) CSR (:func:`canonical_csr`), so the result is canonical too.

    Built from the arrays directly (each entry moved once), instead of scipy's ``vstack``,
    a row permutation and a re-canonicalisation (several passes and copies).
    """
    n_a = len(mats)
    lengths = np.stack([np.diff(m.indptr) for m in mats], axis=1).reshape(-1)
    nnz = int(lengths.sum())
    index_dtype = _index_dtype(nnz, n_states * n_a, n_states)
    indptr = np.zeros(n_states * n_a + 1, dtype=np.int64)
    np.cumsum(lengths, out=indptr[1:])
    data = np.empty(nnz)
    indices = np.empty(nnz, dtype=index_dtype)
    for a, m in enumerate(mats):
        # entry k of row s of mats[a] goes to indptr[s·A + a] + (k − m.indptr[s])
        start = indptr[a:-1:n_a] - m.indptr[:-1]
        dest = np.repeat(start, np.diff(m.indptr)) + np.arange(m.nnz)
        data[dest] = m.data
        indices[dest] = m.indices
    return sp.csr_array((data, indices, indptr.astype(index_dtype)),
                        shape=(n_states * n_a, n_states))


def _index_dtype(*sizes: int):
    """int32 when every size (non-zeros, rows, columns) fits in it, else int64."""
    return np.int32 if max(sizes) < np.iinfo(np.int32).max else np.int64


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _check_index_array(name: str, what: str, arr, error=ModelError) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.dtype.kind not in "iu":
        raise error(f"`{name}` has {what} of dtype {arr.dtype}: expected integers")
    if arr.ndim != 1:
        raise error(f"`{name}` has {what} of shape {arr.shape}: expected one dimension")
    return arr


def check_compressed(name: str, data, indices, indptr, n_major: int, n_minor: int, *,
                     error=ModelError) -> None:
    """Raise unless (data, indices, indptr) is a well-formed compressed (CSR/CSC) structure of
    ``n_major`` rows over ``n_minor`` columns: integer index arrays, ``indptr`` of length
    ``n_major + 1`` from 0, non-decreasing, ending at ``len(indices) == len(data)``, and every
    index in ``0 .. n_minor - 1``. Out-of-range indices would make scipy read or write outside
    its buffers (a wrong number or a segfault), so this runs before any scipy call."""
    indptr = _check_index_array(name, "`indptr`", indptr, error)
    indices = _check_index_array(name, "`indices`", indices, error)
    data = np.asarray(data)
    if data.ndim != 1:
        raise error(f"`{name}` has data of shape {data.shape}: expected one dimension")
    check_real_dtype(name, data.dtype, error)
    if indptr.shape != (n_major + 1,):
        raise error(f"`{name}` has `indptr` of length {indptr.size}: expected {n_major + 1} "
                    f"(rows + 1)")
    if indptr[0] != 0:
        raise error(f"`{name}` has `indptr[0]` = {int(indptr[0])}: expected 0")
    steps = np.diff(indptr.astype(np.int64) if indptr.dtype.kind == "u" else indptr)
    if (steps < 0).any():
        k = _first(steps < 0)
        raise error(f"`{name}` has `indptr[{k + 1}]` = {int(indptr[k + 1])} < `indptr[{k}]` = "
                    f"{int(indptr[k])}: row pointers must not decrease")
    if int(indptr[-1]) != indices.size or indices.size != data.size:
        raise error(f"`{name}` has `indptr[-1]` = {int(indptr[-1])}, {indices.size} indices and "
                    f"{data.size} values: the three must agree")
    if indices.size and (int(indices.min()) < 0 or int(indices.max()) >= n_minor):
        bad = (indices < 0) | (indices >= n_minor)  # only to name the first bad entry
        k = _first(bad)
        raise error(f"`{name}` has index {int(indices[k])} at stored entry {k}: expected "
                    f"0 .. {n_minor - 1}")


def safe_sparse(name: str, matrix) -> sp.csr_array:
    """A scipy sparse ``matrix`` as CSR after checking its raw arrays (any format)."""
    if matrix.ndim != 2:
        raise ModelError(f"`{name}` is a sparse array of shape {matrix.shape}: expected 2-D")
    check_real_dtype(name, matrix.dtype, ModelError)
    n_rows, n_cols = (int(x) for x in matrix.shape)
    fmt = matrix.format
    if fmt in ("csr", "csc"):
        major, minor = (n_rows, n_cols) if fmt == "csr" else (n_cols, n_rows)
        check_compressed(name, matrix.data, matrix.indices, matrix.indptr, major, minor)
    elif fmt == "bsr":
        r, c = matrix.blocksize
        data = np.asarray(matrix.data)
        if data.ndim != 3 or data.shape[1:] != (r, c) or n_rows % r or n_cols % c:
            raise ModelError(f"`{name}` is a BSR matrix with inconsistent blocks {data.shape}")
        check_compressed(name, np.empty(data.shape[0]), matrix.indices, matrix.indptr,
                         n_rows // r, n_cols // c)
    else:
        if fmt != "coo":
            matrix = matrix.tocoo()  # lil, dok, dia: built in Python/numpy, safe to convert
        row, col = matrix.coords if hasattr(matrix, "coords") else (matrix.row, matrix.col)
        row = _check_index_array(name, "row indices", row)
        col = _check_index_array(name, "column indices", col)
        data = np.asarray(matrix.data)
        if not row.size == col.size == data.size:
            raise ModelError(f"`{name}` has {row.size} rows, {col.size} columns and {data.size} "
                             "values: they must agree")
        for idx, n, what in ((row, n_rows, "row"), (col, n_cols, "column")):
            bad = (idx < 0) | (idx >= n)
            if bad.any():
                k = _first(bad)
                raise ModelError(f"`{name}` has {what} index {int(idx[k])} at stored entry {k}: "
                                 f"expected 0 .. {n - 1}")
    return canonical_csr(matrix, (n_rows, n_cols))


def adopt_canonical(name: str, matrix) -> sp.csr_array:
    """``matrix``'s own arrays as a CSR, without a copy, when it already is what
    :func:`safe_sparse` would make of it: a CSR of float64 values with one integer index dtype,
    well formed (:func:`check_compressed`), sorted and summed (scipy's own check, no temporary
    of the matrix's length) and without stored zeros. Anything else gets :func:`safe_sparse`'s
    copy. For a matrix of hundreds of millions of entries, the copy would be the build's peak."""
    if not (sp.issparse(matrix) and matrix.format == "csr" and matrix.dtype == np.float64
            and matrix.indices.dtype == matrix.indptr.dtype
            and matrix.indptr.dtype in (np.int32, np.int64)):
        return safe_sparse(name, matrix)
    n_rows, n_cols = (int(x) for x in matrix.shape)
    check_compressed(name, matrix.data, matrix.indices, matrix.indptr, n_rows, n_cols)
    adopted = sp.csr_array((matrix.data, matrix.indices, matrix.indptr), shape=(n_rows, n_cols),
                           copy=False)
    if not adopted.has_canonical_format or not np.all(adopted.data):  # unsorted, duplicate, 0
        return safe_sparse(name, matrix)
    for arr in (matrix.data, matrix.indices, matrix.indptr):  # the caller's handles too
        arr.flags.writeable = False
    return adopted
