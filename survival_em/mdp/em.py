"""Algorithm 1 of the paper (variational EM), MDP case: E-steps, M-step, the EM loop.

Two E-steps, each a single backward pass that writes the new policy:

* :func:`soft_bellman_e_step` — Q restricted to Q_{π_Q} (true dynamics, Markov
  π_Q); the analytic maximiser of −F(Q_{π_Q}, P_{π^k}) (Rawlik et al. 2012):

      V_T = 0,   Ψₜ(s,a) = r(s,a) + Σ_{s'} P(s'|s,a) Vₜ₊₁(s'),
      Vₜ(s) = log Σ_a π^k_t(a|s) exp Ψₜ(s,a),
      π_Q,t(a|s) = π^k_t(a|s) exp(Ψₜ(s,a) − Vₜ(s)),
      max_{π_Q} −F(Q_{π_Q}, P_{π^k}) = Σ_s P(s₀=s) V₀(s).

* :func:`posterior_e_step` — Q unrestricted, i.e. the exact posterior
  P(τ | Ā_T, π^k); the M-step takes its action conditionals (Toussaint & Storkey
  2006):  π^{k+1}_t(a|s) = π^k_t(a|s) p(s,a) (Pβₜ₊₁)(s,a) / βₜ(s).

The M-step of Algorithm 1 is π^{k+1} = π_Q^k (:func:`m_step`). Derivations:
proofs/C3_m_step.md, proofs/C6_soft_bellman.md, proofs/C10_posterior_em.md.
"""

from __future__ import annotations

import warnings
from typing import Literal, NamedTuple

import numpy as np

from survival_em.core import backups as bk
from survival_em.core import kernels as _kernels
from survival_em.core.checks import check_discount, check_horizon, check_tolerance
from survival_em.core.errors import HorizonError, PolicyError, require_fully_observed
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    check_policy_horizon,
    markov_policy,
    state_policy_at,
    trusted_policy,
    uniform_policy,
)
from survival_em.core.progress import progress as progress_reporter
from survival_em.core.scan import ShiftedMessage
from survival_em.mdp.inference import _steps

__all__ = [
    "EStep",
    "soft_bellman_e_step",
    "soft_bellman_e_step_discounted",
    "posterior_e_step",
    "m_step",
    "EMRecord",
    "EMResult",
    "run_em",
]

EStepKind = Literal["soft-bellman", "posterior"]


class EStep(NamedTuple):
    """Result of one E-step.

    policy: the new policy π_Q^k (time-varying (T, S, A), or stationary (S, A)
        for the discounted E-step).
    value: soft-Bellman: max_{π_Q} −F(Q_{π_Q}, P_{π^k}) = Σ_s P(s₀=s) V₀(s);
        posterior: log P(Ā_T | π^k) (the bound is tight at the exact posterior).
    state_values: V₀(s) (soft-Bellman) or log β₀(s) (posterior), shape (S,).
    max_change: max over (t, s, a) of |π_Q − π^k|.
    """

    policy: Policy
    value: float
    state_values: np.ndarray
    max_change: float

    def __repr__(self) -> str:
        from survival_em.core.display import fields_table

        return fields_table(self)


def _writable_table(model: SurvivalModel, prior: Policy, horizon: int,
                    out: np.ndarray | None) -> np.ndarray:
    shape = (horizon, model.n_states, model.n_actions)
    if out is None:
        return np.empty(shape)
    if out.shape != shape or out.dtype != np.float64 or not out.flags.writeable:
        raise PolicyError(f"`out` has shape {out.shape}, dtype {out.dtype}: expected a writable "
                          f"float64 array of shape {shape}")
    return out


def _initial_value(model: SurvivalModel, z: np.ndarray, log_space: bool) -> float:
    """Σ_s P(s₀=s) zₛ (0·(−inf) = 0), or its log-space analogue log Σ_s P(s₀=s) e^{zₛ}."""
    if log_space:
        return bk.log_total(model.log_initial + z)
    return _kernels.masked_dot(model.initial, z)


class _Record(NamedTuple):
    """The new policy's log P(Ā_T | π) and T·J_T(π), from the E-step's own backward pass."""

    log_survival: float
    expected_log_reward: float


