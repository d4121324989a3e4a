"""The discounted value of a policy on the process without death, by an exact sparse solve.

    V = r_π + γ P_π V,      r_π(s) = Σ_a π(a|s) log p(s,a),

solved directly (SuperLU) for small models and by BiCGSTAB with iterative refinement for
large ones (matrix-free: each product is one threaded pass over the model's matrix, P_π is
not built), with an a-posteriori error bound ‖r_π − (I − γP_π)V‖_∞ / (1 − γρ); or the sum
truncated at a horizon T by backward induction (:func:`discounted_value`). The paper's
agent optimises this return with γ = 0.95 (:data:`DEFAULT_DISCOUNT`).
"""

from __future__ import annotations

import warnings
from numbers import Real
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from survival_em.core import _backups as bk
from survival_em.core.errors import HorizonError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    check_horizon,
    state_policy_at,
)
from survival_em.mdp.inference import _check_horizon

__all__ = [
    "DiscountedValue",
    "discounted_value",
    "DEFAULT_DISCOUNT",
    "DIRECT_SOLVE_MAX_STATES",
]

#: The paper's γ (Sarsa(λ) with γ = 0.95).
DEFAULT_DISCOUNT = 0.95
#: ``method="auto"`` of :func:`discounted_value` factorises (I − γP_π) when S is at most this.
#: On the default paper grid (S = 196,344) SuperLU with COLAMD needs 9.3 GB and 9 minutes
#: (measured: L and U hold 3.9·10⁸ non-zeros), so the grid uses the iterative solver.
DIRECT_SOLVE_MAX_STATES = 5000

class DiscountedValue(NamedTuple):
    """The discounted value of a policy on the process without death.

    value: Σ_s P(s₀=s) V(s).
    state_values: V(s) = E_π[Σ_t γᵗ r(s_t, a_t) | s₀ = s], shape (S,); the sum runs over
        t = 0 .. ∞ (``horizon`` None) or t = 0 .. T−1.
    error_bound: a bound on ‖V − V_exact‖_∞ (0 for the finite sum, which is exact up to
        rounding): ‖r_π − (I − γP_π)V‖_∞ / (1 − γρ), ρ the largest row sum of P_π.
    residual: ‖r_π − (I − γP_π)V‖_∞ (0 for the finite sum).
    horizon: None for the infinite sum, else T.
    method: "direct" (SuperLU), "iterative" (BiCGSTAB with refinement) or "backward"
        (the finite sum by backward induction).
    """

    value: float
    state_values: np.ndarray
    error_bound: float
    residual: float
    horizon: int | None
    method: str

    def __repr__(self) -> str:
        from survival_em.core._display import fields_table

        kind = "infinite horizon" if self.horizon is None else f"truncated at T = {self.horizon}"
        return fields_table(self, title=f"DiscountedValue ({kind})")


def _check_discount(discount) -> float:
    if isinstance(discount, bool) or not isinstance(discount, Real) or not 0 < discount < 1:
        raise HorizonError(f"`discount` is {discount!r}: expected 0 < γ < 1")
    return float(discount)


