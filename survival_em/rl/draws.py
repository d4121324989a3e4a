"""The one inverse-CDF draw every sampler of the package makes from a CSR row.

The rule: for a row with entries ``[r0, r1)`` of a CSR matrix and ``cum`` the model's own
per-row running sums of its data (:attr:`~survival_em.core.model.SurvivalModel.transition_cdf`,
:attr:`~survival_em.core.model.SurvivalModel.observation_cdf`, no renormalised copy), a uniform
u ∈ [0, 1) picks the first entry k with ``cum[k] > u·cum[r1 − 1]``, and ``r1 − 1`` when
rounding leaves none (u·total can round up to the total). The draw is ``indices[k]``.

:func:`draw_row` makes it for one row in plain Python (``bisect`` over memoryviews: the
Gymnasium environment and Sarsa step one episode at a time, where a numpy call per draw would
cost more than the draw); :func:`draw_rows` makes it for a batch of rows with numpy (a binary
search vectorised over the rows: log₂ of the widest row passes). They give the same entry for
the same uniform (tested against each other), so every sampler follows the same process.
"""

from __future__ import annotations

from bisect import bisect_right

import numpy as np

__all__ = ["draw_row", "draw_rows"]


def draw_row(indptr, indices, cum, row: int, u: float) -> int:
    """``indices[k]`` for the entry k of CSR row ``row`` that the uniform ``u`` picks.

    ``indptr``, ``indices``, ``cum``: the matrix's arrays (numpy arrays or memoryviews of
    them); ``cum`` aligned with ``indices``.
    """
    r0, r1 = indptr[row], indptr[row + 1]
    k = bisect_right(cum, u * cum[r1 - 1], r0, r1)
    return indices[k if k < r1 else r1 - 1]


def draw_rows(indptr: np.ndarray, indices: np.ndarray, cum: np.ndarray, rows: np.ndarray,
              u: np.ndarray) -> np.ndarray:
    """:func:`draw_row` for each row of ``rows`` with the uniform of the same position of
    ``u``, as int64."""
    lo = indptr[rows].astype(np.int64)
    hi = indptr[rows + 1].astype(np.int64) - 1
    target = u * cum[hi]
    while True:
        open_ = lo < hi
        if not open_.any():
            break
        mid = (lo + hi) // 2
        right = open_ & (cum[mid] <= target)
        left = open_ & ~right
        lo[right] = mid[right] + 1
        hi[left] = mid[left]
    return indices[lo].astype(np.int64)
