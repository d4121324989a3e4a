"""evaluate's forward step, three ways (private; survival_em.mdp.inference is its user).

``d' = Pᵀ w`` and ``log Pᵀ e^{log w}`` for the weights w = d·π of a step: the fused numba
kernels over all of Pᵀ, the rows of P of the few weighted (s, a) only (a deterministic
policy on the paper grid reaches ~300 of 196,344 states), or the scipy products with the
exact rule for low rows. Every way makes the same sums in the same order
(tests/mdp/test_inference_shortcuts.py).
"""

from __future__ import annotations

import numpy as np

from survival_em.core import backups as bk
from survival_em.core import kernels as _kernels
from survival_em.core import sparse as _sparse
from survival_em.core.model import SurvivalModel

#: The forward step restricted to the weighted (s, a) when they are at most this share of S·A.
SUPPORT_SHARE = 1 / 8


def _forward_step(model: SurvivalModel, weights: np.ndarray, log_w: np.ndarray, top: float,
                  scaled: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``d' = Pᵀ w`` and ``log Pᵀ e^{log w}`` (``scaled = e^{log w − top}``): the numpy
    backend's forward step (the numba backend's evaluate calls :func:`_fused_forward`).

    Three ways, the same sums in the same order (equal bitwise to the fused kernel's products:
    tests/mdp/test_inference_shortcuts.py):

    * every (s, a) weighted: the fused kernel, one read of Pᵀ;
    * at most :data:`SUPPORT_SHARE` of them (a deterministic policy on the paper grid reaches
      ~300 of 196,344 states): the rows of P of the weighted (s, a) only, ``P[rows]ᵀ w[rows]``
      (each output adds its terms in increasing (s, a) as Pᵀ's rows do; the left-out terms are
      exact zeros), the rows below ``EXACT_BELOW`` that a finite input reaches recomputed
      exactly, the others exactly −inf (as :func:`~survival_em.core.sparse.log_finish`);
    * else the scipy products and ``log_finish``. The kernel's exact fallback would take log
      of every non-zero of a row that no weighted (s, a) reaches.
    """
    unweighted = np.isneginf(log_w)
    if not unweighted.any():
        return _kernels.forward_step(model, weights, log_w, top, scaled)
    live = (~unweighted | (weights > 0)).reshape(-1)
    n_live = int(np.count_nonzero(live))
    if n_live > SUPPORT_SHARE * live.size:
        return (_kernels.matvec(model, weights.reshape(-1), "forward"),
                bk.log_push_forward(model, log_w, top, scaled))
    return _support_forward(model, weights, log_w, top, scaled, live)


def _support_forward(model, weights, log_w, top, scaled, live):
    """:func:`_forward_step` from the rows of P of the (s, a) in ``live`` only."""
    rows = np.flatnonzero(live)
    sub_t = model.transition_matrix[rows].T  # (S, n_live), the columns in increasing (s, a)
    return sub_t @ weights.reshape(-1)[rows], _support_log(model, sub_t, rows, log_w, top, scaled)


#: log 1e-300: evaluate_scale's smallest scaled value times the smallest coefficient above it
#: cannot underflow to 0.
_LOG_NO_UNDERFLOW = float(np.log(1e-300))


def _fused_forward(model: SurvivalModel, x2: np.ndarray, log_w: np.ndarray, top: float,
                   low: float, rows: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_forward_step` on the numba kernels' interleaved ``x2`` = (w, e^{log w − top}).

    ``rows``: the live (s, a), when at most :data:`SUPPORT_SHARE` of them (else None): P's
    rows of those only, scattered. Else one read of Pᵀ; when no finite input's product with
    a coefficient can underflow (``low``, the smallest scaled value of a finite log w, times
    the smallest coefficient is > 1e-300), a row summing to exactly 0 reaches only −inf
    inputs and is −inf without its exact walk.
    """
    if rows is not None:
        return _kernels.support_forward(model, rows, x2, log_w, top)
    zero_dead = low == np.inf or (
        low > 0 and float(np.log(low)) + model.forward_operator.log_min_coefficient > _LOG_NO_UNDERFLOW)
    return _kernels.forward_fused(model, x2, log_w, top, zero_dead)


def _support_log(model, sub_t, rows, log_w, top, scaled) -> np.ndarray:
    """``log Pᵀ e^{log w}`` from the columns ``rows`` (every finite log w among them)."""
    y = sub_t @ scaled.reshape(-1)[rows]
    with np.errstate(divide="ignore"):
        log_d = np.log(y)
    log_d += top
    low = np.flatnonzero(y < _sparse.EXACT_BELOW)
    if low.size:
        finite = np.isfinite(log_w.reshape(-1)[rows]).astype(np.float64)
        low = low[(sub_t @ finite)[low] > 0]  # reached by a finite input: exact; else −inf
        if low.size:
            log_d[low] = _sparse.exact_rows(model.forward_operator.matrix, low, log_w.reshape(-1))
    return log_d


def _log_forward(model: SurvivalModel, log_w: np.ndarray) -> np.ndarray:
    """``log Pᵀ e^{log w}`` alone (``log w`` not all −inf): the support path of
    :func:`_forward_step` when few (s, a) are finite, else the scipy product and log_finish."""
    top = float(np.max(log_w))
    scaled = np.exp(log_w - top)
    finite = np.isfinite(log_w).reshape(-1)
    if np.count_nonzero(finite) > SUPPORT_SHARE * finite.size:
        return bk.log_push_forward(model, log_w, top, scaled)
    rows = np.flatnonzero(finite)
    return _support_log(model, model.transition_matrix[rows].T, rows, log_w, top, scaled)
