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

from typing import Literal, NamedTuple

import numpy as np

from survival_em.core import _backups as bk
from survival_em.core import _sparse
from survival_em.core._checks import check_discount, check_tolerance
from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    check_horizon,
    markov_policy,
    state_policy_at,
    uniform_policy,
)
from survival_em.mdp.inference import _check_horizon, _steps, _Sum, evaluate, free_energy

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
        from survival_em.core._display import fields_table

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


def _backward_e_step(model, prior, horizon, out, log_space: bool) -> EStep:
    """The shared backward pass: z ← shifted Vₜ (or log βₜ), πₜ ← π^k_t exp(Ψₜ − Vₜ).

    Soft-Bellman: Ψₜ = r + P Vₜ₊₁ (a mat-vec); posterior: Ψₜ = r + log P exp(log βₜ₊₁)
    (the exact log-space mat-vec). The element-wise work of each row block runs on
    the thread that multiplied it; πₜ^k is read before πₜ is written, so ``out`` may
    be the prior's own table.
    """
    pol = as_policy(model, prior)
    check_horizon(pol, horizon)
    table = _writable_table(model, pol, horizon, out)
    z, shift = np.zeros(model.n_states), _Sum()
    n_a = model.n_actions
    stationary = None if pol.time_varying else state_policy_at(model, pol, 0)
    max_change = 0.0
    for t in range(horizon - 1, -1, -1):
        probs = stationary if stationary is not None else state_policy_at(model, pol, t)
        v = np.empty(model.n_states)
        new = table[t]
        changes = []

        def fn(r0, r1, y, probs=probs, v=v, new=new, changes=changes):
            s = slice(r0 // n_a, r1 // n_a)
            x = y.reshape(-1, n_a)  # a fresh array: the block's product or log_q_values
            if not log_space:
                x += model.reward[s]
            x += bk.log_of(probs[s])
            v[s] = bk.logsumexp_actions(x)
            x -= v[s][:, None]
            np.exp(x, out=x)
            changes.append(float(np.max(np.abs(x - probs[s]))) if x.size else 0.0)
            new[s] = x

        if log_space:
            psi = bk.log_q_values(model, z)
            fn(0, model.n_states * n_a, psi)
        else:
            _sparse.map_blocks(model._backward_op, z, fn)
        top = float(np.max(v))
        z = v - top
        shift.add(top)
        max_change = max(max_change, *changes)
    state_values = z + shift.value
    if log_space:
        value = bk.log_total(model.log_initial + z) + shift.value
    else:
        value = float(model.initial @ z) + shift.value
    view = table.view()
    view.flags.writeable = False
    return EStep(Policy(view, "state", n_a), value, state_values, max_change)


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
    horizon = _check_horizon(horizon)
    return _backward_e_step(model, prior, horizon, out, log_space=False)


def posterior_e_step(model: SurvivalModel, prior, horizon: int, *,
                     out: np.ndarray | None = None) -> EStep:
    """The exact-posterior E-step with its M-step: the action conditionals of P(τ|Ā_T, π^k).

        log βₜ(s) = log Σ_a π^k_t(a|s) exp(r(s,a) + log Σ_{s'} P(s'|s,a) βₜ₊₁(s')),
        π^{k+1}_t(a|s) = π^k_t(a|s) exp(r(s,a) + log (Pβₜ₊₁)(s,a) − log βₜ(s)).

    ``value`` is log P(Ā_T | π^k). ``out`` as in :func:`soft_bellman_e_step`.
    """
    horizon = _check_horizon(horizon)
    return _backward_e_step(model, prior, horizon, out, log_space=True)


def soft_bellman_e_step_discounted(model: SurvivalModel, prior, discount: float, *,
                                   tol: float = 1e-10, max_iterations: int = 1_000_000) -> EStep:
    """The discounted, stationary soft-Bellman E-step (γ < 1, infinite horizon).

        V(s) = log Σ_a π(a|s) exp(r(s,a) + γ Σ_{s'} P(s'|s,a) V(s')),
        π_Q(a|s) = π(a|s) exp(r(s,a) + γ (PV)(s,a) − V(s)),

    the maximiser of E_Q Σₜ γᵗ [r(sₜ,aₜ) − log π_Q(aₜ|sₜ)/π(aₜ|sₜ)]. The fixed point
    is found by iterating the γ-contraction until ‖ΔV‖_∞ ≤ tol (1−γ)/γ.
    """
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
        delta = float(np.max(np.abs(v_new - v)))
        v = v_new
        if delta <= stop:
            break
    else:
        raise HorizonError(f"`max_iterations` ({max_iterations}) reached with ‖ΔV‖ = {delta:.3g}")
    psi = model.reward + discount * bk.expected_next(model, v)
    new = np.exp(psi + log_probs - v[:, None])
    return EStep(markov_policy(model, new, atol=1e-9), float(model.initial @ v), v,
                 float(np.max(np.abs(new - probs))))


def m_step(e_step: EStep) -> Policy:
    """Algorithm 1's M-step: π^{k+1} = argmax_π −F(Q_{π_Q^k}, P_π) = π_Q^k (proofs/C3_m_step.md)."""
    return e_step.policy


class EMRecord(NamedTuple):
    """One EM iteration k (after its M-step, π^{k+1} = π_Q^k).

    e_step_value: the E-step's optimum (soft-Bellman: max −F(Q, P_{π^k}); posterior:
        log P(Ā_T | π^k)).
    neg_free_energy: −F after the M-step, by the free-energy recursion:
        −F(Q_{π_Q^k}, P_{π^{k+1}}) (soft-Bellman; equals T·J_T(π^{k+1}) by claim C4);
        for the posterior E-step the tight bound −F(P(·|Ā_T,π^k), P_{π^k}) = log P(Ā_T|π^k).
    expected_log_reward: T·J_T(π^{k+1}) by :func:`~survival_em.mdp.inference.evaluate`.
    log_survival: log P(Ā_T | π^{k+1}).
    kl_to_posterior: KL(P_{π^{k+1}} ‖ P(·|Ā_T, π^{k+1})) = log_survival − expected_log_reward
        by the posterior-chain recursion (the Jensen gap, claim C8).
    max_policy_change: max |π^{k+1} − π^k|.
    """

    iteration: int
    e_step_value: float
    neg_free_energy: float
    expected_log_reward: float
    log_survival: float
    kl_to_posterior: float
    max_policy_change: float

    def __repr__(self) -> str:
        return (f"EMRecord(k={self.iteration}, −F={self.neg_free_energy:.10g}, "
                f"T·J_T={self.expected_log_reward:.10g}, log P(Ā_T)={self.log_survival:.10g}, "
                f"Δπ={self.max_policy_change:.3g})")


class EMResult(NamedTuple):
    """policy: the final π (a copy); history: one :class:`EMRecord` per iteration;
    converged: whether ``max_policy_change`` fell to ``tol`` or below."""

    policy: Policy
    history: list
    converged: bool

    def __repr__(self) -> str:
        from survival_em.core._display import table

        hist = list(self.history)
        shown = hist if len(hist) <= 8 else hist[:3] + [None] + hist[-4:]
        rows = [("…", "", "", "", "") if r is None else
                (r.iteration, r.neg_free_energy, r.expected_log_reward, r.log_survival,
                 f"{r.max_policy_change:.3g}") for r in shown]
        title = (f"EMResult: {len(hist)} iterations, converged={self.converged}, "
                 f"policy {self.policy.table.shape}")
        return table(title, rows, header=("k", "−F", "T·J_T", "log P(Ā_T)", "max Δπ"))


def _progress(iterations: int, progress: bool | None):
    """A tqdm bar on a terminal, else a line every 10 s on stderr (False: silent)."""
    from survival_em.core._progress import progress as _reporter

    return _reporter(iterations, "EM", "it", progress)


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
        The history's numbers are each computed by a separate recursion:
        the E-step's backward pass, :func:`free_energy`, :func:`evaluate`.
    """
    horizon = _check_horizon(horizon)
    tol = check_tolerance("tol", tol, HorizonError)
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise HorizonError(f"`iterations` is {iterations!r}: expected an integer >= 1")
    if e_step not in ("soft-bellman", "posterior"):
        hint = (" (the POMDP E-step is survival_em.run_em(..., e_step='gradient'))"
                if e_step == "gradient" else "")
        raise ValueError(f"`e_step` is {e_step!r}: expected 'soft-bellman' or 'posterior'{hint}")
    step = soft_bellman_e_step if e_step == "soft-bellman" else posterior_e_step
    pol = as_policy(model, uniform_policy(model) if initial_policy is None else initial_policy)
    if pol.over != "state":
        raise PolicyError("`initial_policy` must be a state policy for the MDP E-steps")
    check_horizon(pol, horizon)
    table = np.empty((horizon, model.n_states, model.n_actions))
    history: list[EMRecord] = []
    bar = _progress(iterations, progress)
    converged = False
    prior = pol
    for k in range(iterations):
        est = step(model, prior, horizon, out=table)
        new = m_step(est)
        if e_step == "soft-bellman":
            fe = free_energy(model, new, new, horizon)
            neg_f, kl_post = fe.neg_free_energy, fe.kl_posterior
        else:
            neg_f = est.value
            kl_post = free_energy(model, new, new, horizon).kl_posterior
        ev = evaluate(model, new, horizon)
        history.append(EMRecord(k, est.value, neg_f, ev.expected_log_reward, ev.log_survival,
                                kl_post, est.max_change))
        prior = new
        if bar is not None:
            bar.update(1)
            bar.set_postfix(log_survival=f"{ev.log_survival:.6g}")
        if est.max_change <= tol:
            converged = True
            break
    if bar is not None:
        bar.close()
    final = np.array(table)
    final.flags.writeable = False
    return EMResult(Policy(final, "state", model.n_actions), history, converged)
