"""Exact inference for a fixed policy, in log space.

Conventions (``docs/paper-grid.md``, "Lifetime and the finite-horizon
objectives"): the draws A₁ .. A_T depend on s₀ .. s_{T-1}, so

    log P(Ā_T | π) = log S(T),   S(t) = E_π[ Π_{u<t} p(s_u, a_u) ],
    T·J_T(π)       = E_π[ Σ_{t=0}^{T-1} r(s_t, a_t) ],   r = log p.

The paper writes Ā_T = {A₀, …, A_{T+1}} but sums t = 0 .. T-1 in its own
derivation; the derivation's convention is used (proofs/NOTATION.md).

Every function takes (model, policy, horizon) and returns a NamedTuple or an
array; derivations of the recursions are in proofs/recursions.md.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numpy as np

from survival_em.core import backups as bk
from survival_em.core import kernels as _kernels
from survival_em.core.checks import check_horizon
from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.forward import evaluation_steps
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Policy, as_policy, check_policy_horizon, state_policy_at
from survival_em.core.scan import CompensatedSum, ShiftedMessage

__all__ = [
    "Evaluation",
    "ForwardMessages",
    "FreeEnergy",
    "evaluate",
    "state_marginals",
    "forward_messages",
    "backward_messages",
    "posterior_marginals",
    "free_energy",
    "median_lifetime",
]


class Evaluation(NamedTuple):
    """Exact value of a policy over a horizon T.

    log_survival: log P(Ā_T | π) = log S(T).
    expected_log_reward: T·J_T(π) = E_π[Σ_{t<T} log p(s_t, a_t)] (process without death).
    survival_curve: S(t) = P(A₁ = … = A_t = 1 | π), t = 0 .. T (S(0) = 1).
    log_survival_curve: log S(t), t = 0 .. T (finite even where S(t) underflows).
    median_lifetime: the smallest m with S(m+1) ≤ 1/2; None when S(T) > 1/2.
    mean_lifetime: E[min(L, T)] = Σ_{t=1}^{T} S(t), L the lifetime.
    """

    log_survival: float
    expected_log_reward: float
    survival_curve: np.ndarray
    log_survival_curve: np.ndarray
    median_lifetime: int | None
    mean_lifetime: float

    @property
    def survival_probability(self) -> float:
        """P(Ā_T) = exp(log_survival): the plain probability beside its log (0 may underflow)."""
        return float(np.exp(self.log_survival))

    def __repr__(self) -> str:
        from survival_em.core.display import table

        rows = [("log_survival", "log P(Ā_T)", self.log_survival),
                ("survival", "S(T)", float(self.survival_curve[-1])),
                ("expected_log_reward", "T·J_T", self.expected_log_reward),
                ("median_lifetime", "", self.median_lifetime),
                ("mean_lifetime", "E[min(L, T)]", self.mean_lifetime),
                ("survival_curve", "S(t), t ≤ T", self.survival_curve)]
        return table(f"Evaluation over T = {len(self.survival_curve) - 1}",
                     [(f"{f:<20} {m}", v) for f, m, v in rows])


class ForwardMessages(NamedTuple):
    """Scaled forward messages of the process with death.

    log_filtered: log P(s_t = s | A₁ = … = A_t = 1, π), shape (T+1, S).
    log_survival_curve: log S(t), shape (T+1,); log P(s_t, Ā_t) = sum of the two.
    """

    log_filtered: np.ndarray
    log_survival_curve: np.ndarray

    def __repr__(self) -> str:
        from survival_em.core.display import fields_table

        return fields_table(self)


class FreeEnergy(NamedTuple):
    """The variational quantities of a policy π_Q against a prior policy π.

    neg_free_energy: −F(Q_{π_Q}, P_π) = E_Q[log P(Ā_T | τ)] − KL(Q || P_π).
    q_expected_log_reward: E_Q[Σ_{t<T} log p(s_t, a_t)] (T·J_T of π_Q).
    kl_prior: KL(Q_{π_Q} || P_π) over trajectories.
    kl_posterior: KL(Q_{π_Q} || P(· | Ā_T, π)), by the posterior chain's recursion.
    log_survival: log P(Ā_T | π) of the prior policy.
    """

    neg_free_energy: float
    q_expected_log_reward: float
    kl_prior: float
    kl_posterior: float
    log_survival: float

    def __repr__(self) -> str:
        from survival_em.core.display import fields_table

        return fields_table(self, title="FreeEnergy (−F = log P(Ā_T) − KL(Q‖posterior))")


def _steps(model: SurvivalModel, policy: Policy, horizon: int, reverse: bool = False,
           actions: bool = False) -> Iterator[tuple[int, np.ndarray, np.ndarray | None]]:
    """Yield (t, π_t(a|s), log π_t(a|s)), computing a stationary policy once.

    ``actions``: a deterministic state policy yields its actions (S,) and None instead of
    its one-hot tables (for the kernels that read the actions themselves)."""
    cached = None
    order = range(horizon - 1, -1, -1) if reverse else range(horizon)
    # A deterministic state policy's rows are one-hot: log 1 = 0 and log 0 = −inf exactly,
    # without a log over the (S, A) table every step.
    one_hot = policy.over == "state" and np.asarray(policy.table).dtype.kind in "iu"
    if one_hot and actions:
        for t in order:
            yield t, np.ascontiguousarray(policy.table[t] if policy.time_varying
                                          else policy.table), None
        return
    for t in order:
        if policy.time_varying or cached is None:
            probs = state_policy_at(model, policy, t)
            cached = (probs, np.where(probs > 0, 0.0, -np.inf) if one_hot else bk.log_of(probs))
        yield (t, *cached)


def _prepare(model, policy, horizon) -> tuple[Policy, int]:
    horizon = check_horizon(horizon)
    pol = as_policy(model, policy)
    check_policy_horizon(pol, horizon)
    return pol, horizon


def _has_sure_death(model: SurvivalModel) -> bool:
    """Whether some survival is exactly 0 (reward −inf), so that 0·(−inf) must be read as 0."""
    return bool(np.isneginf(model.reward).any())


def _masked_sum(weights: np.ndarray, values: np.ndarray) -> float:
    """Σ weights·values over the entries with weights > 0 (0·(−inf) = 0)."""
    pos = weights > 0
    return float(np.sum(weights[pos] * values[pos]))


def median_lifetime(survival_curve: np.ndarray) -> int | None:
    """Smallest m with S(m+1) ≤ 1/2, from S(0..T); None when S(T) > 1/2."""
    below = np.flatnonzero(np.asarray(survival_curve)[1:] <= 0.5)
    return int(below[0]) if below.size else None


def evaluate(model: SurvivalModel, policy, horizon: int) -> Evaluation:
    """Exact log P(Ā_T | π), T·J_T(π) and the survival curve of a policy.

    Two forward recursions, t = 0 .. T-1 (proofs/recursions.md §1–2):

        dₜ₊₁(s')  = Σ_{s,a} P(s'|s,a) πₜ(a|s) dₜ(s),             d₀ = P(s₀)
        T·J_T     = Σₜ Σ_{s,a} dₜ(s) πₜ(a|s) r(s,a)
        log cₜ    = log Σ_{s,a} exp(log fₜ(s) + log πₜ(a|s) + r(s,a))
        log S(t+1) = log S(t) + log cₜ
        log fₜ₊₁  = log P·exp(log fₜ + log πₜ + r) − log cₜ        (scaled filter)

    Parameters
    ----------
    model : SurvivalModel
    policy : Policy or array
        Stationary or time-varying over exactly ``horizon`` steps.
    horizon : int
        T ≥ 1.

    Returns
    -------
    Evaluation
    """
    pol, horizon = _prepare(model, policy, horizon)
    return _forward_pass(model, pol, horizon)


def _forward_pass(model: SurvivalModel, pol: Policy, horizon: int,
                  filtered: np.ndarray | None = None) -> Evaluation:
    """:func:`evaluate`'s loop, the step operations on the model's backend
    (:func:`survival_em.core.forward.evaluation_steps`); a deterministic policy is handed to
    them as its actions.

    ``filtered`` (T + 1, S): receives log fₜ for every t ≥ 1 (:func:`forward_messages`); −inf
    from the step where S(t) = 0 on."""
    d, log_f = model.initial.copy(), model.log_initial.copy()
    log_curve = np.zeros(horizon + 1)
    reward_total, log_s = CompensatedSum(), CompensatedSum()
    steps = evaluation_steps(model, _has_sure_death(model))
    for t, probs, log_probs in _steps(model, pol, horizon, actions=True):
        parts, top = steps.prepare((d, log_f), (probs, log_probs))
        for part in parts:
            reward_total.add(part)
        if top == -np.inf:  # S(t+1) = 0: dead for sure from here on, and T·J_T = −inf already
            log_curve[t + 1:] = -np.inf
            reward_total.add(-np.inf)
            if filtered is not None:
                filtered[t + 1:] = -np.inf
            break
        log_c = float(np.log(steps.scale(top))) + top
        log_curve[t + 1] = log_s.add(log_c)
        if t + 1 < horizon or filtered is not None:
            d, log_f = steps.forward(top)
            log_f -= log_c
            if filtered is not None:
                filtered[t + 1] = log_f
    return _evaluation(log_curve, reward_total)


def _evaluation(log_curve: np.ndarray, reward_total: CompensatedSum) -> Evaluation:
    curve = np.exp(log_curve)
    return Evaluation(
        log_survival=float(log_curve[-1]),
        expected_log_reward=reward_total.value,
        survival_curve=curve,
        log_survival_curve=log_curve,
        median_lifetime=median_lifetime(curve),
        mean_lifetime=float(curve[1:].sum()),
    )


def state_marginals(model: SurvivalModel, policy, horizon: int) -> np.ndarray:
    """P_π(s_t = s) of the process without death, t = 0 .. T, shape (T+1, S)."""
    pol, horizon = _prepare(model, policy, horizon)
    out = np.empty((horizon + 1, model.n_states))
    out[0] = model.initial
    for t, probs, _ in _steps(model, pol, horizon):
        out[t + 1] = bk.push_forward(model, out[t][:, None] * probs)
    return out


def forward_messages(model: SurvivalModel, policy, horizon: int) -> ForwardMessages:
    """Scaled forward messages of the process with death (see :func:`evaluate`)."""
    pol, horizon = _prepare(model, policy, horizon)
    log_f = np.empty((horizon + 1, model.n_states))
    log_f[0] = model.log_initial
    ev = _forward_pass(model, pol, horizon, filtered=log_f)
    return ForwardMessages(log_f, ev.log_survival_curve)


def backward_messages(model: SurvivalModel, policy, horizon: int) -> np.ndarray:
    """log βₜ(s) = log P(A_{t+1} = … = A_T = 1 | sₜ = s, π), t = 0 .. T, shape (T+1, S).

        log β_T = 0,
        log βₜ(s) = log Σ_a πₜ(a|s) exp(r(s,a) + log Σ_{s'} P(s'|s,a) βₜ₊₁(s')).
    """
    pol, horizon = _prepare(model, policy, horizon)
    log_beta = np.zeros((horizon + 1, model.n_states))
    msg = ShiftedMessage(model.n_states)  # z = log βₜ − Mₜ (survival_em.core.scan)
    for t, probs, log_probs in _steps(model, pol, horizon, reverse=True, actions=True):
        shift = msg.take(_kernels.policy_backward(model, msg.z, probs, log_probs))
        log_beta[t] = msg.z + shift
    return log_beta


def posterior_marginals(model: SurvivalModel, policy, horizon: int) -> np.ndarray:
    """γₜ(s, a) = P(sₜ = s, aₜ = a | Ā_T, π), t = 0 .. T-1, shape (T, S, A).

        γₜ(s,a) = exp(log fₜ(s) + log S(t) + log πₜ(a|s) + r(s,a)
                      + log Σ_{s'} P(s'|s,a) βₜ₊₁(s') − log S(T))
    """
    pol, horizon = _prepare(model, policy, horizon)
    log_beta = backward_messages(model, pol, horizon)
    fwd = forward_messages(model, pol, horizon)
    log_total = fwd.log_survival_curve[-1]
    if log_total == -np.inf:
        raise PolicyError(f"`policy` survives the horizon {horizon} with probability 0: the "
                          "posterior P(τ | Ā_T, π) does not exist")
    out = np.empty((horizon, model.n_states, model.n_actions))
    for t, _, log_probs in _steps(model, pol, horizon):
        log_alpha = fwd.log_filtered[t] + fwd.log_survival_curve[t]
        out[t] = np.exp(log_alpha[:, None] + log_probs + bk.log_q_values(model, log_beta[t + 1])
                        - log_total)
    return out


def _local_kl(model: SurvivalModel, q: Policy, p: Policy, t: int,
              q_probs: np.ndarray) -> np.ndarray:
    """kₜ(s) = Σ_o P(o|s) Σ_a π_Q(a|x) log(π_Q(a|x) / π(a|x')), shape (S,).

    x, x' are s or o as each policy is over states or observations; for two
    state policies (or a fully observed model) the observation cancels.
    """
    if model.observations is None or (q.over == "state" and p.over == "state"):
        p_probs = state_policy_at(model, p, t)
        return _kl_rows(q_probs, p_probs)
    from survival_em.core.policy import table_probs_at  # the raw (X, A) tables

    obs = model.observations
    rows = np.repeat(np.arange(model.n_states), np.diff(obs.indptr))
    cols = obs.indices
    q_x, p_x = table_probs_at(q, t), table_probs_at(p, t)
    q_rows = q_x[cols] if q.over == "observation" else q_x[rows]
    p_rows = p_x[cols] if p.over == "observation" else p_x[rows]
    return np.bincount(rows, weights=obs.data * _kl_rows(q_rows, p_rows),
                       minlength=model.n_states)


def _kl_rows(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Σ_a q log(q/p) per row, with 0 log 0 = 0 and +inf where q > 0 = p."""
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(q > 0, q * (np.log(q) - bk.log_of(p)), 0.0)
    return terms.sum(axis=1)


def free_energy(model: SurvivalModel, q_policy, policy, horizon: int, *,
                log_beta: np.ndarray | None = None) -> FreeEnergy:
    """−F(Q_{π_Q}, P_π), KL(Q || P_π) and KL(Q || P(·|Ā_T, π)) by recursions.

    With qₜ the state marginals of Q (no death) and βₜ the backward messages of π
    (proofs/recursions.md §4–5):

        KL(Q || P_π)      = Σₜ Σ_s qₜ(s) kₜ(s)                 (kₜ: :func:`_local_kl`)
        −F                = Σₜ Σ_{s,a} qₜ(s) π_Q,ₜ(a|s) r(s,a) − KL(Q || P_π)
        KL(Q || posterior) = log P(Ā_T|π) − Σ_s P(s₀=s) log β₀(s)
                           + Σₜ Σ_s qₜ(s) [kₜ(s) + log βₜ(s)
                             − Σ_a π_Q,ₜ(a|s)(r(s,a) + Σ_{s'} P(s'|s,a) log βₜ₊₁(s'))]

    the last being the KL between the two Markov chains Q and the posterior
    chain (initial ∝ P(s₀)β₀, actions ∝ π e^{r} Pβₜ₊₁ / βₜ, transitions ∝ P βₜ₊₁).

    ``log_beta``: ``backward_messages(model, policy, horizon)`` when the caller has it (several
    q policies against one prior read one backward pass); shape (T+1, S).
    """
    q_pol, horizon = _prepare(model, q_policy, horizon)
    p_pol, _ = _prepare(model, policy, horizon)
    if log_beta is None:
        log_beta = backward_messages(model, p_pol, horizon)
    elif np.shape(log_beta) != (horizon + 1, model.n_states):
        raise HorizonError(f"`log_beta` has shape {np.shape(log_beta)}: expected "
                           f"({horizon + 1}, {model.n_states}) (T + 1, S)")
    stationary = not (q_pol.time_varying or p_pol.time_varying)
    k_stationary = None
    with np.errstate(invalid="ignore"):
        log_survival = bk.log_total(model.log_initial + log_beta[0])
        q_t = model.initial.copy()
        reward_q = kl_prior = 0.0
        kl_post = log_survival - _masked_sum(model.initial, log_beta[0])
        for t, q_probs, _ in _steps(model, q_pol, horizon):
            if not stationary:
                k_t = _local_kl(model, q_pol, p_pol, t, q_probs)
            elif k_stationary is None:  # two stationary policies: kₜ is the same every step
                k_t = k_stationary = _local_kl(model, q_pol, p_pol, t, q_probs)
            weights = q_t[:, None] * q_probs
            r_q = _masked_sum(weights, model.reward)
            kl_t = _masked_sum(q_t, k_t)
            next_log_beta = bk.expected_next(model, log_beta[t + 1])
            kl_post += kl_t + _masked_sum(q_t, log_beta[t]) - _masked_sum(
                weights, model.reward + next_log_beta)
            reward_q += r_q
            kl_prior += kl_t
            q_t = bk.push_forward(model, weights)
    # Extended reals: Q puts mass where P_π has none (KL(Q‖P_π) = +inf) or on a fatal action
    # (E_Q log P(Ā_T|τ) = −inf), or P(Ā_T|π) = 0: the posterior gives those trajectories 0,
    # so KL(Q ‖ posterior) = +inf (and the sums above would read −inf − (−inf)).
    if kl_prior == np.inf or reward_q == -np.inf or log_survival == -np.inf:
        kl_post = np.inf
    return FreeEnergy(
        neg_free_energy=reward_q - kl_prior,
        q_expected_log_reward=reward_q,
        kl_prior=kl_prior,
        kl_posterior=kl_post,
        log_survival=log_survival,
    )
