"""The reachable belief space of a survival POMDP, and exact planning and EM on it.

A history h_t = (o₀, a₀, …, a_{t−1}, o_t) enters each objective only through
a belief, so the optima over *history-dependent* policies are dynamic programs
on the tree of reachable beliefs, enumerated here from P(s₀) up to depth T − 1.
There are two belief processes, one per objective:

* ``"no-death"`` — for T·J_T = E Σ_{t<T} log p(s_t, a_t), which lives on the
  process without death: b_t(s) = P(s_t = s | h_t),

      b₀(s) ∝ P(s₀ = s) P(o₀|s),
      b_{t+1}(s') ∝ Σ_s b_t(s) P(s'|s,a) P(o'|s'),   P(o'|b,a) = the normaliser,

  with the expected reward R(b,a) = Σ_s b(s) log p(s,a) and

      V_t(b) = max_a [R(b,a) + Σ_{o'} P(o'|b,a) V_{t+1}(b'_{a,o'})],   V_T = 0.

* ``"survival"`` — for log P(Ā_T), the belief conditioned on having survived:
  b̃_t(s) = P(s_t = s | h_t, A₁ = … = A_t = 1),

      b̃_{t+1}(s') ∝ Σ_s b̃_t(s) p(s,a) P(s'|s,a) P(o'|s'),

  with the multiplicative value (the probability of surviving the rest)

      W_t(b̃) = max_a Σ_{o'} P(A_{t+1}=1, o'|b̃,a) W_{t+1}(b̃'_{a,o'}),   W_T = 1,
      P(A_{t+1}=1, o'|b̃,a) = Σ_{s,s'} b̃(s) p(s,a) P(s'|s,a) P(o'|s'),

  computed in log space. Σ_{o'} P(A_{t+1}=1, o'|b̃,a) = σ(b̃,a) = Σ_s b̃(s) p(s,a).

On the no-death tree, :func:`belief_soft_bellman_e_step` is Algorithm 1's
analytic E-step with a history-dependent π_Q (exact), and :func:`belief_em`
runs Algorithm 1 with it and checks C4 and C5 there.

Merging (how the tree becomes a DAG)
------------------------------------
Beliefs are stored in log space on their support (every entry exact: nothing
underflows, whatever the survival probabilities). Two beliefs of the same
depth are one node when they have the same support and the same quantised
log-entries ``rint(log b(s) / rtol)``; that implies
max_s |log b(s) − log b'(s)| ≤ rtol (default :data:`MERGE_RTOL` = 1e-12), so
merging changes V by at most ~rtol·Σ_s b(s)|V-coefficients| and log W by at
most rtol. The merge is found with a 64-bit fingerprint (splitmix64 of each
(s, quantised log b(s)), summed per belief) and then confirmed by comparing
the quantised entries exactly; on a fingerprint collision it falls back to an
exact dictionary. Merging is sound but not complete: two beliefs within rtol
on either side of a quantisation boundary stay two nodes, which costs size,
never exactness. The node kept is the first candidate in (parent, action,
observation) order; its log-entries are stored as computed.

Size limit: :class:`BeliefSpaceTooLarge` (a ``ValueError``) when the nodes
exceed ``max_nodes`` (default :data:`MAX_NODES`) or one expansion would need
more than :data:`MAX_ENTRIES` intermediate entries.

Observations are the model's CSR ``(S, O)``; a fully observed model reads o = s.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
import scipy.sparse as sp

from .em import EMRecord
from .errors import HorizonError, PolicyError
from .inference import _check_horizon
from .model import SurvivalModel

__all__ = [
    "MAX_NODES",
    "MAX_ENTRIES",
    "MERGE_RTOL",
    "BeliefSpaceTooLarge",
    "BeliefLayer",
    "BeliefSpace",
    "belief_space",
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

Process = Literal["no-death", "survival"]

#: Default limit on the number of belief nodes over all depths.
MAX_NODES = 250_000
#: Limit on the intermediate (node, state, action, next state, observation) entries of one depth.
MAX_ENTRIES = 30_000_000
#: Default merging tolerance on |log b(s) − log b'(s)| (see the module docstring).
MERGE_RTOL = 1e-12


class BeliefSpaceTooLarge(ValueError):
    """The reachable belief space exceeds its stated size limit."""


class BeliefLayer(NamedTuple):
    """The belief nodes of one depth t and the edges to depth t + 1.

    indptr, states, log_belief: node n's belief in CSR form: log b(s) for
        s = states[indptr[n]:indptr[n+1]] (ascending), the support only.
    step: (N, A) — no-death: R(b,a) = Σ_s b(s) log p(s,a); survival:
        log σ(b̃,a) = log Σ_s b̃(s) p(s,a).
    edge_node, edge_action, edge_observation, edge_child: (E,) int64 arrays,
        sorted by (node, action, observation): from node n under a, observing
        o_{t+1} = o, the belief is node ``edge_child`` of depth t + 1; one edge
        per o of positive probability. Empty at depth T − 1.
    edge_log_prob: (E,) — no-death: log P(o'|b,a); survival:
        log P(A_{t+1}=1, o'|b̃,a).
    n_candidates: the number of beliefs computed for this depth before merging.
    """

    indptr: np.ndarray
    states: np.ndarray
    log_belief: np.ndarray
    step: np.ndarray
    edge_node: np.ndarray
    edge_action: np.ndarray
    edge_observation: np.ndarray
    edge_child: np.ndarray
    edge_log_prob: np.ndarray
    n_candidates: int

    @property
    def n_nodes(self) -> int:
        return int(self.indptr.size - 1)

    def beliefs(self, n_states: int) -> sp.csr_array:
        """The beliefs b(s) as a CSR ``(N, S)`` matrix (probabilities, not logs)."""
        return sp.csr_array((np.exp(self.log_belief), self.states, self.indptr),
                            shape=(self.n_nodes, n_states))


class BeliefSpace(NamedTuple):
    """The reachable beliefs of depths 0 … T − 1 (module docstring).

    process: "no-death" or "survival".
    horizon: T.
    rtol: the merging tolerance.
    layers: T :class:`BeliefLayer` s, depth 0 first.
    root_node, root_observation, root_log_prob: one entry per o₀ with
        P(o₀) = Σ_s P(s₀=s) P(o₀|s) > 0: its depth-0 node, o₀, log P(o₀).
    n_actions, n_observations: A, O.
    """

    process: Process
    horizon: int
    rtol: float
    layers: tuple
    root_node: np.ndarray
    root_observation: np.ndarray
    root_log_prob: np.ndarray
    n_actions: int
    n_observations: int

    @property
    def n_nodes(self) -> tuple[int, ...]:
        """Nodes per depth t = 0 … T − 1."""
        return tuple(layer.n_nodes for layer in self.layers)

    @property
    def total_nodes(self) -> int:
        return sum(self.n_nodes)


# -- segment reductions over sorted keys ---------------------------------------------------


def _starts(keys: np.ndarray) -> np.ndarray:
    """Start index of each run of equal values in a sorted array."""
    if keys.size == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.concatenate(([True], keys[1:] != keys[:-1])))


def _run_logsumexp(values: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """log Σ exp over each run [starts[i], starts[i+1]) of finite values (runs non-empty)."""
    top = np.maximum.reduceat(values, starts)
    lengths = np.diff(np.append(starts, values.size))
    total = np.add.reduceat(np.exp(values - np.repeat(top, lengths)), starts)
    return np.log(total) + top


def _segment_logsumexp(seg: np.ndarray, values: np.ndarray, n_seg: int) -> np.ndarray:
    """log Σ exp of ``values`` per segment id (``seg`` sorted); −inf for an empty segment."""
    out = np.full(n_seg, -np.inf)
    if seg.size:
        starts = _starts(seg)
        out[seg[starts]] = _run_logsumexp(values, starts)
    return out


def _expand(indptr: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For CSR rows ``rows[i]``: (i repeated once per stored entry of its row, entry positions)."""
    start = indptr[rows]
    count = indptr[rows + 1] - start
    rep = np.repeat(np.arange(rows.size), count)
    offset = np.arange(rep.size) - np.repeat(np.cumsum(count) - count, count)
    return rep, start[rep] + offset


# -- the channel -----------------------------------------------------------------------


class _Channel(NamedTuple):
    """The model's arrays in the forms the enumeration reads (all log where a log is used)."""

    n_states: int
    n_actions: int
    n_obs: int
    p_indptr: np.ndarray  # transition_matrix (S·A, S) CSR
    p_indices: np.ndarray
    p_log: np.ndarray
    o_indptr: np.ndarray  # observations (S, O) CSR
    o_indices: np.ndarray
    o_log: np.ndarray
    reward: np.ndarray  # (S, A) log p


def _channel(model: SurvivalModel) -> _Channel:
    p = model.transition_matrix
    if model.observations is None:
        obs = sp.identity(model.n_states, format="csr")
        o_indptr, o_indices = obs.indptr.astype(np.int64), obs.indices.astype(np.int64)
        o_log = np.zeros(model.n_states)
    else:
        obs = model.observations
        o_indptr, o_indices, o_log = (obs.indptr.astype(np.int64), obs.indices.astype(np.int64),
                                      np.log(obs.data))
    return _Channel(model.n_states, model.n_actions, model.n_observations,
                    p.indptr.astype(np.int64), p.indices.astype(np.int64), np.log(p.data),
                    o_indptr, o_indices, o_log, np.asarray(model.reward))


class _Candidates(NamedTuple):
    """Beliefs grouped by (key, observation), sorted by (key, o); entries sorted by s within."""

    key: np.ndarray
    obs: np.ndarray
    log_mass: np.ndarray  # log of the unnormalised mass of the group
    indptr: np.ndarray
    states: np.ndarray
    log_belief: np.ndarray  # normalised


def _check_entries(count: int, what: str) -> None:
    if count > MAX_ENTRIES:
        raise BeliefSpaceTooLarge(
            f"expanding the belief space needs {count} {what} entries at one depth, more than "
            f"MAX_ENTRIES = {MAX_ENTRIES}; lower `horizon` or use a smaller model"
        )


def _observe(ch: _Channel, key: np.ndarray, state: np.ndarray, log_w: np.ndarray,
             n_keys: int) -> _Candidates:
    """Condition weighted next-state entries (key, s', log w) on each observation o'.

    Returns, per (key, o') with positive mass, log Σ_{s'} w(s') P(o'|s') and the
    normalised belief ∝ w(s') P(o'|s') (duplicates over s' summed in log space).
    """
    rep, pos = _expand(ch.o_indptr, state)
    _check_entries(rep.size, "(belief, next state, observation)")
    key, state, obs = key[rep], state[rep], ch.o_indices[pos]
    log_w = log_w[rep] + ch.o_log[pos]
    if (n_keys + 1) * ch.n_obs * ch.n_states >= 2**62:  # pragma: no cover - astronomically large
        raise BeliefSpaceTooLarge("the (node, action, observation, state) keys overflow int64")
    composite = (key * ch.n_obs + obs) * ch.n_states + state
    order = np.argsort(composite, kind="stable")
    composite, log_w = composite[order], log_w[order]
    starts = _starts(composite)
    log_w = _run_logsumexp(log_w, starts)  # sum over duplicate (key, o, s')
    composite = composite[starts]
    state = composite % ch.n_states
    group_key = composite // ch.n_states  # key * O + o
    g_starts = _starts(group_key)
    log_mass = _run_logsumexp(log_w, g_starts)
    lengths = np.diff(np.append(g_starts, group_key.size))
    log_belief = log_w - np.repeat(log_mass, lengths)
    indptr = np.append(g_starts, group_key.size).astype(np.int64)
    gk = group_key[g_starts]
    return _Candidates(gk // ch.n_obs, gk % ch.n_obs, log_mass, indptr, state, log_belief)


# -- merging ---------------------------------------------------------------------------

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + _M1
        z = (z ^ (z >> np.uint64(30))) * _M2
        z = (z ^ (z >> np.uint64(27))) * _M3
        return z ^ (z >> np.uint64(31))


def _quantise(log_belief: np.ndarray, rtol: float) -> np.ndarray:
    """rint(log b / rtol) as float64 (+ 0.0 turns −0.0 into 0.0, so equal values have equal bits).

    Past 2^52 the float is its own rint: equal quanta then mean equal values.
    """
    return np.rint(log_belief / rtol) + 0.0


def _merge(indptr: np.ndarray, states: np.ndarray, log_belief: np.ndarray, rtol: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """Node of each candidate belief, and the representative candidate of each node.

    Nodes are numbered in order of their first candidate.
    """
    n = indptr.size - 1
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    q = _quantise(log_belief, rtol)
    lengths = np.diff(indptr)
    h = _mix(_mix(states.astype(np.uint64)) ^ q.view(np.uint64))
    with np.errstate(over="ignore"):
        fp = np.add.reduceat(h, indptr[:-1]) if h.size else np.zeros(n, dtype=np.uint64)
    fp = _mix(fp ^ _mix(lengths.astype(np.uint64)))
    _, first, inverse = np.unique(fp, return_index=True, return_inverse=True)
    rep = first[inverse]
    same = lengths[rep] == lengths
    if same.all():
        g, pos = _expand(indptr, np.arange(n))
        pos_rep = indptr[rep[g]] + (pos - indptr[g])
        same = (states[pos] == states[pos_rep]) & (q[pos] == q[pos_rep])
    if not same.all():  # a fingerprint collision: exact grouping instead
        table: dict[bytes, int] = {}
        first_list = []
        node = np.empty(n, dtype=np.int64)
        for i in range(n):
            lo, hi = indptr[i], indptr[i + 1]
            k = states[lo:hi].tobytes() + b"|" + q[lo:hi].tobytes()
            if k not in table:
                table[k] = len(first_list)
                first_list.append(i)
            node[i] = table[k]
        return node, np.asarray(first_list, dtype=np.int64)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return rank[inverse], first[order]


# -- the enumeration -------------------------------------------------------------------


def _step_values(ch: _Channel, indptr, states, log_belief, process: Process) -> np.ndarray:
    """(N, A): R(b,a) (no-death) or log σ(b̃,a) (survival)."""
    n = indptr.size - 1
    if process == "no-death":
        return np.add.reduceat(np.exp(log_belief)[:, None] * ch.reward[states], indptr[:-1], axis=0)
    out = np.empty((n, ch.n_actions))
    node = np.repeat(np.arange(n), np.diff(indptr))
    for a in range(ch.n_actions):
        out[:, a] = _segment_logsumexp(node, log_belief + ch.reward[states, a], n)
    return out


def _layer_nodes(cand: _Candidates, rtol: float):
    node_of, reps = _merge(cand.indptr, cand.states, cand.log_belief, rtol)
    _, rep_pos = _expand(cand.indptr, reps)
    counts = np.diff(cand.indptr)[reps]
    indptr = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
    return node_of, indptr, cand.states[rep_pos], cand.log_belief[rep_pos]


def _check_size(total: int, depth: int, horizon: int, max_nodes: int) -> None:
    if total > max_nodes:
        raise BeliefSpaceTooLarge(
            f"`horizon` is {horizon}: the reachable belief space has {total} nodes by depth "
            f"{depth}, more than `max_nodes` = {max_nodes}"
        )


def belief_space(model: SurvivalModel, horizon: int, *, process: Process = "no-death",
                 rtol: float = MERGE_RTOL, max_nodes: int = MAX_NODES) -> BeliefSpace:
    """Enumerate the reachable beliefs of depths 0 … T − 1 and the edges between them.

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (or an MDP, read as o = s).
    horizon : int
        T ≥ 1: the policy acts at t = 0 … T − 1, so those are the depths kept.
    process : {"no-death", "survival"}
        The belief of the process without death (for T·J_T) or the belief
        conditioned on having survived (for log P(Ā_T)); module docstring.
    rtol : float
        Merging tolerance on the log-entries (default :data:`MERGE_RTOL` = 1e-12).
    max_nodes : int
        Raise :class:`BeliefSpaceTooLarge` past this many nodes in total
        (default :data:`MAX_NODES` = 250 000).

    Returns
    -------
    BeliefSpace
    """
    horizon = _check_horizon(horizon)
    if process not in ("no-death", "survival"):
        raise ValueError(f"`process` is {process!r}: expected 'no-death' or 'survival'")
    if not (isinstance(rtol, float | int) and 0 < rtol < 1):
        raise ValueError(f"`rtol` is {rtol!r}: expected 0 < rtol < 1")
    ch = _channel(model)
    n_a = ch.n_actions
    s0 = np.flatnonzero(model.initial > 0).astype(np.int64)
    root = _observe(ch, np.zeros(s0.size, dtype=np.int64), s0, model.log_initial[s0], 1)
    root_node, indptr, states, log_b = _layer_nodes(root, rtol)
    total = indptr.size - 1
    _check_size(total, 0, horizon, max_nodes)
    n_cand = root.key.size
    layers = []
    for t in range(horizon):
        step = _step_values(ch, indptr, states, log_b, process)
        n = indptr.size - 1
        empty = np.zeros(0, dtype=np.int64)
        if t + 1 == horizon:
            layers.append(BeliefLayer(indptr, states, log_b, step, empty, empty, empty, empty,
                                      np.zeros(0), n_cand))
            break
        # entries (node, s) × actions → rows s·A + a of the transition matrix
        node = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
        _check_entries(node.size * n_a, "(belief, state, action)")
        key = (node[:, None] * n_a + np.arange(n_a)).ravel()
        rows = (states[:, None] * n_a + np.arange(n_a)).ravel()
        log_w = np.repeat(log_b, n_a)
        if process == "survival":
            log_w = log_w + ch.reward[states].ravel()
        rep, pos = _expand(ch.p_indptr, rows)
        _check_entries(rep.size, "(belief, state, action, next state)")
        cand = _observe(ch, key[rep], ch.p_indices[pos], log_w[rep] + ch.p_log[pos], n * n_a)
        node_of, indptr_n, states_n, log_b_n = _layer_nodes(cand, rtol)
        # cand.log_mass is log P(o'|b,a), or log P(A_{t+1}=1, o'|b̃,a) for the survival
        # process (its weights carried p(s,a))
        layers.append(BeliefLayer(indptr, states, log_b, step, cand.key // n_a, cand.key % n_a,
                                  cand.obs, node_of, cand.log_mass, n_cand))
        indptr, states, log_b, n_cand = indptr_n, states_n, log_b_n, cand.key.size
        total += indptr.size - 1
        _check_size(total, t + 1, horizon, max_nodes)
    return BeliefSpace(process, horizon, float(rtol), tuple(layers), root_node=root_node,
                       root_observation=root.obs, root_log_prob=root.log_mass,
                       n_actions=n_a, n_observations=ch.n_obs)


# -- policies on belief nodes ----------------------------------------------------------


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


# -- planning --------------------------------------------------------------------------


class BeliefValueIteration(NamedTuple):
    """Value iteration on the no-death belief MDP.

    value: Σ_{o₀} P(o₀) V₀(b₀(o₀)) = max over history-dependent policies of T·J_T.
    node_values: V_t on the nodes of depth t, t = 0 … T − 1.
    policy: the greedy action of every node, per depth ``(N_t,)`` (lowest index on ties).
    space: the no-death :class:`BeliefSpace`.
    """

    value: float
    node_values: tuple
    policy: tuple
    space: BeliefSpace


class BeliefSurvivalDP(NamedTuple):
    """The survival DP on the survival-conditioned belief tree.

    log_survival: log Σ_{o₀} P(o₀) W₀(b̃₀(o₀)) = max over history-dependent
        policies of log P(Ā_T).
    node_log_survival: log W_t on the nodes of depth t.
    policy: the maximising action of every node, per depth (lowest index on ties).
    space: the survival :class:`BeliefSpace`.
    """

    log_survival: float
    node_log_survival: tuple
    policy: tuple
    space: BeliefSpace


def belief_value_iteration(model: SurvivalModel, horizon: int, *, space: BeliefSpace | None = None,
                           rtol: float = MERGE_RTOL, max_nodes: int = MAX_NODES) -> BeliefValueIteration:
    """max over history-dependent policies of T·J_T: value iteration on the belief MDP.

        V_{T−1}(b) = max_a R(b,a),
        V_t(b)     = max_a [R(b,a) + Σ_{o'} P(o'|b,a) V_{t+1}(b'_{a,o'})],

    vectorised over the nodes of each depth. ``space``: a no-death
    :func:`belief_space` of the same horizon to reuse (else it is enumerated).
    """
    horizon = _check_horizon(horizon)
    space = _space_for(model, horizon, space, "no-death", rtol, max_nodes)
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
                       rtol: float = MERGE_RTOL, max_nodes: int = MAX_NODES) -> BeliefSurvivalDP:
    """max over history-dependent policies of log P(Ā_T): the survival DP on beliefs, in log space.

        log W_{T−1}(b̃) = max_a log σ(b̃,a),
        log W_t(b̃)     = max_a log Σ_{o'} P(A_{t+1}=1, o'|b̃,a) W_{t+1}(b̃'_{a,o'}).
    """
    horizon = _check_horizon(horizon)
    space = _space_for(model, horizon, space, "survival", rtol, max_nodes)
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
    history: one :class:`~survival_em.em.EMRecord` per iteration k (after its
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
    horizon = _check_horizon(horizon)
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
