"""Exact log P(Ā_T | π) of a stationary memoryless policy π(a|o) and its gradient, in one sweep.

For π acting on states through the observation channel, π(a|s) = Σ_o P(o|s) π(a|o), and
p(s,a) = P(A_{t+1} = 1 | sₜ = s, aₜ = a), the forward and backward messages

    α₀ = P(s₀),   αₜ₊₁(s') = Σ_{s,a} αₜ(s) π(a|s) p(s,a) P(s'|s,a),
    β_T = 1,      βₜ(s)    = Σ_a π(a|s) p(s,a) Σ_{s'} P(s'|s,a) βₜ₊₁(s'),

give P(Ā_T | π) = Σ_s αₜ(s) βₜ(s) for every t (= Σ_{s,a} α_{T−1}(s) π(a|s) p(s,a)).
P is a polynomial in the entries π(a|o); each of its T factors π(aₜ|oₜ) is differentiated
once, so

    ∂ log P / ∂π(a|o) = g(o,a) = Σ_s P(o|s) G(s,a),
    G(s,a)            = Σ_{t<T} αₜ(s) p(s,a) (P βₜ₊₁)(s,a) / P(Ā_T | π),

and n(o,a) = π(a|o) g(o,a) = Σₜ P(oₜ = o, aₜ = a | Ā_T, π) are the exact posterior counts of
:func:`survival_em.pomdp.observation_em.posterior_observation_counts` (the Fisher identity),
Σ_{o,a} n(o,a) = T. The gradient in logits π = softmax(φ) is n(o,a) − π(a|o) ρ(o) with
ρ(o) = Σ_a n(o,a) (the posterior visits of o).

Scaling
-------
The messages are stored scaled, α̂ₜ = αₜ / max αₜ and β̂ₜ = βₜ / max βₜ, with the logs of the
scales summed (Aₜ = log max-scale products, Bₜ likewise), so nothing overflows and
log P = A_{T−1} + log Σ α̂_{T−1} π p is exact in log space. G's term at t is
α̂ₜ(s) p (P β̂ₜ₊₁) · exp(Aₜ + Bₜ₊₁ − log P). An entry of α̂ₜ or β̂ₜ below 2⁻¹⁰⁷⁴ of its step's
maximum is 0 in float64: it changes P by a relative ≤ 2⁻¹⁰⁷⁴·S, far below rounding. A
weight exp(Aₜ + Bₜ₊₁ − log P) that overflows raises FloatingPointError (never silent).

Cost: T − 1 forward steps and T backward steps, each one pass over the (S·A, S) matrix (the
fused kernels of :mod:`survival_em.pomdp._kernels`; ``backend="numpy"`` computes the same
formulas with scipy), and the (T, S) table of α̂ₜ in memory.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from survival_em.core.checks import check_horizon
from survival_em.core.errors import PolicyError
from survival_em.core.kernels import call_backend
from survival_em.core.model import SurvivalModel
from survival_em.pomdp import _kernels
from survival_em.pomdp.gradient import _observation_matrix

__all__ = ["MemorylessSurvival", "memoryless_log_survival"]


class MemorylessSurvival(NamedTuple):
    """log P(Ā_T | π) of a stationary memoryless π(a|o), and its derivatives.

    log_survival: log P(Ā_T | π) (−inf when π dies surely within T steps).
    grad: g(o,a) = ∂ log P / ∂π(a|o), ``(O, A)``; None when not asked for or log P = −inf.
    counts: n(o,a) = π(a|o) g(o,a), the posterior counts (Σ n = T); None with ``grad``.
    visits: ρ(o) = Σ_a n(o,a); None with ``grad``.
    """

    log_survival: float
    grad: np.ndarray | None
    counts: np.ndarray | None
    visits: np.ndarray | None


def _survival_table(model: SurvivalModel) -> np.ndarray:
    p = np.asarray(model.survival, dtype=np.float64)
    if p.ndim == 1:
        p = p[:, None]
    return np.ascontiguousarray(np.broadcast_to(p, (model.n_states, model.n_actions)))


def _check_probs(model: SurvivalModel, probs) -> np.ndarray:
    p = np.asarray(probs, dtype=np.float64)
    shape = (model.n_observations, model.n_actions)
    if p.shape != shape:
        raise PolicyError(f"`probs` has shape {p.shape}: expected {shape}")
    bad = ~np.isfinite(p) | (p < 0)
    if bad.any():
        idx = np.unravel_index(int(np.flatnonzero(bad)[0]), shape)
        raise PolicyError(f"`probs[{idx[0]}, {idx[1]}]` is {float(p[idx])!r}: expected a probability")
    return p


def memoryless_log_survival(model: SurvivalModel, probs, horizon: int, *, want_grad: bool = True,
                            backend: str = "auto") -> MemorylessSurvival:
    """Exact log P(Ā_T | π) and ∂ log P / ∂π(a|o) for a stationary memoryless policy.

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (a fully observed model reads o = s).
    probs : array (O, A)
        π(a|o), non-negative (rows are used as given: the caller keeps them on the simplex).
    horizon : int
        T ≥ 1.
    want_grad : bool
        False: the forward recursion only.
    backend : {"auto", "numba", "numpy"}
        As in :func:`survival_em.pomdp.gradient.neg_free_energy_and_grad`.

    Returns
    -------
    MemorylessSurvival
        The recursions of the module docstring.
    """
    with call_backend(backend):
        return _log_survival(model, probs, check_horizon(horizon), want_grad)


def _log_survival(model: SurvivalModel, probs, horizon: int, want_grad: bool
                  ) -> MemorylessSurvival:
    """:func:`memoryless_log_survival` on the backend its call chose."""
    pi = _check_probs(model, probs)
    obs = _observation_matrix(model)
    n_s = model.n_states
    pi_s = np.ascontiguousarray(obs @ pi, dtype=np.float64)  # π(a|s)
    surv = _survival_table(model)
    weights = np.ascontiguousarray(pi_s * surv)  # π(a|s) p(s,a)
    alpha = np.empty((horizon if want_grad else 1, n_s))
    log_scale = np.zeros(horizon)  # Aₜ
    cur = np.array(model.initial, dtype=np.float64)
    nxt, scratch = np.empty(n_s), np.empty(n_s)
    for t in range(horizon):
        top = float(cur.max())
        if top == 0.0:
            return MemorylessSurvival(-np.inf, None, None, None)
        cur /= top
        log_scale[t] = (log_scale[t - 1] if t else 0.0) + np.log(top)
        if want_grad:
            alpha[t] = cur
        if t < horizon - 1:
            _kernels.forward_step(model, cur, weights, nxt, scratch)
            cur, nxt = nxt, cur
    last = float(np.einsum("s,sa->", cur, weights))
    if last == 0.0:
        return MemorylessSurvival(-np.inf, None, None, None)
    log_p = float(log_scale[-1] + np.log(last))
    if not want_grad:
        return MemorylessSurvival(log_p, None, None, None)
    acc = np.zeros((n_s, model.n_actions))
    beta, beta_out = None, np.empty(n_s)
    log_beta_scale = 0.0  # B_{t+1}
    for t in range(horizon - 1, -1, -1):
        weight = float(np.exp(log_scale[t] + log_beta_scale - log_p))
        if not np.isfinite(weight):
            raise FloatingPointError(f"memoryless_log_survival: weight exp(A_t + B_t+1 − log P) "
                                     f"overflows at t = {t}")
        _kernels.survival_backward_step(model, beta, surv, pi_s, alpha[t], weight, acc, beta_out)
        top = float(beta_out.max())
        beta_out /= top
        log_beta_scale += float(np.log(top))
        beta, beta_out = beta_out, (np.empty(n_s) if beta is None else beta)
    grad = np.asarray(obs.T @ acc) if model.observations is not None else acc
    counts = pi * grad
    return MemorylessSurvival(log_p, grad, counts, counts.sum(axis=1))
