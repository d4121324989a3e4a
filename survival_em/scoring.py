"""Exact scoring of an agent: its survival curve, values and regrets, with no sampling.

An RL agent trained in a simulator is a policy over observations (a
probability table, or a Q-table read greedily or ε-greedily, see
:func:`q_table_policy`).  This module computes, exactly and from the model's
own arrays (the same ones the simulator samples from):

* :func:`score_policy`: S(t), the median and mean lifetime, log P(Ā_T | π),
  T·J_T(π), the discounted value, and the regrets against the ground truths
  (:func:`ground_truth`: the MDP optimum, the survival-DP optimum, the
  discounted optimum, the uniform random policy and, when one is supplied
  (:func:`with_best_memoryless`), the best memoryless observation policy *found*
  by some search, a lower bound on the memoryless class's optimum);
* :func:`grid_lifetime_stats`: for the paper grid, the quantities the paper
  plots, from the absorbing chain: the battery at death and the numbers of A and
  B eaten (expectations, distributions and medians).

Conventions (``shared/spec/paper-grid.md``; as in :mod:`survival_em.inference`)
---------------------------------------------------------------------------
The draw A_{t+1} depends on s_t (and a_t), t = 0 .. T−1.  The lifetime L is the
number of draws passed before the first failure, P(L ≥ t) = S(t); the median
lifetime is the smallest m with S(m+1) ≤ 1/2.  In a step from s_t the draw
A_{t+1} comes first; if it fails the agent dies in s_t and the step's
transition (and what it would eat) does not happen.  So s_t for t ≤ L are the
states visited alive, the battery at death is E(s_L), and "A eaten at step t"
means the agent passed draw t+1 and s_{t+1} has c = 2.  Over a horizon T the
counts are truncated: N_A = #{t = 1 .. min(L, T) : c(s_t) = 2}, and likewise
N_B with c = 3.

Writing α_t(s) = P(s_t = s, A₁ = … = A_t = 1) = S(t) f_t(s) (f_t the filter of
:func:`~survival_em.inference.forward_messages`), q_t(s) = Σ_a π_t(a|s) p(s,a)
and δ_t(s) = Σ_a π_t(a|s) (1 − p(s,a)):

    P(L = t, s_L = s) = α_t(s) δ_t(s),   t = 0 .. T−1,
    α_{t+1}(s') = Σ_{s,a} α_t(s) π_t(a|s) p(s,a) P(s'|s,a),
    S(t+1) = Σ_s α_t(s) q_t(s),   Σ_{t<T} Σ_s α_t(s) δ_t(s) + S(T) = 1.

The derivations are in the docstrings below (not under ``proofs/``).
"""

from __future__ import annotations

import math
import warnings
from numbers import Real
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import _backups as bk
from .errors import HorizonError, ModelError, PolicyError
from .grid import GridLayout
from .inference import _check_horizon, evaluate
from .model import SurvivalModel
from .planning import survival_dp, value_iteration
from .policy import (
    Policy,
    as_policy,
    check_horizon,
    deterministic_policy,
    observation_policy,
    state_policy_at,
    uniform_policy,
)

__all__ = [
    "CountDistribution",
    "DiscountedValue",
    "GridLifetimeStats",
    "GroundTruth",
    "Reference",
    "Regret",
    "Score",
    "discounted_value",
    "grid_lifetime_stats",
    "ground_truth",
    "q_table_policy",
    "score_policy",
    "with_best_memoryless",
    "DEFAULT_DISCOUNT",
    "DEFAULT_MAX_COUNT",
    "DIRECT_SOLVE_MAX_STATES",
]

#: The paper's γ (Sarsa(λ) with γ = 0.95).
DEFAULT_DISCOUNT = 0.95
#: Default cap of the eaten-object counters of :func:`grid_lifetime_stats`.
DEFAULT_MAX_COUNT = 50
#: ``method="auto"`` of :func:`discounted_value` factorises (I − γP_π) when S is at most this.
#: On the default paper grid (S = 196,344) SuperLU with COLAMD needs 9.3 GB and 9 minutes
#: (measured: L and U hold 3.9·10⁸ non-zeros), so the grid uses the iterative solver.
DIRECT_SOLVE_MAX_STATES = 5000


