"""One-step backups shared by inference, planning and EM (private).

With ``P`` the model's ``(S*A, S)`` transition matrix:

* ``q_values(model, v_tp1)``      Qₜ(s,a) = r(s,a) + Σ_{s'} P(s'|s,a) Vₜ₊₁(s')
* ``log_q_values(model, w_tp1)``  log Wₜ(s,a) = r(s,a) + log Σ_{s'} P(s'|s,a) exp wₜ₊₁(s')
* ``push_forward(model, w)``      d'(s') = Σ_{s,a} P(s'|s,a) w(s,a)
* ``log_push_forward(model, lw)`` log d'(s') = log Σ_{s,a} P(s'|s,a) exp lw(s,a)

and the action reductions ``logsumexp_actions`` and ``log_total``.
"""

from __future__ import annotations

import numpy as np

from survival_em.core import sparse as _sparse
from survival_em.core.model import SurvivalModel


def _states(model: SurvivalModel, r0: int, r1: int) -> slice:
    a = model.n_actions
    return slice(r0 // a, r1 // a)


def q_values(model: SurvivalModel, v_tp1: np.ndarray) -> np.ndarray:
    """``r + P v`` as an ``(S, A)`` array."""
    out = np.empty((model.n_states, model.n_actions))

    def fn(r0, r1, y):
        s = _states(model, r0, r1)
        np.add(y.reshape(-1, model.n_actions), model.reward[s], out=out[s])

    _sparse.map_blocks(model.backward_operator, v_tp1, fn)
    return out


def greedy_backup(model: SurvivalModel, v_tp1: np.ndarray, discount: float = 1.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Vₜ(s) = max_a [r(s,a) + γ Σ_{s'} P(s'|s,a) Vₜ₊₁(s')] and its argmax (lowest index on ties).

    Fused per row block, so the reduction runs on the thread that computed the block.
    """
    v = np.empty(model.n_states)
    actions = np.empty(model.n_states, dtype=np.int32)

    def fn(r0, r1, y):
        s = _states(model, r0, r1)
        q = y.reshape(-1, model.n_actions)
        if discount != 1.0:
            q *= discount
        q += model.reward[s]
        v[s], actions[s] = max_actions(q)

    _sparse.map_blocks(model.backward_operator, v_tp1, fn)
    return v, actions


def soft_backup(model: SurvivalModel, v_tp1: np.ndarray, log_prior: np.ndarray,
                want_q: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Vₜ(s) = log Σ_a π(a|s) exp Ψₜ(s,a), Ψₜ = r + P Vₜ₊₁; also Ψₜ when ``want_q``.

    ``log_prior`` is log π as ``(S, A)`` (``-inf`` where π = 0).
    """
    v = np.empty(model.n_states)
    psi = np.empty((model.n_states, model.n_actions)) if want_q else None

    def fn(r0, r1, y):
        s = _states(model, r0, r1)
        q = y.reshape(-1, model.n_actions)
        q += model.reward[s]
        if psi is not None:
            psi[s] = q
        q += log_prior[s]
        v[s] = logsumexp_actions(q)

    _sparse.map_blocks(model.backward_operator, v_tp1, fn)
    return v, psi


def max_actions(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row maxima of an ``(S, A)`` array and their first argmax, by a loop over the A columns
    (numpy's reductions over a short last axis are several times slower)."""
    best = q[:, 0].copy()
    arg = np.zeros(q.shape[0], dtype=np.int32)
    for a in range(1, q.shape[1]):
        col = q[:, a]
        better = col > best
        arg[better] = a
        np.maximum(best, col, out=best)
    return best, arg


def expected_next(model: SurvivalModel, v_tp1: np.ndarray) -> np.ndarray:
    """``Σ_{s'} P(s'|s,a) v(s')`` as an ``(S, A)`` array (no reward); for ``v`` of shape
    ``(S, k)``, the k columns from one read of the matrix, as ``(S, A, k)``."""
    return _sparse.matvec(model.backward_operator, v_tp1).reshape(model.n_states, model.n_actions,
                                                              *v_tp1.shape[1:])


def log_q_values(model: SurvivalModel, log_w_tp1: np.ndarray) -> np.ndarray:
    """``r + log P exp(log_w)`` as an ``(S, A)`` array, exact in log space."""
    out = _sparse.log_matvec(model.backward_operator, log_w_tp1)
    out = out.reshape(model.n_states, model.n_actions)
    out += model.reward
    return out


def push_forward(model: SurvivalModel, weights: np.ndarray) -> np.ndarray:
    """``d'(s') = Σ_{s,a} P(s'|s,a) w(s,a)`` for ``weights`` of shape ``(S, A)``; for
    ``(S, A, k)``, the k columns from one read of the matrix, as ``(S, k)``."""
    return _sparse.matvec(model.forward_operator, weights.reshape(-1, *weights.shape[2:]))


def log_push_forward(model: SurvivalModel, log_weights: np.ndarray, top: float | None = None,
                     scaled: np.ndarray | None = None) -> np.ndarray:
    """``log Σ_{s,a} P(s'|s,a) exp lw(s,a)``, exact in log space (``top``, ``scaled``:
    see :func:`survival_em.core.sparse.log_matvec`)."""
    return _sparse.log_matvec(model.forward_operator, log_weights.reshape(-1), top,
                              None if scaled is None else scaled.reshape(-1))


def logsumexp_actions(x: np.ndarray) -> np.ndarray:
    """Row-wise ``log Σ_a exp x[s, a]`` of an ``(S, A)`` array; ``-inf`` rows stay ``-inf``.

    A loop over the A columns (see :func:`max_actions`).
    """
    top = x[:, 0].copy()
    for a in range(1, x.shape[1]):
        np.maximum(top, x[:, a], out=top)
    shift = np.where(np.isfinite(top), top, 0.0)
    acc = np.exp(x[:, 0] - shift)
    for a in range(1, x.shape[1]):
        acc += np.exp(x[:, a] - shift)
    with np.errstate(divide="ignore"):
        out = np.log(acc)
    out += shift
    return out


def log_total(x: np.ndarray) -> float:
    """``log Σ exp x`` over all entries (``-inf`` when all are ``-inf``)."""
    top = float(np.max(x))
    if not np.isfinite(top):
        return top
    return float(np.log(np.exp(x - top).sum()) + top)


def log_of(p: np.ndarray) -> np.ndarray:
    """Elementwise log with ``log 0 = -inf`` and no warning."""
    with np.errstate(divide="ignore"):
        return np.log(p)
