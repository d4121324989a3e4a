"""Finite-state controllers (FSCs): N memory nodes, exact value, −F(φ, θ) and its gradient.

An N-node controller reads the observation and its own node and draws the action and
the next node jointly:

    n₀ ~ ν                       (fixed, not learned; default ν = δ₀, i.e. n₀ = 0)
    oₜ ~ P(·|sₜ),   (aₜ, nₜ₊₁) ~ π(a, n' | nₜ, oₜ),   sₜ₊₁ ~ P(·|sₜ, aₜ),

with π(a, n' | n, o) = softmax over the A·N pairs of the logits φ[n, o, a, n']
(``table[n, o, a, n']``). N = 1 is the memoryless policy of :mod:`survival_em.pomdp.gradient`.

Trajectories and the bound
--------------------------
The controller's trajectory is τ = (s₀, n₀, o₀, a₀, n₁, s₁, …, s_T, n_T, o_T): the nodes are
part of τ, so KL(Q_φ ‖ P_θ) is the KL over these augmented trajectories,

    KL = Σₜ E_φ[ log π_φ(aₜ, nₜ₊₁ | nₜ, oₜ) − log π_θ(aₜ, nₜ₊₁ | nₜ, oₜ) ],

and −F(φ, θ) = T·J_T(φ) − KL ≤ log P(Ā_T | θ) (the decomposition C1 on the product chain
below). At φ = θ it is T·J_T(θ) (C4), and the parametric C5 argument applies unchanged.

Recursions with (S, N) arrays
-----------------------------
The process (sₜ, nₜ) is a Markov chain on S·N states. Rather than building it, every
recursion runs on (S, N) arrays and calls the model's own sparse operators N times a
step (work N·nnz(P) per step; the product chain's matrix would hold N²·nnz(P)). With
π(a, n'|s, n) = Σ_o P(o|s) π(a, n'|n, o), L = log π_φ − log π_θ and
κ(s, n) = Σ_o P(o|s) KL(π_φ(·|n, o) ‖ π_θ(·|n, o)):

    d₀(s, n) = P(s₀=s) ν(n),
    dₜ₊₁(s', n') = Σ_{s,a} P(s'|s,a) Σ_n π_φ(a, n'|s, n) dₜ(s, n),
    U_T = 0,   qₜ(s, a, n') = r(s,a) + Σ_{s'} P(s'|s,a) Uₜ₊₁(s', n'),
    Uₜ(s, n) = Σ_{a,n'} π_φ(a, n'|s, n) qₜ(s, a, n') − κ(s, n),
    −F(φ, θ) = Σ_s P(s₀=s) Σ_n ν(n) U₀(s, n),

and, exactly as in :mod:`survival_em.pomdp.gradient` (the −log π_φ term's own derivative
Σ π ∂log π = 0 drops out, the softmax Jacobian gives the centring),

    ∂(−F)/∂φ[n,o,j] = π_φ(j|n,o) [M(n,o,j) − Σ_{j'} π_φ(j'|n,o) M(n,o,j')],   j = (a, n'),
    M(n,o,(a,n')) = Σₜ Σ_s P(o|s) dₜ(s,n) qₜ(s,a,n') − ρ(n,o) L(n,o,(a,n')),
    ρ(n,o) = Σₜ Σ_s P(o|s) dₜ(s,n).

The gauge (a shift of φ[n, o, :, :]) is fixed by the warm start as in
:mod:`survival_em.pomdp.gradient`, and the E-step's rows are rescaled by √ρ(n, o) as there.
Memory: the (T, S, N) table of dₜ.

The product chain
-----------------
:func:`product_chain` builds the same process as a :class:`~survival_em.core.model.SurvivalModel`
on states x = s·N + n, actions j = a·N + n', observations y = o·N + n:
P(x'|x, j) = P(s'|s,a) 1[n'' = n'], P(y|x) = P(o|s) 1[n_y = n], p(x, j) = p(s, a),
P(x₀) = P(s₀) ν(n₀); :func:`controller_policy` is the controller as an observation policy
π(j|y) there. Its trajectories are the augmented τ above, so every quantity of the
package (evaluate, free_energy, oracle.brute_force) applies to controllers through it;
the tests use it as the independent reference for the (S, N) recursions.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.special import log_softmax

from survival_em.core import backups as bk
from survival_em.core.checks import check_horizon
from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import Policy
from survival_em.core.scan import CompensatedSum
from survival_em.pomdp.ascent import _Family, _inner_options, _lbfgs_ascent
from survival_em.pomdp.gradient import GradientEStep, NegFreeEnergy, _observation_matrix

__all__ = [
    "Controller",
    "FSCEvaluation",
    "controller",
    "fsc_evaluate",
    "fsc_neg_free_energy_and_grad",
    "fsc_e_step",
    "product_chain",
    "controller_policy",
]


class Controller(NamedTuple):
    """A finite-state controller.

    table: π(a, n' | n, o) as ``(N, O, A, N)`` (``table[n, o, a, n']``), each ``table[n, o]``
        summing to 1 over (a, n').
    initial_node: ν(n₀), shape (N,).
    """

    table: np.ndarray
    initial_node: np.ndarray

    @property
    def n_nodes(self) -> int:
        return int(self.table.shape[0])


class FSCEvaluation(NamedTuple):
    """Exact value of a controller over a horizon T.

    log_survival: log P(Ā_T | π) (log-space scaled forward filter).
    expected_log_reward: T·J_T(π) = E_π Σ_{t<T} log p(sₜ, aₜ) (process without death).
    """

    log_survival: float
    expected_log_reward: float


# -- construction and validation ----------------------------------------------------------


def _initial_node(n_nodes: int, initial_node) -> np.ndarray:
    if initial_node is None:
        nu = np.zeros(n_nodes)
        nu[0] = 1.0
        return nu
    nu = np.asarray(initial_node, dtype=np.float64)
    if nu.shape != (n_nodes,) or not np.all(np.isfinite(nu)) or np.any(nu < 0):
        raise PolicyError(f"`initial_node` is {nu!r}: expected {n_nodes} finite probabilities >= 0")
    if abs(nu.sum() - 1.0) > 1e-12:
        raise PolicyError(f"`initial_node` sums to {float(nu.sum())!r}, not 1 (nothing is renormalised)")
    return nu


def _check_fsc_logits(model: SurvivalModel, name: str, x, n_nodes: int | None = None) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    o, a = model.n_observations, model.n_actions
    if arr.ndim != 4 or arr.shape[1:3] != (o, a) or arr.shape[0] != arr.shape[3] or (
            n_nodes is not None and arr.shape[0] != n_nodes):
        n = "N" if n_nodes is None else n_nodes
        raise PolicyError(f"`{name}` has shape {arr.shape}: expected ({n}, {o}, {a}, {n}) logits "
                          "φ[n, o, a, n']")
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = ", ".join(map(str, np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape)))
        raise PolicyError(f"`{name}[{idx}]` is {float(arr[bad][0])!r}: logits must be finite")
    return arr


def _joint_log_softmax(logits: np.ndarray) -> np.ndarray:
    """log π(a, n'|n, o): log-softmax over the last two axes of ``(N, O, A, N)``."""
    n, o, a, _ = logits.shape
    return log_softmax(logits.reshape(n, o, a * n), axis=-1).reshape(logits.shape)


def controller(model: SurvivalModel, logits, initial_node=None) -> Controller:
    """The controller π(a, n'|n, o) = softmax over (a, n') of ``logits[n, o]``; ν default δ₀."""
    arr = _check_fsc_logits(model, "logits", logits)
    table = np.exp(_joint_log_softmax(arr))
    table.flags.writeable = False
    return Controller(table, _initial_node(arr.shape[0], initial_node))


def _check_controller(model: SurvivalModel, ctrl: Controller) -> Controller:
    table = np.asarray(ctrl.table, dtype=np.float64)
    n = table.shape[0] if table.ndim == 4 else None
    if n is None or table.shape != (n, model.n_observations, model.n_actions, n):
        raise PolicyError(f"`controller.table` has shape {table.shape}: expected (N, "
                          f"{model.n_observations}, {model.n_actions}, N)")
    bad = ~np.isfinite(table) | (table < 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        idx = ", ".join(map(str, np.unravel_index(k, table.shape)))
        raise PolicyError(f"`controller.table[{idx}]` is {float(table.ravel()[k])!r}: "
                          "probabilities are finite and >= 0")
    err = np.abs(table.sum(axis=(2, 3)) - 1.0)
    if err.max() > 1e-12:
        idx = np.unravel_index(int(np.argmax(err)), err.shape)
        raise PolicyError(f"`controller.table[{idx[0]}, {idx[1]}]` sums to "
                          f"{float(table[idx].sum())!r}, not 1 (nothing is renormalised)")
    return Controller(table, _initial_node(n, ctrl.initial_node))


def _state_joint(model: SurvivalModel, obs: sp.csr_array, x: np.ndarray) -> np.ndarray:
    """Σ_o P(o|s) x[n, o, ...] as ``(S, N, ...)``."""
    n, o = x.shape[:2]
    rest = x.shape[2:]
    flat = np.moveaxis(x, 1, 0).reshape(o, -1)
    return np.asarray(obs @ flat).reshape((model.n_states, n) + rest)


def _observation_sum(obs: sp.csr_array, x: np.ndarray) -> np.ndarray:
    """Σ_s P(o|s) x[s, n, ...] as ``(N, O, ...)``."""
    s, n = x.shape[:2]
    rest = x.shape[2:]
    out = np.asarray(obs.T @ x.reshape(s, -1)).reshape((obs.shape[1], n) + rest)
    return np.moveaxis(out, 0, 1)


def _push(model: SurvivalModel, d: np.ndarray, pi_s: np.ndarray) -> np.ndarray:
    """dₜ₊₁(s', n') = Σ_{s,a} P(s'|s,a) Σ_n π(a, n'|s, n) d(s, n), ``pi_s`` of shape (S, N, A, N)."""
    summed = np.einsum("sn,snam->sam", d, pi_s)  # (S, A, N'): the N' columns of one product
    return bk.push_forward(model, summed)


def _next_values(model: SurvivalModel, u: np.ndarray) -> np.ndarray:
    """Σ_{s'} P(s'|s,a) U(s', n') as (S, A, N')."""
    return bk.expected_next(model, np.ascontiguousarray(u))  # one read of P, N' columns


# -- exact evaluation ----------------------------------------------------------------------


def fsc_evaluate(model: SurvivalModel, ctrl: Controller, horizon: int) -> FSCEvaluation:
    """Exact log P(Ā_T | π) and T·J_T(π) of a finite-state controller.

    The recursions of :func:`~survival_em.mdp.inference.evaluate` on (S, N) arrays:

        dₜ₊₁(s',n') = Σ_{s,a} P(s'|s,a) Σ_n π(a,n'|s,n) dₜ(s,n),     d₀ = P(s₀) ν,
        T·J_T = Σₜ Σ_{s,n,a,n'} dₜ(s,n) π(a,n'|s,n) r(s,a),
        log wₜ = log fₜ(s,n) + log π(a,n'|s,n) + r(s,a),   log cₜ = log Σ exp log wₜ,
        log fₜ₊₁(s',n') = log Σ_{s,a} P(s'|s,a) Σ_n exp log wₜ(s,n,a,n') − log cₜ,
        log P(Ā_T) = Σₜ log cₜ,

    fₜ(s, n) = P(sₜ, nₜ | A₁ = … = Aₜ = 1), all in log space (no underflow at large T).
    """
    horizon = check_horizon(horizon)
    ctrl = _check_controller(model, ctrl)
    obs = _observation_matrix(model)
    probs = _state_joint(model, obs, ctrl.table)  # π(a, n'|s, n), (S, N, A, N)
    # log π(a, n'|s, n) laid out as [n, n', s, a], so each (n, n') slice is a contiguous (S, A)
    log_probs = np.ascontiguousarray(np.transpose(bk.log_of(probs), (1, 3, 0, 2)))
    # Σ_{a,n'} π r per (s, n), in the extended reals: 0·(−inf) = 0 (sure death, r = −inf)
    pi_a = probs.sum(axis=3)
    with np.errstate(invalid="ignore"):  # the 0·(−inf) that np.where discards
        step_reward = np.where(pi_a > 0, pi_a * model.reward[:, None, :], 0.0).sum(axis=2)
    n_nodes = ctrl.n_nodes
    d = model.initial[:, None] * ctrl.initial_node[None, :]
    log_f = bk.log_of(d)
    reward_total, log_s = CompensatedSum(), CompensatedSum()
    for t in range(horizon):
        live = d > 0
        reward_total.add(float(np.sum(d[live] * step_reward[live])))
        # log Σ_n exp(log fₜ(s,n) + log π(a,n'|s,n)) + r(s,a), as [n', s, a], exactly (logaddexp)
        lw = log_f[:, 0][None, :, None] + log_probs[0]
        for n in range(1, n_nodes):
            np.logaddexp(lw, log_f[:, n][None, :, None] + log_probs[n], out=lw)
        lw += model.reward[None]
        log_c = bk.log_total(lw)
        log_s.add(log_c)
        if t + 1 < horizon:
            d = _push(model, d, probs)
            log_f = np.stack([bk.log_push_forward(model, lw[m]) for m in range(n_nodes)],
                             axis=1) - log_c
    return FSCEvaluation(log_survival=log_s.value, expected_log_reward=reward_total.value)


# -- −F and its gradient -------------------------------------------------------------------


def fsc_neg_free_energy_and_grad(model: SurvivalModel, phi, theta, horizon: int, *,
                                 initial_node=None, want_grad: bool = True) -> NegFreeEnergy:
    """Exact −F(φ, θ) = T·J_T(φ) − KL(P_φ ‖ P_θ) over augmented trajectories, and ∂(−F)/∂φ.

    Parameters
    ----------
    model : SurvivalModel
    phi, theta : array (N, O, A, N)
        Logits φ[n, o, a, n'] of the variational and the prior controller.
    horizon : int
    initial_node : array (N,), optional
        ν(n₀), fixed; default n₀ = 0.
    want_grad : bool
        False: the value only.

    Returns
    -------
    NegFreeEnergy
        The recursions of the module docstring.
    """
    horizon = check_horizon(horizon)
    phi = _check_fsc_logits(model, "phi", phi)
    theta = _check_fsc_logits(model, "theta", theta, phi.shape[0])
    nu = _initial_node(phi.shape[0], initial_node)
    obs = _observation_matrix(model)
    log_pi = _joint_log_softmax(phi)
    pi = np.exp(log_pi)
    log_ratio = log_pi - _joint_log_softmax(theta)  # L(n, o, a, n')
    pi_s = _state_joint(model, obs, pi)  # (S, N, A, N')
    kappa = _state_joint(model, obs, np.sum(pi * log_ratio, axis=(2, 3)))  # (S, N)
    reward = model.reward
    d = None
    if want_grad:
        d = np.empty((horizon, model.n_states, phi.shape[0]))
        d[0] = model.initial[:, None] * nu[None, :]
        for t in range(horizon - 1):
            d[t + 1] = _push(model, d[t], pi_s)
    u = np.zeros((model.n_states, phi.shape[0]))
    acc = np.zeros_like(pi_s) if want_grad else None
    for t in range(horizon - 1, -1, -1):
        q = reward[:, :, None] + (_next_values(model, u) if t + 1 < horizon else 0.0)  # (S, A, N')
        if want_grad:
            acc += d[t][:, :, None, None] * q[:, None]
        u = np.einsum("snam,sam->sn", pi_s, q) - kappa
    value = float(model.initial @ (u @ nu))
    if not want_grad:
        return NegFreeEnergy(value, None)
    rho = _observation_sum(obs, d.sum(axis=0))  # (N, O)
    m = _observation_sum(obs, acc) - rho[:, :, None, None] * log_ratio
    grad = pi * (m - np.sum(pi * m, axis=(2, 3), keepdims=True))
    return NegFreeEnergy(value, grad, rho)


def fsc_e_step(model: SurvivalModel, theta, horizon: int, *, initial_node=None,
               maxiter: int | None = None, gtol: float | None = None, ftol: float | None = None,
               maxfun: int | None = None, precondition: bool | None = None) -> GradientEStep:
    """The parametric E-step for controllers: L-BFGS-B on :func:`fsc_neg_free_energy_and_grad`,
    warm-started at φ = θ; stopping rules as in :func:`survival_em.pomdp.gradient_em.gradient_e_step`."""
    horizon = check_horizon(horizon)
    theta = _check_fsc_logits(model, "theta", theta)
    opts = _inner_options(None, maxiter=maxiter, gtol=gtol, ftol=ftol, maxfun=maxfun,
                          precondition=precondition)
    return _lbfgs_ascent(lambda x, g: fsc_neg_free_energy_and_grad(
        model, x, theta, horizon, initial_node=initial_node, want_grad=g), theta, opts)


def _family(model: SurvivalModel, horizon: int, n_nodes: int, opts: Mapping[str, Any]) -> _Family:
    """The controller class for :func:`survival_em.pomdp.gradient_em.gradient_em` (n₀ = 0)."""

    def record(theta):
        ctrl = controller(model, theta)
        neg_f = fsc_neg_free_energy_and_grad(model, theta, theta, horizon, want_grad=False).value
        ev = fsc_evaluate(model, ctrl, horizon)
        return neg_f, ev.expected_log_reward, ev.log_survival, ev.log_survival - ev.expected_log_reward

    return _Family(
        e_step=lambda theta: _lbfgs_ascent(lambda x, g: fsc_neg_free_energy_and_grad(
            model, x, theta, horizon, want_grad=g), theta, opts),
        record=record,
        probs=lambda theta: np.exp(_joint_log_softmax(theta)),
        policy=lambda theta: controller(model, theta),
    )


# -- the product chain (a SurvivalModel; for tiny models and tests) --------------------------


def product_chain(model: SurvivalModel, n_nodes: int, initial_node=None) -> SurvivalModel:
    """The (state, node) chain as a POMDP with S·N states, A·N actions, O·N observations.

    Indices x = s·N + n, j = a·N + n', y = o·N + n (see the module docstring); a fully
    observed model gets P(o|s) = 1[o = s].
    """
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int | np.integer) or n_nodes < 1:
        raise PolicyError(f"`n_nodes` is {n_nodes!r}: expected an integer >= 1")
    n = int(n_nodes)
    nu = _initial_node(n, initial_node)
    eye = sp.identity(n, format="csr")
    mats = []
    for a in range(model.n_actions):
        p_a = model.transitions(a)
        for m in range(n):
            to_m = sp.csr_array((np.ones(n), (np.arange(n), np.full(n, m))), shape=(n, n))
            mats.append(sp.kron(p_a, to_m, format="csr"))
    obs = sp.kron(_observation_matrix(model), eye, format="csr")
    p = model.survival
    survival = np.repeat(p, n) if p.ndim == 1 else np.repeat(np.repeat(p, n, axis=0), n, axis=1)
    return SurvivalModel(mats, survival, np.kron(model.initial, nu), obs,
                         metadata={"name": "product_chain", "n_nodes": n})


def controller_policy(model: SurvivalModel, ctrl: Controller) -> Policy:
    """The controller as the observation policy π(j = a·N + n' | y = o·N + n) of
    :func:`product_chain` ``(model, N)``."""
    ctrl = _check_controller(model, ctrl)
    n, o, a, _ = ctrl.table.shape
    table = np.transpose(ctrl.table, (1, 0, 2, 3)).reshape(o * n, a * n).copy()
    table.flags.writeable = False
    return Policy(table, "observation", a * n)  # rows checked by _check_controller
