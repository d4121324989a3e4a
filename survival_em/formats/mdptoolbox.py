"""pymdptoolbox's ``(P, R)`` arrays as survival models (claim C12, through ``from_reward_mdp``).

pymdptoolbox's shapes: ``P`` is (A, S, S) (or a sequence of A (S, S) matrices, sparse or
dense) with ``P[a][s, s'] = P(s'|s,a)``; ``R`` is (S,), (S, A), (A, S, S) with
``R[a][s, s']``, or a sequence of A (S, S) matrices. The step reward is its expectation
R(s, a) = Σ_{s'} P(s'|s,a) R[a][s, s'], and the survival p = exp(R − max R).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from survival_em.core.model import ROW_SUM_ATOL
from survival_em.formats._errors import FormatError
from survival_em.mdp.reward_mdp import RewardConversion, from_reward_mdp

__all__ = ["from_mdptoolbox", "mdptoolbox_rewards"]


def _dense(m) -> np.ndarray:
    return m.toarray() if sp.issparse(m) else np.asarray(m, dtype=np.float64)


def mdptoolbox_rewards(P, R) -> np.ndarray:
    """R(s, a) from pymdptoolbox's ``R`` of shape (S,), (S, A) or (A, S, S) / a sequence."""
    mats = [_dense(m) for m in P]
    n_a, n_s = len(mats), mats[0].shape[0]
    if isinstance(R, np.ndarray) and R.ndim <= 2:
        r = np.asarray(R, dtype=np.float64)
        if r.shape == (n_s,):
            return np.repeat(r[:, None], n_a, axis=1)
        if r.shape == (n_s, n_a):
            return r
        raise FormatError(f"`R` has shape {r.shape}: expected ({n_s},), ({n_s}, {n_a}) or "
                          f"({n_a}, {n_s}, {n_s})")
    rs = [_dense(m) for m in R]
    if len(rs) != n_a or any(m.shape != (n_s, n_s) for m in rs):
        raise FormatError(f"`R` holds {len(rs)} matrices of shapes {[m.shape for m in rs][:3]}…: "
                          f"expected {n_a} of ({n_s}, {n_s})")
    return np.stack([np.sum(mats[a] * rs[a], axis=1) for a in range(n_a)], axis=1)


def from_mdptoolbox(P, R, initial=None, *, atol: float = ROW_SUM_ATOL) -> RewardConversion:
    """The survival model p = exp(R(s,a) − max R) of pymdptoolbox's ``(P, R)``.

    ``initial``: P(s₀), default uniform (pymdptoolbox has none). Returns the
    :class:`~survival_em.mdp.reward_mdp.RewardConversion` (``model``, ``offset`` = max R):
    a finite-horizon value plus T·offset is the toolbox's undiscounted total reward, and a
    discounted value plus offset/(1 − γ) its discounted value.
    """
    mats = [_dense(m) for m in P]
    n_s = mats[0].shape[0] if mats and mats[0].ndim == 2 else 0
    if n_s == 0:
        raise FormatError("`P` is empty or not a sequence of (S, S) matrices")
    rewards = mdptoolbox_rewards(mats, R)
    if initial is None:
        initial = np.full(n_s, 1.0 / n_s)
    return from_reward_mdp(np.stack(mats), rewards, initial, atol=atol,
                           metadata={"name": "pymdptoolbox", "format": "mdptoolbox"})
