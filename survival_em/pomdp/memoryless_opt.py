"""Optimisers of log P(Ā_T | π) over stationary memoryless policies π(a|o), with a KKT certificate.

Every method climbs f(π) = log P(Ā_T | π) over the product of simplices Δ^O (one row π(·|o)
per observation) with the exact value and gradient g = ∂f/∂π of
:func:`survival_em.pomdp.memoryless_grad.memoryless_log_survival` (one forward and one backward
sweep per evaluation), and reports where it ended with the stationarity residual

    gap(π) = Σ_o [max_a g(o,a) − ρ(o)],   ρ(o) = Σ_a π(a|o) g(o,a) = Σ_a n(o,a),

the Frank–Wolfe gap max_{π'} ⟨g, π' − π⟩ ≥ 0. gap = 0 exactly at a KKT point of f on Δ^O
(g(o,a) = ρ(o) where π(a|o) > 0, ≤ ρ(o) elsewhere: proofs/memoryless_kkt.md, which also
shows that EM's fixed points with full support are KKT points). f is not concave, so a KKT
point is a *local* certificate: its value is a lower bound on the best memoryless value.
``converged`` means gap ≤ ``gtol``.

Methods
-------
``"em"``
    Exact-posterior observation EM, π'(a|o) = n(o,a) / ρ(o) (rows with ρ(o) = 0 kept): one
    evaluation per iteration, monotone (the EM bound).
``"squarem"``
    EM accelerated by the squared extrapolation SqS3 of Varadhan & Roland (2008) on
    θ = log π: from θ₀, θ₁ = M(θ₀), θ₂ = M(θ₁), r = θ₁ − θ₀, v = θ₂ − 2θ₁ + θ₀,
    α = −min(α_max, max(1, ‖r‖/‖v‖)), θ' = log_softmax(θ₀ − 2αr + α²v) (entries with π = 0 stay
    0; α = −1 gives θ₂). α_max starts at 1 and is multiplied by 4 when |α| reaches it
    (Varadhan & Roland's step.max0 = 1, mstep = 4), divided by 4 (not below 1) on a rejection.
    The safeguard: θ' is accepted only when f(θ') ≥ f(θ₁); otherwise the iteration ends at θ₂
    (two plain EM steps), so f never decreases. Three or four evaluations per iteration.
``"mirror"``
    Mirror ascent (exponentiated gradient) with the natural-gradient row scaling 1/ρ(o):
    log π'(a|o) = log π(a|o) + η (g(o,a)/ρ(o) − 1), renormalised per row; a step is kept
    when it raises f beyond rounding, or when f stays within rounding of the best value so far
    and the KKT residual falls (then η ← 2η); else η ← η/2 and the step is retried. A step
    too short to change log π in floating point is no step: η doubles instead. Near a KKT
    point the ascent of a good step, about η Σ ρ π (g/ρ − 1)², is far below the rounding of
    f (a few ulp of log P); comparing the two values there decides by rounding alone, which
    differs between machines (SIMD sums) and, on a refusal, shrinks η until the step changes
    nothing — an exact comparison then stalls, a step that moves nothing being "accepted".
    The KKT residual is a gradient, known to a few ulp of g, so it still decides there.
    Monotone to rounding: every kept value is within :func:`rounding_band` of the best.
``"lbfgs"``
    scipy's L-BFGS-B on the logits φ (π = softmax φ, no bounds; the gradient
    n(o,a) − π(a|o) ρ(o)), from log π⁰ (π⁰ > 0 required). L-BFGS-B only accepts steps
    that lower −f, so the iterates are monotone too.

References
----------
R. Varadhan, C. Roland, "Simple and globally convergent methods for accelerating the
convergence of any EM algorithm", Scand. J. Statist. 35 (2008) 335–353.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize
from scipy.special import log_softmax, logsumexp

from survival_em.core.checks import check_horizon
from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.model import ROW_SUM_ATOL, SurvivalModel
from survival_em.core.policy import Policy
from survival_em.pomdp.memoryless_grad import MemorylessSurvival, memoryless_log_survival

__all__ = [
    "METHODS",
    "DEFAULT_GTOL",
    "OptRecord",
    "MemorylessOptResult",
    "kkt_residual",
    "rounding_band",
    "optimise_memoryless",
]

#: The optimisers of :func:`optimise_memoryless`.
METHODS = ("em", "squarem", "mirror", "lbfgs")
#: Default stationarity tolerance on the Frank–Wolfe gap (units of log P).
DEFAULT_GTOL = 1e-6
#: A step may lower log P by at most this relative amount and still count as monotone.
MONOTONE_RTOL = 1e-12
#: Units of the rounding of log P in :func:`rounding_band` (a bound with a margin, not a fit).
ROUNDING_ULPS = 16


class OptRecord(NamedTuple):
    """One iterate: value = log P(Ā_T | π) there, seconds since the start, evaluations so far."""

    value: float
    seconds: float
    evaluations: int


class MemorylessOptResult(NamedTuple):
    """Where an optimiser of :func:`optimise_memoryless` ended.

    probs: π(a|o), ``(O, A)``, read-only. policy: the same as an observation :class:`Policy`.
    log_survival: log P(Ā_T | π) (a lower bound on the best memoryless value).
    kkt_residual: the Frank–Wolfe gap Σ_o [max_a g(o,a) − ρ(o)] at π (module docstring).
    max_logit_grad: max_{o,a} |n(o,a) − π(a|o) ρ(o)|, the logit gradient's sup norm.
    converged: kkt_residual ≤ gtol.
    monotone: the recorded values never fell by more than MONOTONE_RTOL·max(1, |log P|).
    history: one :class:`OptRecord` per iterate (the start first).
    method, iterations, evaluations, seconds: what ran; rejected: extrapolations or mirror
    steps refused by the safeguard; message: why it stopped.
    """

    probs: np.ndarray
    policy: Policy
    log_survival: float
    kkt_residual: float
    max_logit_grad: float
    converged: bool
    monotone: bool
    history: list
    method: str
    iterations: int
    evaluations: int
    seconds: float
    rejected: int
    message: str


def kkt_residual(ev: MemorylessSurvival) -> float:
    """Σ_o [max_a g(o,a) − ρ(o)] ≥ 0 from an evaluation with its gradient (0 at a KKT point)."""
    return float(np.sum(np.max(ev.grad, axis=1) - ev.visits))


def _max_logit_grad(ev: MemorylessSurvival, probs: np.ndarray) -> float:
    return float(np.max(np.abs(ev.counts - probs * ev.visits[:, None])))


class _Run:
    """Counts evaluations and keeps the clock; ``evaluate(log π)`` → MemorylessSurvival."""

    def __init__(self, model, horizon, backend):
        self.model, self.horizon, self.backend = model, horizon, backend
        self.evaluations, self.start = 0, time.perf_counter()
        self.history: list[OptRecord] = []

    def evaluate(self, log_pi: np.ndarray) -> MemorylessSurvival:
        self.evaluations += 1
        return memoryless_log_survival(self.model, np.exp(log_pi), self.horizon, backend=self.backend)

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def record(self, value: float) -> None:
        self.history.append(OptRecord(float(value), self.elapsed(), self.evaluations))


def _em_map(log_pi: np.ndarray, ev: MemorylessSurvival) -> np.ndarray:
    """log of π'(a|o) = n(o,a)/ρ(o); rows with ρ(o) = 0 keep log π (observation_em's M-step)."""
    out = log_pi.copy()
    seen = ev.visits > 0
    with np.errstate(divide="ignore"):
        log_n = np.log(ev.counts[seen])
    out[seen] = log_n - logsumexp(log_n, axis=1, keepdims=True)
    return out


def _normalise(theta: np.ndarray) -> np.ndarray:
    """log_softmax per row; −inf entries (π = 0) stay −inf."""
    return log_softmax(theta, axis=1)


def _extrapolate(t0: np.ndarray, t1: np.ndarray, t2: np.ndarray, step_max: float):
    """SqS3 on the finite entries: (θ₀ − 2αr + α²v, α) with α = −min(step_max, max(1, ‖r‖/‖v‖))."""
    finite = np.isfinite(t0) & np.isfinite(t1) & np.isfinite(t2)
    with np.errstate(invalid="ignore"):  # −inf − (−inf) where π = 0: masked out
        r = np.where(finite, t1 - t0, 0.0)
        v = np.where(finite, t2 - 2.0 * t1 + t0, 0.0)
    nv = float(np.linalg.norm(v))
    alpha = -min(step_max, max(1.0, float(np.linalg.norm(r)) / nv)) if nv > 0 else -step_max
    with np.errstate(invalid="ignore"):
        out = np.where(finite, t0 - 2.0 * alpha * r + alpha * alpha * v, -np.inf)
    return _normalise(out), alpha


def rounding_band(value: float, horizon: int) -> float:
    """How far two computed values of log P(Ā_T | π) may differ by rounding alone.

    ``ROUNDING_ULPS · ε · (|log P| + T)``: each of the sweep's T steps renormalises in log
    space (an absolute error of a few ε in log P each), and the value itself carries a
    relative error of a few ε. Capped at ``MONOTONE_RTOL · max(1, |log P|) / 4`` (reached only
    when T ≳ 10³ max(1, |log P|)), so that a step kept within the band of the best value is
    still monotone in the sense of :class:`MemorylessOptResult`.
    """
    scale = max(1.0, abs(value))
    return min(ROUNDING_ULPS * float(np.finfo(np.float64).eps) * (abs(value) + horizon),
               MONOTONE_RTOL * scale / 4)


def _accepts(candidate: float, reference: float, band: float = 0.0, closer: bool = False) -> bool:
    """The safeguard: keep a point only if log P did not fall.

    Beyond rounding: ``candidate ≥ reference + band``; within it (``|candidate − reference| ≤
    band``, where the comparison says nothing) only when the point is ``closer`` to
    stationarity (a smaller KKT residual). ``band = 0``: the plain test candidate ≥ reference.
    """
    return candidate >= reference + band or (closer and candidate >= reference - band)


class _State(NamedTuple):
    log_pi: np.ndarray
    ev: MemorylessSurvival


def _stop(run: _Run, state: _State, gtol: float, iterations: int, max_iter: int,
          budget: float | None) -> str | None:
    if kkt_residual(state.ev) <= gtol:
        return f"KKT residual {kkt_residual(state.ev):.3g} <= gtol {gtol:g}"
    if iterations >= max_iter:
        return f"iteration limit {max_iter} reached"
    if budget is not None and run.elapsed() >= budget:
        return f"wall budget {budget:g} s spent"
    return None


def _loop(run: _Run, state: _State, step: Callable, gtol, max_iter, budget):
    iterations, rejected = 0, 0
    while (message := _stop(run, state, gtol, iterations, max_iter, budget)) is None:
        new, refused = step(state)
        rejected += refused
        if new is None:  # the mirror step found no ascent: f is flat to rounding along it
            message = "no step along the mirror direction raises log P (rounding level)"
            break
        state = new
        iterations += 1
        run.record(state.ev.log_survival)
    return state, iterations, rejected, message


def _em_step(run: _Run):
    def step(state: _State):
        log_pi = _em_map(state.log_pi, state.ev)
        return _State(log_pi, run.evaluate(log_pi)), 0

    return step


def _squarem_step(run: _Run, mstep: float = 4.0):
    step_max = [1.0]  # SQUAREM's step.max0 = 1, multiplied by mstep = 4 when |α| hits it

    def step(state: _State):
        t1 = _em_map(state.log_pi, state.ev)
        ev1 = run.evaluate(t1)
        t2 = _em_map(t1, ev1)
        cand, alpha = _extrapolate(state.log_pi, t1, t2, step_max[0])
        ok = not np.isnan(cand).any()  # a step so long that a row's logits overflowed
        ev_c = run.evaluate(cand) if ok else None
        if ok and _accepts(ev_c.log_survival, ev1.log_survival):
            if -alpha >= step_max[0]:
                step_max[0] *= mstep
            return _State(cand, ev_c), 0
        step_max[0] = max(1.0, step_max[0] / mstep)
        return _State(t2, run.evaluate(t2)), 1  # two plain EM steps: f(θ₂) ≥ f(θ₁) ≥ f(θ₀)

    return step


def _mirror_step(run: _Run, eta0: float = 1.0, eta_max: float = 2.0**64):
    eta = [eta0]
    best = [-np.inf]  # the best value kept so far: every kept value is within the band of it

    def step(state: _State):
        refused, shrunk = 0, False
        best[0] = max(best[0], state.ev.log_survival)
        band = rounding_band(best[0], run.horizon)
        gap = kkt_residual(state.ev)
        seen = state.ev.visits > 0
        direction = np.zeros_like(state.log_pi)
        direction[seen] = state.ev.grad[seen] / state.ev.visits[seen, None] - 1.0
        while True:
            cand = _normalise(state.log_pi + eta[0] * direction)
            if np.array_equal(cand, state.log_pi):  # η·direction below the resolution of log π
                if shrunk or eta[0] >= eta_max:  # the shortest step that moves was refused
                    eta[0] = eta0
                    return None, refused
                eta[0] *= 2.0
                continue
            ok = not np.isnan(cand).any()  # η so large that a row's logits overflowed
            ev_c = run.evaluate(cand) if ok else None
            if ok and _accepts(ev_c.log_survival, best[0], band, kkt_residual(ev_c) < gap):
                eta[0] *= 2.0
                return _State(cand, ev_c), refused
            refused, shrunk = refused + 1, True
            eta[0] /= 2.0
            if eta[0] < 1e-12:  # no ascent along the mirror direction at any step tried
                eta[0] = eta0
                return None, refused

    return step


def _lbfgs(run: _Run, state: _State, gtol, max_iter, budget):
    shape = state.log_pi.shape
    cache: dict = {}

    def fun(x):
        log_pi = _normalise(x.reshape(shape))
        ev = run.evaluate(log_pi)
        cache["last"] = (x.copy(), log_pi, ev)
        if not np.isfinite(ev.log_survival):
            return np.inf, np.zeros(x.size)
        pi = np.exp(log_pi)
        return -ev.log_survival, -(ev.counts - pi * ev.visits[:, None]).ravel()

    best = [state]
    counter = [0]
    message = [None]

    def callback(intermediate_result):
        x = intermediate_result.x
        hit = cache.get("last")
        if hit is None or not np.array_equal(hit[0], x):
            log_pi = _normalise(x.reshape(shape))
            hit = (x.copy(), log_pi, run.evaluate(log_pi))
        best[0] = _State(hit[1], hit[2])
        counter[0] += 1
        run.record(hit[2].log_survival)
        message[0] = _stop(run, best[0], gtol, counter[0], max_iter, budget)
        if message[0] is not None:
            raise StopIteration

    if _stop(run, state, gtol, 0, max_iter, budget) is None:
        out = minimize(fun, state.log_pi.ravel().copy(), jac=True, method="L-BFGS-B",
                       callback=callback,
                       options={"maxiter": max_iter, "maxfun": 10 * max_iter + 100, "gtol": 0.0,
                                "ftol": 0.0, "maxcor": 20})
        if message[0] is None:
            message[0] = f"L-BFGS-B: {out.message}"
    else:
        message[0] = _stop(run, state, gtol, 0, max_iter, budget)
    return best[0], counter[0], 0, message[0]


def _start(model: SurvivalModel, initial, method: str) -> np.ndarray:
    shape = (model.n_observations, model.n_actions)
    if initial is None:
        return np.full(shape, -np.log(model.n_actions))
    if isinstance(initial, Policy):
        if initial.over != "observation" or initial.time_varying:
            raise PolicyError(f"`initial` is a {'time-varying ' if initial.time_varying else ''}"
                              f"policy over {initial.over}s: expected a stationary observation policy")
        table = np.asarray(initial.table)
        initial = np.eye(model.n_actions)[table] if initial.deterministic else table
    p = np.array(initial, dtype=np.float64)
    if p.shape != shape:
        raise PolicyError(f"`initial` has shape {p.shape}: expected {shape}")
    bad = ~np.isfinite(p) | (p < 0) | ((p == 0) if method == "lbfgs" else False)
    if bad.any():
        o, a = np.unravel_index(int(np.flatnonzero(bad)[0]), shape)
        need = "> 0 (L-BFGS on logits)" if method == "lbfgs" else "a probability"
        raise PolicyError(f"`initial[{o}, {a}]` is {float(p[o, a])!r}: expected {need}")
    sums = p.sum(axis=1)
    worst = int(np.argmax(np.abs(sums - 1.0)))
    if abs(sums[worst] - 1.0) > ROW_SUM_ATOL:
        raise PolicyError(f"`initial[{worst}]` sums to {float(sums[worst])!r}, not 1 "
                          f"(atol {ROW_SUM_ATOL:g}; nothing is renormalised)")
    with np.errstate(divide="ignore"):
        return np.log(p)


def optimise_memoryless(model: SurvivalModel, horizon: int, method: str = "mirror", *,
                        max_iter: int = 1000, gtol: float = DEFAULT_GTOL, budget: float | None = None,
                        initial=None, backend: str = "auto") -> MemorylessOptResult:
    """Climb log P(Ā_T | π) over stationary memoryless π(a|o) to a KKT point (or a budget).

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (a fully observed model reads o = s).
    horizon : int
        T ≥ 1.
    method : {"em", "squarem", "mirror", "lbfgs"}
        The optimiser (module docstring).
    max_iter : int
        The most iterations (≥ 1).
    gtol : float
        Stop when the KKT residual (the Frank–Wolfe gap) is ≤ gtol (≥ 0).
    budget : float, optional
        Stop after this many wall seconds (checked between iterations; None: no limit).
        With a budget the result depends on the machine's speed.
    initial : array (O, A) or Policy, optional
        π⁰ (rows on the simplex within 1e-12, strictly positive for "lbfgs"); uniform by default.
    backend : {"auto", "numba", "numpy"}
        Of the value-and-gradient sweep.

    Returns
    -------
    MemorylessOptResult
    """
    horizon = check_horizon(horizon)
    if method not in METHODS:
        raise ValueError(f"`method` is {method!r}: expected one of {', '.join(map(repr, METHODS))}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 1:
        raise HorizonError(f"`max_iter` is {max_iter!r}: expected an integer >= 1")
    if not (isinstance(gtol, float | int) and np.isfinite(gtol) and gtol >= 0):
        raise HorizonError(f"`gtol` is {gtol!r}: expected a finite number >= 0")
    if budget is not None and not (isinstance(budget, float | int) and budget > 0):
        raise HorizonError(f"`budget` is {budget!r}: expected a number of seconds > 0")
    log_pi = _start(model, initial, method)
    run = _Run(model, horizon, backend)
    ev = run.evaluate(log_pi)
    if not np.isfinite(ev.log_survival):
        raise PolicyError("`initial`: log P(Ā_T | π⁰) = −inf (sure death within T): no gradient")
    run.record(ev.log_survival)
    state = _State(log_pi, ev)
    if method == "lbfgs":
        state, iterations, rejected, message = _lbfgs(run, state, float(gtol), int(max_iter), budget)
    else:
        step = {"em": _em_step, "squarem": _squarem_step, "mirror": _mirror_step}[method](run)
        state, iterations, rejected, message = _loop(run, state, step, float(gtol), int(max_iter),
                                                     budget)
    probs = np.exp(state.log_pi)
    probs.flags.writeable = False
    values = [r.value for r in run.history]
    monotone = all(b >= a - MONOTONE_RTOL * max(1.0, abs(a))
                   for a, b in zip(values, values[1:], strict=False))
    res = kkt_residual(state.ev)
    return MemorylessOptResult(
        probs=probs, policy=Policy(probs, "observation", model.n_actions),
        log_survival=float(state.ev.log_survival), kkt_residual=res,
        max_logit_grad=_max_logit_grad(state.ev, probs), converged=bool(res <= gtol),
        monotone=monotone, history=run.history, method=method, iterations=iterations,
        evaluations=run.evaluations, seconds=run.elapsed(), rejected=rejected, message=message)
