"""Certified bounds on both history-dependent optima where exact planning does not reach.

:func:`pomdp_bounds` returns lower ≤ optimum ≤ upper for max T·J_T or max log P(Ā_T)
(proofs/Q9_alpha_vectors.md §8):

* **lower** — the exact value of an explicit policy: a layered plan (a time-indexed
  finite-state controller: at depth t, node k takes ``actions[t][k]`` and moves to
  ``successors[t][k, o']`` on observing o') built by point-based backups (Pineau, Gordon &
  Thrun 2003) at beliefs reached from the roots, then evaluated by :func:`evaluate_plan`, a
  forward pass over (node, state) on the model's own arrays. Any plan is a history-dependent
  policy, so its value is ≤ the optimum.
* **upper** — the fast informed bound (Hauskrecht 2000): one vector per action,

      T·J_T:      α_a^t(s) = r(s,a) + Σ_{o'} max_{a'} Σ_{s'} G_{a,o'}[s,s'] α_{a'}^{t+1}(s'),
      log P(Ā_T): α_a^t(s) = p(s,a) Σ_{o'} max_{a'} Σ_{s'} G_{a,o'}[s,s'] α_{a'}^{t+1}(s')   (logs),

  with the tighter step Σ_{o'} max_{a'} (w G_{a,o'})·α_{a'}^1 at each root weight w. It is ≤
  the fully observed MDP's optimum and ≥ the POMDP's (the max over a' moves inside the sum over
  states).
  Then the sawtooth bound (:mod:`survival_em.pomdp._sawtooth`) at the lower bound's sampled
  beliefs, backed up depth by depth against min(fast informed, chords through the next depth's
  points), tightens it; ``upper`` is the smaller, ``informed_upper`` the first alone.

Both live on the lumped planning states of :mod:`survival_em.pomdp._planning_form`; the
survival vectors are kept in logs (the plan's backups with a per-state log scale).

With ``time_budget``, ``gap`` or ``max_trials`` an anytime search follows the backups at the
sampled beliefs (:mod:`survival_em.pomdp._search`: HSVI-style trials and corner sweeps, both
bounds per depth); ``lower`` is then the exact value of the plan its vectors form and ``upper``
min(the search's sawtooth, the fast informed bound).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.backend import backend
from survival_em.core.checks import check_horizon, check_tolerance
from survival_em.core.model import SurvivalModel
from survival_em.core.progress import progress as progress_reporter
from survival_em.pomdp._planning_form import PlanningForm, planning_form
from survival_em.pomdp._prune import values_at
from survival_em.pomdp._sawtooth import sawtooth_upper
from survival_em.pomdp._search import Search, _ext_matvec
from survival_em.pomdp.belief_space import _segment_logsumexp
from survival_em.pomdp.policy_graph import LayeredPlan, PlanEvaluation, evaluate_plan, trim_plan

__all__ = ["LayeredPlan", "PomdpBounds", "PlanEvaluation", "pomdp_bounds", "evaluate_plan"]

OBJECTIVES = ("log_survival", "expected_log_reward")


class PomdpBounds(NamedTuple):
    """lower ≤ max over history-dependent policies ≤ upper, for ``objective``.

    lower: the plan's exact value (:func:`evaluate_plan`); policy: the plan.
    upper: the sawtooth bound at the same beliefs (:mod:`survival_em.pomdp._sawtooth`), or the
        fast informed bound where that is lower.
    backup_value: the plan's value by its own backups (= lower up to rounding).
    n_beliefs: the beliefs backed up at each depth.
    informed_upper: the fast informed bound alone (≥ upper).
    trials: the anytime search's trials (0 without one).
    """

    lower: float
    upper: float
    policy: LayeredPlan
    objective: str
    backup_value: float
    n_beliefs: tuple
    informed_upper: float = np.inf
    trials: int = 0


def _logsumexp(x: np.ndarray, axis: int = 0):
    top = np.max(x, axis=axis, keepdims=True)
    shift = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(np.log(np.exp(x - shift).sum(axis=axis, keepdims=True)) + shift, axis=axis)


def _roots(model: SurvivalModel, form: PlanningForm) -> tuple[np.ndarray, np.ndarray]:
    """(o₀ with P(o₀) > 0, ``(R, n)`` w_{o₀}(u) = Σ_{x∈u} P(s₀ = x) P(o₀|x))."""
    obs = sp.identity(model.n_states, format="csr") if model.observations is None else model.observations
    rows = np.repeat(np.arange(model.n_states), np.diff(obs.indptr))
    w = np.zeros((form.n_states, obs.shape[1]))
    np.add.at(w, (form.state_of[rows], obs.indices), model.initial[rows] * obs.data)
    keep = np.flatnonzero(w.sum(axis=0) > 0)
    return keep, w[:, keep].T.copy()


def _row_log_dot(g: sp.csr_array, log_v: np.ndarray) -> np.ndarray:
    """log Σ_{s'} G[s,s'] e^{v(s')} per row s, exact in logs (−inf for an empty sum)."""
    rows = np.repeat(np.arange(g.shape[0]), np.diff(g.indptr))
    with np.errstate(divide="ignore"):
        x = np.log(g.data) + log_v[g.indices]
    live = np.isfinite(x)  # a run of −inf alone would form −inf − (−inf)
    return _segment_logsumexp(rows[live], x[live], g.shape[0])


# -- the upper bound -----------------------------------------------------------------------


def _informed_vectors(form: PlanningForm, horizon: int, objective: str, first: int = 1) -> list:
    """The fast informed bound's vectors α_a^t as ``(A, n)`` arrays (logs for log P), per depth
    t = ``first`` … T − 1 (entry 0 is None when first = 1: the roots take the tighter step of
    _informed_bound; the anytime search asks for depth 0 as well)."""
    survival = objective == "log_survival"
    with np.errstate(divide="ignore"):
        log_p = np.log(form.survival)
    q = (log_p if survival else form.reward).T.copy()  # (A, n) at depth T − 1
    out = [None] * horizon
    if horizon > 1:
        out[horizon - 1] = q
    for t in range(horizon - 2, first - 1, -1):
        nxt = np.empty_like(q)
        for a, per_o in enumerate(form.blocks):
            terms = []
            for g in per_o:
                if g.nnz == 0:
                    continue
                inner = np.stack([_row_log_dot(g, q[b]) if survival else _ext_matvec(g, q[b])
                                  for b in range(len(q))])
                terms.append(inner.max(axis=0))
            total = _logsumexp(np.stack(terms)) + log_p[:, a] if survival else np.sum(terms, axis=0)
            nxt[a] = total if survival else total + form.reward[:, a]
        q = out[t] = nxt
    return out


def _informed_bound(form: PlanningForm, roots: np.ndarray, horizon: int, objective: str,
                    qs: list) -> float:
    survival = objective == "log_survival"
    q = qs[1] if horizon > 1 else None
    values = []
    for w in roots:
        per_a = []
        for a, per_o in enumerate(form.blocks):
            if horizon == 1:
                with np.errstate(divide="ignore"):
                    per_a.append(np.log(w @ form.survival[:, a]) if survival
                                 else values_at(w[None], form.reward[:, a][None])[0, 0])
                continue
            u_base = w * form.survival[:, a] if survival else w
            terms = []
            for g in per_o:
                u = g.T @ u_base
                if not u.any():
                    continue
                if survival:
                    with np.errstate(divide="ignore"):
                        terms.append(max(_logsumexp(np.log(u) + q[b]) for b in range(len(q))))
                else:
                    terms.append(values_at(u[None], q)[0].max())
            if survival:
                per_a.append(_logsumexp(np.asarray(terms)) if terms else -np.inf)
            else:
                per_a.append(values_at(w[None], form.reward[:, a][None])[0, 0] + sum(terms))
        values.append(max(per_a))
    return float(_logsumexp(np.asarray(values)) if survival else np.sum(values))


# -- the lower bound: point-based backups at sampled beliefs ------------------------------------


def _children(form: PlanningForm, beliefs: np.ndarray, survival: bool):
    """Every (belief, a, o') successor: (weights P(o'|b,a) or P(A=1,o'|b̃,a), normalised beliefs)."""
    mass, kids = [], []
    for a, per_o in enumerate(form.blocks):
        base = beliefs * form.survival[:, a][None, :] if survival else beliefs
        for g in per_o:
            u = np.asarray((g.T @ base.T).T)
            m = u.sum(axis=1)
            ok = m > 0
            mass.append(m[ok])
            kids.append(u[ok] / m[ok, None])
    return np.concatenate(mass), np.concatenate(kids)


def _sample_beliefs(form, roots, horizon, survival, n_beliefs, rng) -> list:
    """Beliefs per depth: the roots, then at most ``n_beliefs`` children of the last depth's,
    drawn without replacement with probability ∝ their weight (all of them when fewer)."""
    depth = [roots / roots.sum(axis=1, keepdims=True)]
    for _ in range(horizon - 1):
        mass, kids = _children(form, depth[-1], survival)
        if len(kids) > n_beliefs:
            pick = rng.choice(len(kids), size=n_beliefs, replace=False, p=mass / mass.sum())
            kids = kids[pick]
        depth.append(np.unique(kids, axis=0) if len(kids) else depth[-1][:1])
    return depth


class _Layer(NamedTuple):
    vectors: np.ndarray  # (K, n): T·J_T values, or α̂ with α = e^{log_scale} α̂
    log_scale: np.ndarray | None
    actions: np.ndarray
    successors: np.ndarray | None


def _backup(form: PlanningForm, beliefs: np.ndarray, nxt: _Layer, survival: bool) -> _Layer:
    """The best backed-up vector at each belief: per action, each o' takes the successor vector
    that is best at b G_{a,o'}; then the best action."""
    n_b, n_o = len(beliefs), len(form.blocks[0])
    scores, vecs, succ, scales = [], [], [], []
    for a, per_o in enumerate(form.blocks):
        if survival:
            with np.errstate(divide="ignore"):
                top = np.full(form.n_states, -np.inf)
                for g in per_o:  # the row's largest log scale, per state
                    rows = np.repeat(np.arange(form.n_states), np.diff(g.indptr))
                    np.maximum.at(top, rows, nxt.log_scale[g.indices])
                m_a = np.where(np.isfinite(top), top, 0.0)
                scale = np.where(np.isfinite(top), top + np.log(form.survival[:, a]), -np.inf)
        total = np.zeros((n_b, form.n_states))
        choice = np.full((n_b, n_o), -1, dtype=np.int64)
        weight = beliefs  # the beliefs on the action's scale (survival: times e^{m_a − max m_a})
        if survival:
            weight = beliefs * np.exp(scale - np.max(scale[np.isfinite(scale)], initial=0.0))
        for o, g in enumerate(per_o):
            if g.nnz == 0:
                continue
            if survival:
                h = sp.csr_array(g.multiply(np.exp(np.minimum(nxt.log_scale[None, :] - m_a[:, None], 0.0))))
                proj = (h @ nxt.vectors.T).T  # (K, n), on the scale m_a
            else:
                proj = np.stack([_ext_matvec(g, v) for v in nxt.vectors])
            k = np.argmax(values_at(weight, proj), axis=1)
            choice[:, o] = k
            total = total + proj[k]
        if not survival:
            total = total + form.reward[:, a][None, :]
            scores.append(values_at(beliefs, total)[np.arange(n_b), np.arange(n_b)])
        else:
            with np.errstate(divide="ignore"):
                x = np.log(beliefs) + scale[None, :] + np.log(total)
            scores.append(_logsumexp(x, axis=1))
            scales.append(scale)
        vecs.append(total)
        succ.append(choice)
    best = np.argmax(np.stack(scores), axis=0)
    rows = np.arange(n_b)
    v = np.stack(vecs)[best, rows]
    s = np.stack(succ)[best, rows]
    keys = np.c_[best, s]
    _, first = np.unique(keys, axis=0, return_index=True)
    first = np.sort(first)
    if not survival:
        return _Layer(v[first], None, best[first], s[first])
    with np.errstate(divide="ignore"):
        log_v = np.log(v[first]) + np.stack(scales)[best[first]]
    c = log_v.max(axis=0)
    c_fin = np.where(np.isfinite(c), c, 0.0)
    return _Layer(np.exp(log_v - c_fin), np.where(np.isfinite(c), c, -np.inf), best[first], s[first])


def _root_choice(layer: _Layer, roots: np.ndarray, survival: bool) -> tuple[np.ndarray, np.ndarray]:
    if not survival:
        vals = values_at(roots, layer.vectors)
    else:
        with np.errstate(divide="ignore"):
            x = np.log(roots)[:, None, :] + layer.log_scale[None, None, :] + np.log(layer.vectors)[None]
        vals = _logsumexp(x, axis=2)
    node = np.argmax(vals, axis=1)
    return node, vals[np.arange(len(roots)), node]


def _point_based_plan(model, form, roots, root_obs, horizon, objective, beliefs):
    survival = objective == "log_survival"
    table = (form.survival if survival else form.reward).T
    if survival:
        with np.errstate(divide="ignore"):
            top = np.log(table.max(axis=0))
        layer = _Layer(np.where(table > 0, table / np.exp(np.where(np.isfinite(top), top, 0.0)), 0.0),
                       top, np.arange(form.n_actions), None)
    else:
        layer = _Layer(table.copy(), None, np.arange(form.n_actions), None)
    actions, successors = [layer.actions], []
    for t in range(horizon - 2, -1, -1):
        layer = _backup(form, beliefs[t], layer, survival)
        actions.append(layer.actions)
        successors.append(layer.successors)
    node, vals = _root_choice(layer, roots, survival)
    value = float(_logsumexp(vals) if survival else np.sum(vals))
    plan = LayeredPlan(root_obs, node, tuple(actions[::-1]), tuple(successors[::-1]))
    return plan, value, tuple(len(b) for b in beliefs)


_RESERVE_EVERY = 16  # trials between two estimates of the final evaluate_plan's seconds


class _Budget(NamedTuple):
    """When the anytime search stops: ``time_budget`` seconds after ``start``
    (time.perf_counter), a gap ≤ ``gap``, or ``max_trials`` trials (each None: no limit)."""

    start: float
    time_budget: float | None
    gap: float | None
    max_trials: int | None


def _anytime(model, form, root, horizon, objective, beliefs, budget: _Budget,
             progress) -> PomdpBounds:
    """The anytime search of :mod:`survival_em.pomdp._search` from the sampled beliefs;
    ``root`` = (the root observations, the root weights) of :func:`_roots`."""
    root_obs, roots = root
    start, time_budget, gap, max_trials = budget
    qs = _informed_vectors(form, horizon, objective, first=0)
    informed = _informed_bound(form, roots, horizon, objective, qs)
    search = Search(form, roots, horizon, objective, qs, backend(model))
    with (np.errstate(divide="ignore", invalid="ignore", over="ignore"),
          progress_reporter(max_trials, "pomdp_bounds", "trials", progress) as bar):
        for t in range(horizon - 2, -1, -1):  # the sampled beliefs first, depth by depth
            search.backup(t, beliefs[t])
        per_node, reserve = 0.0, 0.0  # evaluate_plan's seconds per plan node, and for the plan
        if time_budget is not None:
            first = trim_plan(LayeredPlan(root_obs, *search.plan()))
            clock = time.perf_counter()
            evaluate_plan(model, first)
            per_node = (time.perf_counter() - clock) / sum(len(a) for a in first.actions)
        while True:
            up, lo = search.root_bounds()[:2]
            up = min(up, informed)
            width = 0.0 if up == lo else up - lo
            bar.set_postfix(refresh=False, lower=f"{lo:.6f}", upper=f"{up:.6f}", gap=f"{width:.3g}")
            if (width <= 0 or (gap is not None and width <= gap)
                    or (max_trials is not None and search.trials >= max_trials)
                    or (time_budget is not None
                        and time.perf_counter() - start + reserve >= time_budget)):
                break
            search.trial()
            bar.update(1)
            if time_budget is not None and search.trials % _RESERVE_EVERY == 0:
                plan = trim_plan(LayeredPlan(root_obs, *search.plan()))
                reserve = per_node * sum(len(a) for a in plan.actions)
        plan = trim_plan(LayeredPlan(root_obs, *search.plan()))
    exact = evaluate_plan(model, plan)
    lower = exact.log_survival if objective == "log_survival" else exact.expected_log_reward
    return PomdpBounds(lower, min(search.root_upper, informed), plan, objective, lo,
                       tuple(len(b) for b in beliefs), informed, search.trials)


def pomdp_bounds(model: SurvivalModel, horizon: int, objective: str = "log_survival", *,
                 n_beliefs: int = 64, seed: int = 0, progress: bool | None = None,
                 time_budget: float | None = None, gap: float | None = None,
                 max_trials: int | None = None) -> PomdpBounds:
    """Certified lower and upper bounds on max log P(Ā_T) or max T·J_T (module docstring).

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (or an MDP, read as o = s).
    horizon : int
        T ≥ 1.
    objective : {"log_survival", "expected_log_reward"}
        Which optimum is bounded (the plan is built for it).
    n_beliefs : int
        Beliefs backed up per depth (children of the previous depth's, drawn by weight).
    seed : int
        The draw of the beliefs.
    progress : bool, optional
        None (default): a bar on a terminal, else a line every 10 s on stderr, over its 5
        stages (belief samples, point-based backups, the plan's exact value, the fast informed
        bound, the sawtooth); with a search, over its trials, showing lower, upper and gap.
        False: silent.  The bounds do not depend on it.
    time_budget, gap, max_trials : optional
        Any of them runs the anytime search (:mod:`survival_em.pomdp._search`) after the
        backups at the sampled beliefs, until ``time_budget`` seconds from the call's start
        (checked between trials), upper − lower ≤ ``gap`` (nats for log P; by the backed-up
        lower, within rounding of the certified one) or ``max_trials`` trials, whichever comes
        first (or the gap closes). ``gap`` alone may run long. The result is deterministic
        unless ``time_budget`` stops it. ``upper`` is then min(the search's, the fast informed
        bound) and ``lower`` the exact value of the plan its vectors form. ``time_budget``
        covers that evaluation too: the trials stop where the time left is what the plan's
        evaluation is estimated to take (its seconds per node on the first plan, times the
        plan's nodes, every 16 trials).

    Returns
    -------
    PomdpBounds
    """
    horizon = check_horizon(horizon)
    if objective not in OBJECTIVES:
        raise ValueError(f"`objective` is {objective!r}: expected one of {OBJECTIVES}")
    if isinstance(n_beliefs, bool) or not isinstance(n_beliefs, int | np.integer) or n_beliefs < 1:
        raise ValueError(f"`n_beliefs` is {n_beliefs!r}: expected an integer >= 1")
    start = time.perf_counter()
    if time_budget is not None:
        time_budget = check_tolerance("time_budget", time_budget, ValueError, allow_zero=False)
    if gap is not None:
        gap = check_tolerance("gap", gap, ValueError)
    if max_trials is not None and (isinstance(max_trials, bool) or max_trials < 0
                                   or not isinstance(max_trials, int | np.integer)):
        raise ValueError(f"`max_trials` is {max_trials!r}: expected an integer >= 0 or None")
    if horizon > 1 and (time_budget is not None or gap is not None or max_trials is not None):
        form = planning_form(model)
        root_obs, roots = _roots(model, form)
        beliefs = _sample_beliefs(form, roots, horizon, objective == "log_survival",
                                  int(n_beliefs), np.random.default_rng(seed))
        budget = _Budget(start, time_budget, gap, None if max_trials is None else int(max_trials))
        return _anytime(model, form, (root_obs, roots), horizon, objective, beliefs, budget,
                        progress)
    with progress_reporter(5, "pomdp_bounds", "stages", progress) as bar:
        def stage(name: str) -> None:
            bar.set_description(f"pomdp_bounds: {name}")

        stage("belief samples")
        form = planning_form(model)
        root_obs, roots = _roots(model, form)
        beliefs = _sample_beliefs(form, roots, horizon, objective == "log_survival",
                                  int(n_beliefs), np.random.default_rng(seed))
        bar.update(1)
        stage("point-based backups")
        plan, backup_value, sizes = _point_based_plan(model, form, roots, root_obs, horizon,
                                                      objective, beliefs)
        bar.update(1)
        stage("exact value of the plan")
        exact = evaluate_plan(model, plan)
        lower = exact.log_survival if objective == "log_survival" else exact.expected_log_reward
        bar.update(1)
        stage("fast informed bound")
        qs = _informed_vectors(form, horizon, objective)
        informed = _informed_bound(form, roots, horizon, objective, qs)
        bar.update(1)
        stage("sawtooth upper bound")
        upper = min(informed, sawtooth_upper(form, roots, beliefs, qs, objective))
        bar.update(1)
    return PomdpBounds(lower, upper, plan, objective, backup_value, sizes, informed)
