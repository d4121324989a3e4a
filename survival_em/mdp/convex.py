"""The soft-Bellman E-step posed as a convex program in occupancy measures (claim C6).

An independent implementation of :func:`~survival_em.mdp.em.soft_bellman_e_step`:
the same maximisation of −F(Q_{π_Q}, P_{π^k}) over Markov π_Q, written as an
exponential-cone program over state-action occupancy measures and handed to a
conic solver through cvxpy. It knows nothing of the backward pass; the tests
(tests/mdp/test_convex.py) check that both give the same optimum and policy.

Derivation (finite horizon T, MDP, prior π^k Markov)
-----------------------------------------------------
For a Markov π_Q, Q = Q_{π_Q} and P_{π^k} share P(s₀) and P(s'|s,a); only the
action factors differ, so along a trajectory τ = (s₀, a₀, …, s_{T−1}, a_{T−1})

    log Q(τ)/P_{π^k}(τ) = Σₜ log π_Q,ₜ(aₜ|sₜ) / π^k_t(aₜ|sₜ).

Let νₜ(s) = Q(sₜ = s) and μₜ(s,a) = Q(sₜ = s, aₜ = a) = νₜ(s) π_Q,ₜ(a|s). Then

    KL(Q ‖ P_{π^k}) = Σₜ E_Q[KL(π_Q,ₜ(·|sₜ) ‖ π^k_t(·|sₜ))]
                    = Σₜ Σ_s νₜ(s) Σ_a π_Q,ₜ(a|s) log(π_Q,ₜ(a|s) / π^k_t(a|s))
                    = Σₜ Σ_{s,a} μₜ(s,a) log(μₜ(s,a) / (π^k_t(a|s) νₜ(s)))
                    = Σₜ Σ_{s,a} rel_entr(μₜ(s,a), π^k_t(a|s) νₜ(s)),

and E_Q[log P(Ā_T | τ)] = E_Q[Σₜ r(sₜ,aₜ)] = Σₜ Σ_{s,a} μₜ(s,a) r(s,a). So

    −F(Q_{π_Q}, P_{π^k}) = Σₜ Σ_{s,a} [μₜ(s,a) r(s,a) − rel_entr(μₜ(s,a), π^k_t(a|s) νₜ(s))].

The occupancy measures of Markov policies are exactly the μ ≥ 0 with

    Σ_a μ₀(s,a) = P(s₀ = s),   Σ_a μₜ₊₁(s',a) = Σ_{s,a} P(s'|s,a) μₜ(s,a),

(a feasible μ is the occupancy of πₜ(a|s) = μₜ(s,a)/νₜ(s), any row where νₜ(s) = 0).
rel_entr(x, y) = x log(x/y) is jointly convex and y = π^k ⊙ ν is affine in μ, so
maximising the objective above over that polytope is a convex (exponential-cone)
program whose optimum is max_{π_Q Markov} −F(Q_{π_Q}, P_{π^k}). Where π^k_t(a|s) = 0,
KL < ∞ forces μₜ(s,a) = 0: those entries are not variables at all.

Discounted, stationary version
------------------------------
With γ < 1 and a stationary prior π, the *unnormalised* discounted occupancy
μ(s,a) = Σₜ γᵗ Q(sₜ = s, aₜ = a) (total mass 1/(1−γ)) satisfies

    Σ_a μ(s',a) = P(s₀ = s') + γ Σ_{s,a} P(s'|s,a) μ(s,a),

and the same computation gives E_Q Σₜ γᵗ [r(sₜ,aₜ) − log π_Q(aₜ|sₜ)/π(aₜ|sₜ)]
= Σ_{s,a} [μ(s,a) r(s,a) − rel_entr(μ(s,a), π(a|s) ν(s))], whose maximum is
Σ_s P(s₀=s) V(s) of :func:`~survival_em.mdp.em.soft_bellman_e_step_discounted`. (With
the normalised measure d = (1−γ)μ, a probability, the objective is the same
expression in d divided by 1−γ: rel_entr is positively homogeneous.)

Numerics
--------
Only (t, s, a) with π^k_t(a|s) > 0 and s reachable at t under π^k (the same
states as under any π_Q with finite KL) are variables; every other μ is exactly
0. Programs with more than ``max_size`` (default 20,000) candidate entries are
refused. CLARABEL runs with tol_gap_abs = tol_gap_rel = tol_feas = 1e-10 and
static regularisation 1e-12: on 500 random tiny models every solve ended
"optimal" but one, with |value error| ≤ 1.1e-10·max(1, |value|); tolerances of
1e-12 end "optimal_inaccurate" on a sixth of them without a better value. The
maximiser is less accurate than the value: −F is flat to second order at its
maximum, so a duality gap δ leaves |Δμ| ~ √δ (observed ≤ 5e-6) and
|Δπₜ(a|s)| ~ √(δ/νₜ(s)).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_horizon
from survival_em.core.errors import HorizonError, PolicyError, require_fully_observed
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Policy, as_policy, markov_policy, policy_table

__all__ = [
    "ConvexEStep",
    "ProblemSizeError",
    "ConvexSolveError",
    "DEFAULT_MAX_SIZE",
    "convex_e_step",
    "convex_e_step_discounted",
]

#: Largest T·S·A (or S·A, discounted) accepted by default.
DEFAULT_MAX_SIZE = 20_000

#: Tight defaults for CLARABEL (interior point, exponential cone); SCS (first order) gets eps 1e-9.
_DEFAULT_OPTS = {
    "CLARABEL": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10,
                 "static_regularization_constant": 1e-12, "max_iter": 500},
    "SCS": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200_000},
}


class ProblemSizeError(ValueError):
    """The convex program would be larger than ``max_size`` variables."""


class ConvexSolveError(RuntimeError):
    """The conic solver did not return an optimal (or optimal-inaccurate) solution."""


class ConvexEStep(NamedTuple):
    """Solution of the E-step's convex program.

    value: the solver's optimum of −F(Q_{π_Q}, P_{π^k}) (discounted: of
        E_Q Σₜ γᵗ [r − log π_Q/π]); accurate to the solver's tolerances only.
    policy: π_Q,ₜ(a|s) = μₜ(s,a) / νₜ(s), (T, S, A) (discounted: stationary (S, A));
        the prior's row where νₜ(s) ≤ ``mass_tol`` (unreachable states).
    occupancy: μₜ(s,a) = Q(sₜ = s, aₜ = a), (T, S, A) (discounted: Σₜ γᵗ Q(sₜ=s, aₜ=a), (S, A));
        exactly 0 where the prior is 0 or s is unreachable, solver round-off below 0 set to 0.
    status: cvxpy's status string ("optimal" or "optimal_inaccurate").
    solver: the name of the solver used.
    """

    value: float
    policy: Policy
    occupancy: np.ndarray
    status: str
    solver: str


def _state_prior(model: SurvivalModel, prior) -> Policy:
    pol = as_policy(model, prior)
    if pol.over != "state" and not model.is_fully_observed:
        raise PolicyError("`prior` is observation-based: the MDP E-step needs a state policy")
    return pol


def _check_size(size: int, max_size: int, what: str, mass_tol) -> None:
    if isinstance(mass_tol, bool) or not (isinstance(mass_tol, float | int) and mass_tol >= 0):
        raise HorizonError(f"`mass_tol` is {mass_tol!r}: expected a number >= 0")
    if size > max_size:
        raise ProblemSizeError(
            f"`model` gives {what} = {size} occupancy variables, more than `max_size` = "
            f"{max_size}: the convex E-step is a cross-check for small models "
            "(use the soft-Bellman E-step in survival_em.mdp.em)"
        )


def _action_sum(n_states: int, n_actions: int) -> sp.csr_array:
    """M with (M x)(s) = Σ_a x(s*A + a), shape (S, S*A)."""
    return sp.csr_array(sp.kron(sp.eye_array(n_states), np.ones((1, n_actions))))


def _solve(support_mask, objective_parts, flow, rhs, solver, solver_opts):
    """Maximise Σ r x − Σ rel_entr(x, Y x) over x = Eᵀ z, z ≥ 0, flow x = rhs.

    ``support_mask`` marks the entries of x that are variables (the rest are 0);
    ``objective_parts`` is (r_flat, Y) with Y the sparse map x ↦ π^k ⊙ ν.
    Returns (value, x, status, solver name).
    """
    r_flat, y_map = objective_parts
    # Survival 0 (r = −inf): any mass there makes the objective −inf, so those entries are 0
    # at the optimum; when no feasible x avoids them, the optimum is −inf (an error here).
    fatal = np.isneginf(r_flat)
    support = np.flatnonzero(support_mask & ~fatal)
    embed = sp.csr_array((np.ones(support.size), (support, np.arange(support.size))),
                         shape=(support_mask.size, support.size))
    z = cp.Variable(support.size, nonneg=True)
    y_support = sp.csr_array((y_map @ embed)[support])
    objective = cp.Maximize(r_flat[support] @ z - cp.sum(cp.rel_entr(z, y_support @ z)))
    problem = cp.Problem(objective, [sp.csr_array(flow @ embed) @ z == rhs])
    name = (solver or cp.CLARABEL).upper()
    opts = {**_DEFAULT_OPTS.get(name, {}), **solver_opts}
    problem.solve(solver=name, **opts)
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or z.value is None:
        hint = ""
        if fatal.any() and problem.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            hint = (": every feasible occupancy puts mass on an action with survival 0, so the "
                    "optimum is -inf (the soft-Bellman E-step returns it exactly)")
        raise ConvexSolveError(f"solver {name} returned status {problem.status!r}{hint}")
    if problem.status == cp.OPTIMAL_INACCURATE:
        warnings.warn(f"solver {name} reports an inaccurate optimum", RuntimeWarning, stacklevel=3)
    x = np.zeros(support_mask.size)
    x[support] = np.maximum(z.value, 0.0)
    return float(problem.value), x, problem.status, name


def _push_support(model: SurvivalModel, active: np.ndarray) -> np.ndarray:
    """States s' with P(s'|s,a) > 0 for some active (s, a); ``active`` is (S, A) bool."""
    return (model.transition_matrix.T @ active.ravel().astype(np.float64)) > 0


def _support_finite(model: SurvivalModel, prior_table: np.ndarray) -> np.ndarray:
    """(T, S, A) bool: π^k_t(a|s) > 0 and s reachable at t under π^k (hence under every π_Q)."""
    support = np.empty(prior_table.shape, dtype=bool)
    reach = model.initial > 0
    for t in range(prior_table.shape[0]):
        support[t] = reach[:, None] & (prior_table[t] > 0)
        reach = _push_support(model, support[t])
    return support


def _support_discounted(model: SurvivalModel, prior_table: np.ndarray) -> np.ndarray:
    """(S, A) bool: π(a|s) > 0 and s reachable at some t ≥ 0 under π."""
    reach = model.initial > 0
    while True:
        grown = reach | _push_support(model, reach[:, None] & (prior_table > 0))
        if np.array_equal(grown, reach):
            return reach[:, None] & (prior_table > 0)
        reach = grown


def _recover(mu: np.ndarray, prior_table: np.ndarray, mass_tol: float) -> np.ndarray:
    """π(a|s) = μ(s,a)/Σ_a μ(s,a) along the last axis; the prior's row where Σ_a μ ≤ mass_tol."""
    nu = mu.sum(axis=-1, keepdims=True)
    reachable = nu > mass_tol
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(reachable, mu / np.where(reachable, nu, 1.0), prior_table)