def _backward_e_step(model, prior, horizon, out, log_space: bool, log_table=None,
                     prior_log=None, record: bool = False) -> tuple[EStep, _Record | None]:
    """The shared backward pass: z ← shifted Vₜ (or log βₜ), πₜ ← π^k_t exp(Ψₜ − Vₜ).

    Soft-Bellman: Ψₜ = r + P Vₜ₊₁; posterior: Ψₜ = r + log P exp(log βₜ₊₁) (the exact
    log-space product). One kernel call per step (:func:`survival_em.core.kernels.em_backup`):
    the fast form x = Ψ + log π, π_Q = e^{x − max}/Σ, log π_Q = x − max − log Σ. πₜ^k is read
    before πₜ is written, so ``out`` may be the prior's own table (and ``log_table`` its log
    table, given as ``prior_log``: log π then never goes through exp and log again).

    ``record``: also the new policy's log βₜ and Jₜ (its survival and T·J_T), by the
    same product (two more columns: one read of the matrix per step).
    """
    pol = as_policy(model, prior)
    check_policy_horizon(pol, horizon)
    table = _writable_table(model, pol, horizon, out)
    n_s, n_a = model.n_states, model.n_actions
    # Vₜ (or log βₜ) of the E-step, and the record's log βₜ and Jₜ of the new policy
    msg, msg_b, msg_j = ShiftedMessage(n_s), ShiftedMessage(n_s), ShiftedMessage(n_s)
    columns = np.empty((n_s, 3)) if record else None  # the record's packed columns, reused
    stationary = None
    if not pol.time_varying:
        stationary = state_policy_at(model, pol, 0)
        stationary_log = bk.log_of(stationary)
    max_change = 0.0
    for t in range(horizon - 1, -1, -1):
        if stationary is not None:
            probs, log_probs = stationary, stationary_log
        elif prior_log is not None:
            probs, log_probs = state_policy_at(model, pol, t), prior_log[t]
        else:
            probs = state_policy_at(model, pol, t)
            log_probs = bk.log_of(probs)
        out_log = None if log_table is None else log_table[t]  # None: log π_Q not kept
        v, change, b, j = _kernels.em_backup(
            model, msg.z, log_space, probs, log_probs, table[t], out_log,
            record=(msg_b.z, msg_j.z) if record else None,
            offsets=(0.0 if log_space else msg.shift, msg_j.shift), columns=columns)
        # shifted in place (the kernel's fresh outputs; no array of this step is kept)
        msg.take(v)
        if record:
            msg_b.take(b)
            msg_j.take(j)
        max_change = max(max_change, change)
    state_values = msg.value()
    value = _initial_value(model, msg.z, log_space) + msg.shift
    rec = None
    if record:
        rec = _Record(_initial_value(model, msg_b.z, True) + msg_b.shift,
                      _initial_value(model, msg_j.z, False) + msg_j.shift)
    view = table.view()
    view.flags.writeable = False
    # The kernel wrote each row as e/Σe (or kept the prior's row): a probability table by
    # construction. Validating it again would re-read the whole (T, S, A) table every
    # iteration.
    return EStep(trusted_policy(view, "state", n_a), value, state_values, max_change), rec


def soft_bellman_e_step(model: SurvivalModel, prior, horizon: int, *,
                        out: np.ndarray | None = None) -> EStep:
    """The analytic soft-Bellman E-step for Markov π_Q (see the module docstring).

    Parameters
    ----------
    model : SurvivalModel
    prior : Policy or array
        π^k, stationary or time-varying over ``horizon`` steps (state-based).
    horizon : int
    out : ndarray (T, S, A), optional
        Where to write π_Q; it may be the prior's own (writable) table, which is
        then overwritten step by step (each πₜ^k is read before πₜ is written),
        so one EM iteration needs a single policy table.

    Returns
    -------
    EStep
        ``value`` = max_{π_Q} −F(Q_{π_Q}, P_{π^k}).
    """
    require_fully_observed(model, "soft_bellman_e_step")
    horizon = check_horizon(horizon)
    return _backward_e_step(model, prior, horizon, out, log_space=False)[0]