def _policy_matrix(model: SurvivalModel, probs: np.ndarray) -> sp.csr_array:
    """P_π[s, s'] = Σ_a π(a|s) P(s'|s,a) as a CSR (S, S)."""
    tm = model.transition_matrix
    w = probs.reshape(-1)
    row = np.repeat(np.arange(tm.shape[0]), np.diff(tm.indptr))
    coo = sp.coo_array((tm.data * w[row], (row // model.n_actions, tm.indices)),
                       shape=(model.n_states, model.n_states))
    return sp.csr_array(coo)  # sums the duplicates (one per action reaching s')


def _finite_discounted(model: SurvivalModel, pol: Policy, gamma: float,
                       horizon: int) -> DiscountedValue:
    """V_t = Σ_a π_t(a|s) [r(s,a) + γ Σ_{s'} P(s'|s,a) V_{t+1}(s')], V_T = 0."""
    v = np.zeros(model.n_states)
    cached = None
    for t in range(horizon - 1, -1, -1):
        if pol.time_varying or cached is None:
            cached = state_policy_at(model, pol, t)
        q = bk.expected_next(model, v)
        q *= gamma
        q += model.reward
        v = np.einsum("sa,sa->s", cached, q)
    return DiscountedValue(float(model.initial @ v), v, 0.0, 0.0, horizon, "backward")


def _operator(model: SurvivalModel, probs: np.ndarray, gamma: float) -> spla.LinearOperator:
    """(I − γP_π) as a matrix-free operator: v ↦ v − γ Σ_a π(a|s) Σ_{s'} P(s'|s,a) v(s'), one
    threaded pass over the model's own (S·A, S) matrix (P_π is never built)."""
    n = model.n_states

    def apply(v):
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        out = np.einsum("sa,sa->s", probs, bk.expected_next(model, np.ascontiguousarray(v)))
        out *= -gamma
        out += v
        return out

    return spla.LinearOperator((n, n), matvec=apply, dtype=np.float64)


def _solve_discounted(m, r_pi: np.ndarray, target: float, method: str,
                      guess: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Solve (I − γP_π)V = r_π until ‖residual‖_∞ ≤ ``target`` (refining); return V and it.

    ``m`` is the CSR matrix (``"direct"``) or the operator of :func:`_operator`."""
    if method == "direct":
        lu = spla.splu(sp.csc_array(m))
        solve = lu.solve
    else:
        def solve(rhs):
            # BiCGSTAB stops on ‖res‖₂ ≤ atol, and ‖·‖_∞ ≤ ‖·‖₂; the true residual is
            # recomputed below, since the recursively updated one can drift.
            x, info = spla.bicgstab(m, rhs, rtol=0.0, atol=0.5 * target, maxiter=20_000)
            if info != 0:
                x, info = spla.gmres(m, rhs, rtol=0.0, atol=0.5 * target, restart=60,
                                     maxiter=2_000)
            return x
    v = np.zeros_like(r_pi) if guess is None else np.array(guess, dtype=np.float64)
    residual = r_pi - m @ v
    err = float(np.max(np.abs(residual)))
    for _ in range(6):  # iterative refinement: V += solve(r − MV)
        if err <= target:
            break
        v += solve(residual)
        residual = r_pi - m @ v
        err = float(np.max(np.abs(residual)))
    return v, err


def discounted_value(model: SurvivalModel, policy, discount: float = DEFAULT_DISCOUNT, *,
                     horizon: int | None = None, tol: float = 1e-10, method: str = "auto",
                     guess: np.ndarray | None = None) -> DiscountedValue:
    """E_π[Σ_t γᵗ r(s_t, a_t)] on the process without death, r = log p.

    Infinite horizon (``horizon`` None, stationary policies only): V solves

        (I − γ P_π) V = r_π,   P_π[s, s'] = Σ_a π(a|s) P(s'|s,a),   r_π(s) = Σ_a π(a|s) r(s,a),

    by a sparse LU factorisation (``"direct"``, SuperLU) or by BiCGSTAB
    (``"iterative"``, GMRES if it breaks down), each followed by iterative
    refinement V ← V + solve(r_π − (I − γP_π)V) until ‖r_π − (I − γP_π)V‖_∞ ≤
    tol·(1 − γρ).  Since (I − γP_π)⁻¹ = Σ_k γᵏP_πᵏ has ∞-norm ≤ 1/(1 − γρ), ρ the
    largest row sum of P_π (1 within the model's row-sum tolerance),

        ‖V − V_exact‖_∞ ≤ ‖r_π − (I − γP_π)V‖_∞ / (1 − γρ) = ``error_bound`` ≤ tol,

    up to the rounding of the residual's own evaluation (about
    ε·(1 + γ)·‖V‖_∞·(non-zeros per row), ~1e-13 on the paper grid).  ``"auto"``
    factorises when S ≤ :data:`DIRECT_SOLVE_MAX_STATES`; on the paper grid the LU
    is impractical (SuperLU with COLAMD, uniform policy: 3.9·10⁸ non-zeros in L and
    U, 9.3 GB peak, 555 s, residual 9e-13), so it iterates (BiCGSTAB: about 130
    iterations, 4–15 s depending on the machine's load, residual ~1e-12).

    Finite horizon T (any policy; required for a time-varying one): the sum over
    t = 0 .. T−1 by backward induction,

        V_T = 0,   V_t(s) = Σ_a π_t(a|s) [r(s,a) + γ Σ_{s'} P(s'|s,a) V_{t+1}(s')].

    Parameters
    ----------
    model : SurvivalModel
    policy : Policy or array
    discount : float
        γ ∈ (0, 1) (default 0.95).
    horizon : int, optional
        T for the finite sum; None for the infinite one.
    tol : float
        Target bound on ‖V − V_exact‖_∞ of the infinite sum (default 1e-10).
    method : {"auto", "direct", "iterative"}
    guess : array (S,), optional
        A starting point for the infinite sum (e.g. value iteration's V for its greedy
        policy); the refinement only corrects it, so the result does not depend on it
        beyond the stated bound.

    Returns
    -------
    DiscountedValue
        With the a-posteriori ``error_bound``; when refinement cannot reach ``tol``
        a ``RuntimeWarning`` is issued and the achieved bound is returned.
    """
    gamma = _check_discount(discount)
    pol = as_policy(model, policy)
    if horizon is not None or pol.time_varying:
        if horizon is None:
            raise HorizonError("`policy` is time-varying: the discounted sum needs its `horizon`")
        horizon = _check_horizon(horizon)
        check_horizon(pol, horizon)
        return _finite_discounted(model, pol, gamma, horizon)
    if method not in ("auto", "direct", "iterative"):
        raise HorizonError(f"`method` is {method!r}: expected 'auto', 'direct' or 'iterative'")
    if not (isinstance(tol, Real) and tol > 0):
        raise HorizonError(f"`tol` is {tol!r}: expected > 0")
    if method == "auto":
        method = "direct" if model.n_states <= DIRECT_SOLVE_MAX_STATES else "iterative"
    probs = state_policy_at(model, pol, 0)
    r_pi = np.einsum("sa,sa->s", probs, model.reward)
    # ρ = max_s Σ_a π(a|s) Σ_{s'} P(s'|s,a), the largest row sum of P_π
    row_sums = np.asarray(model.transition_matrix.sum(axis=1)).reshape(model.n_states, model.n_actions)
    rho = float(np.max(np.einsum("sa,sa->s", probs, row_sums)))
    factor = 1.0 / (1.0 - gamma * rho)
    if method == "direct":
        m = sp.csr_array(sp.identity(model.n_states, format="csr") - gamma * _policy_matrix(model, probs))
    else:
        m = _operator(model, probs, gamma)
    if guess is not None and np.shape(guess) != (model.n_states,):
        raise HorizonError(f"`guess` has shape {np.shape(guess)}: expected ({model.n_states},)")
    v, err = _solve_discounted(m, r_pi, tol / factor, method, guess)
    bound = err * factor
    if bound > tol:
        warnings.warn(f"discounted_value: the {method} solve reached an error bound {bound:.3g} > "
                      f"`tol` {tol:g}", RuntimeWarning, stacklevel=2)
    return DiscountedValue(float(model.initial @ v), v, bound, err, None, method)


# -- ground truths -------------------------------------------------------------------------------