# -- policies from Q-tables ----------------------------------------------------------------------
def q_table_policy(model: SurvivalModel, q_table, epsilon: float = 0.0) -> Policy:
    """The greedy or ε-greedy observation policy of a Q-table.

        g(o)      = min argmax_a Q(o, a)          (ties broken to the lowest action index)
        π(a | o)  = (1 − ε)·1[a = g(o)] + ε / A

    Parameters
    ----------
    model : SurvivalModel
    q_table : array (O, A)
        Finite action values per observation (for a fully observed model O = S).
    epsilon : float
        ε ∈ [0, 1]; 0 gives the greedy policy, 1 the uniform one.

    Returns
    -------
    Policy
        A stationary observation policy with an ``(O, A)`` float64 table.

    Raises
    ------
    PolicyError
        ``q_table`` is not ``(O, A)``, not real, or not finite; ``epsilon`` is not in [0, 1].
    """
    q = np.asarray(q_table)
    n_obs, n_act = model.n_observations, model.n_actions
    if q.shape != (n_obs, n_act):
        raise PolicyError(f"`q_table` has shape {q.shape}: expected ({n_obs}, {n_act}) (O, A)")
    if q.dtype == bool or not np.issubdtype(q.dtype, np.number) or np.iscomplexobj(q):
        raise PolicyError(f"`q_table` has dtype {q.dtype}: expected real numbers")
    q = q.astype(np.float64, copy=False)
    bad = ~np.isfinite(q)
    if bad.any():
        o, a = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), q.shape)
        raise PolicyError(f"`q_table[{o}, {a}]` is {float(q[o, a])!r}: action values must be finite")
    if isinstance(epsilon, bool) or not isinstance(epsilon, Real) or not 0 <= epsilon <= 1:
        raise PolicyError(f"`epsilon` is {epsilon!r}: expected a real number in [0, 1]")
    eps = float(epsilon)
    greedy = np.argmax(q, axis=1)  # the first maximum: the lowest index among ties
    probs = np.full((n_obs, n_act), eps / n_act)
    probs[np.arange(n_obs), greedy] += 1.0 - eps
    return observation_policy(model, probs)


# -- the discounted value ------------------------------------------------------------------------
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


