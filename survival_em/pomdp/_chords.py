"""The sawtooth's chords over a growing point set: one kernel for a block of queries (Q9 §8).

For a query row u (a belief, unnormalised) and points b_i with upper values, the chord of b_i is
formed only where supp b_i ⊆ supp u (else κ_i = 0 and the chord is u·cup, which the caller's
minimum already holds); :meth:`Supports.chords` returns min_i of the chords per row, by numba
(CSR supports and 64-bit masks) or numpy (dense 0/1 supports), the same formula pair by pair
(tests/pomdp/test_bounds_search_kernels.py compares the two and a pair-by-pair reference).
"""

from __future__ import annotations

import numpy as np

try:  # numba is optional (the ``fast`` extra): chords_numpy computes the same numbers
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without numba
    HAVE_NUMBA = False
else:
    HAVE_NUMBA = True

__all__ = ["Rows", "Supports", "chords_numpy", "chords_numba", "HAVE_NUMBA"]


class Rows:
    """An append-only 2-D array."""

    def __init__(self, width: int, dtype=np.float64):
        self.data, self.n = np.empty((8, width), dtype=dtype), 0

    def add(self, row) -> int:
        if self.n == len(self.data):
            self.data = np.concatenate([self.data, np.empty_like(self.data)])
        self.data[self.n] = row
        self.n += 1
        return self.n - 1

    @property
    def view(self) -> np.ndarray:
        return self.data[:self.n]


class Supports:
    """The points' supports and 1/b_i(s) there: CSR rows and bit masks (numba), dense rows
    (numpy)."""

    def __init__(self, width: int):
        self.idx, self.inv, self.val = np.empty(64, dtype=np.int64), np.empty(64), np.empty(64)
        self.ptr, self.n, self.nnz = np.zeros(9, dtype=np.int64), 0, 0
        self.masks = Rows(-(-width // 64), dtype=np.uint64)
        self.dense, self.dense_inv, self.rows = Rows(width), Rows(width), Rows(width)

    def add(self, b: np.ndarray) -> None:
        sup = b > 0
        idx = np.flatnonzero(sup)
        end = self.nnz + len(idx)
        while end > len(self.idx):
            self.idx = np.concatenate([self.idx, np.empty_like(self.idx)])
            self.inv = np.concatenate([self.inv, np.empty_like(self.inv)])
            self.val = np.concatenate([self.val, np.empty_like(self.val)])
        if self.n + 2 > len(self.ptr):
            self.ptr = np.concatenate([self.ptr, np.zeros_like(self.ptr)])
        self.idx[self.nnz:end], self.inv[self.nnz:end], self.val[self.nnz:end] = idx, 1.0 / b[idx], b[idx]
        self.n, self.nnz = self.n + 1, end
        self.ptr[self.n] = end
        mask = np.zeros(self.masks.data.shape[1], dtype=np.uint64)
        np.bitwise_or.at(mask, idx >> 6, np.left_shift(np.uint64(1), (idx & 63).astype(np.uint64)))
        self.masks.add(mask)
        self.dense.add(sup.astype(np.float64))
        self.dense_inv.add(np.where(sup, 1.0 / np.where(sup, b, 1.0), np.inf))
        self.rows.add(b)

    def chords(self, u: np.ndarray, base: np.ndarray, extra: np.ndarray, scale, numba: bool):
        """min over the points i with supp b_i ⊆ supp u_q of the chord at row q (+inf where
        none): T·J_T (``scale`` None) base_q − κ_qi extra_i; log P (``scale`` = (ĉ rows, m))
        max(base_q − κ_qi b_i·ĉ_q + p, p) with p = κ_qi e^{extra_i − m_q}, linear on the row's
        scale (rows with m_q = −inf are skipped)."""
        hat, m = scale if scale is not None else (np.zeros((1, 1)), np.zeros(1))
        if numba:
            points = (self.ptr[:self.n + 1], self.idx[:self.nnz], self.inv[:self.nnz],
                      self.val[:self.nnz], self.masks.view)
            return chords_numba(np.ascontiguousarray(u), points, (base, extra),
                                (np.ascontiguousarray(hat), m), scale is not None)
        return chords_numpy(u, (self.rows.view, self.dense.view, self.dense_inv.view), base,
                            extra, scale)


def chords_numpy(u, points, base, extra, scale) -> np.ndarray:
    """:meth:`Supports.chords` from the points' dense rows ``points`` = (b_i, their 0/1
    supports, 1/b_i(s) there and +inf elsewhere); u ≥ 0."""
    pts, support, inv = points
    out = np.full(len(u), np.inf)
    q, i = np.nonzero(((u == 0).astype(np.float64) @ support.T) == 0)  # q ascending
    if scale is not None:
        hat, m = scale
        keep = np.isfinite(m[q])
        q, i = q[keep], i[keep]
    if not q.size:
        return out
    on = support[i] > 0
    with np.errstate(invalid="ignore"):  # 0·inf off the support
        kappa = np.where(on, u[q] * inv[i], np.inf).min(axis=1)
    if scale is None:
        saw = base[q] - kappa * extra[i]
    else:
        dot = np.einsum("ij,ij->i", pts[i], hat[q])
        point = kappa * np.exp(extra[i] - m[q])
        saw = np.maximum(base[q] - kappa * dot + point, point)
    first = np.flatnonzero(np.r_[True, q[1:] != q[:-1]])
    out[q[first]] = np.minimum.reduceat(saw, first)
    return out


if HAVE_NUMBA:
    @njit(cache=True, nogil=True)
    def chords_numba(u, points, values, scale, survival):  # pragma: no cover - compiled; tested against numpy
        """:func:`chords_numpy` from ``points`` = (ptr, idx, inv, val, masks), the points' CSR
        rows (``idx[ptr[i]:ptr[i+1]]``, ``inv`` = 1/b_i and ``val`` = b_i there) and support bit
        masks (state s: bit s % 64 of word s // 64), ``values`` = (base, extra) and ``scale`` =
        (ĉ rows, m): a chord is formed only where the masks say supp b_i ⊆ supp u_q."""
        ptr, idx, inv, val, masks = points
        base, extra = values
        hat, m = scale
        n_q, n = u.shape
        n_pts, n_w = len(ptr) - 1, masks.shape[1]
        out = np.full(n_q, np.inf)
        row = np.zeros(n_w, dtype=np.uint64)
        one = np.uint64(1)
        for q in range(n_q):
            if survival and not np.isfinite(m[q]):
                continue
            row[:] = 0
            for s in range(n):
                if u[q, s] != 0.0:
                    row[s >> 6] |= one << np.uint64(s & 63)
            best = np.inf
            for i in range(n_pts):
                inside = True
                for w in range(n_w):
                    if masks[i, w] & ~row[w]:
                        inside = False
                        break
                if not inside:
                    continue
                k = np.inf
                for j in range(ptr[i], ptr[i + 1]):
                    x = u[q, idx[j]] * inv[j]
                    if x < k:
                        k = x
                if survival:
                    dot = 0.0
                    for j in range(ptr[i], ptr[i + 1]):
                        dot += hat[q, idx[j]] * val[j]
                    point = k * np.exp(extra[i] - m[q])
                    saw = max(base[q] - k * dot + point, point)
                else:
                    saw = base[q] - k * extra[i]
                if saw < best:
                    best = saw
            out[q] = best
        return out
else:  # pragma: no cover - exercised only without numba
    def chords_numba(*args):
        raise RuntimeError("numba is not installed")
