"""evaluate's forward step and its per-step work, on either backend.

One step of the forward pass of :func:`survival_em.mdp.inference.evaluate` for the weights
w = d·π of a step: Σ w·r, the largest log w = log f + log π + r, the scaled sum
cₜ = Σ e^{log w − top}, then ``d' = Pᵀ w`` and ``log Pᵀ e^{log w}``.
:func:`evaluation_steps` returns the backend's implementation of those three operations
(:class:`NumpySteps`, the reference, or :class:`NumbaSteps`, the fused kernels), so that the
algorithm code runs one loop whatever the backend.

The forward product itself, three ways: the fused kernel over all of Pᵀ, the rows of P of
the few weighted (s, a) only (a deterministic policy on the paper grid reaches ~300 of
196,344 states), or the scipy products with the exact rule for low rows. Every way makes the
same sums in the same order (tests/mdp/test_inference_shortcuts.py).
"""

from __future__ import annotations

import numpy as np

from survival_em.core import backups as bk
from survival_em.core import kernels as _kernels
from survival_em.core import sparse as _sparse

__all__ = ["NumbaSteps", "NumpySteps", "SUPPORT_SHARE", "evaluation_steps"]

#: The forward step restricted to the weighted (s, a) when they are at most this share of S·A.
SUPPORT_SHARE = 1 / 8


def _forward_step(model, weights: np.ndarray, log_w: np.ndarray, top: float,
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


def _fused_forward(model, pair: np.ndarray, log_w: np.ndarray, top: float,
                   low: float, rows: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_forward_step` on the numba kernels' interleaved ``pair`` = (w, e^{log w − top}).

    ``rows``: the live (s, a), when at most :data:`SUPPORT_SHARE` of them (else None): P's
    rows of those only, scattered. Else one read of Pᵀ; when no finite input's product with
    a coefficient can underflow (``low``, the smallest scaled value of a finite log w, times
    the smallest coefficient is > 1e-300), a row summing to exactly 0 reaches only −inf
    inputs and is −inf without its exact walk.
    """
    if rows is not None:
        return _kernels.support_forward(model, rows, pair, log_w, top)
    zero_dead = low == np.inf or (
        low > 0 and float(np.log(low)) + model.forward_operator.log_min_coefficient > _LOG_NO_UNDERFLOW)
    return _kernels.forward_fused(model, pair, log_w, top, zero_dead)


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


# -- one step of evaluate's forward pass, per backend ----------------------------------------


class NumpySteps:
    """The reference: w, log w and e^{log w − top} as (S, A) arrays, written a block of rows
    at a time; the forward product by :func:`_forward_step`.

    ``policy`` = (π (S, A), log π), or a deterministic policy's (actions (S,), None), read as
    its one-hot rows (log 1 = 0, log 0 = −inf exactly; built once per actions array)."""

    def __init__(self, model, sure_death: bool) -> None:
        shape = (model.n_states, model.n_actions)
        self.model, self.sure_death = model, bool(sure_death)
        self.weights, self.log_w, self.scaled = np.empty(shape), np.empty(shape), np.empty(shape)
        self._actions = self._tables = None

    def _tables_of(self, probs: np.ndarray, log_probs: np.ndarray | None):
        if log_probs is not None:
            return probs, log_probs
        if probs is not self._actions:
            one_hot = np.zeros(self.weights.shape)
            one_hot[np.arange(one_hot.shape[0]), probs] = 1.0
            self._actions, self._tables = probs, (one_hot, np.where(one_hot > 0, 0.0, -np.inf))
        return self._tables

    def prepare(self, forward: tuple[np.ndarray, np.ndarray],
                policy: tuple[np.ndarray, np.ndarray | None]) -> tuple[list[float], float]:
        """w = d·π and log w = log f + log π + r for ``forward`` = (d, log f); returns the
        blocks' Σ w·r (0·log 0 = 0 under sure death) and max log w."""
        d, log_f = forward
        probs, log_probs = self._tables_of(*policy)
        reward, weights, log_w = self.model.reward, self.weights, self.log_w

        def block(lo, hi):
            s = slice(lo, hi)
            np.multiply(d[s, None], probs[s], out=weights[s])
            np.add(log_f[s, None], log_probs[s], out=log_w[s])
            log_w[s] += reward[s]
            if self.sure_death:  # a step of probability 0 adds nothing
                pos = weights[s] > 0
                part = float(np.sum(weights[s][pos] * reward[s][pos]))
            else:
                part = float(np.sum(weights[s] * reward[s]))
            return part, float(np.max(log_w[s]))

        parts = _sparse.map_ranges(self.model.n_states, block)
        return [p for p, _ in parts], max(m for _, m in parts)

    def scale(self, top: float) -> float:
        """Σ e^{log w − top} (kept for the forward product)."""
        log_w, scaled = self.log_w, self.scaled

        def block(lo, hi):
            np.subtract(log_w[lo:hi], top, out=scaled[lo:hi])
            np.exp(scaled[lo:hi], out=scaled[lo:hi])
            return float(scaled[lo:hi].sum())

        return sum(_sparse.map_ranges(self.model.n_states, block))

    def forward(self, top: float) -> tuple[np.ndarray, np.ndarray]:
        """(d', log Pᵀ e^{log w}) of the step prepared and scaled."""
        return _forward_step(self.model, self.weights, self.log_w, top, self.scaled)


class NumbaSteps:
    """The fused kernels: one pass over (S, A) for w and log w
    (:func:`~survival_em.core.kernels.evaluate_prepare`, which also lists the live (s, a)
    when few), one for their scaled exponentials, and :func:`_fused_forward`; a deterministic
    policy is read as its actions. The same operations as :class:`NumpySteps`."""

    def __init__(self, model, sure_death: bool) -> None:
        n = model.n_states * model.n_actions
        self.model, self.sure_death = model, bool(sure_death)
        self.pair, self.log_w = np.empty((n, 2)), np.empty(n)
        self.live_rows = np.empty(n, dtype=np.int64)
        self.cap = int(SUPPORT_SHARE * n)
        self._rows, self._low = None, np.inf

    def prepare(self, forward, policy) -> tuple[list[float], float]:
        parts, top, self._rows = _kernels.evaluate_prepare(
            self.model, forward, policy, self.sure_death, (self.pair, self.log_w),
            self.live_rows, self.cap)
        return parts, top

    def scale(self, top: float) -> float:
        total, self._low = _kernels.evaluate_scale(self.model, self.log_w, top, self.pair)
        return total

    def forward(self, top: float) -> tuple[np.ndarray, np.ndarray]:
        return _fused_forward(self.model, self.pair, self.log_w, top, self._low, self._rows)


def evaluation_steps(model, sure_death: bool) -> NumpySteps | NumbaSteps:
    """The step operations of evaluate's forward pass on the backend a call on ``model`` runs
    (:func:`survival_em.core.backend.backend`); ``sure_death``: some reward is −inf."""
    steps = NumpySteps if _kernels.backend(model) == "numpy" else NumbaSteps
    return steps(model, sure_death)