def posterior_e_step(model: SurvivalModel, prior, horizon: int, *,
                     out: np.ndarray | None = None) -> EStep:
    """The exact-posterior E-step with its M-step: the action conditionals of P(τ|Ā_T, π^k).

        log βₜ(s) = log Σ_a π^k_t(a|s) exp(r(s,a) + log Σ_{s'} P(s'|s,a) βₜ₊₁(s')),
        π^{k+1}_t(a|s) = π^k_t(a|s) exp(r(s,a) + log (Pβₜ₊₁)(s,a) − log βₜ(s)).

    ``value`` is log P(Ā_T | π^k). ``out`` as in :func:`soft_bellman_e_step`.
    """
    require_fully_observed(model, "posterior_e_step")
    horizon = check_horizon(horizon)
    return _backward_e_step(model, prior, horizon, out, log_space=True)[0]


def soft_bellman_e_step_discounted(model: SurvivalModel, prior, discount: float, *,
                                   tol: float = 1e-10, max_iterations: int = 1_000_000) -> EStep:
    """The discounted, stationary soft-Bellman E-step (γ < 1, infinite horizon).

        V(s) = log Σ_a π(a|s) exp(r(s,a) + γ Σ_{s'} P(s'|s,a) V(s')),
        π_Q(a|s) = π(a|s) exp(r(s,a) + γ (PV)(s,a) − V(s)),

    the maximiser of E_Q Σₜ γᵗ [r(sₜ,aₜ) − log π_Q(aₜ|sₜ)/π(aₜ|sₜ)]. The fixed point
    is found by iterating the γ-contraction until ‖ΔV‖_∞ ≤ tol (1−γ)/γ.
    """
    require_fully_observed(model, "soft_bellman_e_step_discounted")
    discount = check_discount(discount, HorizonError)
    pol = as_policy(model, prior)
    if pol.time_varying:
        raise PolicyError("`prior` is time-varying: the discounted E-step needs a stationary one")
    probs = next(_steps(model, pol, 1))[1]
    log_probs = bk.log_of(probs)
    v = np.zeros(model.n_states)
    stop = tol * (1 - discount) / discount
    for _ in range(max_iterations):
        psi = model.reward + discount * bk.expected_next(model, v)
        v_new = bk.logsumexp_actions(psi + log_probs)
        both = np.isfinite(v_new) | np.isfinite(v)  # −inf stays −inf (V decreases from 0)
        delta = float(np.max(np.abs(v_new[both] - v[both]))) if both.any() else 0.0
        v = v_new
        if delta <= stop:
            break
    else:
        raise HorizonError(f"`max_iterations` ({max_iterations}) reached with ‖ΔV‖ = {delta:.3g}")
    psi = model.reward + discount * bk.expected_next(model, v)
    dead = v == -np.inf  # every action impossible: keep the prior row (never reached by Q)
    with np.errstate(invalid="ignore"):
        new = np.where(dead[:, None], probs, np.exp(psi + log_probs - v[:, None]))
    return EStep(markov_policy(model, new, atol=1e-9), _kernels.masked_dot(model.initial, v), v,
                 float(np.max(np.abs(new - probs))))


def m_step(e_step: EStep) -> Policy:
    """Algorithm 1's M-step: π^{k+1} = argmax_π −F(Q_{π_Q^k}, P_π) = π_Q^k (proofs/C3_m_step.md)."""
    return e_step.policy


class EMRecord(NamedTuple):
    """One EM iteration k (after its M-step, π^{k+1} = π_Q^k).

    e_step_value: the E-step's optimum (soft-Bellman: max −F(Q, P_{π^k}); posterior:
        log P(Ā_T | π^k)).
    neg_free_energy: −F after the M-step, −F(Q_{π_Q^k}, P_{π^{k+1}}) (soft-Bellman; equals
        T·J_T(π^{k+1}) by claim C4, and is computed as that);
        for the posterior E-step the tight bound −F(P(·|Ā_T,π^k), P_{π^k}) = log P(Ā_T|π^k).
    expected_log_reward: T·J_T(π^{k+1}), by its backward recursion Jₜ = Σ_a π(r + P Jₜ₊₁).
    log_survival: log P(Ā_T | π^{k+1}).
    kl_to_posterior: KL(P_{π^{k+1}} ‖ P(·|Ā_T, π^{k+1})) = log_survival − expected_log_reward
        (the Jensen gap, claim C8); +inf when log_survival = −inf.
    max_policy_change: max |π^{k+1} − π^k|.
    """

    iteration: int
    e_step_value: float
    neg_free_energy: float
    expected_log_reward: float
    log_survival: float
    kl_to_posterior: float
    max_policy_change: float

    @property
    def survival_probability(self) -> float:
        """P(Ā_T | π^{k+1}) = exp(log_survival): the plain probability beside its log (0 may underflow)."""
        return float(np.exp(self.log_survival))

    def __repr__(self) -> str:
        return (f"EMRecord(k={self.iteration}, −F={self.neg_free_energy:.10g}, "
                f"T·J_T={self.expected_log_reward:.10g}, log P(Ā_T)={self.log_survival:.10g}, "
                f"Δπ={self.max_policy_change:.3g})")


