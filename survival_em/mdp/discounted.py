"""The discounted value of a policy on the process without death, by an exact sparse solve.

    V = r_π + γ P_π V,      r_π(s) = Σ_a π(a|s) log p(s,a),

solved directly (SuperLU) for small models and by BiCGSTAB with iterative refinement for
large ones (matrix-free: each product is one threaded pass over the model's matrix, P_π is
not built), with an a-posteriori error bound ‖r_π − (I − γP_π)V‖_∞ / (1 − γρ); or the sum
truncated at a horizon T by backward induction (:func:`discounted_value`); a deterministic
policy reads only its rows s·A + a(s). The optimum max_π V_π by modified policy iteration,
certified by its Bellman residual (:func:`discounted_optimum`). The paper's agent optimises
this return with γ = 0.95 (:data:`DEFAULT_DISCOUNT`).
"""

from __future__ import annotations

import warnings
from numbers import Integral, Real
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from survival_em.core import kernels as _kernels
from survival_em.core.checks import check_discount, check_horizon
from survival_em.core.errors import HorizonError, require_fully_observed
from survival_em.core.kernels import ChosenRows
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    check_policy_horizon,
    deterministic_policy,
    state_policy_at,
)
from survival_em.mdp.planning import ValueIteration, value_iteration

__all__ = [
    "DiscountedValue",
    "discounted_value",
    "discounted_optimum",
    "DEFAULT_DISCOUNT",
    "DIRECT_SOLVE_MAX_STATES",
]

#: The paper's γ (Sarsa(λ) with γ = 0.95).
DEFAULT_DISCOUNT = 0.95
#: ``method="auto"`` of :func:`discounted_value` factorises (I − γP_π) when S is at most this.
#: Past it the LU factors' fill-in grows far faster than the matrix (on the default paper grid
#: L and U would hold ~40 times its non-zeros), so larger models use the iterative solver.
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
        from survival_em.core.display import fields_table

        kind = "infinite horizon" if self.horizon is None else f"truncated at T = {self.horizon}"
        return fields_table(self, title=f"DiscountedValue ({kind})")


def _expected_next(model: SurvivalModel, v: np.ndarray) -> np.ndarray:
    """``P v`` as (S, A): the numba product through the codebook when numba is on (bitwise
    scipy's sums, :func:`survival_em.core.kernels.matvec`)."""
    return _kernels.matvec(model, np.ascontiguousarray(v, dtype=np.float64)).reshape(
        model.n_states, model.n_actions)


