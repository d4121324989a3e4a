"""Brute-force oracle: the paper's sums over trajectories, literally, for tiny models.

Every quantity here is a sum over all trajectories

    τ = (s₀, [o₀], a₀, s₁, [o₁], a₁, …, s_{T-1}, [o_{T-1}], a_{T-1}, s_T[, o_T])

(the o's only when the model has observations), with

    P(τ|π)   = P(s₀) ∏_{t=0}^{T} P(oₜ|sₜ) ∏_{t=0}^{T-1} πₜ(aₜ|xₜ) P(sₜ₊₁|sₜ,aₜ),
    P(Ā_T|τ) = ∏_{t=0}^{T-1} p(sₜ, aₜ),       p = ``model.survival`` ((S,) or (S, A)),

where xₜ = sₜ for a state policy and xₜ = oₜ for an observation policy.  The
trajectory space is one numpy array axis per variable of τ, in the order
above; each factor of P(τ|π) is added to a log-probability tensor by fancy
indexing with open index grids (``np.indices(..., sparse=True)``), and every
Σ_τ is a sum (or a logsumexp) over all axes.  Nothing here calls a forward,
backward or Bellman recursion: it is the independent reference the
recursions are tested against.

Conventions: 0·log 0 = 0 (a trajectory outside the support of the weighting
distribution contributes nothing), and a KL divergence is +inf as soon as
Q(τ) > 0 where the other distribution is 0 (then -F = -inf).

The paper writes Ā_T = {A₀ = 1, …, A_{T+1} = 1}, but its own derivation,
log P(Ā_T|τ) = Σ_{t=0}^{T-1} log P(A_{t+1} = 1|sₜ), uses the draws A₁ … A_T;
the derivation's convention is the one used here.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.special import logsumexp

from survival_em.core.errors import HorizonError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    check_policy_horizon,
    deterministic_policy,
    policy_table,
)

__all__ = [
    "BruteForce",
    "BestDeterministic",
    "brute_force",
    "best_deterministic",
    "n_trajectories",
    "MAX_TRAJECTORIES",
    "MAX_POLICIES",
]

#: Default limit on the number of trajectories :func:`brute_force` enumerates.
MAX_TRAJECTORIES = 2_000_000
#: Default limit on the number of policies :func:`best_deterministic` enumerates.
MAX_POLICIES = 1_000_000
# Work per chunk of best_deterministic (policies × state paths).
_CHUNK = 1 << 20


class BruteForce(NamedTuple):
    """Exact sums over every trajectory τ of a tiny model.

    log_survival : float
        log P(Ā_T|π) = log Σ_τ P(τ|π) P(Ā_T|τ).
    expected_log_reward : float
        T·J_T(π) = Σ_τ P(τ|π) Σ_{t=0}^{T-1} log p(sₜ, aₜ).
    state_marginals : ndarray (T+1, S)
        P_π(sₜ = s) = Σ_τ P(τ|π) 1[sₜ = s], t = 0 … T, the process without death.
    posterior_marginals : ndarray (T, S, A)
        γₜ(s, a) = P(sₜ = s, aₜ = a | Ā_T, π) = Σ_τ P(τ|Ā_T,π) 1[sₜ = s, aₜ = a].
    neg_free_energy : float or None
        -F(Q, P_π) = Σ_τ Q(τ) [log P(Ā_T|τ) − log(Q(τ)/P(τ|π))], Q = P(·|π_Q).
    kl_prior : float or None
        KL(Q ‖ P_π) = Σ_τ Q(τ) log(Q(τ)/P(τ|π)).
    kl_posterior : float or None
        KL(Q ‖ P(·|Ā_T,π)) = Σ_τ Q(τ) log(Q(τ)/P(τ|Ā_T,π)),
        P(τ|Ā_T,π) = P(Ā_T|τ) P(τ|π) / P(Ā_T|π).
    q_expected_log_reward : float or None
        E_Q Σ_{t=0}^{T-1} log p(sₜ, aₜ) = Σ_τ Q(τ) log P(Ā_T|τ), i.e. T·J_T(π_Q).

    The last four are None unless a ``q_policy`` was given.
    """

    log_survival: float
    expected_log_reward: float
    state_marginals: np.ndarray
    posterior_marginals: np.ndarray
    neg_free_energy: float | None = None
    kl_prior: float | None = None
    kl_posterior: float | None = None
    q_expected_log_reward: float | None = None


class BestDeterministic(NamedTuple):
    """Optima over every deterministic time-varying Markov state policy.

    expected_log_reward : float
        max_d T·J_T(d) over all d = (d₀, …, d_{T-1}), dₜ : S → A.
    expected_log_reward_policy : Policy
        A maximiser, actions ``(T, S)``: the lexicographically first d (of
        ``table.ravel()``) whose value is within the tie tolerance of the max.
    log_survival : float
        max_d log P(Ā_T|d).
    log_survival_policy : Policy
        A maximiser, chosen the same way.
    """

    expected_log_reward: float
    expected_log_reward_policy: Policy
    log_survival: float
    log_survival_policy: Policy


# -- helpers --------------------------------------------------------------------------


def _check_horizon_arg(horizon) -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise HorizonError(f"`horizon` is {horizon!r}: expected an integer >= 1")
    return int(horizon)


def _log(x: np.ndarray) -> np.ndarray:
    """log with log 0 = -inf and no warning."""
    with np.errstate(divide="ignore"):
        return np.log(np.asarray(x, dtype=np.float64))


def _log_x_policy(model: SurvivalModel, policy: Policy, horizon: int) -> np.ndarray:
    """log πₜ(a|x) as ``(T, X, A)``, x the variable the policy reads in τ.

    A state policy (or any policy of a fully observed model, where oₜ = sₜ) goes
    through :func:`policy_table`; an observation policy of a POMDP uses its own
    ``(T?, O, A)`` table, so that the o's of τ are enumerated literally.
    """
    if policy.over == "state" or model.is_fully_observed:
        return _log(policy_table(model, policy, horizon))
    table = policy.table
    if policy.deterministic:
        probs = np.zeros(table.shape + (policy.n_actions,))
        np.put_along_axis(probs, table[..., None].astype(np.intp), 1.0, axis=-1)
    else:
        probs = np.asarray(table, dtype=np.float64)
    if not policy.time_varying:
        probs = np.broadcast_to(probs, (horizon,) + probs.shape)
    return _log(probs)


class _Space(NamedTuple):
    """The trajectory space: one axis per variable of τ, as open index grids."""

    shape: tuple[int, ...]
    s: list  # index grids of s₀ … s_T
    o: list | None  # index grids of o₀ … o_T (None when fully observed)
    a: list  # index grids of a₀ … a_{T-1}
    s_axis: list[int]
    a_axis: list[int]


def n_trajectories(model: SurvivalModel, horizon: int) -> int:
    """The number of trajectories τ :func:`brute_force` enumerates.

    S^(T+1)·A^T·O^(T+1) for a model with observations, S^(T+1)·A^T without
    (an exact Python integer).
    """
    horizon = _check_horizon_arg(horizon)
    n_o = 1 if model.is_fully_observed else model.n_observations
    return model.n_states ** (horizon + 1) * model.n_actions**horizon * n_o ** (horizon + 1)


def _space(model: SurvivalModel, horizon: int, max_trajectories: int) -> _Space:
    n_s, n_a = model.n_states, model.n_actions
    observed = not model.is_fully_observed
    n_o = model.n_observations if observed else 1
    count = n_trajectories(model, horizon)
    if count > max_trajectories:
        formula = "S^(T+1)·A^T·O^(T+1)" if observed else "S^(T+1)·A^T"
        raise HorizonError(
            f"`horizon` is {horizon}: {formula} = {count} trajectories exceeds "
            f"`max_trajectories` = {max_trajectories} (the brute-force oracle is for tiny models)"
        )
    shape, s_axis, o_axis, a_axis = [], [], [], []
    for t in range(horizon + 1):
        s_axis.append(len(shape))
        shape.append(n_s)
        if observed:
            o_axis.append(len(shape))
            shape.append(n_o)
        if t < horizon:
            a_axis.append(len(shape))
            shape.append(n_a)
    grids = np.indices(tuple(shape), sparse=True)
    return _Space(
        shape=tuple(shape),
        s=[grids[i] for i in s_axis],
        o=[grids[i] for i in o_axis] if observed else None,
        a=[grids[i] for i in a_axis],
        s_axis=s_axis,
        a_axis=a_axis,
    )


def _log_trajectory(
    model: SurvivalModel, policy: Policy, horizon: int, space: _Space
) -> np.ndarray:
    """log P(τ|π) on the whole trajectory space (an array of shape ``space.shape``)."""
    log_trans = _log(model.dense_transitions())  # [a, s, s']
    log_pi = _log_x_policy(model, policy, horizon)  # [t, x, a]
    x = space.o if policy.over == "observation" and space.o is not None else space.s
    out = np.zeros(space.shape)
    out += _log(model.initial)[space.s[0]]
    if space.o is not None:
        log_obs = _log(model.observations.toarray())  # [s, o]
        for t in range(horizon + 1):
            out += log_obs[space.s[t], space.o[t]]
    for t in range(horizon):
        out += log_pi[t][x[t], space.a[t]]
        out += log_trans[space.a[t], space.s[t], space.s[t + 1]]
    return out


def _log_survival_given_trajectory(model: SurvivalModel, horizon: int, space: _Space) -> np.ndarray:
    """log P(Ā_T|τ) = Σ_{t=0}^{T-1} log p(sₜ, aₜ), broadcastable to ``space.shape``."""
    log_p = _log(model.survival)
    out = np.zeros((1,) * len(space.shape))
    for t in range(horizon):
        if log_p.ndim == 1:
            out = out + log_p[space.s[t]]
        else:
            out = out + log_p[space.s[t], space.a[t]]
    return out


def _expect(log_w: np.ndarray, f: np.ndarray) -> float:
    """Σ_τ w(τ) f(τ) over the support of w (0·f = 0, even where f = ±inf)."""
    support = np.isfinite(log_w)
    f = np.broadcast_to(f, log_w.shape)
    if np.any(f[support] == -np.inf):  # w(τ) > 0 (even if exp underflows) with f(τ) = −inf
        return -math.inf
    return float(np.sum(np.exp(log_w[support]) * f[support]))


def _kl(log_q: np.ndarray, log_p: np.ndarray) -> float:
    """Σ_τ Q log(Q/P) with 0 log 0 = 0 and +inf where Q > 0 = P."""
    support = np.isfinite(log_q)
    if np.any(~np.isfinite(log_p[support])):
        return math.inf
    return float(np.sum(np.exp(log_q[support]) * (log_q[support] - log_p[support])))


def _marginal(weights: np.ndarray, keep: tuple[int, ...]) -> np.ndarray:
    """Σ of ``weights`` over every axis of τ not in ``keep``."""
    return weights.sum(axis=tuple(i for i in range(weights.ndim) if i not in keep))


# -- public ---------------------------------------------------------------------------


def brute_force(
    model: SurvivalModel,
    policy,
    horizon: int,
    q_policy=None,
    *,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> BruteForce:
    """Every objective of the paper's variational argument, by literal enumeration of τ.

    Implements the sums of the paper's section "Maximization of Survival
    Probability by Variational Method" (the decomposition
    log P(Ā_T|π) = -F(Q, P_π) + KL(Q ‖ P(·|Ā_T,π)) and -F(P_π, P_π) = T·J_T(π)),
    with no recursion: each Σ_τ runs over all
    S^(T+1)·A^T·O^(T+1) trajectories (S^(T+1)·A^T when fully observed).

    Parameters
    ----------
    model : SurvivalModel
        A tiny model.
    policy : Policy or array
        π, read by :func:`~survival_em.core.policy.as_policy` (state or observation
        policy, stationary or time-varying over ``horizon`` steps).
    horizon : int
        T >= 1.
    q_policy : Policy or array, optional
        π_Q, defining Q(τ) = P(τ|π_Q) (the paper's restricted family
        Q(τ|π_Q)); when given, -F, both KL divergences and E_Q Σ log p are returned.
    max_trajectories : int
        Refuse models with more trajectories than this (default
        :data:`MAX_TRAJECTORIES` = 2e6).

    Returns
    -------
    BruteForce
        With, writing P(τ) = P(τ|π), R(τ) = log P(Ā_T|τ) = Σ_{t<T} log p(sₜ,aₜ),

        * log_survival          = log Σ_τ P(τ) e^{R(τ)}           (a logsumexp)
        * expected_log_reward   = Σ_τ P(τ) R(τ)
        * state_marginals[t, s] = Σ_τ P(τ) 1[sₜ = s]
        * posterior_marginals[t, s, a] = Σ_τ P(τ) e^{R(τ)} 1[sₜ = s, aₜ = a] / P(Ā_T|π)
        * neg_free_energy       = Σ_τ Q(τ) [R(τ) − log Q(τ) + log P(τ)]
        * kl_prior              = Σ_τ Q(τ) [log Q(τ) − log P(τ)]
        * kl_posterior          = Σ_τ Q(τ) [log Q(τ) − R(τ) − log P(τ) + log P(Ā_T|π)]
        * q_expected_log_reward = Σ_τ Q(τ) R(τ)

        Terms with Q(τ) = 0 are 0; Q(τ) > 0 = P(τ) makes both KL +inf and -F -inf.
        Survival 0 gives R(τ) = −inf (exact, in the extended reals); when P(Ā_T|π) = 0
        there is no posterior: its marginals are 0 and ``kl_posterior`` is +inf.

    Raises
    ------
    HorizonError
        ``horizon`` is not an integer >= 1, or there are more than
        ``max_trajectories`` trajectories.
    PolicyError
        A policy does not fit the model or the horizon.

    Notes
    -----
    The paper's Ā_T runs to A_{T+1}; its derivation sums t = 0 … T-1, which is
    the convention here (R(τ) has T terms; proofs/errata.md).  The o's of τ are
    enumerated whenever the model has observations, also for a state policy
    (where each Σₒ P(o|s) = 1 changes nothing but the count).

    References
    ----------
    Paper §II-B ("Maximization of Survival Probability by Variational Method"),
    the display ``eq:log_fe`` and the relation -F(P_π, P_π) = T·J_T(π);
    proofs/C1_decomposition.md and proofs/C8_jensen_gap.md.
    """
    horizon = _check_horizon_arg(horizon)
    pol = as_policy(model, policy)
    check_policy_horizon(pol, horizon)
    q_pol = None
    if q_policy is not None:
        q_pol = as_policy(model, q_policy)
        check_policy_horizon(q_pol, horizon)
    space = _space(model, horizon, max_trajectories)

    log_p_tau = _log_trajectory(model, pol, horizon, space)
    reward = np.broadcast_to(_log_survival_given_trajectory(model, horizon, space), space.shape)
    log_joint = log_p_tau + reward  # log P(Ā_T, τ|π)
    log_survival = float(logsumexp(log_joint))
    prior = np.exp(log_p_tau)
    if log_survival == -math.inf:  # sure death: no posterior; its marginals are reported as 0
        log_posterior = np.full(space.shape, -np.inf)
    else:
        log_posterior = log_joint - log_survival  # log P(τ|Ā_T, π)
    posterior = np.exp(log_posterior)
    state_marginals = np.stack([_marginal(prior, (i,)) for i in space.s_axis])
    posterior_marginals = np.stack(
        [_marginal(posterior, (i, j)) for i, j in zip(space.s_axis[:-1], space.a_axis, strict=True)]
    )
    result = BruteForce(
        log_survival=log_survival,
        expected_log_reward=_expect(log_p_tau, reward),
        state_marginals=state_marginals,
        posterior_marginals=posterior_marginals,
    )
    if q_pol is None:
        return result

    log_q = _log_trajectory(model, q_pol, horizon, space)
    kl_prior = _kl(log_q, log_p_tau)
    q_reward = _expect(log_q, reward)
    if math.isinf(kl_prior):
        neg_free_energy = -math.inf
    else:
        with np.errstate(invalid="ignore"):  # -inf - -inf off the support of Q, masked
            neg_free_energy = _expect(log_q, reward - log_q + log_p_tau)
    return result._replace(
        neg_free_energy=neg_free_energy,
        kl_prior=kl_prior,
        kl_posterior=_kl(log_q, log_posterior),  # +inf when P(Ā_T|π) = 0 (Q has support)
        q_expected_log_reward=q_reward,
    )


def best_deterministic(
    model: SurvivalModel,
    horizon: int,
    *,
    max_policies: int = MAX_POLICIES,
    max_trajectories: int = MAX_TRAJECTORIES,
    tie_atol: float = 1e-12,
    tie_rtol: float = 1e-12,
) -> BestDeterministic:
    """max T·J_T and max log P(Ā_T) over all A^(S·T) deterministic Markov state policies.

    Each policy d = (d₀, …, d_{T-1}), dₜ : S → A, is evaluated by the literal sum
    over τ.  Since πₜ(a|s) = 1[a = dₜ(s)], the sum over each aₜ keeps only
    aₜ = dₜ(sₜ), and each Σ_{oₜ} P(oₜ|sₜ) = 1, so it runs over the S^(T+1) state
    paths σ = (s₀, …, s_T):

        P(σ|d)   = P(s₀) ∏_{t=0}^{T-1} P(sₜ₊₁|sₜ, dₜ(sₜ)),
        T·J_T(d) = Σ_σ P(σ|d) Σ_{t=0}^{T-1} log p(sₜ, dₜ(sₜ)),
        log P(Ā_T|d) = log Σ_σ P(σ|d) ∏_{t=0}^{T-1} p(sₜ, dₜ(sₜ)),

    vectorised over paths and chunks of policies (no recursion).

    Parameters
    ----------
    model : SurvivalModel
        A tiny model (observations, if any, are irrelevant to state policies).
    horizon : int
        T >= 1.
    max_policies : int
        Refuse when A^(S·T) exceeds this (default :data:`MAX_POLICIES` = 1e6).
    max_trajectories : int
        Refuse when S^(T+1) exceeds this (default :data:`MAX_TRAJECTORIES`).
    tie_atol, tie_rtol : float
        Values within ``tie_atol + tie_rtol·|max|`` of the max are ties (default
        1e-12 each: equal in exact arithmetic, different in the last bits).

    Returns
    -------
    BestDeterministic
        Both maxima; each policy is the lexicographically first (in the order of
        ``actions.ravel()`` for ``actions`` of shape ``(T, S)``) among the ties.

    Raises
    ------
    HorizonError
        ``horizon`` is not an integer >= 1, or the enumeration is too large.
    """
    horizon = _check_horizon_arg(horizon)
    n_s, n_a = model.n_states, model.n_actions
    n_policies = n_a ** (n_s * horizon)
    if n_policies > max_policies:
        raise HorizonError(
            f"`horizon` is {horizon}: A^(S·T) = {n_policies} deterministic policies exceeds "
            f"`max_policies` = {max_policies}"
        )
    n_paths = n_s ** (horizon + 1)
    if n_paths > max_trajectories:
        raise HorizonError(
            f"`horizon` is {horizon}: S^(T+1) = {n_paths} state paths exceeds "
            f"`max_trajectories` = {max_trajectories}"
        )
    paths = np.indices((n_s,) * (horizon + 1)).reshape(horizon + 1, n_paths)  # [t, path]
    log_trans = _log(model.dense_transitions())
    log_p = _log(model.survival)
    log_init = _log(model.initial)[paths[0]]  # [path]

    j_values = np.empty(n_policies)
    s_values = np.empty(n_policies)
    chunk = max(1, _CHUNK // n_paths)
    digits = (n_a,) * (n_s * horizon)
    for start in range(0, n_policies, chunk):
        stop = min(start + chunk, n_policies)
        d = np.stack(np.unravel_index(np.arange(start, stop), digits), axis=-1)
        d = d.reshape(stop - start, horizon, n_s)  # [policy, t, s], lexicographic order
        log_path = np.broadcast_to(log_init, (stop - start, n_paths)).copy()
        reward = np.zeros((stop - start, n_paths))
        for t in range(horizon):
            a_t = d[:, t, paths[t]]  # [policy, path]
            log_path += log_trans[a_t, paths[t], paths[t + 1]]
            reward += log_p[paths[t]] if log_p.ndim == 1 else log_p[paths[t], a_t]
        weight = np.exp(log_path)  # exactly 0 off the support
        on = np.isfinite(log_path)
        with np.errstate(invalid="ignore"):  # 0·(−inf) off the support, masked to 0
            contrib = np.where(on, weight * reward, 0.0)
        contrib[on & (reward == -np.inf)] = -np.inf  # survival 0 on a path of positive weight
        j_values[start:stop] = np.sum(contrib, axis=1)
        s_values[start:stop] = logsumexp(log_path + reward, axis=1)

    def pick(values: np.ndarray) -> tuple[float, Policy]:
        best = float(np.max(values))
        k = int(np.flatnonzero(values >= best - (tie_atol + tie_rtol * abs(best)))[0])
        actions = np.array(np.unravel_index(k, digits)).reshape(horizon, n_s)
        return best, deterministic_policy(model, actions)

    j_best, j_policy = pick(j_values)
    s_best, s_policy = pick(s_values)
    return BestDeterministic(j_best, j_policy, s_best, s_policy)
