"""Exact finite-horizon alpha-vector planning for both objectives (incremental pruning).

Both optima over history-dependent policies are convex and piecewise linear in the belief
(proofs/Q9_alpha_vectors.md §1–§2): with Γ_t a finite set of vectors,

    T·J_T:      V_t(b) = max_{α∈Γ_t} b·α,      Γ_{T−1} = {r(·,a)},
                α = r(·,a) + Σ_{o'} G_{a,o'} g_{o'},             g_{o'} ∈ Γ_{t+1},
    log P(Ā_T): W_t(b̃) = max_{α∈Γ_t} b̃·α,     Γ_{T−1} = {p(·,a)},
                α = p(·,a) ∘ Σ_{o'} G_{a,o'} g_{o'},

with G_{a,o'}[s, s'] = P(s'|s,a) P(o'|s'), r = log p, and the root value
Σ_{o₀} P(o₀) V₀(b₀(o₀)) (log Σ_{o₀} P(o₀) W₀(b̃₀(o₀)) for the survival objective), the
quantities :func:`~survival_em.pomdp.belief_planning.belief_value_iteration` and
:func:`~survival_em.pomdp.belief_planning.belief_survival_dp` compute on the belief tree.
Each Γ_t is built by incremental pruning (Cassandra, Littman & Zhang 1997),
prune(… prune(prune(Γ_{a,1}) ⊕ prune(Γ_{a,2})) ⊕ …), with the pruning of
:mod:`survival_em.pomdp._prune` (pointwise dominance, witness points, Lark's filter with
HiGHS LPs). Three exact reductions keep the vectors short and few (Q9 §3, §5, §6):

* **Lumping** (:mod:`survival_em.pomdp._planning_form`). States with the same transition
  rows and survival (for every action) have the same entry in every vector; they are planned
  as one state. A Cassandra ``.POMDP`` file read by :mod:`survival_em.formats.cassandra` has
  one model state per (file state, last observation): its pairs lump back to the file's
  states (hallway: 896 model states → 57 planning states).
* **Faces.** After observing o the belief lives on F_o = the states that can emit o; Γ_t is
  kept per face (pruned on it, vectors of length |F_o|).
* **Scaling.** A survival vector's entries shrink like P(Ā) (they underflow past ~745
  nats): each face's set is stored as α(s) = e^{c(s)} α̂(s), with max_α α̂(s) = 1 per state
  s and the log scale c carried (a positive diagonal rescaling of the simplex changes no
  pruning decision). Sure death (p = 0) gives exact zeros (c = −inf where every vector is 0).

Sure death and T·J_T: r = log 0 = −inf; vectors hold −inf exactly (0·(−inf) = 0 at a belief
that puts no mass there) and the pruning treats the states where a vector is −inf as its own
support class (Q9 §4), so the value is exact in the extended reals, −inf included.
"""

from __future__ import annotations

import math
import time
from typing import Literal, NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_horizon
from survival_em.core.model import SurvivalModel
from survival_em.pomdp._planning_form import PlanningForm, face_blocks, planning_form
from survival_em.pomdp._prune import LP_BACKENDS, PRUNE_TOL, prune, values_at
from survival_em.pomdp.belief_space import BeliefSpaceTooLarge, _segment_logsumexp, belief_space

__all__ = ["MAX_VECTORS", "MAX_CANDIDATES", "TREE_NODES", "AlphaVectorsTooLarge", "AlphaTimeLimit",
           "PlanningForm",
           "AlphaLayer", "AlphaPlan", "planning_form", "alpha_value_iteration", "alpha_survival_dp"]

Objective = Literal["expected_log_reward", "log_survival"]

#: Default limit on the vectors of one face at one depth.
MAX_VECTORS = 20_000
#: Cross-sum candidates (vectors) formed at once before they are pruned (larger sums go in chunks).
MAX_CANDIDATES = 200_000
#: Default node budget of the belief tree above the vectors (``tree_depth="auto"``).
TREE_NODES = 20_000
#: Witness points kept per face between prunes (the most recent).
_POINTS_KEPT = 256


