"""Exact planning and Algorithm 1 on the reachable belief space of a POMDP.

On the tree (DAG after merging) of :func:`~survival_em.pomdp.belief_space.belief_space`:
:func:`belief_value_iteration` (the history-dependent optimum of T·J_T, no-death process),
:func:`belief_survival_dp` (the history-dependent optimum of log P(Ā_T), survival-conditioned
process, log space), :func:`evaluate_belief_policy`, the analytic soft-Bellman E-step with a
history-dependent π_Q (:func:`belief_soft_bellman_e_step`, exact) and :func:`belief_em`, which
runs Algorithm 1 with it and checks C4 and C5 on the tree. The recursions are in the docstring
of :mod:`survival_em.pomdp.belief_space`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_horizon
from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.mdp.em import EMRecord
from survival_em.pomdp.alpha import TREE_NODES, AlphaPlan, alpha_survival_dp, alpha_value_iteration
from survival_em.pomdp.belief_space import (
    MAX_NODES,
    MERGE_RTOL,
    BeliefLayer,
    BeliefSpace,
    BeliefSpaceTooLarge,
    Process,
    _channel,
    _expand,
    _run_logsumexp,
    _segment_logsumexp,
    _starts,
    belief_space,
)

__all__ = [
    "BeliefValueIteration",
    "BeliefSurvivalDP",
    "BeliefEStep",
    "BeliefEvaluation",
    "BeliefEMResult",
    "belief_value_iteration",
    "belief_survival_dp",
    "belief_soft_bellman_e_step",
    "evaluate_belief_policy",
    "belief_neg_free_energy",
    "uniform_belief_policy",
    "belief_em",
]

def uniform_belief_policy(space: BeliefSpace) -> tuple[np.ndarray, ...]:
    """π(a | node) = 1/A on every node of every depth: tables ``(N_t, A)``."""
    return tuple(np.full((n, space.n_actions), 1.0 / space.n_actions) for n in space.n_nodes)


def _policy_probs(space: BeliefSpace, policy, atol: float = 1e-12) -> tuple[np.ndarray, ...]:
    """A belief-node policy as T probability tables ``(N_t, A)``.

    Accepted per depth: integer actions ``(N_t,)`` or probabilities ``(N_t, A)``.
    """
    if len(policy) != space.horizon:
        raise PolicyError(f"`policy` has {len(policy)} depths: expected T = {space.horizon}")
    out = []
    for t, (table, n) in enumerate(zip(policy, space.n_nodes, strict=True)):
        table = np.asarray(table)
        if np.issubdtype(table.dtype, np.integer):
            if table.shape != (n,) or (table.size and (table.min() < 0 or table.max() >= space.n_actions)):
                raise PolicyError(f"`policy[{t}]` has shape {table.shape}: expected ({n},) actions "
                                  f"in 0 .. {space.n_actions - 1}")
            probs = np.zeros((n, space.n_actions))
            probs[np.arange(n), table] = 1.0
        else:
            probs = np.asarray(table, dtype=np.float64)
            if probs.shape != (n, space.n_actions):
                raise PolicyError(f"`policy[{t}]` has shape {probs.shape}: expected ({n}, {space.n_actions})")
            if not np.all(np.isfinite(probs)) or (probs < 0).any():
                raise PolicyError(f"`policy[{t}]` has entries that are negative or not finite")
            err = np.abs(probs.sum(axis=1) - 1.0)
            if err.size and err.max() > atol:
                k = int(np.argmax(err))
                raise PolicyError(f"`policy[{t}, {k}]` sums to {probs[k].sum()!r}, not 1")
        out.append(probs)
    return tuple(out)


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


def _logsumexp_rows(x: np.ndarray) -> np.ndarray:
    top = np.max(x, axis=1)
    shift = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return np.log(np.exp(x - shift[:, None]).sum(axis=1)) + shift


def _segments(layer: BeliefLayer, n_actions: int) -> np.ndarray:
    return layer.edge_node * n_actions + layer.edge_action


def _continuation(layer: BeliefLayer, v_next: np.ndarray, n_actions: int) -> np.ndarray:
    """Σ_{o'} P(o'|b,a) V_{t+1}(b'_{a,o'}) as ``(N, A)``."""
    n = layer.n_nodes
    total = np.bincount(_segments(layer, n_actions),
                        weights=np.exp(layer.edge_log_prob) * v_next[layer.edge_child],
                        minlength=n * n_actions)
    return total.reshape(n, n_actions)


def _log_continuation(layer: BeliefLayer, log_w_next: np.ndarray, n_actions: int) -> np.ndarray:
    """log Σ_{o'} P(A=1, o'|b̃,a) W_{t+1}(b̃'_{a,o'}) as ``(N, A)``."""
    n = layer.n_nodes
    out = _segment_logsumexp(_segments(layer, n_actions),
                             layer.edge_log_prob + log_w_next[layer.edge_child], n * n_actions)
    return out.reshape(n, n_actions)


def _space_for(model: SurvivalModel, horizon: int, space: BeliefSpace | None, process: Process,
               rtol: float, max_nodes: int) -> BeliefSpace:
    if space is None:
        return belief_space(model, horizon, process=process, rtol=rtol, max_nodes=max_nodes)
    if space.process != process or space.horizon != horizon:
        raise ValueError(f"`space` is the {space.process!r} space of T = {space.horizon}: "
                         f"expected the {process!r} space of T = {horizon}")
    return space


#: The values of ``method`` of the two planners.
METHODS = ("enumerate", "alpha", "auto")


def _chosen_space(model: SurvivalModel, horizon: int, space: BeliefSpace | None, process: Process,
                  rtol: float, max_nodes: int, method: str) -> BeliefSpace | None:
    """The enumerated space, or None where the alpha vectors plan instead.

    "auto" enumerates unless the tree exceeds its limits (:class:`BeliefSpaceTooLarge`), or
    the objective is log P(Ā_T) on a model with survival 0 (the survival-conditioned
    enumeration is not defined there: it forms −inf − (−inf)), and then plans by alpha vectors.
    """
    if method not in METHODS:
        raise ValueError(f"`method` is {method!r}: expected one of {METHODS}")
    if method == "alpha" and space is not None:
        raise ValueError("`space` is given with method='alpha': the alpha vectors plan on the whole "
                         "simplex (pass method='enumerate' to reuse a belief space)")
    if method == "alpha" or (method == "auto" and space is None and process == "survival"
                             and np.any(model.survival == 0)):
        return None
    if method == "auto" and space is None:
        try:
            return belief_space(model, horizon, process=process, rtol=rtol, max_nodes=max_nodes)
        except BeliefSpaceTooLarge:
            return None
    return _space_for(model, horizon, space, process, rtol, max_nodes)


# -- planning --------------------------------------------------------------------------


class BeliefValueIteration(NamedTuple):
    """Value iteration on the no-death belief MDP.

    value: Σ_{o₀} P(o₀) V₀(b₀(o₀)) = max over history-dependent policies of T·J_T.
    node_values: V_t on the nodes of depth t, t = 0 … T − 1.
    policy: the greedy action of every node, per depth ``(N_t,)`` (lowest index on ties).
    space: the no-death :class:`BeliefSpace`.
    alpha_vectors: the :class:`~survival_em.pomdp.alpha.AlphaPlan` when the alpha vectors
        planned (``method="alpha"``, or "auto" past the tree's limits); then ``node_values``,
        ``policy`` and ``space`` are None (the tree of all T depths was not built; the plan
        holds the tree of its top depths and the vectors of the rest). None otherwise.
    """

    value: float
    node_values: tuple | None
    policy: tuple | None
    space: BeliefSpace | None
    alpha_vectors: AlphaPlan | None = None

    def __repr__(self) -> str:
        if self.node_values is None:
            return f"BeliefValueIteration(value={self.value:.10g}, by {self.alpha_vectors!r})"
        return (f"BeliefValueIteration(value={self.value:.10g}, T = {len(self.node_values)}, "
                f"nodes per depth {[len(v) for v in self.node_values][:6]}…)")


class BeliefSurvivalDP(NamedTuple):
    """The survival DP on the survival-conditioned belief tree.

    log_survival: log Σ_{o₀} P(o₀) W₀(b̃₀(o₀)) = max over history-dependent
        policies of log P(Ā_T).
    node_log_survival: log W_t on the nodes of depth t.
    policy: the maximising action of every node, per depth (lowest index on ties).
    space: the survival :class:`BeliefSpace`.
    alpha_vectors: as in :class:`BeliefValueIteration` (then the three fields above are None).
    """

    log_survival: float
    node_log_survival: tuple | None
    policy: tuple | None
    space: BeliefSpace | None
    alpha_vectors: AlphaPlan | None = None

    @property
    def survival_probability(self) -> float:
        """max_π P(Ā_T | π) = exp(log_survival): the plain probability beside its log (0 may underflow)."""
        return float(np.exp(self.log_survival))

    def __repr__(self) -> str:
        if self.node_log_survival is None:
            return f"BeliefSurvivalDP(log_survival={self.log_survival:.10g}, by {self.alpha_vectors!r})"
        return (f"BeliefSurvivalDP(log_survival={self.log_survival:.10g}, T = "
                f"{len(self.node_log_survival)}, nodes per depth "
                f"{[len(v) for v in self.node_log_survival][:6]}…)")


def belief_value_iteration(model: SurvivalModel, horizon: int, *, space: BeliefSpace | None = None,
                           rtol: float = MERGE_RTOL, max_nodes: int = MAX_NODES,
                           method: str = "enumerate") -> BeliefValueIteration:
    """max over history-dependent policies of T·J_T: value iteration on the belief MDP.

        V_{T−1}(b) = max_a R(b,a),
        V_t(b)     = max_a [R(b,a) + Σ_{o'} P(o'|b,a) V_{t+1}(b'_{a,o'})],

    vectorised over the nodes of each depth. ``space``: a no-death
    :func:`belief_space` of the same horizon to reuse (else it is enumerated).

    ``method``: "enumerate" (default: the belief tree of all T depths, the recursion above),
    "alpha" (:func:`~survival_em.pomdp.alpha.alpha_value_iteration`: the same optimum by alpha
    vectors, exact on the whole simplex; proofs/Q9_alpha_vectors.md), or "auto" (enumerate
    unless the tree exceeds ``max_nodes`` or another of its limits, then alpha vectors).
    """
    horizon = check_horizon(horizon)
    space = _chosen_space(model, horizon, space, "no-death", rtol, max_nodes, method)
    if space is None:
        plan = alpha_value_iteration(model, horizon, tree_nodes=min(max_nodes, TREE_NODES))
        return BeliefValueIteration(plan.value, None, None, None, plan)
    n_a = space.n_actions
    values, actions = [None] * horizon, [None] * horizon
    v_next = None
    for t in range(horizon - 1, -1, -1):
        layer = space.layers[t]
        psi = layer.step if v_next is None else layer.step + _continuation(layer, v_next, n_a)
        actions[t] = np.argmax(psi, axis=1)
        v_next = values[t] = psi[np.arange(layer.n_nodes), actions[t]]
    value = float(np.sum(np.exp(space.root_log_prob) * values[0][space.root_node]))
    return BeliefValueIteration(value, tuple(values), tuple(actions), space)


def belief_survival_dp(model: SurvivalModel, horizon: int, *, space: BeliefSpace | None = None,
                       rtol: float = MERGE_RTOL, max_nodes: int = MAX_NODES,
                       method: str = "enumerate") -> BeliefSurvivalDP:
    """max over history-dependent policies of log P(Ā_T): the survival DP on beliefs, in log space.

        log W_{T−1}(b̃) = max_a log σ(b̃,a),
        log W_t(b̃)     = max_a log Σ_{o'} P(A_{t+1}=1, o'|b̃,a) W_{t+1}(b̃'_{a,o'}).

    ``method``: "enumerate" (default), "alpha" (:func:`~survival_em.pomdp.alpha.alpha_survival_dp`)
    or "auto" (enumerate unless the tree exceeds its limits, or survival is 0 somewhere: the
    survival-conditioned tree forms −inf − (−inf) there; then alpha vectors), as in
    :func:`belief_value_iteration`.
    """
    horizon = check_horizon(horizon)
    space = _chosen_space(model, horizon, space, "survival", rtol, max_nodes, method)
    if space is None:
        plan = alpha_survival_dp(model, horizon, tree_nodes=min(max_nodes, TREE_NODES))
        return BeliefSurvivalDP(plan.value, None, None, None, plan)
    n_a = space.n_actions
    values, actions = [None] * horizon, [None] * horizon
    w_next = None
    for t in range(horizon - 1, -1, -1):
        layer = space.layers[t]
        psi = layer.step if w_next is None else _log_continuation(layer, w_next, n_a)
        actions[t] = np.argmax(psi, axis=1)
        w_next = values[t] = psi[np.arange(layer.n_nodes), actions[t]]
    x = space.root_log_prob + values[0][space.root_node]
    top = float(np.max(x))
    log_survival = float(np.log(np.sum(np.exp(x - top))) + top)
    return BeliefSurvivalDP(log_survival, tuple(values), tuple(actions), space)


# -- Algorithm 1 on beliefs ------------------------------------------------------------


class BeliefEStep(NamedTuple):
    """The soft-Bellman E-step on the no-death belief tree.

    policy: π_Q on the nodes, per depth ``(N_t, A)``.
    value: max_{π_Q} −F(Q_{π_Q}, P_{π^k}) = Σ_{o₀} P(o₀) V₀(b₀(o₀)).
    node_values: V_t per depth.
    max_change: max |π_Q − π^k| over nodes and actions.
    """

    policy: tuple
    value: float
    node_values: tuple
    max_change: float


def belief_soft_bellman_e_step(space: BeliefSpace, prior) -> BeliefEStep:
    """Algorithm 1's E-step with a history-dependent π_Q, exact, on the belief MDP.

        Ψ_t(b,a) = R(b,a) + Σ_{o'} P(o'|b,a) V_{t+1}(b'_{a,o'}),   V_T = 0,
        V_t(b)   = log Σ_a π^k(a|b) exp Ψ_t(b,a),
        π_Q(a|b) = π^k(a|b) exp(Ψ_t(b,a) − V_t(b)).

    Q(τ) = P(τ|π_Q) shares dynamics and observations with P_{π^k}, so
    −F(Q, P_{π^k}) = E_Q Σ_t [r(s_t,a_t) − log π_Q(a_t|h_t)/π^k(a_t|h_t)]; with π^k a
    function of the belief node, the maximiser over all history-dependent π_Q is
    a function of the node too (induction on t), and the recursion above is the
    MDP E-step of proofs/C6_soft_bellman.md on the belief MDP.
    """
    if space.process != "no-death":
        raise ValueError("`space` must be the 'no-death' belief space (the bound lives on it)")
    probs = _policy_probs(space, prior)
    n_a, horizon = space.n_actions, space.horizon
    values, new = [None] * horizon, [None] * horizon
    v_next = None
    max_change = 0.0
    for t in range(horizon - 1, -1, -1):
        layer = space.layers[t]
        psi = layer.step if v_next is None else layer.step + _continuation(layer, v_next, n_a)
        x = psi + _log(probs[t])
        v = _logsumexp_rows(x)
        new[t] = np.exp(x - v[:, None])
        max_change = max(max_change, float(np.max(np.abs(new[t] - probs[t]))) if v.size else 0.0)
        v_next = values[t] = v
    value = float(np.sum(np.exp(space.root_log_prob) * values[0][space.root_node]))
    return BeliefEStep(tuple(new), value, tuple(values), max_change)


def _kl_rows(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(q > 0, q * (_log(q) - _log(p)), 0.0)
    return terms.sum(axis=1)


def belief_neg_free_energy(space: BeliefSpace, q_policy, policy) -> tuple[float, float, float]:
    """(−F(Q_{π_Q}, P_π), E_Q Σ_t r, KL(Q ‖ P_π)) by a forward pass over the no-death tree.

    μ₀(n) = Σ_{o₀ → n} P(o₀), μ_{t+1}(n') = Σ_{(n,a,o') → n'} μ_t(n) π_Q(a|n) P(o'|b_n,a);
    E_Q Σ r = Σ_t Σ_n μ_t(n) Σ_a π_Q(a|n) R(b_n,a); KL = Σ_t Σ_n μ_t(n) KL(π_Q(·|n) ‖ π(·|n)).
    """
    if space.process != "no-death":
        raise ValueError("`space` must be the 'no-death' belief space")
    q_probs, p_probs = _policy_probs(space, q_policy), _policy_probs(space, policy)
    mu = np.bincount(space.root_node, weights=np.exp(space.root_log_prob),
                     minlength=space.n_nodes[0])
    reward = kl = 0.0
    for t, layer in enumerate(space.layers):
        w = mu[:, None] * q_probs[t]
        reward += float(np.sum(w * layer.step))
        kl_t = _kl_rows(q_probs[t], p_probs[t])
        kl += float(np.sum(np.where(mu > 0, mu * kl_t, 0.0)))
        if t + 1 < space.horizon:
            flow = w[layer.edge_node, layer.edge_action] * np.exp(layer.edge_log_prob)
            mu = np.bincount(layer.edge_child, weights=flow, minlength=space.n_nodes[t + 1])
    return reward - kl, reward, kl


class BeliefEvaluation(NamedTuple):
    """A belief-node policy evaluated in state space (independent of the belief vectors).

    expected_log_reward: T·J_T(π) = E_π Σ_{t<T} log p(s_t, a_t).
    log_survival: log P(Ā_T | π).
    """

    expected_log_reward: float
    log_survival: float


def evaluate_belief_policy(model: SurvivalModel, space: BeliefSpace, policy) -> BeliefEvaluation:
    """T·J_T and log P(Ā_T) of a policy on the nodes of ``space``, by a forward pass over (node, state).

    The policy is history-dependent: a history reaches the node the edges
    (node, a, o') → child lead it to. With α_t(n, s) = P(s_t = s, node_t = n) (no
    death) and α̃_t(n, s) = P(s_t = s, node_t = n, A₁..A_t = 1), both in log space:

        α₀(n, s) = Σ_{o₀ → n} P(s₀ = s) P(o₀|s),
        α_{t+1}(n', s') = Σ_{(n,a,o') → n'} Σ_s α_t(n, s) π(a|n) P(s'|s,a) P(o'|s'),
        α̃ the same with an extra factor p(s,a),
        T·J_T = Σ_t Σ_{n,s,a} α_t(n,s) π(a|n) log p(s,a),
        P(Ā_T) = Σ_{n,s,a} α̃_{T−1}(n,s) π(a|n) p(s,a).

    Only the edge map is read (not the beliefs or the edge probabilities), so
    this checks the belief tree as well as evaluating the policy. Either belief
    space may be used.
    """
    probs = _policy_probs(space, policy)
    ch = _channel(model)
    n_s, n_a, n_o = ch.n_states, ch.n_actions, ch.n_obs
    obs = sp.identity(n_s, format="csr") if model.observations is None else model.observations
    obs_t = sp.csr_array(obs.T)
    obs_t.sort_indices()
    rep, pos = _expand(obs_t.indptr.astype(np.int64), space.root_observation)
    node = space.root_node[rep]
    state = obs_t.indices[pos].astype(np.int64)
    log_a = np.log(obs_t.data[pos]) + model.log_initial[state]
    keep = np.isfinite(log_a)
    node, state, log_a = _group(node[keep], state[keep], [log_a[keep]], n_s)
    log_a, log_at = log_a[0], log_a[0]
    reward = 0.0
    log_survival = -np.inf
    for t, layer in enumerate(space.layers):
        log_pi = _log(probs[t])[node]  # (entries, A)
        lw = log_a[:, None] + log_pi
        lwt = log_at[:, None] + log_pi + ch.reward[state]
        live = np.isfinite(lw)
        reward += float(np.sum(np.exp(lw[live]) * ch.reward[state][live]))
        if t + 1 == space.horizon:
            x = lwt[np.isfinite(lwt)]
            top = float(np.max(x))
            log_survival = float(np.log(np.sum(np.exp(x - top))) + top)
            break
        e_idx, a_idx = np.nonzero(live)
        rows = state[e_idx] * n_a + a_idx
        rep, pos = _expand(ch.p_indptr, rows)
        s_next = ch.p_indices[pos]
        base = (node[e_idx] * n_a + a_idx)[rep]
        lw_n = lw[e_idx, a_idx][rep] + ch.p_log[pos]
        lwt_n = lwt[e_idx, a_idx][rep] + ch.p_log[pos]
        rep2, pos2 = _expand(ch.o_indptr, s_next)
        o_next = ch.o_indices[pos2]
        key = base[rep2] * n_o + o_next
        edge_key = (layer.edge_node * n_a + layer.edge_action) * n_o + layer.edge_observation
        at = np.searchsorted(edge_key, key)
        if np.any(at >= edge_key.size) or np.any(edge_key[np.minimum(at, edge_key.size - 1)] != key):
            raise RuntimeError("internal: a reachable (node, action, observation) has no edge")
        child = layer.edge_child[at]
        node, state, (log_a, log_at) = _group(
            child, s_next[rep2],
            [lw_n[rep2] + ch.o_log[pos2], lwt_n[rep2] + ch.o_log[pos2]], n_s)
    return BeliefEvaluation(reward, log_survival)


def _group(node: np.ndarray, state: np.ndarray, logs: list, n_states: int):
    """Sum (in log space) the entries of each (node, state); sorted by (node, state)."""
    key = node * n_states + state
    order = np.argsort(key, kind="stable")
    key = key[order]
    starts = _starts(key)
    out = [_run_logsumexp(x[order], starts) for x in logs]
    key = key[starts]
    return key // n_states, key % n_states, out


class BeliefEMResult(NamedTuple):
    """Algorithm 1 on the belief MDP (π over belief nodes).

    policy: the final π^K, per depth ``(N_t, A)``.
    history: one :class:`~survival_em.mdp.em.EMRecord` per iteration k (after its
        M-step π^{k+1} = π_Q^k): ``e_step_value`` = max −F(Q, P_{π^k}) (backward
        pass); ``neg_free_energy`` = −F(Q_{π_Q^k}, P_{π^{k+1}}) by the forward pass
        over the belief tree (:func:`belief_neg_free_energy`);
        ``expected_log_reward``, ``log_survival`` of π^{k+1} by the state-space
        pass (:func:`evaluate_belief_policy`); ``kl_to_posterior`` =
        log_survival − expected_log_reward (the Jensen gap, C8, by that
        identity); ``max_policy_change``.
    space: the no-death :class:`BeliefSpace`.
    c4_residual: max_k |neg_free_energy − expected_log_reward| (C4: 0).
    c5_worst_decrease: max_k (f_{k−1} − f_k) over the neg_free_energy values
        (C5: ≤ 0 up to rounding; −inf with one iteration).
    e_step_residual: max_k |e_step_value − −F(Q_{π_Q^k}, P_{π^k})|, the latter by
        the forward pass (the backward value is the bound of its own policy).
    """

    policy: tuple
    history: list
    space: BeliefSpace
    c4_residual: float
    c5_worst_decrease: float
    e_step_residual: float


def belief_em(model: SurvivalModel, horizon: int, iterations: int = 20, *,
              space: BeliefSpace | None = None, initial_policy=None, rtol: float = MERGE_RTOL,
              max_nodes: int = MAX_NODES) -> BeliefEMResult:
    """Algorithm 1 with the exact history-dependent E-step, on the no-death belief tree.

    E-step :func:`belief_soft_bellman_e_step`; M-step π^{k+1} = π_Q^k. Each
    record's numbers come from three separate computations (backward pass,
    tree forward pass, state-space pass); C4 and C5 are measured, not assumed
    (:class:`BeliefEMResult`). ``initial_policy``: π⁰ on the nodes (default uniform).
    """
    horizon = check_horizon(horizon)
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise HorizonError(f"`iterations` is {iterations!r}: expected an integer >= 1")
    space = _space_for(model, horizon, space, "no-death", rtol, max_nodes)
    prior = _policy_probs(space, uniform_belief_policy(space) if initial_policy is None
                          else initial_policy)
    history: list[EMRecord] = []
    c4 = e_res = 0.0
    worst = -np.inf
    for k in range(iterations):
        est = belief_soft_bellman_e_step(space, prior)
        e_fwd, _, _ = belief_neg_free_energy(space, est.policy, prior)
        new = est.policy  # the M-step
        neg_f, _, _ = belief_neg_free_energy(space, new, new)
        ev = evaluate_belief_policy(model, space, new)
        if history:
            worst = max(worst, history[-1].neg_free_energy - neg_f)
        history.append(EMRecord(k, est.value, neg_f, ev.expected_log_reward, ev.log_survival,
                                ev.log_survival - ev.expected_log_reward, est.max_change))
        c4 = max(c4, abs(neg_f - ev.expected_log_reward))
        e_res = max(e_res, abs(est.value - e_fwd))
        prior = new
    return BeliefEMResult(prior, history, space, c4, worst, e_res)
