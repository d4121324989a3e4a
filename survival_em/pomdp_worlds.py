"""POMDP worlds with exact ground truth: the paper grid as a POMDP, and a noisy grid.

* :func:`grid_beliefs_are_point_masses` — on the paper grid (observation
  (x, a, b, c, Ê); the battery classes Ê hide E) every reachable belief is a
  point mass: E starts at ``battery_start`` and moves deterministically with
  what the agent sees (E' = clip(E − decay + recharge·[c' = 2]), and c' is
  observed), and (x, a, b, c) are observed. So the belief-space optima equal
  the MDP optima, checked here on a small instance (:func:`small_paper_grid`).
* :func:`noisy_grid_pomdp` — the same grid with a sensor that reports a and b
  swapped with probability q: the agent must remember which object was
  reported where, and memory matters.
* :func:`pomdp_ordering` — the ordering
  best memoryless ≤ belief-space (history-dependent) optimum ≤ fully observed
  (MDP) optimum, for T·J_T and log P(Ā_T), each level computed exactly
  (the memoryless level exactly by enumeration when A^O allows, else a lower
  bound by coordinate ascent, flagged).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from . import _backups as bk
from .belief import MAX_NODES, belief_space, belief_survival_dp, belief_value_iteration
from .errors import ModelError
from .grid import GridLayout, paper_grid
from .inference import _check_horizon
from .memoryless import (
    MAX_MEMORYLESS_POLICIES,
    best_deterministic_memoryless,
    local_search_memoryless,
    n_memoryless_policies,
)
from .model import SurvivalModel
from .planning import survival_dp, value_iteration

__all__ = [
    "SMALL_GRID",
    "small_paper_grid",
    "GridBeliefCheck",
    "grid_beliefs_are_point_masses",
    "NOISY_GRID",
    "noisy_grid_pomdp",
    "POMDPOrdering",
    "pomdp_ordering",
]

#: The small paper-grid instance whose belief space is enumerated in full.
SMALL_GRID = dict(width=2, height=2, battery_max=10, battery_start=6, optimum=6, scale=30,
                  battery_bins=3)


def small_paper_grid(**overrides) -> SurvivalModel:
    """``paper_grid(**SMALL_GRID)`` (2×2, E ∈ 0..10 starting at the optimum 6, 3 classes):
    1 584 states, 432 observations; keywords override :data:`SMALL_GRID`."""
    return paper_grid(**{**SMALL_GRID, **overrides})


class GridBeliefCheck(NamedTuple):
    """The point-mass check on a paper grid.

    point_masses: every node of both belief spaces (no-death and survival) has
        a one-state support.
    max_support: the largest support of a node (1 when ``point_masses``).
    n_nodes: (no-death, survival) total nodes.
    belief_value, mdp_value: belief-space max T·J_T, and value_iteration's.
    belief_log_survival, mdp_log_survival: belief-space max log P(Ā_T), and survival_dp's.
    value_residual, log_survival_residual: |belief − MDP| of each.
    """

    point_masses: bool
    max_support: int
    n_nodes: tuple
    belief_value: float
    mdp_value: float
    belief_log_survival: float
    mdp_log_survival: float
    value_residual: float
    log_survival_residual: float


def grid_beliefs_are_point_masses(model: SurvivalModel, horizon: int, *,
                                  max_nodes: int = MAX_NODES) -> GridBeliefCheck:
    """Enumerate both belief spaces of a (paper-grid) POMDP and compare their optima with the MDP's.

    Holds for any model: ``point_masses`` says whether every reachable belief
    is a point mass, and the residuals compare
    :func:`~survival_em.belief.belief_value_iteration` /
    :func:`~survival_em.belief.belief_survival_dp` with
    :func:`~survival_em.planning.value_iteration` / :func:`~survival_em.planning.survival_dp`
    (equal when the beliefs are point masses; the belief optimum is never above).
    """
    horizon = _check_horizon(horizon)
    spaces = [belief_space(model, horizon, process=p, max_nodes=max_nodes)
              for p in ("no-death", "survival")]
    max_support = max(int(np.max(np.diff(layer.indptr))) for s in spaces for layer in s.layers)
    vi = belief_value_iteration(model, horizon, space=spaces[0])
    dp = belief_survival_dp(model, horizon, space=spaces[1])
    mdp_v = value_iteration(model, horizon).value
    mdp_s = survival_dp(model, horizon).log_survival
    return GridBeliefCheck(max_support == 1, max_support, (spaces[0].total_nodes, spaces[1].total_nodes),
                           vi.value, mdp_v, dp.log_survival, mdp_s, abs(vi.value - mdp_v),
                           abs(dp.log_survival - mdp_s))


#: Defaults of :func:`noisy_grid_pomdp` (any paper_grid keyword may be given).
NOISY_GRID = dict(width=2, height=2, battery_max=6, battery_start=4, optimum=4, scale=8,
                  recharge=3, battery_bins=2, b_drift=0.0)


def noisy_grid_pomdp(swap_probability: float = 0.25, **grid_params) -> SurvivalModel:
    """The paper grid with a sensor that swaps the reported a and b with probability q.

    The state, dynamics, survival and start are ``paper_grid(**params)``'s
    (params: :data:`NOISY_GRID` updated by ``grid_params``); the observation of
    s = (x, a, b, E, c) is

        o = (x, a, b, c, Ê)  with probability 1 − q,
        o = (x, b, a, c, Ê)  with probability q            (q = ``swap_probability``),

    independently at every step, built from the grid's own encodings
    (:class:`~survival_em.grid.GridLayout`). With q = 0 it is the paper grid
    (point-mass beliefs); with 0 < q < 1/2 a single report does not say which
    object is food, the sequence of reports does, and c = 2 or 3 after EAT
    says what was eaten. With the defaults: 2×2 cells, E ∈ 0..6 starting at the
    optimum 4, f(E) = exp(−(E − 4)²/8), recharge 3, 2 battery classes, B fixed
    (b_drift 0): 1 008 states, 288 observations.
    """
    if isinstance(swap_probability, bool) or not isinstance(swap_probability, float | int) \
            or not 0 <= swap_probability <= 1:
        raise ModelError(f"`swap_probability` is {swap_probability!r}: expected a number in [0, 1]")
    q = float(swap_probability)
    params = {**NOISY_GRID, **grid_params}
    base = paper_grid(**params)
    layout = GridLayout.of(base)
    st = base.state_labels
    e_hat = layout.battery_class(st["E"])
    truthful = layout.observation_index(st["x"], st["a"], st["b"], st["c"], e_hat)
    swapped = layout.observation_index(st["x"], st["b"], st["a"], st["c"], e_hat)
    n = base.n_states
    rows = np.concatenate([np.arange(n), np.arange(n)])
    cols = np.concatenate([truthful, swapped])
    vals = np.concatenate([np.full(n, 1.0 - q), np.full(n, q)])
    obs = sp.csr_array((vals, (rows, cols)), shape=(n, base.n_observations))
    meta = base.metadata
    return SurvivalModel(
        base.transition_matrix, base.survival, base.initial, obs,
        state_labels=st, action_labels=base.action_labels,
        observation_labels=base.observation_labels,
        metadata={"name": "noisy-grid", "builder": "noisy_grid_pomdp",
                  "params": {**meta["params"], "swap_probability": q}},
    )


class POMDPOrdering(NamedTuple):
    """best memoryless ≤ belief optimum ≤ MDP optimum, for both objectives.

    memoryless_expected_log_reward, memoryless_log_survival: the best
        deterministic stationary memoryless value (exact when
        ``memoryless_exact``; else a local optimum of coordinate ascent, a
        lower bound).
    belief_expected_log_reward, belief_log_survival: the optima over
        history-dependent policies (belief-space VI and survival DP).
    mdp_expected_log_reward, mdp_log_survival: value_iteration and survival_dp.
    memoryless_exact: whether the memoryless level was enumerated.
    n_memoryless_policies: A^O.
    belief_nodes: (no-death, survival) total belief nodes.
    """

    memoryless_expected_log_reward: float
    belief_expected_log_reward: float
    mdp_expected_log_reward: float
    memoryless_log_survival: float
    belief_log_survival: float
    mdp_log_survival: float
    memoryless_exact: bool
    n_memoryless_policies: int
    belief_nodes: tuple


def _qmdp_actions(model: SurvivalModel, horizon: int, log_space: bool) -> np.ndarray:
    """a(o) = argmax_a Σ_s P(o|s) Q₀(s,a), Q₀ the MDP's first-step values (a start point)."""
    if horizon > 1:
        if log_space:
            w = survival_dp(model, horizon - 1).state_log_survival
            q = bk.log_q_values(model, w)
            q = np.exp(q - q.max())
        else:
            q = bk.q_values(model, value_iteration(model, horizon - 1).state_values)
    else:
        q = np.exp(model.reward) if log_space else np.asarray(model.reward)
    obs = sp.identity(model.n_states, format="csr") if model.observations is None else model.observations
    return np.asarray(np.argmax(obs.T @ q, axis=1)).ravel()


