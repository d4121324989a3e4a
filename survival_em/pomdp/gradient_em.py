"""Parametric Algorithm 1 for POMDPs: the L-BFGS E-step and the EM loop.

:func:`gradient_e_step` ascends −F(φ, θ^k) (:func:`~survival_em.pomdp.gradient.neg_free_energy_and_grad`)
from the warm start φ = θ^k with L-BFGS-B (:mod:`survival_em.pomdp.ascent`); :func:`gradient_em`
runs Algorithm 1 over softmax memoryless policies (stationary or time-varying) or N-node
finite-state controllers (:mod:`survival_em.pomdp.fsc`), with the M-step θ^{k+1} = φ^k,
recording per iteration −F, T·J_T, log P(Ā_T) and whether the inner ascent ended below its
start (then C5's chain is not certified). Derivations: proofs/Q1–Q3.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.special import log_softmax

from survival_em.core.checks import check_horizon
from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.progress import progress as progress_reporter
from survival_em.mdp.em import EMRecord
from survival_em.mdp.inference import evaluate, free_energy
from survival_em.pomdp.ascent import _Family, _inner_options, _lbfgs_ascent
from survival_em.pomdp.fsc import _check_fsc_logits
from survival_em.pomdp.fsc import _family as _fsc_family
from survival_em.pomdp.gradient import (
    GradientEMResult,
    GradientEStep,
    InnerRecord,
    _check_logits,
    neg_free_energy_and_grad,
    softmax_policy,
)

__all__ = [
    "gradient_e_step",
    "gradient_em",
]

# -- the E-step: L-BFGS-B on the exact value and gradient ----------------------------------


def gradient_e_step(model: SurvivalModel, theta, horizon: int, *, maxiter: int | None = None,
                    gtol: float | None = None, ftol: float | None = None,
                    maxfun: int | None = None, precondition: bool | None = None) -> GradientEStep:
    """The parametric E-step φ^k = argmax_φ −F(φ, θ^k) (paper eq. ``algo2_1``), by L-BFGS-B.

    scipy's L-BFGS-B (``jac=True``, no bounds) minimises −(−F) with the exact value and
    gradient of :func:`neg_free_energy_and_grad`, warm-started at φ = θ^k, in rounds on
    visit-rescaled logits (module docstring, "The inner ascent").

    Parameters
    ----------
    model : SurvivalModel
    theta : array (O, A) or (T, O, A)
        Logits θ^k of the prior (and the warm start).
    horizon : int
    maxiter, gtol, ftol, maxfun, precondition
        Stopping rules, defaults :data:`DEFAULT_INNER` (500, 1e-8, 1e-13, 2000, True):
        converged when max_i |∂(−F)/∂φ_i| ≤ gtol, or when a round of L-BFGS-B (which itself
        stops when one iteration improves −F by ≤ ftol·max(|f_k|, |f_{k+1}|, 1)) gains
        ≤ ftol·max(|−F|, 1) in all; not converged after maxiter iterations / maxfun
        evaluations in all. ``precondition``: rescale each row φ[o] by √max(ρ(o), 10⁻² max ρ)
        at the start of each round of ≤ 100 iterations (module docstring, "The inner ascent").

    Returns
    -------
    GradientEStep
        ``ended_below_start`` reports whether −F(φ^k, θ^k) < −F(θ^k, θ^k): L-BFGS-B's line
        search only accepts decreasing steps, but a failed line search is reported, not
        hidden. C5 (proofs/C5_monotone_bound.md) holds at every iteration where it is False.
    """
    horizon = check_horizon(horizon)
    theta = _check_logits(model, "theta", theta, horizon)
    opts = _inner_options(None, maxiter=maxiter, gtol=gtol, ftol=ftol, maxfun=maxfun,
                          precondition=precondition)
    return _lbfgs_ascent(
        lambda x, g: neg_free_energy_and_grad(model, x, theta, horizon, want_grad=g), theta, opts)


# -- the EM loop ---------------------------------------------------------------------------


def _parse_policy_class(policy_class: str) -> tuple[str, int]:
    if policy_class == "memoryless":
        return "memoryless", 1
    if policy_class == "memoryless-time-varying":
        return "time-varying", 1
    if isinstance(policy_class, str) and policy_class.startswith("fsc:"):
        tail = policy_class[4:]
        if tail.isdigit() and int(tail) >= 1:
            return "fsc", int(tail)
    raise ValueError(f"`policy_class` is {policy_class!r}: expected 'memoryless', "
                     "'memoryless-time-varying' or 'fsc:N' with N >= 1")


def _memoryless_family(model, horizon, opts) -> _Family:
    def record(theta):
        pol = softmax_policy(model, theta)
        fe = free_energy(model, pol, pol, horizon)
        ev = evaluate(model, pol, horizon)
        return fe.neg_free_energy, ev.expected_log_reward, ev.log_survival, fe.kl_posterior

    return _Family(
        e_step=lambda theta: _lbfgs_ascent(
            lambda x, g: neg_free_energy_and_grad(model, x, theta, horizon, want_grad=g), theta, opts),
        record=record,
        probs=lambda theta: np.exp(log_softmax(theta, axis=-1)),
        policy=lambda theta: softmax_policy(model, theta),
    )


def gradient_em(model: SurvivalModel, horizon: int, iterations: int = 20, *,
                policy_class: str = "memoryless", initial=None, inner: Mapping[str, Any] | None = None,
                tol: float = 0.0, seed: int = 0, progress: bool | None = None) -> GradientEMResult:
    """Parametric Algorithm 1 (paper eqs. ``algo2_1``, ``algo2_2``): L-BFGS E-step, copy M-step.

        φ^k = argmax_φ −F(φ, θ^k)   (inner L-BFGS-B ascent warm-started at φ = θ^k)
        θ^{k+1} = φ^k               (M-step: argmax_θ −F(φ^k, θ) = φ^k, claim C3)

    Parameters
    ----------
    model : SurvivalModel
    horizon : int
        T.
    iterations : int
        K ≥ 1, the most EM iterations.
    policy_class : {"memoryless", "memoryless-time-varying", "fsc:N"}
        Softmax observation policies φ[o, a], time-varying φ[t, o, a], or N-node finite-state
        controllers φ[n, o, a, n'] (:mod:`survival_em.pomdp.fsc`, start node n₀ = 0).
    initial : array, optional
        θ⁰ (logits of the class's shape). Default: zeros (the uniform policy) for the
        memoryless classes; for a controller N(0, 1) logits drawn from ``seed`` (the uniform
        controller is a symmetric stationary point in which the nodes are never told apart).
    inner : mapping, optional
        Overrides of :data:`DEFAULT_INNER` (maxiter, gtol, ftol, maxfun, precondition).
    tol : float
        Stop once ``max_policy_change`` ≤ tol.
    seed : int
        Seed of the default controller θ⁰.
    progress : bool, optional
        A tqdm bar; by default only when stderr is a terminal.

    Returns
    -------
    GradientEMResult
        ``history`` of :class:`~survival_em.mdp.em.EMRecord`, each number from its own recursion:
        e_step_value from the inner ascent, neg_free_energy from the free-energy recursion at
        φ = θ = θ^{k+1} (memoryless: :func:`~survival_em.mdp.inference.free_energy`), T·J_T and
        log P(Ā_T) from :func:`~survival_em.mdp.inference.evaluate` (controllers:
        :func:`~survival_em.pomdp.fsc.fsc_evaluate`), kl_to_posterior from free_energy (controllers:
        log P(Ā_T) − T·J_T, claim C8). ``inner[k].ended_below_start`` flags the iterations at
        which C5's chain is not certified.
    """
    horizon = check_horizon(horizon)
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise HorizonError(f"`iterations` is {iterations!r}: expected an integer >= 1")
    kind, n_nodes = _parse_policy_class(policy_class)
    opts = _inner_options(inner)
    if kind == "fsc":
        family = _fsc_family(model, horizon, n_nodes, opts)
        theta = (np.random.default_rng(seed).standard_normal(
            (n_nodes, model.n_observations, model.n_actions, n_nodes))
            if initial is None else _check_fsc_logits(model, "initial", initial, n_nodes))
    else:
        family = _memoryless_family(model, horizon, opts)
        shape = (model.n_observations, model.n_actions)
        if kind == "time-varying":
            shape = (horizon, *shape)
        theta = np.zeros(shape) if initial is None else _check_logits(model, "initial", initial, horizon)
        if theta.shape != shape:
            raise PolicyError(f"`initial` has shape {theta.shape}: expected {shape} for {policy_class!r}")
    history: list[EMRecord] = []
    records: list[InnerRecord] = []
    bar = progress_reporter(iterations, "gradient EM", "it", progress)
    converged = False
    for k in range(iterations):
        est = family.e_step(theta)
        new = est.phi  # the M-step θ^{k+1} = φ^k
        neg_f, reward, log_surv, kl_post = family.record(new)
        change = float(np.max(np.abs(family.probs(new) - family.probs(theta))))
        history.append(EMRecord(k, est.value, neg_f, reward, log_surv, kl_post, change))
        records.append(InnerRecord(k, **{f: getattr(est, f) for f in InnerRecord._fields[1:]}))
        theta = new
        if bar is not None:
            bar.update(1)
            bar.set_postfix(expected_log_reward=f"{reward:.6g}")
        if change <= tol:
            converged = True
            break
    if bar is not None:
        bar.close()
    final = np.array(theta)
    final.flags.writeable = False
    return GradientEMResult(family.policy(final), history, converged, final, records,
                            not any(r.ended_below_start for r in records))

