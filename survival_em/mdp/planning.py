"""Optimal-planning baselines: value iteration on r = log p, and the survival DP.

* :func:`value_iteration` maximises T·J_T(π) = E_π[Σ_{t<T} log p(sₜ, aₜ)] (finite
  horizon) or the discounted E_π[Σ γᵗ log p(sₜ, aₜ)] (infinite horizon).
* :func:`survival_dp` maximises the true objective log P(Ā_T | π) by the
  multiplicative dynamic program, in log space.

Both return deterministic policies, ties broken to the lowest action index.
Derivations: proofs/recursions.md §6–7.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from survival_em.core import backups as bk
from survival_em.core import kernels as _kernels
from survival_em.core.checks import check_discount, check_horizon, check_tolerance
from survival_em.core.errors import HorizonError, require_fully_observed
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Policy, action_table, deterministic_policy, trusted_actions
from survival_em.core.scan import ShiftedMessage

__all__ = ["ValueIteration", "SurvivalDP", "value_iteration", "survival_dp"]


class ValueIteration(NamedTuple):
    """Result of value iteration on the reward r(s,a) = log p(s,a).

    value: Σ_s P(s₀=s) V₀(s): max_π T·J_T(π) (finite horizon) or the optimal
        discounted value (discounted).
    state_values: V₀(s), shape (S,).
    policy: deterministic; time-varying (T, S) for a horizon, stationary (S,)
        for a discount.
    horizon: T, or None when discounted.
    discount: γ, or None for a finite horizon.
    iterations: sweeps performed (T for a finite horizon).
    error_bound: a bound on ‖V − V*‖_∞ (0 for a finite horizon).
    """

    value: float
    state_values: np.ndarray
    policy: Policy
    horizon: int | None
    discount: float | None
    iterations: int
    error_bound: float

    def __repr__(self) -> str:
        from survival_em.core.display import fields_table

        kind = f"T = {self.horizon}" if self.horizon is not None else f"γ = {self.discount}"
        return fields_table(self, skip=("horizon", "discount"), title=f"ValueIteration ({kind})")


class SurvivalDP(NamedTuple):
    """Result of the survival dynamic program.

    log_survival: max_π log P(Ā_T | π) = log Σ_s P(s₀=s) W₀(s).
    state_log_survival: log W₀(s) = max_π log P(A₁..A_T = 1 | s₀ = s), shape (S,).
    policy: deterministic time-varying (T, S) optimal policy.
    """

    log_survival: float
    state_log_survival: np.ndarray
    policy: Policy

    @property
    def survival_probability(self) -> float:
        """max_π P(Ā_T | π) = exp(log_survival): the plain probability beside its log (0 may underflow)."""
        return float(np.exp(self.log_survival))

    @property
    def state_survival(self) -> np.ndarray:
        """W₀(s) = exp(state_log_survival): the best survival probability from each state."""
        return np.exp(self.state_log_survival)

    def __repr__(self) -> str:
        from survival_em.core.display import fields_table

        return fields_table(self)


def value_iteration(model: SurvivalModel, horizon: int | None = None, *,
                    discount: float | None = None, tol: float = 1e-10,
                    max_iterations: int = 1_000_000) -> ValueIteration:
    """Finite-horizon or discounted value iteration with reward log p.

    Finite horizon T (backwards from V_T = 0):

        Qₜ(s,a) = r(s,a) + Σ_{s'} P(s'|s,a) Vₜ₊₁(s'),   Vₜ(s) = max_a Qₜ(s,a).

    Discounted (γ < 1): V ← max_a r + γ P V until ‖ΔV‖_∞ ≤ tol (1−γ)/γ, so that
    ‖V − V*‖_∞ ≤ tol (the returned ``error_bound`` is γ‖ΔV‖_∞/(1−γ)); the policy
    is greedy with respect to the final V.

    Parameters
    ----------
    model : SurvivalModel
    horizon : int, optional
        T ≥ 1; give exactly one of ``horizon`` and ``discount``.
    discount : float, optional
        γ in (0, 1).
    tol : float
        Target sup-norm error of the discounted value (default 1e-10).
    max_iterations : int
        Discounted sweeps allowed before a ``HorizonError``.
    """
    require_fully_observed(model, "value_iteration")
    if (horizon is None) == (discount is None):
        raise HorizonError("give exactly one of `horizon` and `discount`")
    if discount is not None:
        return _discounted(model, discount, tol, max_iterations)
    horizon = check_horizon(horizon)
    # Shifted: z = Vₜ − mₜ with a scalar mₜ (the largest finite entry), the shifts summed with
    # compensation. Vₜ grows like (T − t)·|r|, and a product P·Vₜ₊₁ rounds relative to |Vₜ₊₁|:
    # unshifted, T = 10⁵ drifts by a few 1e-12 relative (tests/mdp/test_vi_drift.py).
    # P Vₜ₊₁ = P z + M(1 + δ) with δ the rows' excess over 1 (kept: a row off by 1e-15 would
    # otherwise drift by T²|r|·1e-15/2).
    msg = ShiftedMessage(model.n_states)
    actions = action_table(model, horizon)  # the argmaxes go straight into it
    for t in range(horizon - 1, -1, -1):
        msg.take(_kernels.hard_backup(model, msg.z, offset=msg.shift, out_arg=actions[t])[0])
    return ValueIteration(
        value=_kernels.masked_dot(model.initial, msg.z) + msg.shift, state_values=msg.value(),
        policy=trusted_actions(model, actions), horizon=horizon, discount=None,
        iterations=horizon, error_bound=0.0,
    )


def _discounted(model: SurvivalModel, discount: float, tol: float,
                max_iterations: int) -> ValueIteration:
    gamma = check_discount(discount, HorizonError)
    tol = check_tolerance("tol", tol, HorizonError, allow_zero=False)
    v = np.zeros(model.n_states)
    stop = tol * (1 - gamma) / gamma
    for it in range(1, max_iterations + 1):  # noqa: B007 (read after the loop)
        v_new, _ = _kernels.hard_backup(model, v, gamma)
        # −inf stays −inf (V only decreases from V = 0 since r ≤ 0): compare the finite entries.
        both = np.isfinite(v_new) | np.isfinite(v)
        delta = float(np.max(np.abs(v_new[both] - v[both]))) if both.any() else 0.0
        v = v_new
        if delta <= stop:
            break
    else:
        raise HorizonError(
            f"`max_iterations` ({max_iterations}) reached with ‖ΔV‖ = {delta:.3g} > "
            f"{stop:.3g}; raise it or `tol`"
        )
    _, actions = _kernels.hard_backup(model, v, gamma)
    return ValueIteration(
        value=_kernels.masked_dot(model.initial, v), state_values=v,
        policy=deterministic_policy(model, actions), horizon=None, discount=gamma,
        iterations=it, error_bound=gamma * delta / (1 - gamma),
    )


def survival_dp(model: SurvivalModel, horizon: int) -> SurvivalDP:
    """max over Markov policies of log P(Ā_T | π), by the multiplicative DP in log space.

        log W_T = 0,
        log Wₜ(s) = max_a [ r(s,a) + log Σ_{s'} P(s'|s,a) Wₜ₊₁(s') ],
        max_π log P(Ā_T | π) = log Σ_s P(s₀ = s) W₀(s).

    In an MDP a deterministic Markov policy attains the optimum over all
    history-dependent policies, so this is the optimum of the survival problem.
    """
    require_fully_observed(model, "survival_dp")
    horizon = check_horizon(horizon)
    # Scaled: z = log Wₜ − mₜ, the shifts mₜ summed with compensation.
    msg = ShiftedMessage(model.n_states)
    actions = action_table(model, horizon)
    for t in range(horizon - 1, -1, -1):
        msg.take(_kernels.log_hard_backup(model, msg.z, out_arg=actions[t])[0])
    return SurvivalDP(
        log_survival=bk.log_total(model.log_initial + msg.z) + msg.shift,
        state_log_survival=msg.value(),
        policy=trusted_actions(model, actions),
    )
