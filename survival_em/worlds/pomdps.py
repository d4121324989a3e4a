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
* :func:`tiger_pomdp` — the tiger problem with survival: two observations and
  three actions, small enough that the deterministic memoryless and 2-node
  controller levels are enumerated, and memory matters for both objectives.

The ordering of policy classes on these worlds is :mod:`survival_em.pomdp.ordering`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import check_horizon
from survival_em.core.errors import ModelError
from survival_em.core.model import SurvivalModel
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
from survival_em.pomdp.belief_space import MAX_NODES, belief_space
from survival_em.worlds.grid import GridLayout, paper_grid

__all__ = [
    "SMALL_GRID",
    "small_paper_grid",
    "GridBeliefCheck",
    "grid_beliefs_are_point_masses",
    "NOISY_GRID",
    "noisy_grid_pomdp",
    "TIGER",
    "tiger_pomdp",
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
    :func:`~survival_em.pomdp.belief_planning.belief_value_iteration` /
    :func:`~survival_em.pomdp.belief_planning.belief_survival_dp` with
    :func:`~survival_em.mdp.planning.value_iteration` / :func:`~survival_em.mdp.planning.survival_dp`
    (equal when the beliefs are point masses; the belief optimum is never above).
    """
    horizon = check_horizon(horizon)
    spaces = [belief_space(model, horizon, process=p, max_nodes=max_nodes)
              for p in ("no-death", "survival")]
    max_support = max(int(np.max(np.diff(layer.indptr))) for s in spaces for layer in s.layers)
    vi = belief_value_iteration(model, horizon, space=spaces[0])
    dp = belief_survival_dp(model, horizon, space=spaces[1])
    mdp_v = value_iteration(model.fully_observed(), horizon).value
    mdp_s = survival_dp(model.fully_observed(), horizon).log_survival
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
    (:class:`~survival_em.worlds.grid.GridLayout`). With q = 0 it is the paper grid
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


#: Defaults of :func:`tiger_pomdp`.
TIGER = dict(accuracy=0.85, listen=0.9, tiger=0.4)


def tiger_pomdp(accuracy: float = TIGER["accuracy"], listen: float = TIGER["listen"],
                tiger: float = TIGER["tiger"]) -> SurvivalModel:
    """The tiger problem (Kaelbling, Littman & Cassandra 1998) as a survival POMDP.

    Food lies behind one of two doors, a tiger behind the other; the state is the
    food's side, s ∈ {LEFT, RIGHT}, uniform at the start. Every step the agent hears
    a hint o ∈ {"left", "right"} that names the food's side with probability
    ``accuracy`` (drawn from the state, so also right after a door is opened: unlike
    the original, the hint does not need a LISTEN to be heard). Actions and
    survival p(s, a):

    ==========  =====================  ===========================================
    action      p(s, a)                next state
    ==========  =====================  ===========================================
    LISTEN      ``listen`` (hunger)    the same side
    OPEN-LEFT   1 if s = LEFT, else    uniform (the doors are reset)
                ``tiger``
    OPEN-RIGHT  the mirror image       uniform
    ==========  =====================  ===========================================

    A memoryless policy acts on the last hint only; a controller can count hints;
    the belief is the posterior of the side given the hints since the last opening.
    With the defaults (0.85, 0.9, 0.4) and T = 8 memory matters for both objectives:
    the deterministic memoryless, deterministic 2-node controller, history-dependent
    and fully observed optima are strictly ordered (tests/worlds/test_pomdp_worlds.py), and
    O = 2, A = 3 keep both deterministic classes enumerable (3² and 6⁴ policies).

    References
    ----------
    L. P. Kaelbling, M. L. Littman, A. R. Cassandra, "Planning and acting in partially
    observable stochastic domains", Artificial Intelligence 101 (1998).
    """
    for name, value in (("accuracy", accuracy), ("listen", listen), ("tiger", tiger)):
        if isinstance(value, bool) or not isinstance(value, float | int) or not 0 < value <= 1:
            raise ModelError(f"`{name}` is {value!r}: expected a probability in (0, 1]")
    stay = np.eye(2)
    reset = np.full((2, 2), 0.5)
    survival = np.array([[listen, 1.0, tiger],
                         [listen, tiger, 1.0]], dtype=np.float64)
    hints = np.array([[accuracy, 1.0 - accuracy],
                      [1.0 - accuracy, accuracy]], dtype=np.float64)
    return SurvivalModel(
        np.stack([stay, reset, reset]), survival, np.array([0.5, 0.5]), hints,
        state_labels=["LEFT", "RIGHT"], action_labels=["LISTEN", "OPEN-LEFT", "OPEN-RIGHT"],
        observation_labels=["left", "right"],
        metadata={"name": "tiger", "builder": "tiger_pomdp",
                  "params": {"accuracy": float(accuracy), "listen": float(listen), "tiger": float(tiger)}},
    )
