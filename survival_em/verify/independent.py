"""Independent checks on the model under study, and rows D1 (the discounted agent) and G1
(when the objective gap is zero).

* :func:`monte_carlo_log_reward`: T·J_T(π) = E_π[Σ_{t<T} log p(sₜ, aₜ)] on the process without
  death, estimated from seeded trajectories drawn from the model's own arrays
  (:mod:`survival_em.rl.simulate`), with a normal confidence interval at level 1 − α. C4 sets
  the E-step's −F and the forward filter's T·J_T against it on the model under study, where
  the two exact numbers are one sum by two names.
* :func:`star_residual`: the three-point identity (★) of ``proofs/C7_convergence_rate.md``,
  R(π) − D(π‖π^k) = R(π^{k+1}) − D(π^{k+1}‖π^k) − D(π‖π^{k+1}), as
  ``free_energy(π, π^k).neg_free_energy`` (a backward pass over π) against the E-step's value
  (the soft-Bellman recursion over π^k) minus ``free_energy(π, π^{k+1}).kl_prior``.
* :func:`check_d1`: log P(Ā_T) of the γ = 0.95 value-iteration policy (the agent's objective)
  against the survival-DP optimum, on a small model where they differ (and on the grid in the
  long experiment run).
* :func:`check_g1`: the sufficient condition of ``proofs/G1_zero_gap_condition.md``
  (deterministic transitions, or survival that depends on the action only) makes the gap of C9
  zero; on general seeded models it is zero only sometimes, and the row says how often.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.special import ndtri

from survival_em.core.model import SurvivalModel
from survival_em.core.policy import as_policy, state_policy_at
from survival_em.mdp.discounted import discounted_value
from survival_em.mdp.em import soft_bellman_e_step
from survival_em.mdp.inference import evaluate, free_energy
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.rl.simulate import sample_initial, sample_next
from survival_em.verify.checks import CheckResult, _check
from survival_em.worlds.random_models import random_model

__all__ = ["MonteCarlo", "monte_carlo_log_reward", "mc_excess", "mc_excess_extended",
           "star_residual", "check_d1", "check_g1", "deterministic_model", "MC_ALPHA", "D1_SEED",
           "D1_HORIZON"]

#: Level of the Monte Carlo intervals: a correct implementation fails with probability ≈ α.
MC_ALPHA = 1e-6
#: The small model of D1 (``random_model(D1_SEED, 5, 3, survival_per_action=True)``, T = 20):
#: found by scanning seeds 0 … 39, the first whose γ = 0.95 VI policy is not survival-optimal.
D1_SEED, D1_HORIZON, D1_GAMMA = 2, 20, 0.95


class MonteCarlo(NamedTuple):
    """A seeded Monte Carlo mean and its half-width at level 1 − α (normal approximation).

    With sure death in reach, a trajectory's Σ log p is −inf: ``n_fatal`` counts those, and
    ``mean``, ``half_width`` are then those of the finite trajectories only (the mean of all
    is −inf as soon as ``n_fatal`` > 0)."""

    mean: float
    half_width: float
    n: int
    n_fatal: int = 0


def monte_carlo_log_reward(model: SurvivalModel, policy, horizon: int, n: int,
                           rng: np.random.Generator, alpha: float = MC_ALPHA) -> MonteCarlo:
    """Σ_{t<T} log p(sₜ, aₜ) over ``n`` trajectories of the process without death."""
    pol = as_policy(model, policy)
    states = sample_initial(model, n, rng)
    total = np.zeros(n)
    for t in range(horizon):
        probs = state_policy_at(model, pol, t)[states]
        cum = np.cumsum(probs, axis=1)
        u = rng.random(n)[:, None] * cum[:, -1:]
        actions = np.minimum((u >= cum).sum(axis=1), model.n_actions - 1)
        total += model.reward[states, actions]
        states = sample_next(model, states, actions, rng)
    z = float(ndtri(1.0 - alpha / 2.0))
    finite = total[np.isfinite(total)]
    fatal = int(n - finite.size)
    if finite.size < 2:
        return MonteCarlo(-np.inf if fatal else float(finite.mean()), np.inf, n, fatal)
    return MonteCarlo(float(finite.mean()), z * float(finite.std(ddof=1)) / math.sqrt(finite.size),
                      n, fatal)


def mc_excess_extended(mc: MonteCarlo, exact: float, log_no_fatal: float,
                       alpha: float = MC_ALPHA) -> float:
    """:func:`mc_excess` in the extended reals.

    ``exact`` = −inf: some trajectory meets a zero-survival pair with probability
    q = 1 − exp(``log_no_fatal``) > 0; a sample with no such trajectory (probability
    (1 − q)ⁿ) is plausible only when (1 − q)ⁿ ≥ α, else the excess is inf. ``exact`` finite:
    a sampled −inf trajectory is an impossible event (inf), else the usual interval test.
    """
    if exact == -np.inf:
        return 0.0 if mc.n_fatal > 0 or mc.n * log_no_fatal >= math.log(alpha) else math.inf
    if mc.n_fatal > 0 or not math.isfinite(exact):
        return math.inf
    return mc_excess(mc, exact)


def mc_excess(mc: MonteCarlo, exact: float) -> float:
    """How far ``exact`` lies outside the Monte Carlo interval (0 inside)."""
    return max(0.0, abs(mc.mean - exact) - mc.half_width)


def star_residual(model: SurvivalModel, pi, prior, horizon: int) -> float:
    """|R(π) − D(π‖π^k) − [E-step value − D(π‖π^{k+1})]|, π^{k+1} the soft-Bellman E-step of
    π^k = ``prior`` (R(π^{k+1}) − D(π^{k+1}‖π^k) is the E-step's value)."""
    step = soft_bellman_e_step(model, prior, horizon)
    lhs = free_energy(model, pi, prior, horizon).neg_free_energy
    rhs = step.value - free_energy(model, pi, step.policy, horizon).kl_prior
    return abs(lhs - rhs) / max(1.0, abs(lhs))


def check_d1(tol: float = 1e-10) -> CheckResult:
    """γ-discounted VI vs the survival DP on the D1 model (module docstring)."""
    model = random_model(D1_SEED, 5, 3, survival_per_action=True)
    dvi = value_iteration(model, discount=D1_GAMMA, tol=1e-12)
    dp = survival_dp(model, D1_HORIZON)
    log_p = evaluate(model, dvi.policy, D1_HORIZON).log_survival
    value = discounted_value(model, dvi.policy, D1_GAMMA, tol=1e-12)
    gap = dp.log_survival - log_p
    # Can fail: the DP is the max over policies (gap ≥ 0), and VI's value is its policy's
    # discounted value (a linear solve, another code path), within both error bounds.
    residual = max(0.0, -gap, abs(dvi.value - value.value) - dvi.error_bound - value.error_bound)
    detail = {"values": {"model": f"random_model({D1_SEED}, 5, 3, survival_per_action=True)",
                         "horizon": D1_HORIZON, "gamma": D1_GAMMA,
                         "log_survival_dvi": log_p, "log_survival_dp": dp.log_survival,
                         "gap_nats": gap, "survival_ratio": math.exp(gap)}}
    return _check("D1", f"γ = {D1_GAMMA} VI policy vs survival DP (small model): gap {gap:.3g} nats",
                  residual, tol, detail)


def deterministic_model(seed: int, n_states: int, n_actions: int) -> SurvivalModel:
    """A seeded model with deterministic transitions (a random successor per (s, a)), random
    survival (S, A) and a random initial distribution: it satisfies condition (a) of G1."""
    rng = np.random.default_rng(seed)
    base = random_model(rng, n_states, n_actions, survival_per_action=True)
    succ = rng.integers(n_states, size=(n_actions, n_states))
    dense = np.zeros((n_actions, n_states, n_states))
    np.put_along_axis(dense, succ[..., None], 1.0, axis=2)
    return SurvivalModel(dense, base.survival, base.initial)


def _gap(model: SurvivalModel, horizon: int) -> float:
    vi = value_iteration(model, horizon)
    return survival_dp(model, horizon).log_survival - evaluate(model, vi.policy, horizon).log_survival


def check_g1(seeds=range(20), horizon: int = 6, tol: float = 1e-10) -> CheckResult:
    """G1: under the condition the gap is 0; on general models, how often it is."""
    worst = 0.0
    for seed in seeds:
        det = deterministic_model(seed, 5, 3)
        rng = np.random.default_rng(seed)
        base = random_model(rng, 5, 3)
        action_only = SurvivalModel(base.dense_transitions(),
                                    np.broadcast_to(rng.uniform(0.2, 1.0, 3), (5, 3)).copy(),
                                    base.initial)
        worst = max(worst, abs(_gap(det, horizon)), abs(_gap(action_only, horizon)))
    general = [_gap(random_model(s, 5, 3, survival_per_action=s % 2 == 0), horizon) for s in seeds]
    zero = sum(g <= tol for g in general)
    detail = {"values": {"max_gap_under_condition": worst, "general_models": len(general),
                         "general_zero_gap": int(zero), "general_max_gap": max(general)}}
    return _check("G1", f"gap = 0 under proofs/G1's condition ({2 * len(general)} models); "
                        f"zero on {zero}/{len(general)} general models", worst, tol, detail)