class EMResult(NamedTuple):
    """policy: the final π (a copy); history: one :class:`EMRecord` per iteration;
    converged: whether ``max_policy_change`` fell to ``tol`` or below (False when
    ``degenerate``: the soft-Bellman E-step then has no unique maximiser to converge to);
    degenerate: max_π T·J_T(π) = −inf, sure death being reachable under every policy
    (:func:`survival_em.mdp.death.rl_objective_reach`): the RL objective ranks no policy, and
    the soft-Bellman E-step returns its prior (every π_Q has −F = −inf), while log P(Ā_T|π)
    still ranks them (the posterior E-step, the survival DP);
    unavoidable_starts: the start states from which sure death is unavoidable (empty unless
    degenerate)."""

    policy: Policy
    history: list
    converged: bool
    degenerate: bool = False
    unavoidable_starts: tuple = ()

    def __repr__(self) -> str:
        from survival_em.core.display import table

        hist = list(self.history)
        shown = hist if len(hist) <= 8 else hist[:3] + [None] + hist[-4:]
        rows = [("…", "", "", "", "") if r is None else
                (r.iteration, r.neg_free_energy, r.expected_log_reward, r.log_survival,
                 f"{r.max_policy_change:.3g}") for r in shown]
        title = (f"EMResult: {len(hist)} iterations, converged={self.converged}, "
                 f"policy {self.policy.table.shape}"
                 + (", degenerate: T·J_T = −inf for every policy" if self.degenerate else ""))
        return table(title, rows, header=("k", "−F", "T·J_T", "log P(Ā_T)", "max Δπ"))


def _jensen_gap(log_survival: float, expected_log_reward: float) -> float:
    """log P(Ā_T|π) − T·J_T(π) = KL(P_π ‖ P(·|Ā_T, π)); +inf when P(Ā_T|π) = 0 (no posterior:
    the conditional on a null event is undefined, and every trajectory of P_π is excluded)."""
    if log_survival == -np.inf:
        return np.inf
    return log_survival - expected_log_reward


def _degeneracy(model: SurvivalModel, horizon: int, e_step: str, first: EStep):
    """(degenerate, unavoidable start states) and, for the soft-Bellman E-step, the warning."""
    if not np.any(model.survival == 0):
        return False, ()
    from survival_em.mdp.death import DegenerateObjectiveWarning, rl_objective_reach

    reach = rl_objective_reach(model, horizon)
    starts = tuple(int(s) for s in reach.unavoidable_starts)
    if e_step == "soft-bellman" and first.value == -np.inf:
        shown = reach.dead_states[:10].tolist() + (["…"] if reach.dead_states.size > 10 else [])
        why = (f"sure death (survival 0 under every action at states {shown}; "
               f"{reach.fatal_pairs} fatal (state, action) pairs in all) is reachable within "
               f"T = {horizon} under every policy from the start states {list(starts[:10])}"
               if reach.degenerate else
               "every policy in the prior's support reaches a zero-survival (state, action)")
        warnings.warn(
            f"run_em: T·J_T = −inf: {why}, so the soft-Bellman E-step's −F is −inf for every "
            "π_Q and it returns its prior unchanged. The RL objective cannot rank policies here "
            "while log P(Ā_T|π) can: use run_em(..., e_step='posterior') or survival_dp, or "
            "survival_em.mdp.death.absorb_death to write death as survival.",
            DegenerateObjectiveWarning, stacklevel=3)
    return reach.degenerate, starts