def _solve_discounted(m: sp.csr_array, r_pi: np.ndarray, target: float, method: str,
                      guess: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Solve (I − γP_π)V = r_π until ‖residual‖_∞ ≤ ``target`` (refining); return V and it."""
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
    p_pi = _policy_matrix(model, probs)
    rho = float(np.max(p_pi.sum(axis=1)))
    factor = 1.0 / (1.0 - gamma * rho)
    m = sp.csr_array(sp.identity(model.n_states, format="csr") - gamma * p_pi)
    if guess is not None and np.shape(guess) != (model.n_states,):
        raise HorizonError(f"`guess` has shape {np.shape(guess)}: expected ({model.n_states},)")
    v, err = _solve_discounted(m, r_pi, tol / factor, method, guess)
    bound = err * factor
    if bound > tol:
        warnings.warn(f"discounted_value: the {method} solve reached an error bound {bound:.3g} > "
                      f"`tol` {tol:g}", RuntimeWarning, stacklevel=2)
    return DiscountedValue(float(model.initial @ v), v, bound, err, None, method)


# -- ground truths -------------------------------------------------------------------------------
class Reference(NamedTuple):
    """A reference policy and its exact values over the horizon T.

    policy: the policy (None where it is not stored).
    expected_log_reward: T·J_T(π) = E_π[Σ_{t<T} log p(s_t, a_t)].
    log_survival: log P(Ā_T | π) = log S(T).
    survival_curve: S(t), t = 0 .. T.
    log_survival_curve: log S(t), t = 0 .. T.
    median_lifetime: smallest m with S(m+1) ≤ 1/2 (None when S(T) > 1/2).
    mean_lifetime: E[min(L, T)] = Σ_{t=1}^{T} S(t).
    discounted_value: E_π[Σ_t γᵗ log p(s_t, a_t)]: the infinite sum for a stationary
        policy, the sum over t < T for a time-varying one (``discounted_horizon``).
    discounted_error_bound: bound on the error of ``discounted_value``.
    discounted_horizon: None (infinite sum) or T.
    """

    policy: Policy | None
    expected_log_reward: float
    log_survival: float
    survival_curve: np.ndarray
    log_survival_curve: np.ndarray
    median_lifetime: int | None
    mean_lifetime: float
    discounted_value: float
    discounted_error_bound: float
    discounted_horizon: int | None


class GroundTruth(NamedTuple):
    """The optima and baselines an agent is scored against (:func:`ground_truth`).

    horizon, discount: T and γ.
    n_states, n_actions, n_observations: the model's sizes (checked when reused).
    max_expected_log_reward: max_π T·J_T(π) (finite-horizon value iteration).
    max_log_survival: max_π log P(Ā_T | π) (the survival DP).
    max_discounted_value: max_π E_π[Σ_{t≥0} γᵗ log p] (discounted value iteration).
    max_discounted_error_bound: its error bound (value iteration's ``error_bound``).
    state_values: V₀(s) = max_π E_π[Σ_{t<T} log p | s₀ = s] (finite-horizon VI), shape (S,).
    state_log_survival: max_π log P(A₁ = … = A_T = 1 | s₀ = s) (survival DP), shape (S,).
    discounted_state_values: V*(s), the discounted optimum per state, shape (S,).
    value_iteration: the finite-horizon VI policy (T, S) and its values.
    survival_dp: the survival-DP policy (T, S) and its values.
    discounted_value_iteration: the discounted VI policy (S,) and its values (its
        ``discounted_value`` is the exact value of that greedy policy).
    uniform: the uniformly random policy and its values.
    best_memoryless: the best stationary memoryless observation policy π(a|o) *found* and
        its exact values, or None (:func:`with_best_memoryless`).  There is no exact
        optimiser over that class for large POMDPs (A^O deterministic policies, and the
        optimum may be stochastic), so this is the best policy some search found, how is
        in ``best_memoryless_method``: its values are lower bounds on the class's optima,
        and a memoryless agent may beat it (a negative regret).  It is one policy, so its
        T·J_T and log P(Ā_T) need not both be the class's best.
    best_memoryless_method: how ``best_memoryless`` was found, in words (e.g. "gradient EM,
        20 iterations from uniform"); None when ``best_memoryless`` is None.
    """

    horizon: int
    discount: float
    n_states: int
    n_actions: int
    n_observations: int
    max_expected_log_reward: float
    max_log_survival: float
    max_discounted_value: float
    max_discounted_error_bound: float
    state_values: np.ndarray
    state_log_survival: np.ndarray
    discounted_state_values: np.ndarray
    value_iteration: Reference
    survival_dp: Reference
    discounted_value_iteration: Reference
    uniform: Reference
    best_memoryless: Reference | None = None
    best_memoryless_method: str | None = None


def _reference(model: SurvivalModel, policy: Policy, horizon: int, gamma: float, tol: float,
               guess: np.ndarray | None = None) -> Reference:
    ev = evaluate(model, policy, horizon)
    dv = discounted_value(model, policy, gamma, horizon=horizon if policy.time_varying else None,
                          tol=tol, guess=guess)
    return Reference(policy, ev.expected_log_reward, ev.log_survival,
                     ev.survival_curve, ev.log_survival_curve, ev.median_lifetime,
                     ev.mean_lifetime, dv.value, dv.error_bound, dv.horizon)


def _as_memoryless(model: SurvivalModel, policy, name: str) -> Policy:
    """Validate a stationary memoryless observation policy; errors name ``name``.

    Accepts a :class:`Policy` with ``over == "observation"`` and a stationary table, an
    (O, A) array of probabilities or an (O,) array of integer actions (for a fully
    observed model O = S and o = s).
    """
    n_obs, n_act = model.n_observations, model.n_actions
    if isinstance(policy, Policy):
        if policy.over != "observation":
            raise PolicyError(f"`{name}` is a policy over {policy.over}s: expected an observation "
                              "policy π(a|o) (observation_policy, or an (O, A) / (O,) array)")
        if policy.time_varying:
            raise PolicyError(f"`{name}` is time-varying over T={policy.horizon} steps: expected a "
                              "stationary memoryless policy, (O, A) or (O,)")
        table = policy.table
    else:
        table = np.asarray(policy)
    integer = np.issubdtype(table.dtype, np.integer)
    if table.dtype == bool or not np.issubdtype(table.dtype, np.number) or np.iscomplexobj(table):
        raise PolicyError(f"`{name}` has dtype {table.dtype}: expected float probabilities (O, A) "
                          "or integer actions (O,)")
    if table.shape != ((n_obs,) if integer else (n_obs, n_act)):
        raise PolicyError(f"`{name}` has shape {table.shape} and dtype {table.dtype}: expected "
                          f"({n_obs}, {n_act}) probabilities or ({n_obs},) integer actions")
    try:
        if integer:
            return deterministic_policy(model, table, over="observation")
        return observation_policy(model, table)
    except PolicyError as exc:  # the value checks: name the argument as the caller knows it
        message = str(exc)
        for inner in ("`policy", "`actions"):
            if message.startswith(inner):
                raise PolicyError(f"`{name}" + message[len(inner):]) from None
        raise PolicyError(f"`{name}`: {message}") from None


def with_best_memoryless(gt: GroundTruth, model: SurvivalModel, policy, *, tol: float = 1e-10,
                         found_by: str) -> GroundTruth:
    """``gt`` with ``best_memoryless`` set to ``policy`` and its exact values (pure: a new tuple).

    The reference is whatever stationary memoryless policy the caller *found*, e.g.
    ``survival_em.gradient.gradient_em(model, T, K).policy`` (a local optimum of T·J_T over
    softmax memoryless policies) or, for tiny POMDPs, a maximiser of
    :func:`survival_em.memoryless.best_deterministic_memoryless` (exact over the A^O
    deterministic policies, not over the stochastic ones).  No optimality is checked or
    claimed: its values are lower bounds on max over memoryless π of T·J_T(π) (and of
    log P(Ā_T | π)), so a memoryless agent can score a negative regret against it.  The
    values are those of :func:`~survival_em.inference.evaluate` and :func:`discounted_value`,
    the same recursions :func:`score_policy` runs, so the policy scored against itself (with
    the same ``tol``) has regret exactly 0.

    Parameters
    ----------
    gt : GroundTruth
        From :func:`ground_truth` for ``model``.
    model : SurvivalModel
    policy : Policy or array
        A stationary observation policy: a :class:`Policy` with ``over="observation"``, an
        (O, A) float array π(a|o) or an (O,) integer array a = d(o).  For a fully observed
        model O = S, o = s: memoryless policies are then the stationary Markov ones.
    tol : float
        Error target of its discounted value (default 1e-10; use :func:`score_policy`'s).
    found_by : str
        How the policy was found, stored as ``best_memoryless_method`` (required: a reader
        must be able to tell a local optimum from an exhaustive one).

    Raises
    ------
    PolicyError
        ``policy`` is a state policy, time-varying, of the wrong shape or dtype, or not a
        distribution (the message names `policy`); ``found_by`` is not a non-empty string;
        ``gt`` is not a GroundTruth.
    ModelError
        ``gt`` is for a model of other sizes.
    """
    if not isinstance(gt, GroundTruth):
        raise PolicyError(f"`gt` is a {type(gt).__name__}: expected a GroundTruth")
    sizes = (model.n_states, model.n_actions, model.n_observations)
    if (gt.n_states, gt.n_actions, gt.n_observations) != sizes:
        raise ModelError(f"`gt` is for a model with (S, A, O) = "
                         f"{(gt.n_states, gt.n_actions, gt.n_observations)}, this model has {sizes}")
    if not isinstance(found_by, str) or not found_by.strip():
        raise PolicyError(f"`found_by` is {found_by!r}: expected a non-empty description of the search")
    pol = _as_memoryless(model, policy, "policy")
    ref = _reference(model, pol, gt.horizon, gt.discount, tol)
    return gt._replace(best_memoryless=ref, best_memoryless_method=found_by)


def ground_truth(model: SurvivalModel, horizon: int, discount: float = DEFAULT_DISCOUNT, *,
                 tol: float = 1e-10, best_memoryless=None,
                 best_memoryless_method: str | None = None) -> GroundTruth:
    """Compute once the optima and baselines that :func:`score_policy` compares with.

    * ``value_iteration(model, horizon)``: max T·J_T and its (T, S) policy;
    * ``survival_dp(model, horizon)``: max log P(Ā_T) and its (T, S) policy;
    * ``value_iteration(model, discount=γ, tol=tol)``: the discounted optimum and its (S,) policy;
    * the uniform random policy;
    * optionally a memoryless observation policy found by the caller (see
      :func:`with_best_memoryless`; not an optimum: a lower bound on the class's).

    Each policy is evaluated exactly (:func:`~survival_em.inference.evaluate` and
    :func:`discounted_value`).  Cost on the default paper grid: 2T backward sweeps,
    about 400 discounted sweeps (γ = 0.95), four forward passes of T steps, two
    finite discounted sums and two sparse solves.  Measured (``benchmarks/bench_scoring.py``,
    a 2-CPU machine shared with other jobs, load 4–6): about 70 CPU s (110–130 s wall) at
    T = 100 and 220 CPU s (230–310 s wall) at T = 500, peak resident memory about 1 GiB
    (model included).

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T ≥ 1.
    discount : float
        γ ∈ (0, 1) (default 0.95).
    tol : float
        Error target of the discounted optimum and of the discounted values.
    best_memoryless : Policy or array, optional
        A stationary observation policy (a :class:`Policy` with ``over="observation"``, an
        (O, A) probability or (O,) action array) stored, with its exact values, as
        ``best_memoryless``; validated before any planning.
    best_memoryless_method : str, optional
        How it was found (default "supplied to ground_truth; search not recorded").

    Raises
    ------
    PolicyError
        ``best_memoryless`` is not a stationary observation policy of this model (the
        message names `best_memoryless`), or ``best_memoryless_method`` comes without it.
    """
    horizon = _check_horizon(horizon)
    gamma = _check_discount(discount)
    if best_memoryless is None and best_memoryless_method is not None:
        raise PolicyError("`best_memoryless_method` is given without `best_memoryless`")
    memoryless = None if best_memoryless is None else _as_memoryless(model, best_memoryless,
                                                                      "best_memoryless")
    vi = value_iteration(model, horizon)
    dp = survival_dp(model, horizon)
    vd = value_iteration(model, discount=gamma, tol=tol)
    return GroundTruth(
        horizon=horizon, discount=gamma, n_states=model.n_states, n_actions=model.n_actions,
        n_observations=model.n_observations,
        max_expected_log_reward=vi.value, max_log_survival=dp.log_survival,
        max_discounted_value=vd.value, max_discounted_error_bound=vd.error_bound,
        state_values=vi.state_values, state_log_survival=dp.state_log_survival,
        discounted_state_values=vd.state_values,
        value_iteration=_reference(model, vi.policy, horizon, gamma, tol),
        survival_dp=_reference(model, dp.policy, horizon, gamma, tol),
        discounted_value_iteration=_reference(model, vd.policy, horizon, gamma, tol,
                                              guess=vd.state_values),
        uniform=_reference(model, uniform_policy(model), horizon, gamma, tol),
        best_memoryless=None if memoryless is None else _reference(model, memoryless, horizon,
                                                                   gamma, tol),
        best_memoryless_method=None if memoryless is None else (
            best_memoryless_method or "supplied to ground_truth; search not recorded"),
    )


_ground_truth = ground_truth  # score_policy's keyword shadows the name


# -- scores --------------------------------------------------------------------------------------
class Regret(NamedTuple):
    """The gap between a reference and the agent (reference − agent: ≥ 0 against an optimum,
    negative against a baseline the agent beats).

    expected_log_reward: J_ref − T·J_T(π), in nats.
    log_survival: log S_ref(T) − log S_π(T), in nats.
    survival_ratio: S_π(T) / S_ref(T) = exp(−log_survival).
    discounted_value: V_ref − V_π; None when the two discounted values are not sums over
        the same times (a time-varying agent against an infinite-horizon reference).
    """

    expected_log_reward: float
    log_survival: float
    survival_ratio: float
    discounted_value: float | None


class Score(NamedTuple):
    """The exact score of one policy over a horizon T (:func:`score_policy`).

    horizon, discount: T and γ.
    survival_curve: S(t) = P(A₁ = … = A_t = 1 | π) = P(L ≥ t), t = 0 .. T.
    log_survival_curve: log S(t), t = 0 .. T (finite where S(t) underflows).
    log_survival: log P(Ā_T | π) = log S(T).
    expected_log_reward: T·J_T(π) = E_π[Σ_{t<T} log p(s_t, a_t)] (process without death).
    median_lifetime: smallest m with S(m+1) ≤ 1/2; None when S(T) > 1/2.
    mean_lifetime: E[min(L, T)] = Σ_{t=1}^{T} S(t).
    discounted_value: Σ_s P(s₀=s) V_π(s), V_π = E_π[Σ_t γᵗ log p(s_t, a_t)] on the process
        without death: the infinite sum for a stationary policy (a sparse solve), the sum
        over t < T for a time-varying one.
    discounted_error_bound: a bound on the error of ``discounted_value``.
    regret: against the optima: max T·J_T (value iteration), max log P(Ā_T) (survival DP),
        max discounted value (discounted value iteration).
    regret_uniform: against the uniform random policy (negative: better than uniform).
    regret_best_memoryless: against the ground truth's ``best_memoryless``, the best
        memoryless observation policy *found* (how: ``ground_truth.best_memoryless_method``),
        a lower bound on the class's optimum, not the optimum: a memoryless agent can have a
        negative regret against it, and so can an agent with memory.  None when the ground
        truth has none.
    ground_truth: the :class:`GroundTruth` used.
    """

    horizon: int
    discount: float
    survival_curve: np.ndarray
    log_survival_curve: np.ndarray
    log_survival: float
    expected_log_reward: float
    median_lifetime: int | None
    mean_lifetime: float
    discounted_value: float
    discounted_error_bound: float
    regret: Regret
    regret_uniform: Regret
    regret_best_memoryless: Regret | None
    ground_truth: GroundTruth


def _regret(j_ref: float, log_s_ref: float, v_ref: float, v_ref_horizon: int | None,
            j: float, log_s: float, v: float, v_horizon: int | None) -> Regret:
    gap = log_s_ref - log_s
    return Regret(j_ref - j, gap, math.exp(-gap),
                  v_ref - v if v_ref_horizon == v_horizon else None)


def _regret_vs(ref: Reference, j: float, log_s: float, v: float, v_horizon: int | None) -> Regret:
    return _regret(ref.expected_log_reward, ref.log_survival, ref.discounted_value,
                   ref.discounted_horizon, j, log_s, v, v_horizon)


def _check_ground_truth(model: SurvivalModel, gt, horizon: int, gamma: float) -> GroundTruth:
    if not isinstance(gt, GroundTruth):
        raise PolicyError(f"`ground_truth` is a {type(gt).__name__}: expected a GroundTruth")
    if gt.horizon != horizon or gt.discount != gamma:
        raise HorizonError(
            f"`ground_truth` is for horizon {gt.horizon} and discount {gt.discount!r}, the score "
            f"for horizon {horizon} and discount {gamma!r}: they must agree")
    sizes = (model.n_states, model.n_actions, model.n_observations)
    if (gt.n_states, gt.n_actions, gt.n_observations) != sizes:
        raise ModelError(
            f"`ground_truth` is for a model with (S, A, O) = {(gt.n_states, gt.n_actions, gt.n_observations)}"
            f", this model has {sizes}")
    return gt


def score_policy(model: SurvivalModel, policy, horizon: int, *, discount: float = DEFAULT_DISCOUNT,
                 ground_truth: GroundTruth | None = None, tol: float = 1e-10) -> Score:
    """Score one policy exactly: survival curve, lifetimes, objectives and regrets.

    One forward pass (:func:`~survival_em.inference.evaluate`: S(t), log P(Ā_T|π),
    T·J_T(π)), one discounted value (:func:`discounted_value`: a sparse solve for a
    stationary policy, T backward steps for a time-varying one), and differences
    with the ground truth:

        regret.expected_log_reward = max_π' T·J_T(π') − T·J_T(π)            ≥ 0
        regret.log_survival        = max_π' log P(Ā_T|π') − log P(Ā_T|π)     ≥ 0
        regret.survival_ratio      = P(Ā_T|π) / max_π' P(Ā_T|π')             ∈ (0, 1]
        regret.discounted_value    = max_π' V_γ(π') − V_γ(π)                 ≥ −2·tol
        regret_uniform.*           = the uniform policy's value − the agent's (< 0: better)
        regret_best_memoryless.*   = the found memoryless policy's value − the agent's

    The optima are over Markov state policies, which include every memoryless
    observation policy, so the regrets against them are ≥ 0 for any agent (up to
    rounding, and the discounted optimum's ``tol``).  ``regret_best_memoryless`` (when
    the ground truth has a ``best_memoryless``, see :func:`with_best_memoryless`) has
    no sign: its reference is the best memoryless policy some search found (a local
    optimum of gradient EM, say), a lower bound on the memoryless optimum, so an agent
    that beats it has a negative regret.

    Parameters
    ----------
    model : SurvivalModel
    policy : Policy or array
        The agent: an observation policy (:func:`q_table_policy`,
        :func:`~survival_em.policy.observation_policy`) or any policy of the package.
    horizon : int
        T ≥ 1.
    discount : float
        γ ∈ (0, 1) (default 0.95, the paper's).
    ground_truth : GroundTruth, optional
        Computed once by :func:`ground_truth` for this model, T and γ, so scoring many
        agents does not repeat value iteration and the survival DP; computed here when None.
    tol : float
        Error target of the discounted values (default 1e-10).

    Returns
    -------
    Score

    Raises
    ------
    HorizonError, PolicyError, ModelError
        A bad horizon or discount, a policy that does not fit, or a ground truth for
        another horizon, discount or model size.

    Notes
    -----
    Cost on the default paper grid with a precomputed ground truth: a forward pass
    of T steps and, for a stationary policy, one BiCGSTAB solve with S = 196,344
    unknowns (about 130–150 iterations).  Measured (``benchmarks/bench_scoring.py``,
    a shared 2-CPU machine): 16 CPU s (24 s wall) at T = 100 and 35 CPU s (42–47 s
    wall) at T = 500; without a precomputed ground truth add :func:`ground_truth`'s cost.
    """
    horizon = _check_horizon(horizon)
    gamma = _check_discount(discount)
    pol = as_policy(model, policy)
    check_horizon(pol, horizon)
    if ground_truth is None:
        gt = _ground_truth(model, horizon, gamma, tol=tol)
    else:
        gt = _check_ground_truth(model, ground_truth, horizon, gamma)
    ev = evaluate(model, pol, horizon)
    dv = discounted_value(model, pol, gamma, horizon=horizon if pol.time_varying else None, tol=tol)
    j, log_s, v, v_h = ev.expected_log_reward, ev.log_survival, dv.value, dv.horizon
    return Score(
        horizon=horizon, discount=gamma,
        survival_curve=ev.survival_curve, log_survival_curve=ev.log_survival_curve,
        log_survival=log_s, expected_log_reward=j,
        median_lifetime=ev.median_lifetime, mean_lifetime=ev.mean_lifetime,
        discounted_value=v, discounted_error_bound=dv.error_bound,
        regret=_regret(gt.max_expected_log_reward, gt.max_log_survival,
                       gt.max_discounted_value, None, j, log_s, v, v_h),
        regret_uniform=_regret_vs(gt.uniform, j, log_s, v, v_h),
        regret_best_memoryless=(None if gt.best_memoryless is None
                                else _regret_vs(gt.best_memoryless, j, log_s, v, v_h)),
        ground_truth=gt,
    )


# -- the paper's lifetime statistics -------------------------------------------------------------
class CountDistribution(NamedTuple):
    """The number N of one object eaten over a lifetime truncated at T.

    N = #{t = 1 .. min(L, T) : c(s_t) = k} (k = 2 for A, 3 for B).

    pmf: P(N = n) for n = 0 .. max_count − 1, and pmf[max_count] = P(N ≥ max_count).
    expected: E[N] = Σ_{t=1}^{T} Σ_s α_t(s) 1[c(s) = k], exact whatever the cap.
    median: the smallest m with P(N ≤ m) ≥ 1/2; None when that m ≥ max_count (the median
        falls in the top bin: raise ``max_count``).
    mass_at_cap: P(N ≥ max_count) = pmf[max_count], the mass the cap lumps together.
    """

    pmf: np.ndarray
    expected: float
    median: int | None
    mass_at_cap: float


class GridLifetimeStats(NamedTuple):
    """The paper grid's lifetime statistics of a policy, exact (:func:`grid_lifetime_stats`).

    horizon, max_count: T and the counters' cap.
    alive_probability: P(L ≥ T) = S(T).
    death_probability: P(L < T) = Σ_{t<T} Σ_s α_t(s) δ_t(s) (= 1 − S(T) up to rounding).
    battery_at_death: P(E(s_L) = e | L < T), e = 0 .. E_max (zeros when P(L < T) = 0).
    battery_at_death_mean, battery_at_death_std: its mean and standard deviation
        (nan when P(L < T) = 0).
    eaten_a, eaten_b: the numbers of A and of B eaten (:class:`CountDistribution`).
    """

    horizon: int
    max_count: int
    alive_probability: float
    death_probability: float
    battery_at_death: np.ndarray
    battery_at_death_mean: float
    battery_at_death_std: float
    eaten_a: CountDistribution
    eaten_b: CountDistribution


class _PushStructure(NamedTuple):
    """The sparsity of Mᵀ, M[s, s'] = Σ_a w(s,a) P(s'|s,a), in the permuted state order.

    nnz_row: the transition-matrix row ``s·A + a`` of each of its non-zeros.
    slot: the entry of Mᵀ each non-zero of the transition matrix adds to.
    indices, indptr: CSR structure of Mᵀ (S, S): row s', columns s.
    """

    nnz_row: np.ndarray
    slot: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray


def _push_structure(model: SurvivalModel, inverse: np.ndarray) -> _PushStructure:
    tm = model.transition_matrix
    n_s = model.n_states
    nnz_row = np.repeat(np.arange(tm.shape[0], dtype=np.int64), np.diff(tm.indptr))
    key = inverse[tm.indices].astype(np.int64) * n_s + inverse[nnz_row // model.n_actions]
    unique, slot = np.unique(key, return_inverse=True)
    dst, src = np.divmod(unique, n_s)
    indptr = np.concatenate([[0], np.cumsum(np.bincount(dst, minlength=n_s))])
    dtype = np.int32 if unique.size < np.iinfo(np.int32).max else np.int64
    return _PushStructure(nnz_row, slot.reshape(-1), src.astype(dtype), indptr.astype(dtype))


def _push_matrix(model: SurvivalModel, structure: _PushStructure, weights: np.ndarray
                 ) -> sp.csr_array:
    """Mᵀ with M[s, s'] = Σ_a w(s,a) P(s'|s,a), w = π·p, in the permuted order."""
    tm = model.transition_matrix
    values = np.bincount(structure.slot, weights=tm.data * weights.reshape(-1)[structure.nnz_row],
                         minlength=structure.indices.size)
    n_s = model.n_states
    return sp.csr_array((values, structure.indices, structure.indptr), shape=(n_s, n_s))


def _shift_counter(block: np.ndarray) -> None:
    """In place: the counter column n → n + 1, the top column keeping n ≥ max_count."""
    k = block.shape[1]
    if k == 1:
        return
    block[:, k - 1] += block[:, k - 2]
    block[:, 1:k - 1] = block[:, 0:k - 2]  # numpy copies overlapping slices correctly
    block[:, 0] = 0.0


def _median(pmf: np.ndarray) -> int | None:
    below = np.flatnonzero(np.cumsum(pmf[:-1]) >= 0.5)
    return int(below[0]) if below.size else None


def _count_distribution(pmf: np.ndarray, expected: float) -> CountDistribution:
    return CountDistribution(pmf, float(expected), _median(pmf), float(pmf[-1]))


def grid_lifetime_stats(model: SurvivalModel, policy, horizon: int, *,
                        max_count: int = DEFAULT_MAX_COUNT) -> GridLifetimeStats:
    """The battery at death and the numbers of A and B eaten, exactly, for the paper grid.

    From the absorbing chain, not by simulation.  With α_t = S(t) f_t, q_t and δ_t
    as in the module docstring, E(s) and c(s) read from ``model.state_labels``:

        P(E(s_L) = e, L < T) = Σ_{t=0}^{T−1} Σ_{s : E(s) = e} α_t(s) δ_t(s)
        E[N_A]               = Σ_{t=1}^{T} Σ_s α_t(s) 1[c(s) = 2]     (N_B: c(s) = 3)

    The distributions of N_A and N_B: carry a counter in the state.  With
    β_t(s, n) = P(s_t = s, A₁ = … = A_t = 1, N_t = n), N_t = #{1 ≤ u ≤ t : c(s_u) = 2},

        β₀(s, n) = P(s₀ = s) 1[n = 0],
        β_{t+1}(s', n') = Σ_n 1[n' = n + 1[c(s') = 2]] Σ_{s,a} β_t(s, n) π_t(a|s) p(s,a) P(s'|s,a),
        P(N_A = n) = Σ_{t<T} Σ_s β_t(s, n) δ_t(s) + Σ_s β_T(s, n),

    (death at draw t+1 with N_t eaten, or alive at T with N_T), the counter capped at
    ``max_count``: n' = min(max_count, ·), so the top bin is "≥ max_count" and every
    bin below it is exact.  The counters of A and of B and the filter are the
    2·(max_count + 1) + 1 columns of one dense (S, ·) array, pushed at once by one
    sparse (S, S) × dense product per step, the counters of successors with c = 2
    (resp. 3) then shifted by one.

    Exactness.  The pass runs on scaled probabilities, β_t / S(t) (so the columns
    stay O(1) however small S(t) becomes), dividing by c_t = S(t+1)/S(t) =
    Σ_s f_t(s) q_t(s) each step; the unscaled masses added to the results are
    S(t)·(·), with log S(t) = Σ_{u<t} log c_u.  Every term is a product or sum of
    non-negative numbers, so there is no cancellation: the relative error is a few
    ulp per step (~1e-13 after 500 steps), and a term is lost only where S(t)·(·)
    underflows below 1e-308, far under any reported digit.  Logs are not needed.

    Parameters
    ----------
    model : SurvivalModel
        Built by :func:`~survival_em.grid.paper_grid` (any parameters).
    policy : Policy or array
        Any policy of the package (observation policies act through P(o|s)).
    horizon : int
        T ≥ 1.
    max_count : int
        The counters' cap, ≥ 1 (default :data:`DEFAULT_MAX_COUNT` = 50).  On the grid an
        object is eaten at most every second step, so ``max_count > T // 2 + 1`` is never
        hit; a good agent eats A about every fifth step.

    Returns
    -------
    GridLifetimeStats

    Notes
    -----
    Cost.  The states are reordered (c, E, x, a, b) so that a state's predecessors lie in
    a few nearby blocks, which makes the product about 3 times faster on the grid.
    Set-up: a sort of the nnz(P) = 8.9·10⁶ transition non-zeros (~2 s on the default
    grid) and, per policy (per step for a time-varying one), one ``bincount`` into the
    nnz(P_π) = 7.1·10⁶ entries of the pushed matrix.  Per step: one sparse × dense
    product, nnz(P_π)·(2K + 1) multiply-adds with K = max_count + 1, and O(S·K)
    element-wise work.  Memory: two (S, 2K + 1) float64 arrays (162 MB each on the
    default grid with K = 51) and the matrix; peak resident memory 0.78 GiB, model
    included.  The product is memory-bound: 0.13 s (K = 31) to 0.25 s (K = 51) on an idle
    core; measured on a shared 2-CPU machine with K = 51 (``benchmarks/bench_scoring.py``):
    about 45 CPU s at T = 100 and 300 CPU s at T = 500 (0.45–0.6 CPU s per step,
    set-up included).  The cost is linear in T and in max_count.

    Raises
    ------
    ModelError
        ``model`` was not built by ``paper_grid``.
    HorizonError, PolicyError
        A bad horizon, ``max_count`` or policy.
    """
    layout = GridLayout.of(model)  # raises ModelError unless paper_grid built the model
    horizon = _check_horizon(horizon)
    if isinstance(max_count, bool) or not isinstance(max_count, int | np.integer) or max_count < 1:
        raise HorizonError(f"`max_count` is {max_count!r}: expected an integer >= 1")
    pol = as_policy(model, policy)
    check_horizon(pol, horizon)
    labels = model.state_labels
    n_s, k = model.n_states, int(max_count) + 1
    order = np.lexsort((labels["b"], labels["a"], labels["x"], labels["E"], labels["c"]))
    inverse = np.empty(n_s, dtype=np.int64)
    inverse[order] = np.arange(n_s)
    c_sorted = labels["c"][order]
    e_sorted = labels["E"][order]
    blocks = {c: slice(int(np.searchsorted(c_sorted, c)), int(np.searchsorted(c_sorted, c, "right")))
              for c in (2, 3)}
    structure = _push_structure(model, inverse)
    p_sa = np.broadcast_to(model.survival if model.survival.ndim == 2 else model.survival[:, None],
                           (n_s, model.n_actions))

    filt = 2 * k  # column of the filter f_t
    x = np.zeros((n_s, 2 * k + 1))
    x[:, 0] = x[:, k] = x[:, filt] = model.initial[order]
    log_s = 0.0
    death_state = np.zeros(n_s)
    death_counts = np.zeros(2 * k)
    expected = {2: 0.0, 3: 0.0}
    cached = None
    for t in range(horizon + 1):
        s_t = math.exp(log_s)
        if t >= 1:
            for c, blk in blocks.items():
                expected[c] += s_t * float(x[blk, filt].sum())
        if t == horizon:
            break
        if pol.time_varying or cached is None:
            probs = state_policy_at(model, pol, t)
            w = probs * p_sa
            cached = (_push_matrix(model, structure, w),
                      np.einsum("sa,sa->s", probs, p_sa)[order],
                      np.einsum("sa,sa->s", probs, 1.0 - p_sa)[order])
        push, q, delta = cached
        f = x[:, filt]
        dying = f * delta
        death_state += s_t * dying
        death_counts += s_t * (delta @ x[:, :2 * k])
        c_t = float(f @ q)
        y = push @ x
        _shift_counter(y[blocks[2], 0:k])
        _shift_counter(y[blocks[3], k:2 * k])
        y *= 1.0 / c_t
        x = y
        log_s += math.log(c_t)
    s_T = math.exp(log_s)
    counts = death_counts + s_T * x[:, :2 * k].sum(axis=0)

    battery_mass = np.bincount(e_sorted, weights=death_state, minlength=layout.n_battery)
    p_death = float(death_state.sum())
    if p_death > 0:
        pmf = battery_mass / p_death
        levels = np.arange(pmf.size)
        mean = float(pmf @ levels)
        std = math.sqrt(float(pmf @ (levels - mean) ** 2))
    else:
        pmf, mean, std = np.zeros_like(battery_mass), math.nan, math.nan
    return GridLifetimeStats(
        horizon=horizon, max_count=int(max_count), alive_probability=s_T,
        death_probability=p_death, battery_at_death=pmf, battery_at_death_mean=mean,
        battery_at_death_std=std,
        eaten_a=_count_distribution(counts[:k], expected[2]),
        eaten_b=_count_distribution(counts[k:], expected[3]),
    )
