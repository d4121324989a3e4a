"""The inner ascent of the parametric E-step: L-BFGS-B on an exact −F(φ, θ) and its gradient.

Shared by the memoryless policies (:mod:`survival_em.pomdp.gradient_em`) and the finite-state
controllers (:mod:`survival_em.pomdp.fsc`): a policy family is a :class:`_Family` (its exact
value-and-gradient, its policy and its evaluation), and :func:`_lbfgs_ascent` climbs it from the
warm start θ^k in visit-scaled rounds, recording the −F trace and whether it ended below its start.

L-BFGS-B's own step (scipy's ``setulb``) calls BLAS on (m, m) and length-n arrays; a threaded
OpenBLAS wakes its threads for each of those tiny calls, which on a busy 2-core machine cost
9 ms per call for n = 24 (0.3 ms with one BLAS thread). So the ascent runs with BLAS limited
to one thread (``threadpoolctl``, when installed); the value and gradient run on the package's
own thread pool, which BLAS does not use, so nothing is lost for large models.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import minimize

try:  # optional: limits BLAS threads during L-BFGS-B (module docstring)
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover - without threadpoolctl the ascent runs unchanged
    threadpool_limits = None

from survival_em.pomdp.gradient import (
    _ROUND_ITERATIONS,
    _VISIT_FLOOR,
    DEFAULT_INNER,
    GradientEStep,
    NegFreeEnergy,
)

__all__: list[str] = []


def _inner_options(inner: Mapping[str, Any] | None, **kwargs) -> dict:
    opts = dict(DEFAULT_INNER)
    if inner:
        unknown = set(inner) - set(DEFAULT_INNER)
        if unknown:
            raise ValueError(f"`inner` has unknown keys {sorted(unknown)}: expected some of "
                             f"{sorted(DEFAULT_INNER)}")
        opts.update(inner)
    opts.update({k: v for k, v in kwargs.items() if v is not None})
    return opts


def _one_blas_thread():
    """A context limiting BLAS to one thread (a no-op without threadpoolctl)."""
    if threadpool_limits is None:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _lbfgs_ascent(fun: Callable[[np.ndarray, bool], NegFreeEnergy], theta: np.ndarray,
                  opts: Mapping[str, Any]) -> GradientEStep:
    """Maximise ``fun(φ).value`` from φ = θ by rounds of L-BFGS-B (no bounds); shared with fsc.py.

    Round r starts at φ_r (φ₀ = θ) with the row scales w = √max(ρ(φ_r), 10⁻²·max ρ(φ_r))
    (1 everywhere without ``precondition``) and minimises x ↦ −(−F)(φ_r + x / w) from x = 0
    for at most :data:`_ROUND_ITERATIONS` iterations (without ``precondition``: one round),
    with gradient −∇(−F) / w and pgtol = gtol / max w (so that it stops only when
    max_i |∇_φ(−F)| ≤ gtol). Rounds end when max |∇_φ(−F)| ≤ gtol (converged), when a round
    gains at most ftol·max(|−F|, 1) (converged if the gain is ≥ 0: L-BFGS-B stalls even on
    fresh scales), or when maxiter / maxfun are spent in all (not converged). L-BFGS-B
    accepts only steps that lower its objective, so −F should not fall; the result is
    always where L-BFGS-B ended (never a better point substituted), and
    ``ended_below_start`` is computed from the values.
    """
    shape = theta.shape
    maxiter, maxfun = int(opts["maxiter"]), int(opts["maxfun"])
    gtol, ftol = float(opts["gtol"]), float(opts["ftol"])
    current = fun(theta, True)
    phi, start_value = theta, current.value
    iterations = evaluations = 0
    trace: list[float] = []
    converged, message = False, "no L-BFGS-B iteration was run"
    while True:
        max_grad = float(np.max(np.abs(current.grad))) if current.grad.size else 0.0
        if max_grad <= gtol:
            converged, message = True, f"max |∇(−F)| = {max_grad:.3g} <= gtol = {gtol:g}"
            break
        if iterations >= maxiter or evaluations >= maxfun:
            message = f"iteration or evaluation limit reached ({iterations} iterations, " \
                      f"{evaluations} evaluations); last round: {message}"
            break
        if opts["precondition"]:
            visits = current.visits
            top = float(np.max(visits)) if visits.size else 0.0
            w = np.sqrt(np.maximum(visits, _VISIT_FLOOR * top)) if top > 0 else np.ones(visits.shape)
            round_limit = _ROUND_ITERATIONS
        else:
            w, round_limit = np.ones(shape[: current.visits.ndim]), maxiter
        w = w.reshape(w.shape + (1,) * (len(shape) - w.ndim))
        base = phi
        seen: list = []  # the latest evaluation (x, result)

        def objective(x, base=base, w=w, seen=seen):
            res = fun(base + x.reshape(shape) / w, True)
            seen[:] = [(x.copy(), res)]
            return -res.value, -(res.grad / w).ravel()

        with _one_blas_thread():
            out = minimize(objective, np.zeros(theta.size), jac=True, method="L-BFGS-B",
                           callback=lambda intermediate_result: trace.append(-intermediate_result.fun),
                           options={"maxiter": min(maxiter - iterations, round_limit),
                                    "maxfun": maxfun - evaluations,
                                    "gtol": gtol / float(np.max(w)), "ftol": ftol})
        iterations += int(out.nit)
        evaluations += int(out.nfev)
        message = str(out.message)
        new_phi = base + out.x.reshape(shape) / w
        last = seen[0] if seen and np.array_equal(seen[0][0], out.x) else None
        new = last[1] if last is not None else fun(new_phi, True)
        gain = new.value - current.value
        phi, current = new_phi, new  # where L-BFGS-B ended, even if lower (then reported)
        if gain <= ftol * max(abs(current.value), 1.0):
            max_grad = float(np.max(np.abs(current.grad))) if current.grad.size else 0.0
            converged = gain >= 0
            message = f"a round gained {gain:.3g} <= ftol·max(|−F|, 1); max |∇(−F)| = " \
                      f"{max_grad:.3g}; last round: {message}"
            break
    return GradientEStep(phi=phi, value=current.value, start_value=start_value,
                         iterations=iterations, evaluations=evaluations + 1, converged=converged,
                         message=message, ended_below_start=bool(current.value < start_value),
                         max_abs_grad=float(np.max(np.abs(current.grad))) if current.grad.size
                         else 0.0, trace=np.array(trace))


class _Family(NamedTuple):
    """What gradient_em needs from a policy class."""

    e_step: Callable  # (theta) -> GradientEStep
    record: Callable  # (theta) -> (neg_free_energy, expected_log_reward, log_survival, kl_post)
    probs: Callable  # (theta) -> probability table
    policy: Callable  # (theta) -> the policy object