def convex_e_step(model: SurvivalModel, prior, horizon: int, *, solver: str | None = None,
                  mass_tol: float = 1e-12, max_size: int = DEFAULT_MAX_SIZE,
                  **solver_opts) -> ConvexEStep:
    """max_{π_Q Markov} −F(Q_{π_Q}, P_{π^k}) as an exponential-cone program (claim C6).

    Solves (derivation in the module docstring)

        max_μ  Σₜ Σ_{s,a} μₜ(s,a) r(s,a) − Σₜ Σ_{s,a} rel_entr(μₜ(s,a), π^k_t(a|s) νₜ(s))
        s.t.   μ ≥ 0,  νₜ(s) = Σ_a μₜ(s,a),  ν₀ = P(s₀),
               νₜ₊₁(s') = Σ_{s,a} P(s'|s,a) μₜ(s,a),   t = 0 .. T−2,
               μₜ(s,a) = 0 where π^k_t(a|s) = 0 (or s is unreachable at t),

    an independent check of :func:`~survival_em.mdp.em.soft_bellman_e_step`.

    Parameters
    ----------
    model : SurvivalModel
        Its transitions, reward log p and P(s₀) are used (an MDP; for a POMDP
        the prior must be a state policy and π_Q is a state policy).
    prior : Policy or array
        π^k, stationary or time-varying over ``horizon`` steps, state-based.
    horizon : int
        T ≥ 1.
    solver : str, optional
        A cvxpy solver with the exponential cone; default ``"CLARABEL"``.
        CLARABEL gets tol_gap_abs = tol_gap_rel = tol_feas = 1e-10 and
        static_regularization_constant = 1e-12 unless ``solver_opts`` overrides
        them; SCS gets eps_abs = eps_rel = 1e-9 (and is less reliable here).
    mass_tol : float
        States with νₜ(s) ≤ mass_tol (default 1e-12; structurally unreachable
        states have νₜ(s) = 0 exactly) count as unreachable: their π_Q row is
        the prior's. Any row is optimal there; the soft-Bellman row differs.
        Elsewhere the recovered row's error is about √(δ/νₜ(s)), δ the gap.
    max_size : int
        Refuse programs with T·S·A > max_size (default 20,000).
    **solver_opts
        Passed to ``cvxpy.Problem.solve``.

    Returns
    -------
    ConvexEStep

    Raises
    ------
    ProblemSizeError
        T·S·A > ``max_size``.
    ConvexSolveError
        The solver did not reach an optimum ("optimal_inaccurate" only warns).
    """
    require_fully_observed(model, "convex_e_step")
    horizon = check_horizon(horizon)
    n_s, n_a = model.n_states, model.n_actions
    _check_size(horizon * n_s * n_a, max_size, "T·S·A", mass_tol)
    pol = _state_prior(model, prior)
    prior_table = policy_table(model, pol, horizon)
    m = _action_sum(n_s, n_a)
    eye_t = sp.eye_array(horizon)
    nu_map = sp.kron(eye_t, m)                                        # x ↦ (νₜ)ₜ
    push = sp.kron(sp.eye_array(horizon, k=-1), model.transition_matrix.T)  # x ↦ (P μₜ₋₁)ₜ
    flow = sp.csr_array(nu_map - push)
    rhs = np.concatenate([model.initial, np.zeros((horizon - 1) * n_s)])
    prior_flat = prior_table.ravel()
    y_map = sp.diags_array(prior_flat) @ sp.kron(eye_t, m.T @ m)      # x ↦ π^k ⊙ ν
    r_flat = np.tile(model.reward.ravel(), horizon)
    support = _support_finite(model, prior_table).ravel()
    value, x, status, name = _solve(support, (r_flat, y_map), flow, rhs,
                                    solver, solver_opts)
    mu = x.reshape(horizon, n_s, n_a)
    table = _recover(mu, prior_table, mass_tol)
    return ConvexEStep(value, markov_policy(model, table, atol=1e-9), mu, status, name)