class AlphaVectorsTooLarge(ValueError):
    """A vector set exceeds ``max_vectors``."""


class AlphaTimeLimit(AlphaVectorsTooLarge):
    """The planning ran past ``time_limit`` (checked before each pruning)."""


class AlphaLayer(NamedTuple):
    """Γ_t, one vector set per face of :class:`PlanningForm`.

    vectors[f]: ``(K_f, |F_f|)``; T·J_T: V_t(b) = max_k Σ_i b(F_f[i]) α_k[i];
        log P(Ā_T): W_t(b̃) = max_k Σ_i b̃(F_f[i]) e^{log_scale[f][i]} α_k[i].
    log_scale[f]: ``(|F_f|,)`` (survival objective; None for T·J_T).
    actions[f]: ``(K_f,)`` the action at depth t of each vector's policy tree.
    successors[f]: ``(K_f, O)`` the rest of each vector's policy tree: on observing o after its
        action, the vector ``successors[f][k, o]`` of the next depth's face ``face_of[o]``
        (−1 where o cannot follow); None at depth T − 1. So α_k = r(·,a_k) + Σ_o G_{a_k,o} g_o
        (p(·,a_k) ∘ Σ_o … for log P) with g_o that vector: the policy graph of
        :mod:`survival_em.pomdp.policy_graph`.
    """

    vectors: tuple
    log_scale: tuple | None
    actions: tuple
    successors: tuple | None = None

    @property
    def n_vectors(self) -> int:
        return int(sum(len(v) for v in self.vectors))


class AlphaPlan(NamedTuple):
    """Alpha-vector planning result.

    value: the optimum over history-dependent policies — T·J_T (objective
        "expected_log_reward") or log P(Ā_T) ("log_survival").
    objective: which of the two.
    form: the :class:`PlanningForm` planned on.
    layers: Γ_t for t = k … T − 1 (:class:`AlphaLayer`, depth k first; empty when k = T).
    space: the belief tree of depths 0 … k − 1 (:class:`~survival_em.pomdp.belief_space.BeliefSpace`,
        the no-death or the survival process), k = ``space.horizon``.
    node_values: V_t (or log W_t) on the tree's nodes, t = 0 … k − 1.
    policy: the maximising action of every tree node, per depth (lowest index on ties).
    lps: the number of linear programmes solved.
    """

    value: float
    objective: str
    form: PlanningForm
    layers: tuple
    space: object
    node_values: tuple
    policy: tuple
    lps: int

    @property
    def tree_depth(self) -> int:
        return self.space.horizon

    @property
    def n_vectors(self) -> tuple[int, ...]:
        """Vectors per depth t = k … T − 1 (all faces)."""
        return tuple(layer.n_vectors for layer in self.layers)

    def __repr__(self) -> str:
        return (f"AlphaPlan({self.objective}={self.value:.10g}, T = {self.tree_depth + len(self.layers)}, "
                f"tree depths 0..{self.tree_depth - 1}, {self.form.n_states} planning states, "
                f"vectors per depth {list(self.n_vectors)[:6]}…)")


# -- one backup ----------------------------------------------------------------------------