def _policy_matrix(model: SurvivalModel, probs: np.ndarray) -> sp.csr_array:
    """P_π[s, s'] = Σ_a π(a|s) P(s'|s,a) as a CSR (S, S)."""
    tm = model.transition_matrix
    w = probs.reshape(-1)
    row = np.repeat(np.arange(tm.shape[0]), np.diff(tm.indptr))
    coo = sp.coo_array((tm.data * w[row], (row // model.n_actions, tm.indices)),
                       shape=(model.n_states, model.n_states))
    return sp.csr_array(coo)  # sums the duplicates (one per action reaching s')


def state_actions(model: SurvivalModel, pol: Policy) -> np.ndarray | None:
    """The action table a(s) / aₜ(s) of a deterministic policy over states (directly or, for a
    fully observed model, over o = s); None for any other policy."""
    if pol.deterministic and (pol.over == "state" or model.observations is None):
        return pol.table
    return None


def _chosen(model: SurvivalModel, table: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """table[s, a(s)] for an (S, A) table."""
    return table[np.arange(model.n_states), actions]


def _finite_discounted(model: SurvivalModel, pol: Policy, gamma: float,
                       horizon: int) -> DiscountedValue:
    """V_t = Σ_a π_t(a|s) [r(s,a) + γ Σ_{s'} P(s'|s,a) V_{t+1}(s')], V_T = 0.

    A deterministic state policy reads only its rows: P_a V (the rows s·A + aₜ(s), selected
    once for a run of steps with the same actions), the same sum as Σ_a π(a|s)(P V)(s, a)
    with π one-hot."""
    v = np.zeros(model.n_states)
    actions = state_actions(model, pol)
    cached = selected = None
    for t in range(horizon - 1, -1, -1):
        if actions is not None:
            a_t = actions[t] if pol.time_varying else actions
            same = t < horizon - 1 and (not pol.time_varying or np.array_equal(a_t, actions[t + 1]))
            selected = selected if same else ChosenRows(model, a_t)
            y = selected @ v
            y *= gamma
            y += _chosen(model, model.reward, a_t)
            v = y
            continue
        if pol.time_varying or cached is None:
            cached = state_policy_at(model, pol, t)
        q = _expected_next(model, v)
        q *= gamma
        q += model.reward
        # 0·(−inf) = 0: an action the policy never takes adds nothing, even a fatal one
        v = np.einsum("sa,sa->s", cached, np.where(cached > 0, q, 0.0))
    return DiscountedValue(_kernels.masked_dot(model.initial, v), v, 0.0, 0.0, horizon,
                           "backward")


def _selected_operator(selected: ChosenRows, gamma: float) -> spla.LinearOperator:
    """(I − γP_a) for the rows P_a of a deterministic policy (:class:`ChosenRows`)."""
    def apply(v):
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        out = selected @ v
        out *= -gamma
        out += v
        return out

    n = selected.shape[0]
    return spla.LinearOperator((n, n), matvec=apply, dtype=np.float64)


def _operator(model: SurvivalModel, probs: np.ndarray, gamma: float) -> spla.LinearOperator:
    """(I − γP_π) as a matrix-free operator: v ↦ v − γ Σ_a π(a|s) Σ_{s'} P(s'|s,a) v(s'), one
    threaded pass over the model's own (S·A, S) matrix (P_π is never built)."""
    n = model.n_states

    def apply(v):
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        out = np.einsum("sa,sa->s", probs, _expected_next(model, v))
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
            # recomputed below, since the recursively updated one can drift.  A target under
            # the rounding floor of this right-hand side (a few ulp of its largest entry) is
            # asked of the refinement below, not of the Krylov solver, which would otherwise
            # spend all its iterations on digits float64 does not hold.
            floor = 8.0 * np.finfo(np.float64).eps * float(np.max(np.abs(rhs), initial=0.0))
            atol = max(0.5 * target, floor)
            x, info = spla.bicgstab(m, rhs, rtol=0.0, atol=atol, maxiter=20_000)
            if info != 0:
                x, info = spla.gmres(m, rhs, rtol=0.0, atol=atol, restart=60, maxiter=2_000)
            return x
    v = np.zeros_like(r_pi) if guess is None else np.array(guess, dtype=np.float64)
    residual = r_pi - m @ v
    err = float(np.max(np.abs(residual)))
    for _ in range(6):  # iterative refinement: V += solve(r − MV)
        if err <= target:
            break
        step = solve(residual)
        new_residual = r_pi - m @ (v + step)
        new_err = float(np.max(np.abs(new_residual)))
        if not new_err < err:  # rounding reached: a step that does not lower the residual
            break
        v += step
        residual, err = new_residual, new_err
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
    gamma = check_discount(discount, HorizonError)
    pol = as_policy(model, policy)
    if horizon is not None or pol.time_varying:
        if horizon is None:
            raise HorizonError("`policy` is time-varying: the discounted sum needs its `horizon`")
        horizon = check_horizon(horizon)
        check_policy_horizon(pol, horizon)
        return _finite_discounted(model, pol, gamma, horizon)
    if method not in ("auto", "direct", "iterative"):
        raise HorizonError(f"`method` is {method!r}: expected 'auto', 'direct' or 'iterative'")
    if not (isinstance(tol, Real) and tol > 0):
        raise HorizonError(f"`tol` is {tol!r}: expected > 0")
    if method == "auto":
        method = "direct" if model.n_states <= DIRECT_SOLVE_MAX_STATES else "iterative"
    if guess is not None and np.shape(guess) != (model.n_states,):
        raise HorizonError(f"`guess` has shape {np.shape(guess)}: expected ({model.n_states},)")
    actions = state_actions(model, pol)
    if actions is not None:  # deterministic: only the rows s·A + a(s) are read (same sums)
        selected = ChosenRows(model, actions)
        r_pi = _chosen(model, model.reward, actions)
        rho = float(np.max(selected.csr.sum(axis=1)))
    else:
        probs = state_policy_at(model, pol, 0)
        with np.errstate(invalid="ignore"):  # 0·log 0 = 0: an action never taken adds nothing
            r_pi = np.where(probs > 0, probs * model.reward, 0.0).sum(axis=1)
        # ρ = max_s Σ_a π(a|s) Σ_{s'} P(s'|s,a), the largest row sum of P_π
        row_sums = np.asarray(model.transition_matrix.sum(axis=1)).reshape(model.n_states,
                                                                           model.n_actions)
        rho = float(np.max(np.einsum("sa,sa->s", probs, row_sums)))
    factor = 1.0 / (1.0 - gamma * rho)
    if np.isneginf(r_pi).any():  # a sure death under π: −inf wherever it can be reached
        p_pi = selected.csr if actions is not None else _policy_matrix(model, probs)
        return _with_sure_death(model, p_pi, r_pi, gamma, tol, factor, method, guess)
    if actions is not None:
        m = (sp.csr_array(sp.identity(model.n_states, format="csr") - gamma * selected.csr)
             if method == "direct" else _selected_operator(selected, gamma))
    elif method == "direct":
        m = sp.csr_array(sp.identity(model.n_states, format="csr")
                         - gamma * _policy_matrix(model, probs))
    else:
        m = _operator(model, probs, gamma)
    v, err = _solve_discounted(m, r_pi, tol / factor, method, guess)
    bound = _bounded(err * factor, tol, method)
    return DiscountedValue(float(model.initial @ v), v, bound, err, None, method)


def _doomed(p_pi: sp.csr_array, dead: np.ndarray) -> np.ndarray:
    """The states from which P_π reaches a state of ``dead`` with positive probability (those
    included): a breadth-first search from a source joined to every dead state, along the
    reversed edges of P_π's positive entries."""
    n = p_pi.shape[0]
    edges = sp.coo_array(p_pi)
    keep = edges.data > 0
    sources = np.flatnonzero(dead)
    rows = np.concatenate([edges.col[keep], np.full(sources.size, n)])  # s' -> s, source -> dead
    cols = np.concatenate([edges.row[keep], sources])
    graph = sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(n + 1, n + 1))
    reached = csgraph.breadth_first_order(graph, n, directed=True, return_predecessors=False)
    out = np.zeros(n + 1, dtype=bool)
    out[reached] = True
    return out[:n]


def _with_sure_death(model: SurvivalModel, p_pi: sp.csr_array, r_pi: np.ndarray, gamma: float,
                     tol: float, factor: float, method: str, guess) -> DiscountedValue:
    """The infinite sum when r_π(s) = −inf somewhere (a sure death, log 0).

    From a state that reaches such an s with positive probability the sum is −inf (a term
    γᵗ·(−inf) of positive probability); the other states form a closed set (none of their
    successors reaches it either), on which (I − γP_π)V = r_π is solved as usual, with the
    same bound. A policy that never risks the sure death keeps finite values."""
    doomed = _doomed(p_pi, np.isneginf(r_pi))
    live = np.flatnonzero(~doomed)
    v = np.full(model.n_states, -np.inf)
    err = 0.0
    if live.size:
        sub = p_pi[live][:, live]
        m = sp.csr_array(sp.identity(live.size, format="csr") - gamma * sub)
        sub_guess = None if guess is None else np.asarray(guess, dtype=np.float64)[live]
        v[live], err = _solve_discounted(m, r_pi[live], tol / factor, method, sub_guess)
    bound = _bounded(err * factor, tol, method, stacklevel=4)
    return DiscountedValue(_kernels.masked_dot(model.initial, v), v, bound, err, None, method)


def _bounded(bound: float, tol: float, method: str, stacklevel: int = 3) -> float:
    """``bound``, with a RuntimeWarning (at discounted_value's caller) when it exceeds ``tol``."""
    if bound > tol:
        warnings.warn(f"discounted_value: the {method} solve reached an error bound {bound:.3g} > "
                      f"`tol` {tol:g}", RuntimeWarning, stacklevel=stacklevel)
    return bound


def discounted_optimum(model: SurvivalModel, discount: float = DEFAULT_DISCOUNT, *,
                       tol: float = 1e-10, method: str = "modified_policy_iteration",
                       sweeps: int = 30, max_iterations: int = 100_000) -> ValueIteration:
    """max_π E_π[Σ_t γᵗ log p(sₜ, aₜ)] on the process without death, certified to ``tol``.

    Every method stops on the Bellman residual of its V: T is a γ-contraction with fixed
    point V*, so for any V

        ‖V − V*‖_∞ ≤ ‖TV − V‖_∞ + γ‖V − V*‖_∞,  hence  ‖V − V*‖_∞ ≤ ‖TV − V‖_∞ / (1 − γ),

    and the iteration stops when that bound (``error_bound``) is ≤ ``tol`` (up to the rounding
    of TV − V itself, ~1e-15·‖V‖_∞), whatever the accuracy of the steps before; the policy is
    greedy with respect to the returned V (its own exact value is :func:`discounted_value`'s).
    TV and the greedy a(s) come from one hard backup (the fused kernel).

    * ``"modified_policy_iteration"`` (default; Puterman §6.5): from V = 0, repeat: TV and a;
      stop if ‖TV − V‖ ≤ tol·(1 − γ); else V ← TV, then ``sweeps`` partial evaluations
      V ← r_a + γP_aV on the rows s·A + a(s) alone (selected again only when a changes: a
      1/A of the matrix): many cheap sweeps and few backups instead of as
      many backups.
    * ``"policy_iteration"`` (Howard): V ← the solution of (I − γP_a)V = r_a (BiCGSTAB on P_a,
      warm-started), then TV and a; fewer, dearer iterations (slower on the paper grid:
      ``benchmarks/bench_planning.py``).
    * ``"value_iteration"``: :func:`~survival_em.mdp.planning.value_iteration` (``discount=γ``).

    A model with a sure death (some reward log 0 = −inf) always uses value iteration, which
    keeps −inf exact (the linear steps here do not).

    Parameters
    ----------
    model : SurvivalModel
    discount : float
        γ ∈ (0, 1) (default 0.95).
    tol : float
        Target bound on ‖V − V*‖_∞ (default 1e-10).
    method : {"modified_policy_iteration", "policy_iteration", "value_iteration"}
    sweeps : int
        Partial evaluation sweeps per backup of modified policy iteration (≥ 1).
    max_iterations : int
        Backups allowed before a ``HorizonError``.

    Returns
    -------
    ValueIteration
        ``iterations`` counts the hard backups (value iteration: its sweeps).
    """
    require_fully_observed(model, "discounted_optimum")
    gamma = check_discount(discount, HorizonError)
    if method not in _OPTIMUM_METHODS:
        raise HorizonError(f"`method` is {method!r}: expected one of "
                           f"{', '.join(map(repr, _OPTIMUM_METHODS))}")
    if not (isinstance(tol, Real) and tol > 0):
        raise HorizonError(f"`tol` is {tol!r}: expected > 0")
    for name, value in (("sweeps", sweeps), ("max_iterations", max_iterations)):
        if isinstance(value, bool) or not isinstance(value, Integral) or value < 1:
            raise HorizonError(f"`{name}` is {value!r}: expected an integer >= 1")
    if method == "value_iteration" or np.isneginf(model.reward).any():
        return value_iteration(model, discount=gamma, tol=tol)
    target = tol * (1.0 - gamma)
    v = np.zeros(model.n_states)
    held = selected = None  # the actions whose rows ``selected`` holds
    solve_target = target
    for it in range(1, max_iterations + 1):  # noqa: B007 (read after the loop)
        tv, actions = _kernels.hard_backup(model, v, gamma)
        residual = float(np.max(np.abs(tv - v)))
        if residual <= target:
            break
        same = held is not None and np.array_equal(actions, held)
        if not same:
            held, selected = actions, ChosenRows(model, actions)
        r_a = _chosen(model, model.reward, actions)
        if method == "policy_iteration":
            if same:  # the same policy again: its last solve was not accurate enough
                solve_target *= 0.25
            v, _ = _solve_discounted(_selected_operator(selected, gamma), r_a, solve_target,
                                     "iterative", tv)
            continue
        v = tv
        for _ in range(sweeps):
            y = selected @ v
            y *= gamma
            y += r_a
            v = y
    else:
        raise HorizonError(f"`max_iterations` ({max_iterations}) backups reached with "
                           f"‖TV − V‖ = {residual:.3g} > {target:.3g}; raise it or `tol`")
    return ValueIteration(
        value=_kernels.masked_dot(model.initial, v), state_values=v,
        policy=deterministic_policy(model, actions), horizon=None, discount=gamma,
        iterations=it, error_bound=residual / (1.0 - gamma),
    )


_OPTIMUM_METHODS = ("modified_policy_iteration", "policy_iteration", "value_iteration")


# -- ground truths -------------------------------------------------------------------------------