def convex_e_step_discounted(model: SurvivalModel, prior, discount: float, *,
                             solver: str | None = None, mass_tol: float = 1e-12,
                             max_size: int = DEFAULT_MAX_SIZE, **solver_opts) -> ConvexEStep:
    """The discounted stationary E-step as an exponential-cone program.

        max_μ  Σ_{s,a} μ(s,a) r(s,a) − Σ_{s,a} rel_entr(μ(s,a), π(a|s) ν(s))
        s.t.   μ ≥ 0,  ν(s') = Σ_a μ(s',a) = P(s₀=s') + γ Σ_{s,a} P(s'|s,a) μ(s,a),

    μ the unnormalised discounted occupancy Σₜ γᵗ Q(sₜ=s, aₜ=a) (mass 1/(1−γ)), so
    the optimum equals Σ_s P(s₀=s) V(s) of
    :func:`~survival_em.mdp.em.soft_bellman_e_step_discounted` (module docstring).

    Parameters
    ----------
    model : SurvivalModel
    prior : Policy or array
        A stationary state policy π (S, A).
    discount : float
        0 < γ < 1.
    solver, mass_tol, max_size, **solver_opts
        As in :func:`convex_e_step` (max_size bounds S·A).

    Returns
    -------
    ConvexEStep
        ``policy`` and ``occupancy`` are (S, A).
    """
    require_fully_observed(model, "convex_e_step_discounted")
    if not (isinstance(discount, float | int) and not isinstance(discount, bool)
            and 0 < discount < 1):
        raise HorizonError(f"`discount` is {discount!r}: expected 0 < γ < 1")
    n_s, n_a = model.n_states, model.n_actions
    _check_size(n_s * n_a, max_size, "S·A", mass_tol)
    pol = _state_prior(model, prior)
    if pol.time_varying:
        raise PolicyError("`prior` is time-varying: the discounted E-step needs a stationary one")
    prior_table = policy_table(model, pol, 1)[0]
    m = _action_sum(n_s, n_a)
    flow = sp.csr_array(m - discount * model.transition_matrix.T)
    prior_flat = prior_table.ravel()
    y_map = sp.diags_array(prior_flat) @ (m.T @ m)
    support = _support_discounted(model, prior_table).ravel()
    value, x, status, name = _solve(support, (model.reward.ravel(), y_map), flow,
                                    model.initial, solver, solver_opts)
    mu = x.reshape(n_s, n_a)
    table = _recover(mu, prior_table, mass_tol)
    return ConvexEStep(value, markov_policy(model, table, atol=1e-9), mu, status, name)
