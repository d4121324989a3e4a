"""Parametric Algorithm 1 for POMDPs: the exact −F(φ, θ) and its exact gradient.

The paper (§II-B, eqs. ``algo2_1``, ``algo2_2``) parametrises π_θ and π_φ, ascends
the bound −F(φ, θ^k) by gradient methods (E-step) and copies θ^{k+1} = φ^k
(M-step). Here π_φ is a memoryless softmax observation policy

    π_φ(a|o) = exp φ[o, a] / Σ_b exp φ[o, b]          (stationary, ``phi[o, a]``)
    π_φ,t(a|o) = softmax(φ[t, o, :])_a                  (time-varying, ``phi[t, o, a]``)

acting on states through P(o|s), and −F and ∇_φ(−F) are computed exactly by one
forward and one backward recursion (no sampling). Finite-state controllers are
in :mod:`survival_em.pomdp.fsc`.

The objective
-------------
The trajectory τ = (s₀, o₀, a₀, …, s_{T−1}, o_{T−1}, a_{T−1}, s_T, o_T) includes the
observations; P(o|s) and the dynamics cancel in Q_φ(τ)/P_θ(τ), so

    −F(φ, θ) = E_φ[Σ_{t<T} r(sₜ, aₜ)] − KL(P_φ ‖ P_θ)
             = Σₜ Σ_s dₜ(s) Σ_o P(o|s) Σ_a π_φ(a|o) [r(s,a) − L(o,a)],
    L(o,a)   = log π_φ(a|o) − log π_θ(a|o)      (from log-softmax: finite for finite logits),

with dₜ(s) = P_φ(sₜ = s) the state marginals of the process without death:

    d₀ = P(s₀),   dₜ₊₁(s') = Σ_{s,a} P(s'|s,a) π_φ(a|s) dₜ(s),   π_φ(a|s) = Σ_o P(o|s) π_φ(a|o).

The same number is Σ_s P(s₀=s) U₀(s) for the regularised value

    U_T = 0,   qₜ(s,a) = r(s,a) + Σ_{s'} P(s'|s,a) Uₜ₊₁(s'),
    Uₜ(s) = Σ_o P(o|s) Σ_a π_φ(a|o) [qₜ(s,a) − L(o,a)] = Σ_a π_φ(a|s) qₜ(s,a) − κ(s),
    κ(s) = Σ_o P(o|s) KL(π_φ(·|o) ‖ π_θ(·|o)).

At φ = θ, L = 0 and −F(θ, θ) = T·J_T(θ) (claim C4).

The gradient
------------
Differentiate Uₜ(s) in φ. The −log π_φ term contributes Σ_a π_φ(a|o) ∂ log π_φ(a|o)
= Σ_a ∂π_φ(a|o) = ∂1 = 0 (log π_θ does not depend on φ), so

    ∂Uₜ(s) = Σ_o P(o|s) Σ_a ∂π_φ(a|o) [qₜ(s,a) − L(o,a)] + Σ_a π_φ(a|s) Σ_{s'} P(s'|s,a) ∂Uₜ₊₁(s'),

and unrolling from t = 0 with the forward marginals dₜ (the finite-horizon
likelihood-ratio / policy-gradient identity, summed exactly over s, o, a):

    ∂(−F) = Σₜ Σ_s dₜ(s) Σ_o P(o|s) Σ_a ∂π_φ(a|o) [qₜ(s,a) − L(o,a)].

With the softmax Jacobian ∂π_φ(a|o)/∂φ[o,b] = π_φ(a|o)(δ_ab − π_φ(b|o)):

    ∂(−F)/∂φ[o,b] = π_φ(b|o) [M(o,b) − Σ_a π_φ(a|o) M(o,a)],
    M(o,a) = Σₜ Gₜ(o,a) − ρ(o) L(o,a),
    Gₜ(o,a) = Σ_s P(o|s) dₜ(s) qₜ(s,a),      ρ(o) = Σₜ Σ_s P(o|s) dₜ(s)

(for time-varying φ the sum over t is not taken: ∂/∂φ[t,o,b] uses Gₜ, ρₜ, Lₜ).
Σ_s P(o|s)(·) is one multiplication by P(o|s)ᵀ, done once per evaluation for a
stationary φ (Σₜ dₜ qₜ is accumulated on states first).

Cost: T−1 forward steps and T backward steps, each one pass over the model's matrix and
over each (S, A) array (the fused kernels of :mod:`survival_em.pomdp._kernels`; the
numpy / scipy path, ``backend="numpy"``, computes the same formulas), and the (T, S)
table of dₜ in memory (``benchmarks/bench_gradient.py`` times it against the plain
stacked-CSR value-iteration loop).

Gauge
-----
softmax(φ[o, :]) is invariant under φ[o, :] ↦ φ[o, :] + c. The gradient is
orthogonal to every such direction (Σ_b ∂(−F)/∂φ[o,b] = 0), and every L-BFGS
search direction is a combination of gradients and of differences of iterates,
so the ascent never leaves the affine set Σ_a φ[o,a] = Σ_a θ[o,a]: the gauge is
fixed by the warm start and nothing is bounded. For an observation o never
reached (ρ(o) = 0) the gradient is 0 and φ[o] stays at θ[o]. Since π_θ > 0 the
KL term ρ(o)·KL(π_φ(·|o) ‖ π_θ(·|o)) has unbounded slope at the simplex boundary while
T·J_T is a polynomial in π_φ, so every local maximiser of −F(·, θ) is interior in each
reached row and its logits are finite (they can be large: advantages grow with T·|r|).

The inner ascent
----------------
The E-step (:func:`gradient_e_step`) runs scipy's L-BFGS-B on the exact value and
gradient, warm-started at φ = θ^k. Row o of the gradient carries the factor ρ(o), the
expected number of visits of o, which spans many orders of magnitude on the paper grid,
and so does the curvature of row o (the KL term's block is ρ(o)·(diag π − π πᵀ)). So
the ascent runs in rounds of at most 100 iterations: each round fixes
w(o) = √max(ρ(o), 10⁻²·max ρ) at its start point and runs L-BFGS-B on
x = w·(φ − φ_round), a diagonal preconditioner refreshed as the visits change (it
rescales whole rows, so the gauge argument below is unchanged). On a 3x2 grid from the
uniform θ the preconditioned ascent reaches in 400 iterations a gradient about fifty times
smaller than the plain one, which needs several times as many to come near it.
The floor matters: −F(·, θ) is not concave, and scaling rows by √ρ down to ρ ≈ 10⁻²⁰
(no floor, or a floor of 10⁻⁴) drove rarely seen rows to near-deterministic logits
(π down to 1e-110) and ended at a lower local maximum. The rounds end when
max |∂(−F)/∂φ| ≤ gtol, when a round gains ≤ ftol·max(|−F|, 1), or when the iteration /
evaluation budget is spent (:data:`DEFAULT_INNER`). ``precondition=False`` gives one plain L-BFGS-B run.

Claims C4 and C5 are proofs/C4_bound_equals_rl_objective.md and
proofs/C5_monotone_bound.md (its "parametric version" paragraph).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.special import log_softmax

from survival_em.core.checks import check_horizon
from survival_em.core.errors import PolicyError
from survival_em.core.kernels import call_backend
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Policy, observation_policy
from survival_em.pomdp import _kernels

__all__ = [
    "NegFreeEnergy",
    "GradientEStep",
    "InnerRecord",
    "GradientEMResult",
    "softmax_policy",
    "neg_free_energy_and_grad",
    "DEFAULT_INNER",
]


#: Default rules of the inner ascent (:func:`gradient_e_step`): at most ``maxiter`` L-BFGS-B
#: iterations and ``maxfun`` evaluations in all; converged when max_i |∂(−F)/∂φ_i| ≤ ``gtol``
#: or when a whole round improves −F by at most ``ftol``·max(|−F|, 1); ``precondition``:
#: rescale each row φ[o] by √max(ρ(o), 10⁻² max ρ) (the module docstring, "The inner ascent").
DEFAULT_INNER: Mapping[str, Any] = {"maxiter": 500, "gtol": 1e-8, "ftol": 1e-13, "maxfun": 2000,
                                    "precondition": True}


# The preconditioner of the inner ascent (module docstring, "The inner ascent"): rows are
# scaled by √max(ρ, _VISIT_FLOOR·max ρ), refreshed every _ROUND_ITERATIONS iterations.
_VISIT_FLOOR = 1e-2
_ROUND_ITERATIONS = 100


class NegFreeEnergy(NamedTuple):
    """−F(φ, θ) and its gradient.

    value: −F(φ, θ) = T·J_T(φ) − KL(P_φ ‖ P_θ) (trajectories include the observations).
    grad: ∂(−F)/∂φ, the shape of ``phi`` (None when not asked for).
    visits: ρ = the expected number of visits of each row of ``phi`` under π_φ, i.e.
        Σₜ P_φ(oₜ = o) (stationary, shape (O,)), P_φ(oₜ = o) (time-varying, (T, O)), or
        Σₜ P_φ(nₜ = n, oₜ = o) for a controller, (N, O); None with ``grad``.
    """

    value: float
    grad: np.ndarray | None
    visits: np.ndarray | None = None


class GradientEStep(NamedTuple):
    """Result of one parametric E-step, φ^k ≈ argmax_φ −F(φ, θ^k).

    phi: the logits φ^k where the ascent ended.
    value: −F(φ^k, θ^k).
    start_value: −F(θ^k, θ^k) = T·J_T(θ^k) (C4), the value at the warm start φ = θ^k.
    iterations: L-BFGS-B iterations.
    evaluations: value-and-gradient evaluations (line-search steps included).
    converged: scipy's ``success`` (a stopping rule gtol / ftol met, not maxiter / maxfun).
    message: scipy's message.
    ended_below_start: value < start_value; C5's chain is certified only when False.
    max_abs_grad: max_i |∂(−F)/∂φ_i| at φ^k.
    trace: −F after each L-BFGS-B iteration (length ``iterations``).
    """

    phi: np.ndarray
    value: float
    start_value: float
    iterations: int
    evaluations: int
    converged: bool
    message: str
    ended_below_start: bool
    max_abs_grad: float
    trace: np.ndarray


class InnerRecord(NamedTuple):
    """What the inner ascent of EM iteration k did: the fields of :class:`GradientEStep`
    of the same names (without φ and the trace), copied by name."""

    iteration: int
    value: float
    start_value: float
    iterations: int
    evaluations: int
    converged: bool
    message: str
    ended_below_start: bool
    max_abs_grad: float


class GradientEMResult(NamedTuple):
    """Parametric Algorithm 1. The first three fields are those of :class:`~survival_em.mdp.em.EMResult`
    (``EMResult(*result[:3])`` converts).

    policy: the final π_{θ^K}: an observation :class:`~survival_em.core.policy.Policy` (memoryless)
        or a :class:`~survival_em.pomdp.fsc.Controller` (``policy_class="fsc:N"``).
    history: one :class:`~survival_em.mdp.em.EMRecord` per iteration (fields as for the MDP EM):
        e_step_value = −F(φ^k, θ^k); neg_free_energy = −F(φ^k, θ^{k+1}) = −F(θ^{k+1}, θ^{k+1})
        by the free-energy recursion (= T·J_T(θ^{k+1}), C4); expected_log_reward,
        log_survival of θ^{k+1}; kl_to_posterior = KL(P_{θ^{k+1}} ‖ P(·|Ā_T, θ^{k+1}));
        max_policy_change = max |π_{θ^{k+1}} − π_{θ^k}|.
    converged: ``max_policy_change`` fell to ``tol`` or below.
    parameters: the final logits θ^K.
    inner: one :class:`InnerRecord` per iteration.
    c5_certified: no inner ascent ended below its warm start, so by C5 the sequence
        ``neg_free_energy`` is non-decreasing (up to rounding).
    """

    policy: Any
    history: list
    converged: bool
    parameters: np.ndarray
    inner: list
    c5_certified: bool


# -- policies ---------------------------------------------------------------------------


def _observation_matrix(model: SurvivalModel) -> sp.csr_array:
    """P(o|s) as CSR (S, O); the identity when the model is fully observed."""
    if model.observations is not None:
        return model.observations
    return sp.identity(model.n_states, format="csr")


def _check_logits(model: SurvivalModel, name: str, x, horizon: int | None) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    o, a = model.n_observations, model.n_actions
    ok = arr.shape == (o, a) or (arr.ndim == 3 and arr.shape[1:] == (o, a)
                                 and (horizon is None or arr.shape[0] == horizon))
    if not ok:
        raise PolicyError(f"`{name}` has shape {arr.shape}: expected ({o}, {a}) or "
                          f"({horizon if horizon is not None else 'T'}, {o}, {a}) logits")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = ", ".join(map(str, np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape)))
        raise PolicyError(f"`{name}[{idx}]` is {float(arr[bad][0])!r}: logits must be finite")
    return arr


def softmax_policy(model: SurvivalModel, logits) -> Policy:
    """The observation policy π(a|o) = softmax(logits[o, :]) (or ``logits[t, o, :]``)."""
    arr = _check_logits(model, "logits", logits, None)
    return observation_policy(model, np.exp(log_softmax(arr, axis=-1)))


# -- −F and its gradient ----------------------------------------------------------------


def neg_free_energy_and_grad(model: SurvivalModel, phi, theta, horizon: int, *,
                             want_grad: bool = True, backend: str = "auto") -> NegFreeEnergy:
    """Exact −F(φ, θ) = T·J_T(φ) − KL(P_φ ‖ P_θ) and ∂(−F)/∂φ for softmax observation policies.

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (or an MDP, read as o = s).
    phi : array (O, A) or (T, O, A)
        Logits of π_φ (the variational policy), finite.
    theta : array (O, A) or (T, O, A)
        Logits of π_θ (the prior); a stationary θ is broadcast over t when φ is time-varying.
    horizon : int
        T ≥ 1.
    want_grad : bool
        False: the value only (no table of dₜ is kept).
    backend : {"auto", "numba", "numpy"}
        The forward and backward steps: fused numba kernels (one pass over the matrix and
        over each (S, A) array per step; "auto" when numba is installed) or numpy / scipy.
        Both compute the same formulas (:mod:`survival_em.pomdp._kernels`).

    Returns
    -------
    NegFreeEnergy
        ``value`` = Σ_s P(s₀=s) U₀(s); ``grad`` as derived in the module docstring.

    Notes
    -----
    Implements the E-step objective of the paper's eq. ``algo2_1``; the derivation of the
    forward-backward recursion and of the gradient is the module docstring.
    """
    with call_backend(backend):
        return _neg_free_energy(model, phi, theta, check_horizon(horizon), want_grad)


def _neg_free_energy(model: SurvivalModel, phi, theta, horizon: int, want_grad: bool
                     ) -> NegFreeEnergy:
    """:func:`neg_free_energy_and_grad` on the backend its call chose."""
    phi = _check_logits(model, "phi", phi, horizon)
    theta = _check_logits(model, "theta", theta, horizon)
    if phi.ndim == 2 and theta.ndim == 3:
        raise PolicyError("`theta` is time-varying but `phi` is stationary: use a time-varying `phi`")
    if phi.ndim == 3 and theta.ndim == 2:
        theta = np.broadcast_to(theta, phi.shape)
    obs = _observation_matrix(model)
    log_pi = log_softmax(phi, axis=-1)
    pi = np.exp(log_pi)
    log_ratio = log_pi - log_softmax(theta, axis=-1)  # L(o, a)
    kl_o = np.sum(pi * log_ratio, axis=-1)  # KL(π_φ(·|o) ‖ π_θ(·|o))
    stationary = phi.ndim == 2
    n_s, n_a = model.n_states, model.n_actions

    def at(t):  # π_φ(a|s) and κ(s) at time t, C-contiguous
        if stationary:
            return pi_s, kappa
        return (np.ascontiguousarray(obs @ pi[t], dtype=np.float64),
                np.ascontiguousarray(obs @ kl_o[t], dtype=np.float64))

    if stationary:
        pi_s = np.ascontiguousarray(obs @ pi, dtype=np.float64)
        kappa = np.ascontiguousarray(obs @ kl_o, dtype=np.float64)
    d = None
    d_sum = np.array(model.initial, dtype=np.float64)  # Σₜ dₜ, accumulated by the forward steps
    if want_grad:  # forward: dₜ, t = 0 .. T−1 (the value alone needs only the backward pass)
        d = np.empty((horizon, n_s))
        d[0] = model.initial
        for t in range(horizon - 1):
            _kernels.forward_step(model, d[t], at(t)[0], d[t + 1], d_sum)
    u, u_next = None, np.empty(n_s)
    acc = np.zeros((n_s, n_a)) if want_grad else None
    grad = np.empty_like(phi) if want_grad else None
    visits = np.empty(phi.shape[:-1]) if (want_grad and not stationary) else None
    for t in range(horizon - 1, -1, -1):
        probs, k_t = at(t)
        if want_grad and not stationary:
            acc[:] = 0.0
        _kernels.backward_step(model, u, probs, k_t, None if d is None else d[t], acc, u_next)
        if want_grad and not stationary:  # acc = dₜ qₜ at this t
            visits[t] = np.asarray(obs.T @ d[t])
            m = np.asarray(obs.T @ acc) - visits[t][:, None] * log_ratio[t]
            grad[t] = pi[t] * (m - np.sum(pi[t] * m, axis=-1, keepdims=True))
        u, u_next = u_next, (np.empty(n_s) if u is None else u)
    value = float(model.initial @ u)
    if want_grad and stationary:  # acc = Σₜ dₜ qₜ
        visits = np.asarray(obs.T @ d_sum)
        m = np.asarray(obs.T @ acc) - visits[:, None] * log_ratio
        grad = pi * (m - np.sum(pi * m, axis=-1, keepdims=True))
    return NegFreeEnergy(value, grad, visits)