def _ext_project(vectors: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(K, |F|) rows Σ_{s'} m[s, s'] g(s') with 0·(−inf) = 0 (m ≥ 0 ``(|F|, |F_o|)``)."""
    dead = np.isneginf(vectors)
    out = np.where(dead, 0.0, vectors) @ m.T
    if dead.any():
        out[dead.astype(np.float64) @ (m.T > 0).astype(np.float64) > 0] = -np.inf
    return out


class _Pool(NamedTuple):
    points: list  # per face, (P, |F|) witness points
    lps: list     # one counter
    tol: float
    lp: str
    deadline: float  # time.monotonic() past which a pruning raises AlphaTimeLimit (inf: none)


def _pruned(vectors: np.ndarray, pool: _Pool, f: int) -> np.ndarray:
    if time.monotonic() > pool.deadline:
        raise AlphaTimeLimit(f"face {f}: the planning ran past `time_limit` ({pool.lps[0]} LPs "
                             "solved); raise `time_limit` or use the bounds (pomdp_bounds)")
    res = prune(vectors, pool.points[f], tol=pool.tol, lp=pool.lp)
    pool.lps[0] += res.lps
    if len(res.points):
        pool.points[f] = np.concatenate([res.points, pool.points[f]])[:_POINTS_KEPT]
    return res.keep


def _cross_sum(s_vec: np.ndarray, b_vec: np.ndarray, pool: _Pool, f: int):
    """prune(S ⊕ B) as the index pairs (i, j) of s_vec[i] + b_vec[j] kept, in chunks of S beyond
    MAX_CANDIDATES (prune(X ∪ Y) = prune(prune X ∪ prune Y))."""
    k1, k2 = len(s_vec), len(b_vec)
    step = max(1, MAX_CANDIDATES // k2)
    parts = []
    for lo in range(0, k1, step):
        i = np.repeat(np.arange(lo, min(k1, lo + step)), k2)
        j = np.tile(np.arange(k2), i.size // k2)
        keep = _pruned(s_vec[i] + b_vec[j], pool, f)
        parts.append((i[keep], j[keep]))
    i, j = (np.concatenate(x) for x in zip(*parts, strict=True))
    if len(parts) > 1:
        keep = _pruned(s_vec[i] + b_vec[j], pool, f)
        i, j = i[keep], j[keep]
    return i, j


def _check_size(count: int, t: int, f: int, max_vectors: int) -> None:
    if count > max_vectors:
        raise AlphaVectorsTooLarge(
            f"depth {t}, face {f}: {count} vectors after pruning, more than `max_vectors` = "
            f"{max_vectors}; lower `horizon`, raise `max_vectors` or plan more depths on the tree "
            f"(`tree_depth`)")


def _normalise_scale(v: np.ndarray, c: np.ndarray):
    """(α̂, c) with max_k α̂_k(s) = 1 where some vector is positive (c = −inf where none is)."""
    top = v.max(axis=0)
    pos = top > 0
    out = np.where(pos, v / np.where(pos, top, 1.0), 0.0)
    with np.errstate(divide="ignore"):
        return out, np.where(pos, c + np.log(np.where(pos, top, 1.0)), -np.inf)


def _last_layer(form: PlanningForm, objective: Objective, pool: _Pool) -> AlphaLayer:
    """Γ_{T−1} = {r(·,a)} (or {p(·,a)}, scaled) per face, pruned."""
    vecs, scales, acts = [], [], []
    for f, face in enumerate(form.faces):
        table = (form.reward if objective == "expected_log_reward" else form.survival)[face].T
        keep = _pruned(table, pool, f)
        v = table[keep]
        if objective == "log_survival":
            v, c = _normalise_scale(v, np.zeros(face.size))
            scales.append(c)
        vecs.append(v)
        acts.append(keep.astype(np.int64))
    return AlphaLayer(tuple(vecs), tuple(scales) if objective == "log_survival" else None, tuple(acts))


def _action_sets(form: PlanningForm, mats: list, a: int, f: int, nxt: AlphaLayer,
                 objective: Objective):
    """The sets G_{a,o} Γ_{t+1} on face f (one per o emitted), and the log scale m_a of the
    survival vectors: α = e^{m_a(s)} α̂ with m_a(s) = log p(s,a) + the row's largest log scale."""
    if objective == "expected_log_reward":
        return [_ext_project(nxt.vectors[fo], m) for fo, m, _ in mats], None
    face = form.faces[f]
    row_top = np.full(face.size, -np.inf)
    for fo, m, _ in mats:
        row_top = np.maximum(row_top, np.where(m > 0, nxt.log_scale[fo][None, :], -np.inf).max(axis=1))
    with np.errstate(divide="ignore"):
        log_p = np.log(form.survival[face, a])
    live = np.isfinite(row_top) & np.isfinite(log_p)
    shift = np.where(live, row_top, 0.0)
    sets = []
    for fo, m, _ in mats:
        h = m * np.exp(np.minimum(nxt.log_scale[fo][None, :] - shift[:, None], 0.0))
        h[~live] = 0.0
        sets.append(nxt.vectors[fo] @ h.T)
    return sets, np.where(live, row_top + log_p, -np.inf)


def _incremental(sets: list, pool: _Pool, f: int):
    """prune(… prune(prune(Γ₁) ⊕ prune(Γ₂)) ⊕ …), a one-vector set added as a translation:
    (vectors ``(K, |F|)``, choice ``(K, len(sets))``: the row of each set summed into each)."""
    keeps = [_pruned(b, pool, f) for b in sets]
    pruned = [b[k] for b, k in zip(sets, keeps, strict=True)]
    shift = sum((b[0] for b in pruned if len(b) == 1), np.zeros(pruned[0].shape[1]))
    many = [i for i, b in enumerate(pruned) if len(b) > 1]
    choice_one = np.array([k[0] if len(k) == 1 else -1 for k in keeps], dtype=np.int64)
    if not many:
        return shift[None, :], choice_one[None, :]
    acc, idx = pruned[many[0]], keeps[many[0]][:, None]
    for m in many[1:]:
        i, j = _cross_sum(acc, pruned[m], pool, f)
        acc, idx = acc[i] + pruned[m][j], np.c_[idx[i], keeps[m][j]]
    choice = np.repeat(choice_one[None, :], len(acc), axis=0)
    choice[:, many] = idx
    return acc + shift, choice


def _face_backup(form: PlanningForm, mats: list, f: int, nxt: AlphaLayer, objective: Objective,
                 pool: _Pool):
    """Γ_t on face f: (vectors, log scale or None, actions, successors ``(K, O)``)."""
    per_action, scales, succ = [], [], []
    n_o = len(form.face_of)
    for a in range(form.n_actions):
        sets, m_a = _action_sets(form, mats[a], a, f, nxt, objective)
        acc, choice = _incremental(sets, pool, f)
        if objective == "expected_log_reward":
            acc = acc + form.reward[form.faces[f], a][None, :]
        per_action.append(acc)
        scales.append(m_a)
        s_a = np.full((len(acc), n_o), -1, dtype=np.int64)
        s_a[:, [o for _, _, o in mats[a]]] = choice
        succ.append(s_a)
    actions = np.concatenate([np.full(len(v), a, dtype=np.int64) for a, v in enumerate(per_action)])
    succ = np.concatenate(succ)
    if objective == "expected_log_reward":
        union = np.concatenate(per_action)
        keep = _pruned(union, pool, f)
        return union[keep], None, actions[keep], succ[keep]
    with np.errstate(divide="ignore"):
        tops = np.stack([np.log(v.max(axis=0)) + m for v, m in zip(per_action, scales, strict=True)])
    c = tops.max(axis=0)
    live = np.isfinite(c)
    c0 = np.where(live, c, 0.0)
    union = np.concatenate([v * np.exp(np.where(live & np.isfinite(m), m - c0, -np.inf))
                            for v, m in zip(per_action, scales, strict=True)])
    keep = _pruned(union, pool, f)
    v, c = _normalise_scale(union[keep], c0)
    return v, c, actions[keep], succ[keep]


# -- the tree above the vectors ------------------------------------------------------------


def _planning_beliefs(form: PlanningForm, layer) -> sp.csr_array:
    """The nodes' beliefs over planning states, CSR ``(N, n)`` (members of a class summed)."""
    b = sp.csr_array((np.exp(layer.log_belief), form.state_of[layer.states], layer.indptr),
                     shape=(layer.n_nodes, form.n_states))
    b.sum_duplicates()
    return b


def _frontier(form: PlanningForm, layer, first: AlphaLayer | None, objective: Objective) -> np.ndarray:
    """``(N, A)``: the backup at the nodes of the tree's last depth from Γ of the next depth,

        R(b,a) + Σ_{o'} max_{g} (b G_{a,o'})·g     or     log Σ_{o'} max_{g} (b̃ ∘ p_a) G_{a,o'} e^{c} ĝ,

    (the step values alone when the tree reaches T − 1)."""
    beliefs = _planning_beliefs(form, layer)
    if first is None and objective == "expected_log_reward":
        return layer.step
    if first is None:  # log σ(b̃,a) = log Σ_s b̃(s) p(s,a), exact where p = 0
        with np.errstate(divide="ignore"):
            return np.log(beliefs @ form.survival)
    out = np.empty((layer.n_nodes, form.n_actions))
    for a in range(form.n_actions):
        if objective == "expected_log_reward":
            acc = layer.step[:, a].copy()
        else:
            terms = []
            beliefs_a = sp.csr_array(beliefs * form.survival[:, a][None, :])
        for o, g in enumerate(form.blocks[a]):
            fo = int(form.face_of[o])
            if fo < 0:
                continue
            u = (beliefs @ g if objective == "expected_log_reward" else beliefs_a @ g)
            u = u[:, form.faces[fo]].toarray()
            if not u.any():
                continue
            if objective == "expected_log_reward":
                acc += values_at(u, first.vectors[fo]).max(axis=1)
                continue
            with np.errstate(divide="ignore"):
                x = np.where(u > 0, np.log(u) + first.log_scale[fo][None, :], -np.inf)
            top = x.max(axis=1)
            shift = np.where(np.isfinite(top), top, 0.0)
            with np.errstate(divide="ignore"):
                terms.append(np.log((np.exp(x - shift[:, None]) @ first.vectors[fo].T).max(axis=1)) + shift)
        out[:, a] = acc if objective == "expected_log_reward" else (
            _logsumexp(np.stack(terms), axis=0) if terms else -np.inf)
    return out


def _logsumexp(x: np.ndarray, axis: int):
    top = np.max(x, axis=axis, keepdims=True)
    shift = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(np.log(np.exp(x - shift).sum(axis=axis, keepdims=True)) + shift, axis=axis)


def _tree_dp(space, frontier: np.ndarray, objective: Objective):
    """The belief-tree DP of belief_planning from the frontier's (N, A) table up to the roots."""
    n_a, k = space.n_actions, space.horizon
    values, actions = [None] * k, [None] * k
    psi = frontier
    for t in range(k - 1, -1, -1):
        layer = space.layers[t]
        if t < k - 1:
            seg = layer.edge_node * n_a + layer.edge_action
            if objective == "expected_log_reward":
                cont = np.bincount(seg, weights=np.exp(layer.edge_log_prob) * values[t + 1][layer.edge_child],
                                   minlength=layer.n_nodes * n_a)
                psi = layer.step + cont.reshape(layer.n_nodes, n_a)
            else:
                psi = _segment_logsumexp(seg, layer.edge_log_prob + values[t + 1][layer.edge_child],
                                         layer.n_nodes * n_a).reshape(layer.n_nodes, n_a)
        actions[t] = np.argmax(psi, axis=1)
        values[t] = psi[np.arange(layer.n_nodes), actions[t]]
    x = space.root_log_prob + values[0][space.root_node] if objective == "log_survival" else None
    value = (float(np.sum(np.exp(space.root_log_prob) * values[0][space.root_node]))
             if x is None else float(_logsumexp(x, axis=0)))
    return value, tuple(values), tuple(actions)


def _tree(model: SurvivalModel, horizon: int, process: str, tree_depth, max_nodes: int):
    """The belief tree of depths 0 … k − 1: k = ``tree_depth``, or for "auto" the largest k ≤ T
    whose tree has at most ``max_nodes`` nodes: k doubles its steps while the tree, predicted
    from the last depths' growth, still fits, and halves them past it (a failed try costs
    a whole depth, a try from scratch the tree so far)."""
    if process == "survival" and np.any(model.survival == 0):
        # belief_space's survival process forms −inf − (−inf) where p = 0 (NaN steps and edges):
        # only its roots are used, whose beliefs do not involve p (the steps are recomputed)
        if tree_depth not in ("auto", 1):
            raise ValueError(f"`tree_depth` is {tree_depth!r}: the survival objective plans only the "
                             "roots on the belief tree (tree_depth=1) when some survival is 0")
        with np.errstate(invalid="ignore"):
            return belief_space(model, 1, process=process)
    if tree_depth != "auto":
        if isinstance(tree_depth, bool) or not isinstance(tree_depth, int | np.integer) or not (
                1 <= tree_depth <= horizon):
            raise ValueError(f"`tree_depth` is {tree_depth!r}: expected 'auto' or 1 .. {horizon}")
        return belief_space(model, int(tree_depth), process=process)
    best, step = belief_space(model, 1, process=process), 1
    while best.horizon < horizon:
        k = min(horizon, best.horizon + step)
        sizes = best.n_nodes
        growth = sizes[-1] / sizes[-2] if len(sizes) > 1 else 1.0
        predicted = best.total_nodes + sizes[-1] * sum(growth ** i for i in range(1, k - best.horizon + 1))
        try:
            if predicted > max_nodes:
                raise BeliefSpaceTooLarge("predicted")
            best, step = belief_space(model, k, process=process, max_nodes=max_nodes), 2 * step
        except BeliefSpaceTooLarge:
            if step == 1:
                break
            step //= 2
    return best


def _plan(model: SurvivalModel, horizon: int, objective: Objective, *, form: str, tree_depth,
          tree_nodes: int, tol: float, lp: str, max_vectors: int, time_limit) -> AlphaPlan:
    horizon = check_horizon(horizon)
    if time_limit is not None and (isinstance(time_limit, bool) or not isinstance(time_limit, int | float)
                                   or not time_limit > 0):
        raise ValueError(f"`time_limit` is {time_limit!r}: expected None or seconds > 0")
    deadline = math.inf if time_limit is None else time.monotonic() + float(time_limit)
    if lp not in LP_BACKENDS:
        raise ValueError(f"`lp` is {lp!r}: expected one of {LP_BACKENDS}")
    if isinstance(tol, bool) or not (isinstance(tol, float | int) and 0 <= tol < 1):
        raise ValueError(f"`tol` is {tol!r}: expected 0 <= tol < 1")
    space = _tree(model, horizon, "no-death" if objective == "expected_log_reward" else "survival",
                  tree_depth, tree_nodes)
    k = space.horizon
    pf = planning_form(model, form)
    pool = _Pool([np.zeros((0, face.size)) for face in pf.faces], [0], float(tol), lp, deadline)
    layers = []
    if k < horizon:
        mats = face_blocks(pf)
        layers.append(_last_layer(pf, objective, pool))
        for t in range(horizon - 2, k - 1, -1):
            parts = [_face_backup(pf, mats[f], f, layers[-1], objective, pool) for f in range(len(pf.faces))]
            for f, part in enumerate(parts):
                _check_size(len(part[0]), t, f, max_vectors)
            layers.append(AlphaLayer(tuple(p[0] for p in parts),
                                     tuple(p[1] for p in parts) if objective == "log_survival" else None,
                                     tuple(p[2] for p in parts), tuple(p[3] for p in parts)))
    frontier = _frontier(pf, space.layers[-1], layers[-1] if layers else None, objective)
    value, node_values, policy = _tree_dp(space, frontier, objective)
    return AlphaPlan(value, objective, pf, tuple(layers[::-1]), space, node_values, policy, pool.lps[0])


def alpha_value_iteration(model: SurvivalModel, horizon: int, *, form: str = "lumped",
                          tree_depth="auto", tree_nodes: int = TREE_NODES, tol: float = PRUNE_TOL,
                          lp: str = "auto", max_vectors: int = MAX_VECTORS,
                          time_limit: float | None = None) -> AlphaPlan:
    """max over history-dependent policies of T·J_T by alpha vectors (incremental pruning).

    The value iteration of :func:`~survival_em.pomdp.belief_planning.belief_value_iteration`
    on the whole belief simplex at once (module docstring; derivation in
    proofs/Q9_alpha_vectors.md):

        Γ_{T−1} = {r(·,a)},   Γ_t = prune ∪_a [ r(·,a) + ⊕_{o'} G_{a,o'} Γ_{t+1} ],

    for t ≥ k, then the belief-tree recursion on depths k − 1 … 0 with V_{k−1}(b) = the backup
    of Γ_k at b, and value = Σ_{o₀} P(o₀) V₀(b₀(o₀)). Exact in the extended reals (r = −inf
    where survival is 0).

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (or an MDP, read as o = s).
    horizon : int
        T ≥ 1.
    form : {"lumped", "model", "flat"}
        Plan on the lumped states (default; Q9 §5), on the model's own states, or on the
        model's own states with one face spanning them all (no §5–§6: for measuring them).
    tree_depth : int or "auto"
        Depths 0 … k − 1 on the belief tree (:func:`~survival_em.pomdp.belief_space.belief_space`),
        depths k … T − 1 by vectors: 1 = only the roots on the tree; "auto" (default) the
        largest k whose tree has at most ``tree_nodes`` nodes (k = T: the tree alone).
    tree_nodes : int
        The node budget of ``tree_depth="auto"`` (default :data:`TREE_NODES`).
    tol : float
        The LP tolerance of the pruning, relative to each set's spread (default 1e-10).
    lp : {"auto", "highs", "linprog"}
        The LP backend of :mod:`survival_em.pomdp._prune` ("auto": highspy when it imports).
    max_vectors : int
        Raise :class:`AlphaVectorsTooLarge` when one face's set exceeds this.
    time_limit : float, optional
        Seconds; raise :class:`AlphaTimeLimit` (an :class:`AlphaVectorsTooLarge`) at the first
        pruning past it (default None: no limit).

    Returns
    -------
    AlphaPlan
    """
    return _plan(model, horizon, "expected_log_reward", form=form, tree_depth=tree_depth,
                 tree_nodes=tree_nodes, tol=tol, lp=lp, max_vectors=max_vectors,
                 time_limit=time_limit)


def alpha_survival_dp(model: SurvivalModel, horizon: int, *, form: str = "lumped",
                      tree_depth="auto", tree_nodes: int = TREE_NODES, tol: float = PRUNE_TOL,
                      lp: str = "auto", max_vectors: int = MAX_VECTORS,
                      time_limit: float | None = None) -> AlphaPlan:
    """max over history-dependent policies of log P(Ā_T) by alpha vectors, rescaled per state.

        Γ_{T−1} = {p(·,a)},   Γ_t = prune ∪_a [ p(·,a) ∘ ⊕_{o'} G_{a,o'} Γ_{t+1} ],

    each Γ_t stored as e^{c(s)} α̂(s) (module docstring), then the survival DP of
    :func:`~survival_em.pomdp.belief_planning.belief_survival_dp` on the tree's depths
    k − 1 … 0 in log space, log W_{k−1}(b̃) = log of the backup of Γ_k at b̃. Sure death
    (p = 0) is exact: the entry is 0 and the value −inf when every policy dies surely. The
    parameters and the result are those of :func:`alpha_value_iteration`.
    """
    return _plan(model, horizon, "log_survival", form=form, tree_depth=tree_depth,
                 tree_nodes=tree_nodes, tol=tol, lp=lp, max_vectors=max_vectors,
                 time_limit=time_limit)