def _reachable_observations(space) -> np.ndarray:
    found = [space.root_observation] + [layer.edge_observation for layer in space.layers]
    return np.unique(np.concatenate(found))


def pomdp_ordering(model: SurvivalModel, horizon: int, *,
                   max_policies: int = MAX_MEMORYLESS_POLICIES, max_nodes: int = MAX_NODES,
                   max_sweeps: int = 20) -> POMDPOrdering:
    """The three levels of the ordering, for both objectives, computed exactly.

    Memoryless: :func:`~survival_em.memoryless.best_deterministic_memoryless`
    when A^O ≤ ``max_policies``; otherwise
    :func:`~survival_em.memoryless.local_search_memoryless` from the
    QMDP-style start a(o) = argmax_a Σ_s P(o|s) Q₀(s,a) over the observations
    reachable before T (a lower bound; ``memoryless_exact`` is then False).
    Belief: :func:`~survival_em.belief.belief_value_iteration` and
    :func:`~survival_em.belief.belief_survival_dp`. MDP:
    :func:`~survival_em.planning.value_iteration` and
    :func:`~survival_em.planning.survival_dp` (the state observed).
    """
    horizon = _check_horizon(horizon)
    nd = belief_space(model, horizon, process="no-death", max_nodes=max_nodes)
    sv = belief_space(model, horizon, process="survival", max_nodes=max_nodes)
    vi = belief_value_iteration(model, horizon, space=nd)
    dp = belief_survival_dp(model, horizon, space=sv)
    count = n_memoryless_policies(model)
    if count <= max_policies:
        best = best_deterministic_memoryless(model, horizon, max_policies=max_policies)
        m_j, m_s, exact = best.expected_log_reward, best.log_survival, True
    else:
        reach = _reachable_observations(nd)
        m_j = local_search_memoryless(model, horizon, objective="expected_log_reward",
                                      initial=_qmdp_actions(model, horizon, False),
                                      observations=reach, max_sweeps=max_sweeps).value
        m_s = local_search_memoryless(model, horizon, objective="log_survival",
                                      initial=_qmdp_actions(model, horizon, True),
                                      observations=reach, max_sweeps=max_sweeps).value
        exact = False
    return POMDPOrdering(m_j, vi.value, value_iteration(model, horizon).value,
                         m_s, dp.log_survival, survival_dp(model, horizon).log_survival,
                         exact, count, (nd.total_nodes, sv.total_nodes))
