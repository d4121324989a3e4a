"""The ordering of policy classes in a POMDP, every level an exact value.

For a POMDP, horizon T and each objective (T·J_T and log P(Ā_T)), the classes nest

    deterministic memoryless ⊂ memoryless ⊂ N-node controllers ⊂ history-dependent ⊂ fully observed,
    deterministic memoryless ⊂ deterministic N-node controllers ⊂ N-node controllers,

(a partial order: a stochastic memoryless policy may beat every deterministic controller),
so their optima are ordered (proofs/Q5_policy_class_ordering.md). :func:`policy_class_ordering`
computes one level per class; each is the exact value of an actual policy of its class
(computed by the exact forward recursions), found as follows:

====================================  ==================================================
level                                 how it is found
====================================  ==================================================
deterministic memoryless a = d(o)     every A^O policy enumerated (exact optimum); past
                                      ``max_policies``, coordinate ascent from a QMDP start
                                      over the reachable observations (a lower bound)
memoryless π(a|o)                     the best of: the deterministic level; gradient EM
                                      (T·J_T) or exact-posterior EM (log P) from the
                                      uniform policy and from the deterministic optimum
                                      softened to 0.9 (lower bounds: local optima)
deterministic N-node controller       every deterministic memoryless policy of the product
                                      chain enumerated ((A·N)^(O·N), n₀ = 0: exact); past
                                      ``max_policies``, coordinate ascent from the
                                      deterministic memoryless level embedded (a lower bound)
N-node controller π(a, n'|n, o)       the best of: the two levels above (a memoryless policy
                                      is a controller that ignores its node); gradient EM /
                                      controller posterior EM from the memoryless level
                                      embedded with seeded random node choices, and from
                                      seeded random controllers (lower bounds)
history-dependent (belief space)      belief-space value iteration / survival DP (exact)
fully observed (MDP)                  value_iteration / survival_dp (exact)
====================================  ==================================================

The levels marked exact are optima of their class; the others are lower bounds on it.
What can fail, and is measured by :attr:`Ordering.residual`: every level is at most the
belief-space optimum, the belief-space optimum at most the MDP optimum, and the exact
deterministic memoryless optimum at most the exact deterministic controller optimum
(two independent enumerations). The levels built as "the best of" are ordered by their
construction, not by a check; the memory gain ``controller − memoryless`` is reported as
measured.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core import backups as bk
from survival_em.core.checks import check_horizon
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import observation_policy
from survival_em.core.progress import progress as progress_reporter
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
from survival_em.pomdp.belief_space import MAX_NODES, belief_space
from survival_em.pomdp.fsc import fsc_evaluate, product_chain
from survival_em.pomdp.gradient_em import gradient_em
from survival_em.pomdp.memoryless import (
    best_deterministic_memoryless,
    local_search_memoryless,
    n_memoryless_policies,
)
from survival_em.pomdp.observation_em import controller_posterior_em, observation_posterior_em

__all__ = ["CLASSES", "Level", "Ordering", "policy_class_ordering"]

#: The policy classes of :func:`policy_class_ordering`, smallest first.
CLASSES = ("deterministic memoryless", "memoryless", "deterministic controller", "controller",
           "history-dependent", "fully observed")
_OBJECTIVES = ("expected_log_reward", "log_survival")
_SOFTEN = 0.9  # the deterministic optimum softened to a start point of the EM
# The inner ascent of each gradient E-step here: at most 100 L-BFGS-B iterations (each E-step
# still ends at or above its warm start; a level is the exact value of the policy reached).
_INNER = {"maxiter": 100, "maxfun": 400}


class Level(NamedTuple):
    """One policy class's level: the exact value of a policy of the class, per objective.

    policy_class: one of :data:`CLASSES` (controllers with their N).
    expected_log_reward, log_survival: the two levels (each from its own best policy).
    exact: (T·J_T, log P) each True when it is the optimum of the class, False when a lower bound.
    method: how each was found.
    """

    policy_class: str
    expected_log_reward: float
    log_survival: float
    exact: tuple
    method: tuple


class Ordering(NamedTuple):
    """The levels of :data:`CLASSES`, smallest first, and the checks between them.

    levels: six :class:`Level`.
    n_nodes: N of the controller levels.
    residual: the largest violation (≥ 0; 0 when all hold) of the inequalities that can fail
        (module docstring), over both objectives.
    memory_gain: (T·J_T, log P) of the controller level minus the memoryless level.
    em_values: the raw EM results behind the stochastic levels, ``{name: (T·J_T, log P)}``.
    belief_nodes: (no-death, survival) belief-space sizes.
    """

    levels: tuple
    n_nodes: int
    residual: float
    memory_gain: tuple
    em_values: dict
    belief_nodes: tuple

    def level(self, name: str) -> Level:
        """The level of ``name``: one of :data:`CLASSES`, or a level's own ``policy_class``
        (the controllers' carries " (N = …)")."""
        base = name.split(" (N = ")[0]
        if base not in CLASSES:
            raise ValueError(f"`name` is {name!r}: expected one of {CLASSES}")
        return self.levels[CLASSES.index(base)]

    def table(self) -> str:
        """The levels as a plain-text table."""
        width = max(len(lv.policy_class) for lv in self.levels)
        lines = [f"{'class':<{width}} {'T·J_T':>12} {'log P(Ā_T)':>12}  exact", "-" * (width + 38)]
        for lv in self.levels:
            name = lv.policy_class
            lines.append(f"{name:<{width}} {lv.expected_log_reward:>12.6f} {lv.log_survival:>12.6f}  "
                         f"{'/'.join('yes' if e else 'bound' for e in lv.exact)}")
        return "\n".join(lines)


def _qmdp_actions(model: SurvivalModel, horizon: int, log_space: bool) -> np.ndarray:
    """a(o) = argmax_a Σ_s P(o|s) Q₀(s,a), Q₀ the MDP's first-step values (a start point)."""
    if horizon > 1:
        mdp = model.fully_observed()  # QMDP: the hidden-state values, on purpose
        if log_space:
            q = bk.log_q_values(model, survival_dp(mdp, horizon - 1).state_log_survival)
            q = np.exp(q - q.max())
        else:
            q = bk.q_values(model, value_iteration(mdp, horizon - 1).state_values)
    else:
        q = np.exp(model.reward) if log_space else np.asarray(model.reward)
    obs = sp.identity(model.n_states, format="csr") if model.observations is None else model.observations
    return np.asarray(np.argmax(obs.T @ q, axis=1)).ravel()


def _reachable_observations(space) -> np.ndarray:
    found = [space.root_observation] + [layer.edge_observation for layer in space.layers]
    return np.unique(np.concatenate(found))


def _deterministic(model, horizon, max_policies, starts, observations, max_sweeps):
    """(values, actions, exact) per objective over deterministic memoryless policies of ``model``."""
    if n_memoryless_policies(model) <= max_policies:
        best = best_deterministic_memoryless(model, horizon, max_policies=max_policies)
        return ((best.expected_log_reward, best.log_survival),
                (best.expected_log_reward_policy.table, best.log_survival_policy.table), True)
    values, actions = [], []
    for objective, start in zip(_OBJECTIVES, starts, strict=True):
        res = local_search_memoryless(model, horizon, objective=objective, initial=start,
                                      observations=observations, max_sweeps=max_sweeps)
        values.append(res.value)
        actions.append(np.asarray(res.policy.table))
    return tuple(values), tuple(actions), False


def _softened(actions: np.ndarray, n_actions: int) -> np.ndarray:
    probs = np.full((actions.size, n_actions), (1.0 - _SOFTEN) / n_actions)
    probs[np.arange(actions.size), actions] += _SOFTEN
    return probs


def _node_choices(model: SurvivalModel, n_nodes: int, rng: np.random.Generator) -> np.ndarray:
    """w(n'|n, o, a), Dirichlet(1) draws (N, O, A, N): π(a, n'|n, o) = π(a|o) w(n'|n, o, a) acts
    as the memoryless π(a|o) whatever the node (the embedding of proofs/Q5, step 1)."""
    return rng.dirichlet(np.ones(n_nodes), size=(n_nodes, model.n_observations, model.n_actions))


def _stage(bar, name: str) -> None:
    bar.set_description(f"policy_class_ordering: {name}")


def policy_class_ordering(model: SurvivalModel, horizon: int, *, n_nodes: int = 2,
                          em_iterations: int = 30, seeds=(0, 1), max_policies: int = 1 << 16,
                          max_nodes: int = MAX_NODES, max_sweeps: int = 20,
                          progress: bool | None = None) -> Ordering:
    """The six levels of :data:`CLASSES` for both objectives (module docstring).

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (a fully observed model reads o = s).
    horizon : int
        T.
    n_nodes : int
        N of the controller levels (≥ 2 to say anything beyond memoryless).
    em_iterations : int
        Iterations of each EM run (gradient EM with its default inner ascent; posterior EM).
    seeds : sequence of int
        Seeds of the controller starts (each gives one embedded and one random start).
    max_policies : int
        The most deterministic policies enumerated per class; above it a local search.
    max_nodes : int
        The belief-space size limit (:func:`~survival_em.pomdp.belief_space.belief_space`).
    max_sweeps : int
        Sweeps of each local search.
    progress : bool, optional
        None (default): a bar when stderr is a terminal, else a line on stderr every 10 s
        while the run lasts, ``policy_class_ordering: <stage>: n/N stages (p %), s s``; a
        stage is one EM run (each EM run is silent) or one of the exact levels, N = 7 + 4 ×
        len(seeds).  False: silent.  The levels do not depend on it.
    """
    horizon = check_horizon(horizon)
    seeds = tuple(seeds)
    with progress_reporter(7 + 4 * len(seeds), "policy_class_ordering", "stages", progress) as bar:
        return _ordering(model, horizon, bar, n_nodes=n_nodes, em_iterations=em_iterations,
                         seeds=seeds, max_policies=max_policies, max_nodes=max_nodes,
                         max_sweeps=max_sweeps)


def _ordering(model, horizon, bar, *, n_nodes, em_iterations, seeds, max_policies, max_nodes,
              max_sweeps) -> Ordering:
    """:func:`policy_class_ordering`'s levels, one ``bar`` step per stage."""
    n_a = model.n_actions
    _stage(bar, "belief space and MDP optima")
    nd = belief_space(model, horizon, process="no-death", max_nodes=max_nodes)
    sv = belief_space(model, horizon, process="survival", max_nodes=max_nodes)
    belief = (belief_value_iteration(model, horizon, space=nd).value,
              belief_survival_dp(model, horizon, space=sv).log_survival)
    observed = model.fully_observed()  # the top level: the agent that sees the state
    mdp = (value_iteration(observed, horizon).value, survival_dp(observed, horizon).log_survival)
    reach = _reachable_observations(nd)
    bar.update(1)

    # deterministic memoryless
    _stage(bar, "deterministic memoryless")
    starts = (_qmdp_actions(model, horizon, False), _qmdp_actions(model, horizon, True))
    det_v, det_a, det_exact = _deterministic(model, horizon, max_policies, starts, reach, max_sweeps)
    bar.update(1)

    # memoryless: gradient EM (T·J_T) and posterior EM (log P) from two starts each
    em: dict[str, tuple] = {}
    mem_starts = []  # per start: (gradient EM's logits, posterior EM's probabilities)
    for start_name, probs in (("uniform", np.full((model.n_observations, n_a), 1.0 / n_a)),
                              ("softened deterministic", None)):
        p_j = probs if probs is not None else _softened(det_a[0], n_a)
        p_s = probs if probs is not None else _softened(det_a[1], n_a)
        start = start_name.split()[0]  # "uniform" or "softened"
        _stage(bar, f"memoryless gradient EM, {start} start")
        g = gradient_em(model, horizon, em_iterations, initial=np.log(p_j), inner=_INNER, progress=False)
        bar.update(1)
        _stage(bar, f"memoryless posterior EM, {start} start")
        p = observation_posterior_em(model, horizon, em_iterations, initial=p_s)
        bar.update(1)
        em[f"memoryless gradient EM from {start_name}"] = (g.history[-1].expected_log_reward,
                                                           g.history[-1].log_survival)
        p_value = evaluate(model, observation_policy(model, p.probs), horizon).expected_log_reward
        em[f"memoryless posterior EM from {start_name}"] = (p_value, p.history[-1].log_survival)
        mem_starts.append((np.asarray(g.parameters), p.probs))
    j_runs = [em[k][0] for k in em if "gradient" in k]
    s_runs = [em[k][1] for k in em if "posterior" in k]
    i_j, i_s = int(np.argmax(j_runs)), int(np.argmax(s_runs))
    mem_v = (max(det_v[0], j_runs[i_j]), max(det_v[1], s_runs[i_s]))
    # the memoryless policies the controllers start from: logits (T·J_T), probabilities (log P)
    best_mem = (mem_starts[i_j][0] if j_runs[i_j] >= det_v[0] else np.log(_softened(det_a[0], n_a)),
                mem_starts[i_s][1] if s_runs[i_s] >= det_v[1] else _softened(det_a[1], n_a))

    # deterministic controllers: deterministic memoryless policies of the product chain
    _stage(bar, f"deterministic {n_nodes}-node controllers")
    chain = product_chain(model, n_nodes)
    chain_reach = (reach[:, None] * n_nodes + np.arange(n_nodes)).ravel()
    embed = tuple(np.repeat(a * n_nodes, n_nodes) for a in det_a)  # j = a·N + 0 at every node
    dfsc_v, _, dfsc_exact = _deterministic(chain, horizon, max_policies, embed, chain_reach, max_sweeps)
    bar.update(1)

    # controllers: gradient EM (T·J_T) and controller posterior EM (log P)
    fsc_j, fsc_s = [], []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        w = (_node_choices(model, n_nodes, rng), _node_choices(model, n_nodes, rng))
        embedded = (best_mem[0][None, :, :, None] + np.log(w[0]),  # logits of π(a|o) w(n'|n,o,a)
                    best_mem[1][None, :, :, None] * w[1])          # its probabilities
        for start_name, (theta, table) in (("embedded memoryless", embedded), ("random", (None, None))):
            run = f"{start_name.split()[0]} start, seed {seed}"  # "embedded" or "random"
            _stage(bar, f"{n_nodes}-node gradient EM, {run}")
            g = gradient_em(model, horizon, em_iterations, policy_class=f"fsc:{n_nodes}",
                            initial=theta, seed=seed, inner=_INNER, progress=False)
            bar.update(1)
            _stage(bar, f"{n_nodes}-node posterior EM, {run}")
            c = controller_posterior_em(model, horizon, n_nodes, em_iterations, initial=table, seed=seed)
            bar.update(1)
            fsc_j.append(g.history[-1].expected_log_reward)
            fsc_s.append(c.history[-1].log_survival)
            em[f"{n_nodes}-node gradient EM from {start_name} (seed {seed})"] = (
                fsc_j[-1], g.history[-1].log_survival)
            em[f"{n_nodes}-node posterior EM from {start_name} (seed {seed})"] = (
                fsc_evaluate(model, c.controller, horizon).expected_log_reward, fsc_s[-1])
    fsc_v = (max(dfsc_v[0], mem_v[0], *fsc_j), max(dfsc_v[1], mem_v[1], *fsc_s))

    enum = "enumeration" if det_exact else "coordinate ascent (lower bound)"
    enum_c = "enumeration of the product chain" if dfsc_exact else "coordinate ascent (lower bound)"
    levels = (
        Level(CLASSES[0], *det_v, (det_exact, det_exact), (enum, enum)),
        Level(CLASSES[1], *mem_v, (False, False),
              ("best of deterministic and gradient EM", "best of deterministic and posterior EM")),
        Level(f"{CLASSES[2]} (N = {n_nodes})", *dfsc_v, (dfsc_exact, dfsc_exact), (enum_c, enum_c)),
        Level(f"{CLASSES[3]} (N = {n_nodes})", *fsc_v, (False, False),
              ("best of the levels above and gradient EM", "best of the levels above and posterior EM")),
        Level(CLASSES[4], *belief, (True, True),
              ("belief-space value iteration", "belief-space survival DP")),
        Level(CLASSES[5], *mdp, (True, True), ("value_iteration", "survival_dp")),
    )
    worst = 0.0
    for i in range(2):
        worst = max(worst, *(lv[1 + i] - belief[i] for lv in levels[:4]), belief[i] - mdp[i])
        if det_exact and dfsc_exact:
            worst = max(worst, det_v[i] - dfsc_v[i])
    return Ordering(levels, n_nodes, max(0.0, float(worst)),
                    (fsc_v[0] - mem_v[0], fsc_v[1] - mem_v[1]), em, (nd.total_nodes, sv.total_nodes))
