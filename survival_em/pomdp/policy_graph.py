"""Policy graphs: a POMDP policy as a layered finite-state controller, scored and run from observations.

A :class:`LayeredPlan` (a time-indexed policy graph) is how a history-dependent POMDP policy of
horizon T leaves the planners: node k of depth t takes ``actions[t][k]`` and, on observing o',
moves to node ``successors[t][k, o']`` of depth t + 1; the root of each first observation o₀ is
``root_node``. It reads only observations, so it is a history-dependent policy, and

* :func:`alpha_policy_graph` turns the exact alpha-vector plan of
  :func:`~survival_em.pomdp.alpha.alpha_value_iteration` /
  :func:`~survival_em.pomdp.alpha.alpha_survival_dp` into one (the belief tree's nodes for the
  tree's depths, then one node per alpha vector: each vector is the value of its policy tree,
  whose first action and successors the backup records; proofs/Q9_alpha_vectors.md §9);
  :func:`~survival_em.pomdp.bounds.pomdp_bounds` returns one as its lower bound's policy;
* :func:`evaluate_plan` computes both objectives of a plan exactly (a forward pass over
  (node, state) on the model's own arrays); :func:`plan_controller` writes the plan as a
  :class:`~survival_em.pomdp.fsc.Controller` (one node per plan node, plus a start node), so
  :func:`~survival_em.pomdp.fsc.fsc_evaluate` scores it by an independent code path;
* :class:`GraphAgent` runs it from observations (``reset()``, then ``act(o)`` each step), e.g.
  in :class:`~survival_em.rl.env.SurvivalEnv`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.pomdp._prune import values_at
from survival_em.pomdp.alpha import AlphaPlan, _planning_beliefs
from survival_em.pomdp.fsc import Controller

__all__ = ["LayeredPlan", "PlanEvaluation", "evaluate_plan", "check_plan", "trim_plan",
           "alpha_policy_graph", "plan_controller", "GraphAgent", "MAX_CONTROLLER_ENTRIES"]

#: The largest (N, O, A, N) table :func:`plan_controller` builds (its FSC is dense).
MAX_CONTROLLER_ENTRIES = 50_000_000


class LayeredPlan(NamedTuple):
    """A time-indexed finite-state controller (a history-dependent policy).

    root_observation, root_node: ``(R,)`` the node of depth 0 entered on each o₀.
    actions: per depth t, ``(K_t,)`` the action of each node.
    successors: per depth t < T − 1, ``(K_t, O)`` the node of depth t + 1 entered on o'
        (−1 where o' cannot follow).
    """

    root_observation: np.ndarray
    root_node: np.ndarray
    actions: tuple
    successors: tuple

    @property
    def horizon(self) -> int:
        return len(self.actions)

    @property
    def n_nodes(self) -> tuple[int, ...]:
        return tuple(len(a) for a in self.actions)


class PlanEvaluation(NamedTuple):
    """expected_log_reward: T·J_T of the plan; log_survival: log P(Ā_T) of the plan."""

    expected_log_reward: float
    log_survival: float


def _int_array(name: str, x, ndim: int) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != ndim or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise PolicyError(f"`{name}` has shape {arr.shape} and dtype {arr.dtype}: expected a "
                          f"{ndim}-d integer array")
    return arr.astype(np.int64)


def _check_range(name: str, arr: np.ndarray, lo: int, hi: int) -> None:
    bad = (arr < lo) | (arr >= hi)
    if bad.any():
        idx = ", ".join(map(str, np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape)))
        raise PolicyError(f"`{name}[{idx}]` is {int(arr[bad][0])}: expected {lo} .. {hi - 1}")


def check_plan(plan: LayeredPlan, n_observations: int, n_actions: int) -> LayeredPlan:
    """``plan`` with int64 arrays, or :class:`~survival_em.core.errors.PolicyError` naming the
    first entry that does not fit O observations and A actions (a plan read from a file)."""
    if not isinstance(plan, LayeredPlan):
        raise PolicyError(f"`plan` is a {type(plan).__name__}: expected a LayeredPlan")
    obs = _int_array("plan.root_observation", plan.root_observation, 1)
    root = _int_array("plan.root_node", plan.root_node, 1)
    if obs.shape != root.shape or len(obs) == 0:
        raise PolicyError(f"`plan.root_observation` has {len(obs)} entries and `plan.root_node` "
                          f"{len(root)}: expected the same number, at least one")
    if len(np.unique(obs)) != len(obs):
        raise PolicyError("`plan.root_observation` lists an observation twice")
    horizon = len(plan.actions)
    if horizon < 1 or len(plan.successors) != horizon - 1:
        raise PolicyError(f"`plan` has {horizon} action layers and {len(plan.successors)} "
                          "successor layers: expected T >= 1 and T - 1")
    acts = [_int_array(f"plan.actions[{t}]", a, 1) for t, a in enumerate(plan.actions)]
    _check_range("plan.root_observation", obs, 0, n_observations)
    _check_range("plan.root_node", root, 0, len(acts[0]))
    succ = []
    for t, a in enumerate(acts):
        _check_range(f"plan.actions[{t}]", a, 0, n_actions)
        if t + 1 < horizon:
            s = _int_array(f"plan.successors[{t}]", plan.successors[t], 2)
            if s.shape != (len(a), n_observations):
                raise PolicyError(f"`plan.successors[{t}]` has shape {s.shape}: expected "
                                  f"({len(a)}, {n_observations})")
            _check_range(f"plan.successors[{t}]", s, -1, len(acts[t + 1]))
            succ.append(s)
    return LayeredPlan(obs, root, tuple(acts), tuple(succ))


def trim_plan(plan: LayeredPlan) -> LayeredPlan:
    """The nodes reachable from the roots only, renumbered in order (the same policy)."""
    keep = [np.unique(plan.root_node)]
    for s in plan.successors:
        nxt = s[keep[-1]]
        keep.append(np.unique(nxt[nxt >= 0]))
    new_id = []
    for t, k in enumerate(keep):
        m = np.full(len(plan.actions[t]), -1, dtype=np.int64)
        m[k] = np.arange(len(k))
        new_id.append(m)
    succ = []
    for t, s in enumerate(plan.successors):
        rows = s[keep[t]]
        succ.append(np.where(rows >= 0, new_id[t + 1][np.maximum(rows, 0)], -1))
    return LayeredPlan(plan.root_observation.copy(), new_id[0][plan.root_node],
                       tuple(a[k] for a, k in zip(plan.actions, keep, strict=True)), tuple(succ))


# -- the plan's exact value ---------------------------------------------------------------------


def evaluate_plan(model: SurvivalModel, plan: LayeredPlan) -> PlanEvaluation:
    """T·J_T and log P(Ā_T) of a :class:`LayeredPlan`, by a forward pass over (node, state).

    μ₀(k, s) = Σ_{o₀: root_node = k} P(s₀ = s) P(o₀|s) and
    μ_{t+1}(k', s') = Σ_{k, s, o': successors[t][k, o'] = k'} μ_t(k, s) P(s'|s, a_k) P(o'|s');
    T·J_T = Σ_t Σ_{k,s} μ_t(k, s) r(s, a_k) (0·(−inf) = 0); the survival-weighted μ̃ carries
    p(s, a_k) and is renormalised each step with its log mass summed (no underflow).
    On the model's own arrays: nothing of the planning form is read.
    """
    plan = check_plan(plan, model.n_observations, model.n_actions)
    obs = sp.identity(model.n_states, format="csr") if model.observations is None else model.observations
    obs_dense = obs.toarray()
    # per observation o: the states that emit it and P(o|s') there (a step scatters only those)
    emitting = [(o, cols, obs_dense[cols, o]) for o in range(obs_dense.shape[1])
                if (cols := np.flatnonzero(obs_dense[:, o])).size]
    r = np.asarray(model.reward)
    p = np.exp(r)
    k0 = len(plan.actions[0])
    mu = np.zeros((k0, model.n_states))
    for o, k in zip(plan.root_observation, plan.root_node, strict=True):
        mu[k] += model.initial * obs_dense[:, o]
    mu_t, log_scale, reward = mu.copy(), 0.0, 0.0
    trans = [model.transitions(a) for a in range(model.n_actions)]
    horizon = len(plan.actions)
    for t in range(horizon):
        act = plan.actions[t]
        step = np.where(mu > 0, mu * np.where(mu > 0, r[:, act].T, 0.0), 0.0)
        reward += -np.inf if np.any((mu > 0) & np.isneginf(r[:, act].T)) else float(step.sum())
        survived = mu_t * p[:, act].T
        if t + 1 == horizon:
            total = survived.sum()
            with np.errstate(divide="ignore"):
                return PlanEvaluation(reward, float(np.log(total)) + log_scale if total > 0 else -np.inf)
        nxt, nxt_t = _plan_step(trans, act, (mu, survived), plan.successors[t],
                                len(plan.actions[t + 1]), emitting)
        total = nxt_t.sum()
        if total == 0:
            log_scale = -np.inf
        else:
            nxt_t /= total
            log_scale += float(np.log(total))
        mu, mu_t = nxt, nxt_t
    raise AssertionError("unreachable")  # pragma: no cover


def _plan_step(trans, act, weights, succ, n_next: int, emitting) -> tuple[np.ndarray, np.ndarray]:
    """μ_{t+1} of :func:`evaluate_plan` for both weights (μ, μ̃): the nodes of one action move
    together (one sparse product), then each observation o of ``emitting`` (o, the states that
    emit it, P(o|s') there) scatters those states to the nodes succ[k, o] (one sparse sum)."""
    moved = [np.empty_like(w) for w in weights]
    for a in np.unique(act):
        rows = np.flatnonzero(act == a)
        for w, m in zip(weights, moved, strict=True):
            m[rows] = (trans[a].T @ w[rows].T).T
    out = [np.zeros((n_next, w.shape[1])) for w in weights]
    for o, cols, p_o in emitting:
        src = np.flatnonzero(succ[:, o] >= 0)
        if not src.size:
            continue
        gather = sp.csr_array((np.ones(src.size), (succ[src, o], np.arange(src.size))),
                              shape=(n_next, src.size))
        for m, x in zip(moved, out, strict=True):
            x[:, cols] += gather @ (m[np.ix_(src, cols)] * p_o)
    return out[0], out[1]


# -- the exact plan of the alpha vectors --------------------------------------------------------


def _tree_successors(layer, actions: np.ndarray, n_obs: int) -> np.ndarray:
    """``(N, O)``: the child of each tree node under its chosen action, per observation."""
    out = np.full((layer.n_nodes, n_obs), -1, dtype=np.int64)
    m = layer.edge_action == actions[layer.edge_node]
    out[layer.edge_node[m], layer.edge_observation[m]] = layer.edge_child[m]
    return out


def _offsets(layer) -> np.ndarray:
    return np.concatenate([[0], np.cumsum([len(v) for v in layer.vectors])])


def _frontier_successors(plan: AlphaPlan, actions: np.ndarray) -> np.ndarray:
    """``(N, O)`` at the tree's last depth: on o', the vector of Γ_k best at b G_{a,o'}
    ((b̃ ∘ p_a) G_{a,o'} for log P), the maximiser in the frontier value of Q9 §7."""
    form, first = plan.form, plan.layers[0]
    survival = plan.objective == "log_survival"
    beliefs = _planning_beliefs(form, plan.space.layers[-1]).toarray()
    out = np.full((len(beliefs), len(form.face_of)), -1, dtype=np.int64)
    off = _offsets(first)
    for a in range(form.n_actions):
        rows = np.flatnonzero(actions == a)
        if not rows.size:
            continue
        base = beliefs[rows] * form.survival[:, a][None, :] if survival else beliefs[rows]
        for o, g in enumerate(form.blocks[a]):
            fo = int(form.face_of[o])
            if fo < 0:
                continue
            u = np.asarray((g.T @ base.T).T)[:, form.faces[fo]]
            live = u.sum(axis=1) > 0
            if not live.any():
                continue
            if survival:  # α = e^{c} α̂: the best at u is the best α̂ at u ∘ e^{c − max c}
                with np.errstate(divide="ignore"):
                    x = np.where(u > 0, np.log(np.where(u > 0, u, 1.0)) + first.log_scale[fo][None, :],
                                 -np.inf)
                top = x.max(axis=1, keepdims=True)
                u = np.exp(x - np.where(np.isfinite(top), top, 0.0))
            k = np.argmax(values_at(u[live], first.vectors[fo]), axis=1)
            out[rows[live], o] = off[fo] + k
    return out


def alpha_policy_graph(plan: AlphaPlan) -> LayeredPlan:
    """The optimal policy of an :class:`~survival_em.pomdp.alpha.AlphaPlan` as a :class:`LayeredPlan`.

    Depths t < k (the belief tree): one node per tree node, its action the tree DP's maximiser,
    its successor on o' the child belief; at depth k − 1 the successor on o' is the vector of
    Γ_k that attains the frontier's max over g of (b G_{a,o'})·g. Depths t ≥ k: one node per
    vector of Γ_t (the faces' sets in order), its action and successors those its backup
    recorded (:class:`~survival_em.pomdp.alpha.AlphaLayer`). By Q9 §9 the plan's value, at every
    root, is the planner's: :func:`evaluate_plan` ``(model, graph)`` equals ``plan.value``
    (tested to 1e-10). Only the nodes reachable from the roots are kept (:func:`trim_plan`).
    """
    if not isinstance(plan, AlphaPlan):
        raise PolicyError(f"`plan` is a {type(plan).__name__}: expected an AlphaPlan")
    space, n_obs = plan.space, len(plan.form.face_of)
    k = space.horizon
    actions = [np.asarray(a, dtype=np.int64) for a in plan.policy]
    successors = [_tree_successors(space.layers[t], actions[t], n_obs) for t in range(k - 1)]
    if plan.layers:
        successors.append(_frontier_successors(plan, actions[-1]))
        for t, layer in enumerate(plan.layers):
            actions.append(np.concatenate(layer.actions))
            if t + 1 < len(plan.layers):
                nxt = _offsets(plan.layers[t + 1])
                rows = np.concatenate(layer.successors)
                face = plan.form.face_of[None, :].repeat(len(rows), axis=0)
                successors.append(np.where(rows >= 0, nxt[np.maximum(face, 0)] + rows, -1))
    graph = LayeredPlan(np.asarray(space.root_observation, dtype=np.int64),
                        np.asarray(space.root_node, dtype=np.int64), tuple(actions), tuple(successors))
    return trim_plan(graph)


# -- the plan as a finite-state controller, and as an agent ----------------------------------------


def plan_controller(model: SurvivalModel, plan: LayeredPlan) -> Controller:
    """The plan as a deterministic :class:`~survival_em.pomdp.fsc.Controller` of 1 + Σ_t K_t nodes.

    Node 0 is the start (ν = δ₀); node 1 + Σ_{τ<t} K_τ + k is the plan's node k of depth t.
    The FSC draws (aₜ, nₜ₊₁) from (nₜ, oₜ): at the start on o₀ it enters the root k of o₀ and
    takes its action; at the node of depth t on o' it enters k' = ``successors[t][k, o']`` and
    takes ``actions[t + 1][k']``. So nₜ₊₁ is the plan's node of depth t and the FSC is the plan.
    Rows the plan never reaches (an impossible observation, the last depth) take action 0 and
    stay. The table is dense, ``(N, O, A, N)``: for small plans (at most
    :data:`MAX_CONTROLLER_ENTRIES` entries), as the independent check of :func:`evaluate_plan`.
    """
    plan = check_plan(plan, model.n_observations, model.n_actions)
    sizes = plan.n_nodes
    off = np.concatenate([[1], 1 + np.cumsum(sizes)])
    n, n_o, n_a = int(off[-1]), model.n_observations, model.n_actions
    if n * n_o * n_a * n > MAX_CONTROLLER_ENTRIES:
        raise PolicyError(f"`plan` has {n - 1} nodes: its controller table ({n}, {n_o}, {n_a}, {n}) "
                          f"exceeds MAX_CONTROLLER_ENTRIES = {MAX_CONTROLLER_ENTRIES}")
    table = np.zeros((n, n_o, n_a, n))
    table[np.arange(n), :, 0, np.arange(n)] = 1.0  # the unreached rows: action 0, stay
    for o, k in zip(plan.root_observation, plan.root_node, strict=True):
        table[0, o] = 0.0
        table[0, o, plan.actions[0][k], off[0] + k] = 1.0
    for t, succ in enumerate(plan.successors):
        kk, oo = np.nonzero(succ >= 0)
        nxt = succ[kk, oo]
        table[off[t] + kk, oo] = 0.0
        table[off[t] + kk, oo, plan.actions[t + 1][nxt], off[t + 1] + nxt] = 1.0
    table.flags.writeable = False
    nu = np.zeros(n)
    nu[0] = 1.0
    return Controller(table, nu)


class GraphAgent:
    """Runs a :class:`LayeredPlan` from observations: ``reset()``, then ``act(oₜ)`` → aₜ each step.

    The agent's only state is (t, the node of depth t − 1); it never sees the hidden state, so
    in :class:`~survival_em.rl.env.SurvivalEnv` (``observation="index"``) it is an
    observation-based agent whose exact values are :func:`evaluate_plan` 's.

    Raises
    ------
    PolicyError
        ``act`` past the plan's horizon, or on an observation the plan has no node for.
    """

    def __init__(self, plan: LayeredPlan, n_observations: int, n_actions: int):
        self.plan = check_plan(plan, n_observations, n_actions)
        self._root = dict(zip(self.plan.root_observation.tolist(), self.plan.root_node.tolist(),
                              strict=True))
        self.reset()

    def reset(self) -> None:
        """Start a new episode (depth 0)."""
        self.t, self.node = 0, -1

    def act(self, observation) -> int:
        """The action at depth t after observing ``observation`` = oₜ."""
        o = int(observation)
        t = self.t
        if t >= self.plan.horizon:
            raise PolicyError(f"`act` called at depth {t}: the plan's horizon is {self.plan.horizon}")
        if t == 0:
            node = self._root.get(o, -1)
        else:
            succ = self.plan.successors[t - 1]
            node = int(succ[self.node, o]) if 0 <= o < succ.shape[1] else -1
        if node < 0:
            raise PolicyError(f"`observation` is {o} at depth {t}: the plan has no node for it "
                              "(it cannot follow under the plan)")
        self.t, self.node = t + 1, node
        return int(self.plan.actions[t][node])
