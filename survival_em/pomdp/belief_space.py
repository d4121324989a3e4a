"""The reachable belief space of a survival POMDP (planning and EM on it: belief_planning).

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

from survival_em.core.checks import check_horizon
from survival_em.core.model import SurvivalModel

__all__ = [
    "MAX_NODES",
    "MAX_ENTRIES",
    "MERGE_RTOL",
    "BeliefSpaceTooLarge",
    "BeliefLayer",
    "BeliefSpace",
    "belief_space",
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
    shift = np.where(np.isfinite(top), top, 0.0)  # a run of −inf only (sure death) stays −inf
    total = np.add.reduceat(np.exp(values - np.repeat(shift, lengths)), starts)
    with np.errstate(divide="ignore"):
        return np.log(total) + shift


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
    horizon = check_horizon(horizon)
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


