"""Exact-posterior EM for stationary memoryless observation policies and finite-state controllers.

Planning as inference (Toussaint & Storkey 2006) for the class π(a|o): maximise
log P(Ā_T | π) by EM with the exact posterior P(τ | Ā_T, π^k) over the trajectories
τ = (s₀, o₀, a₀, …, s_{T−1}, o_{T−1}, a_{T−1}) of the process with death.

E-step: the expected counts
----------------------------
With αₜ(s) = P(sₜ = s, A₁ = … = Aₜ = 1 | π) (the forward messages, log fₜ + log S(t)) and
βₜ(s) = P(Aₜ₊₁ = … = A_T = 1 | sₜ = s, π) (the backward messages, β_T = 1), the joint
factorises at step t (the future depends on (sₜ, aₜ) only, not on oₜ):

    P(sₜ = s, oₜ = o, aₜ = a, Ā_T | π) = αₜ(s) P(o|s) π(a|o) p(s,a) Σ_{s'} P(s'|s,a) βₜ₊₁(s'),

so, with wₜ(s,a) = αₜ(s) p(s,a) (Pβₜ₊₁)(s,a) / P(Ā_T),

    n(o,a) = Σ_{t<T} P(oₜ = o, aₜ = a | Ā_T, π) = π(a|o) Σ_s P(o|s) Σ_{t<T} wₜ(s,a),
    Σ_{o,a} n(o,a) = T   (each step has exactly one (o, a)).

Everything runs in log space: L(s,a) = log Σₜ wₜ(s,a) by ``logaddexp`` over t, then
log n(o,a) = log π(a|o) + log Σ_s exp(log P(o|s) + L(s,a)), each (o, a) shifted by its own
maximum. There is no division by π(a|s) (no 0/0) and nothing is clamped to eps: π(a|o) = 0
gives log n = −∞, n = 0 exactly.

M-step
------
The EM bound log P(Ā_T | π') ≥ log P(Ā_T | π^k) + Q(π') − Q(π^k) holds for every π', with
Q(π') = Σ_{o,a} n(o,a) log π'(a|o) (the part of E_post log P(τ, Ā_T | π') that depends on π').
Its maximiser is π^{k+1}(a|o) = n(o,a) / Σ_a n(o,a) (Gibbs), computed as
exp(log n − logsumexp_a log n). A row with Σ_a n(o,a) = 0 (o is never seen at t < T under
π^k) contributes 0 to Q whatever π'(·|o) is, so keeping π^k's row leaves Q(π^{k+1}) at its
maximum and the bound, hence log P(Ā_T | π^{k+1}) ≥ log P(Ā_T | π^k), intact. A deterministic
π is a fixed point: n(o,a) = 0 wherever π(a|o) = 0.

Controllers
-----------
An N-node controller π(a, n'|n, o) is the memoryless observation policy π(j|y), y = o·N + n,
j = a·N + n', of :func:`survival_em.pomdp.fsc.product_chain` (``table[n, o, a, n'] =
probs[o·N + n, a·N + n']``, :func:`survival_em.pomdp.fsc.controller_policy`), so
:func:`controller_posterior_em` is :func:`observation_posterior_em` on the product chain.
The uniform controller is a symmetric fixed point (its nodes are never told apart), hence
the random default start.

References
----------
M. Toussaint, A. Storkey, "Probabilistic inference for solving discrete and continuous
state Markov decision processes", ICML 2006.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from survival_em.core import backups as bk
from survival_em.core.checks import check_horizon
from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.core.policy import (
    Policy,
    as_policy,
    check_policy_horizon,
    observation_policy,
    table_probs_at,
)
from survival_em.mdp.inference import backward_messages, evaluate, forward_messages
from survival_em.pomdp.fsc import Controller, _check_controller, controller_policy, product_chain
from survival_em.pomdp.gradient import _observation_matrix

__all__ = [
    "ObservationEMRecord",
    "ObservationEMResult",
    "ControllerEMResult",
    "posterior_observation_counts",
    "observation_posterior_em",
    "controller_posterior_em",
]

#: Relative tolerance of the ``monotone`` flag: a step may lower log P by 1e-12·max(1, |log P|).
MONOTONE_RTOL = 1e-12


class ObservationEMRecord(NamedTuple):
    """One EM iteration k, π^k → π^{k+1}.

    iteration: k (0-based).
    e_step_value: log P(Ā_T | π^k), from the E-step's forward messages.
    log_survival: log P(Ā_T | π^{k+1}), by :func:`~survival_em.mdp.inference.evaluate`.
    max_policy_change: max_{o,a} |π^{k+1}(a|o) − π^k(a|o)|.
    """

    iteration: int
    e_step_value: float
    log_survival: float
    max_policy_change: float


class ObservationEMResult(NamedTuple):
    """probs: the final π(a|o), ``(O, A)`` (read-only); history: one
    :class:`ObservationEMRecord` per iteration; converged: ``max_policy_change`` ≤ ``tol``
    at the last iteration; monotone: log P(Ā_T | π^k), k = 0 … K, never fell by more than
    :data:`MONOTONE_RTOL`·max(1, |log P|)."""

    probs: np.ndarray
    history: list
    converged: bool
    monotone: bool


class ControllerEMResult(NamedTuple):
    """controller: the final :class:`~survival_em.pomdp.fsc.Controller`; history, converged,
    monotone: as in :class:`ObservationEMResult`, on the product chain."""

    controller: Controller
    history: list
    converged: bool
    monotone: bool


def _as_observation_policy(model: SurvivalModel, policy) -> Policy:
    pol = as_policy(model, policy) if isinstance(policy, Policy) else observation_policy(model, policy)
    if pol.over != "observation":
        raise PolicyError(f"`policy` is over {pol.over}s: expected an observation policy")
    return pol


def _log_obs_sum(obs, log_x: np.ndarray) -> np.ndarray:
    """log Σ_s P(o|s) exp(log_x[s, a]) as ``(O, A)``, each (o, a) shifted by its own maximum."""
    rows = np.repeat(np.arange(obs.shape[0]), np.diff(obs.indptr))
    terms = log_x[rows] + bk.log_of(obs.data)[:, None]  # one row per non-zero P(o|s)
    top = np.full((obs.shape[1], log_x.shape[1]), -np.inf)
    np.maximum.at(top, obs.indices, terms)
    shift = np.where(np.isfinite(top), top, 0.0)
    acc = np.zeros_like(top)
    np.add.at(acc, obs.indices, np.exp(terms - shift[obs.indices]))
    return bk.log_of(acc) + shift


def _log_counts(model: SurvivalModel, pol: Policy, horizon: int) -> tuple[np.ndarray, float]:
    """(log n(o,a), log P(Ā_T | π)); see the module docstring."""
    obs = _observation_matrix(model)
    fwd = forward_messages(model, pol, horizon)
    log_beta = backward_messages(model, pol, horizon)
    log_total = float(fwd.log_survival_curve[-1])
    acc = np.full((model.n_states, model.n_actions), -np.inf)  # L(s,a), or log n when time-varying
    if pol.time_varying:
        acc = np.full((model.n_observations, model.n_actions), -np.inf)
    for t in range(horizon):
        log_alpha = fwd.log_filtered[t] + fwd.log_survival_curve[t]
        log_w = log_alpha[:, None] + bk.log_q_values(model, log_beta[t + 1]) - log_total
        if pol.time_varying:
            log_w = bk.log_of(table_probs_at(pol, t)) + _log_obs_sum(obs, log_w)
        np.logaddexp(acc, log_w, out=acc)
    if not pol.time_varying:
        acc = bk.log_of(table_probs_at(pol, 0)) + _log_obs_sum(obs, acc)
    return acc, log_total


def posterior_observation_counts(model: SurvivalModel, policy, horizon: int) -> np.ndarray:
    """n(o,a) = Σ_{t<T} P(oₜ = o, aₜ = a | Ā_T, π), the E-step of :func:`observation_posterior_em`.

    Parameters
    ----------
    model : SurvivalModel
        A fully observed model reads o = s.
    policy : array (O, A) or Policy
        π(a|o): an ``(O, A)`` probability table, or an observation :class:`Policy`
        (stationary or time-varying over ``horizon`` steps, probabilities or actions).
    horizon : int
        T ≥ 1.

    Returns
    -------
    ndarray (O, A)
        n(o,a) ≥ 0 with Σ_{o,a} n(o,a) = T; the formula of the module docstring.
    """
    horizon = check_horizon(horizon)
    pol = _as_observation_policy(model, policy)
    check_policy_horizon(pol, horizon)
    return np.exp(_log_counts(model, pol, horizon)[0])


def _check_probs(name: str, x, shape: tuple[int, ...], event_axes: int = 1) -> np.ndarray:
    """A table whose last ``event_axes`` axes hold a distribution, checked entry by entry
    (nothing is renormalised)."""
    p = np.array(x, dtype=np.float64)
    if p.shape != shape:
        raise PolicyError(f"`{name}` has shape {p.shape}: expected {shape}")
    bad = ~np.isfinite(p) | (p < 0)
    if bad.any():
        idx = np.unravel_index(int(np.flatnonzero(bad)[0]), shape)
        raise PolicyError(f"`{name}[{', '.join(map(str, idx))}]` is {float(p[idx])!r}: "
                          "probabilities are finite and >= 0")
    sums = p.sum(axis=tuple(range(-event_axes, 0)))
    worst = np.unravel_index(int(np.argmax(np.abs(sums - 1.0))), sums.shape)
    if abs(sums[worst] - 1.0) > ROW_SUM_ATOL:
        raise PolicyError(f"`{name}[{', '.join(map(str, worst))}]` sums to {float(sums[worst])!r}, "
                          f"not 1 (atol {ROW_SUM_ATOL:g}; nothing is renormalised)")
    return p


def _check_loop_args(horizon, iterations, tol) -> int:
    horizon = check_horizon(horizon)
    if isinstance(iterations, bool) or not isinstance(iterations, int | np.integer) or iterations < 1:
        raise HorizonError(f"`iterations` is {iterations!r}: expected an integer >= 1")
    if not (isinstance(tol, float | int) and np.isfinite(tol) and tol >= 0):
        raise HorizonError(f"`tol` is {tol!r}: expected a finite number >= 0")
    return horizon


def _monotone(values: list[float]) -> bool:
    return all(b >= a - MONOTONE_RTOL * max(1.0, abs(a)) for a, b in zip(values, values[1:], strict=False))


def _em_loop(model: SurvivalModel, horizon: int, probs: np.ndarray, iterations: int, tol: float):
    # log P(Ā_T | π^{k+1}) of record k is the E-step value of iteration k + 1 (the same forward
    # recursion), so only the last record needs its own evaluation.
    steps: list[tuple[int, float, float]] = []
    converged = False
    for k in range(iterations):
        pol = Policy(probs, "observation", model.n_actions)
        log_n, log_before = _log_counts(model, pol, horizon)
        log_z = bk.logsumexp_actions(log_n)
        seen = np.isfinite(log_z)  # Σ_a n(o,a) > 0; the other rows keep π^k (module docstring)
        new = probs.copy()
        new[seen] = np.exp(log_n[seen] - log_z[seen, None])
        new.flags.writeable = False
        change = float(np.max(np.abs(new - probs)))
        steps.append((k, log_before, change))
        probs = new
        if change <= tol:
            converged = True
            break
    last = evaluate(model, Policy(probs, "observation", model.n_actions), horizon).log_survival
    afters = [b for _, b, _ in steps[1:]] + [last]
    history = [ObservationEMRecord(k, before, after, change)
               for (k, before, change), after in zip(steps, afters, strict=True)]
    values = [history[0].e_step_value] + [r.log_survival for r in history]
    return probs, history, converged, _monotone(values)


def observation_posterior_em(model: SurvivalModel, horizon: int, iterations: int = 50, *,
                             initial=None, tol: float = 0.0) -> ObservationEMResult:
    """Exact-posterior EM over stationary memoryless policies π(a|o), maximising log P(Ā_T | π).

    π^{k+1}(a|o) = n(o,a) / Σ_a n(o,a), n from :func:`posterior_observation_counts` at π^k
    (rows with Σ_a n = 0 keep π^k's row); log P(Ā_T | π^k) does not decrease
    (module docstring).

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T ≥ 1.
    iterations : int
        K ≥ 1, the most iterations run.
    initial : array (O, A) or Policy, optional
        π⁰, rows on the simplex within 1e-12 (a stationary observation Policy is also
        accepted); uniform by default.
    tol : float
        Stop once ``max_policy_change`` ≤ tol (0: only at an exact fixed point).

    Returns
    -------
    ObservationEMResult
    """
    horizon = _check_loop_args(horizon, iterations, tol)
    shape = (model.n_observations, model.n_actions)
    if initial is None:
        probs = np.full(shape, 1.0 / model.n_actions)
    elif isinstance(initial, Policy):
        pol = _as_observation_policy(model, initial)
        if pol.time_varying:
            raise PolicyError("`initial` is time-varying: the EM is over stationary policies")
        probs = _check_probs("initial", table_probs_at(pol, 0), shape)
    else:
        probs = _check_probs("initial", initial, shape)
    probs.flags.writeable = False
    return ObservationEMResult(*_em_loop(model, horizon, probs, int(iterations), float(tol)))


def controller_posterior_em(model: SurvivalModel, horizon: int, n_nodes: int, iterations: int = 50, *,
                            initial=None, seed=0, tol: float = 0.0) -> ControllerEMResult:
    """Exact-posterior EM over N-node controllers π(a, n'|n, o): :func:`observation_posterior_em`
    on :func:`~survival_em.pomdp.fsc.product_chain` ``(model, N)``.

    Parameters
    ----------
    model, horizon, iterations, tol
        As in :func:`observation_posterior_em`.
    n_nodes : int
        N ≥ 1.
    initial : Controller or array (N, O, A, N), optional
        π⁰(a, n'|n, o) (``table[n, o, a, n']``); a Controller keeps its ν(n₀), an array
        gets ν = δ₀. Default: each row ``table[n, o]`` a Dirichlet(1) draw over the A·N
        pairs from ``numpy.random.default_rng(seed)``, ν = δ₀.
    seed : int or numpy.random.Generator
        For the default start only.

    Returns
    -------
    ControllerEMResult
        ``history``: log P(Ā_T) on the product chain, equal to
        :func:`~survival_em.pomdp.fsc.fsc_evaluate` of the controller.
    """
    horizon = _check_loop_args(horizon, iterations, tol)
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int | np.integer) or n_nodes < 1:
        raise PolicyError(f"`n_nodes` is {n_nodes!r}: expected an integer >= 1")
    n = int(n_nodes)
    shape = (n, model.n_observations, model.n_actions, n)
    if initial is None:
        rows = np.random.default_rng(seed).dirichlet(np.ones(shape[2] * n), size=shape[:2])
        ctrl = Controller(rows.reshape(shape), np.eye(n)[0])
    else:
        is_ctrl = isinstance(initial, Controller)
        table = _check_probs("initial.table" if is_ctrl else "initial",
                             initial.table if is_ctrl else initial, shape, event_axes=2)
        ctrl = Controller(table, initial.initial_node if is_ctrl else np.eye(n)[0])
    ctrl = _check_controller(model, ctrl)
    chain = product_chain(model, n, ctrl.initial_node)
    probs = np.array(controller_policy(model, ctrl).table)
    probs.flags.writeable = False
    probs, history, converged, monotone = _em_loop(chain, horizon, probs, int(iterations), float(tol))
    table = np.transpose(probs.reshape(shape[1], n, shape[2], n), (1, 0, 2, 3)).copy()
    table.flags.writeable = False
    return ControllerEMResult(Controller(table, ctrl.initial_node), history, converged, monotone)