def run_em(model: SurvivalModel, horizon: int, iterations: int = 20, *,
           e_step: EStepKind = "soft-bellman", initial_policy=None, tol: float = 0.0,
           progress: bool | None = None) -> EMResult:
    """Run Algorithm 1 for ``iterations`` iterations (or until the policy changes by ≤ ``tol``).

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T.
    iterations : int
        K ≥ 1, the most iterations run.
    e_step : {"soft-bellman", "posterior"}
        The analytic E-step for Markov π_Q, or the exact posterior (Q unrestricted). The
        POMDP's parametric E-step is ``survival_em.run_em(..., e_step="gradient")``
        (:mod:`survival_em.algorithm1`).
    initial_policy : Policy or array, optional
        π⁰ (state-based); the uniform policy by default.
    tol : float
        Stop once ``max_policy_change`` ≤ tol (0: only once the policy stops changing at all).
    progress : bool, optional
        A tqdm progress bar; by default shown only when stderr is a terminal.
    Returns
    -------
    EMResult
        The history's numbers come from the E-step's own backward pass: with the E-step's
        column P·Vₜ₊₁ (or P·βₜ₊₁ of π^k) the same read of the matrix gives P·βₜ₊₁ and P·Jₜ₊₁
        of the new policy, so each iteration reads the matrix once per step
        (tests/mdp/test_em_record.py checks them against :func:`evaluate` and :func:`free_energy`).
    """
    require_fully_observed(model, f"run_em(e_step={e_step!r})")
    horizon = check_horizon(horizon)
    tol = check_tolerance("tol", tol, HorizonError)
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise HorizonError(f"`iterations` is {iterations!r}: expected an integer >= 1")
    if e_step not in ("soft-bellman", "posterior"):
        hint = (" (the POMDP E-step is survival_em.run_em(..., e_step='gradient'))"
                if e_step == "gradient" else "")
        raise ValueError(f"`e_step` is {e_step!r}: expected 'soft-bellman' or 'posterior'{hint}")
    pol = as_policy(model, uniform_policy(model) if initial_policy is None else initial_policy)
    if pol.over != "state":
        raise PolicyError("`initial_policy` must be a state policy for the MDP E-steps")
    check_policy_horizon(pol, horizon)
    table = np.empty((horizon, model.n_states, model.n_actions))
    # log π carried between iterations (never exp'd and logged); not needed when K = 1
    log_table = np.empty_like(table) if iterations > 1 else None
    history: list[EMRecord] = []
    bar = progress_reporter(iterations, "EM", "it", progress)
    converged = stuck = degenerate = False
    starts: tuple = ()
    prior, prior_log = pol, None
    log_space = e_step == "posterior"
    for k in range(iterations):
        # log π^{k+1} is kept only for a next iteration (the last one does not write it).
        keep_log = log_table if k < iterations - 1 else None
        est, rec = _backward_e_step(model, prior, horizon, table, log_space, keep_log, prior_log,
                                    record=True)
        new = m_step(est)
        # The record of π^{k+1} from the same pass (C4: −F(Q_{π_Q}, P_{π_Q}) = T·J_T(π_Q); C8:
        # KL(P_π ‖ P(·|Ā_T, π)) = log P(Ā_T|π) − T·J_T(π)).
        ev = rec
        neg_f = ev.expected_log_reward if e_step == "soft-bellman" else est.value
        kl_post = _jensen_gap(ev.log_survival, ev.expected_log_reward)
        history.append(EMRecord(k, est.value, neg_f, ev.expected_log_reward, ev.log_survival,
                                kl_post, est.max_change))
        prior, prior_log = new, log_table
        if bar is not None:
            bar.update(1)
            bar.set_postfix(log_survival=f"{ev.log_survival:.6g}")
        if k == 0:
            degenerate, starts = _degeneracy(model, horizon, e_step, est)
            # −F = −inf for every π_Q: a policy that stops changing is no maximiser's fixed point
            stuck = e_step == "soft-bellman" and est.value == -np.inf
        if est.max_change <= tol:
            converged = True
            break
    if bar is not None:
        bar.close()
    table.flags.writeable = False  # no other reference to it is left: returned without a copy
    return EMResult(trusted_policy(table, "state", model.n_actions), history, converged and not stuck,
                    degenerate, starts)
