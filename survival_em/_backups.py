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

from . import _sparse
from .model import SurvivalModel


def q_values(model: SurvivalModel, v_tp1: np.ndarray) -> np.ndarray:
    """``r + P v`` as an ``(S, A)`` array."""
    pv = _sparse.matvec(model._backward_op, v_tp1).reshape(model.n_states, model.n_actions)
    pv += model.reward
    return pv


def expected_next(model: SurvivalModel, v_tp1: np.ndarray) -> np.ndarray:
    """``Σ_{s'} P(s'|s,a) v(s')`` as an ``(S, A)`` array (no reward)."""
    return _sparse.matvec(model._backward_op, v_tp1).reshape(model.n_states, model.n_actions)


def log_q_values(model: SurvivalModel, log_w_tp1: np.ndarray) -> np.ndarray:
    """``r + log P exp(log_w)`` as an ``(S, A)`` array, exact in log space."""
    out = _sparse.log_matvec(model._backward_op, log_w_tp1)
    out = out.reshape(model.n_states, model.n_actions)
    out += model.reward
    return out


def push_forward(model: SurvivalModel, weights: np.ndarray) -> np.ndarray:
    """``d'(s') = Σ_{s,a} P(s'|s,a) w(s,a)`` for ``weights`` of shape ``(S, A)``."""
    return _sparse.matvec(model._forward_op, weights.reshape(-1))


def log_push_forward(model: SurvivalModel, log_weights: np.ndarray) -> np.ndarray:
    """``log Σ_{s,a} P(s'|s,a) exp lw(s,a)``, exact in log space."""
    return _sparse.log_matvec(model._forward_op, log_weights.reshape(-1))


def logsumexp_actions(x: np.ndarray) -> np.ndarray:
    """Row-wise ``log Σ_a exp x[s, a]`` of an ``(S, A)`` array; ``-inf`` rows stay ``-inf``."""
    top = x.max(axis=1)
    shift = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.exp(x - shift[:, None]).sum(axis=1))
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
