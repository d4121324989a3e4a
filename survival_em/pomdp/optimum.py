"""The POMDP optimum as a policy: exact where the alpha vectors reach, a certified bracket beyond.

:func:`pomdp_optimum` is the one call behind ``groundtruth --pomdp`` and the POMDP rows of
``verify --model``: for one objective (max log P(Ā_T) or max T·J_T over history-dependent
policies) it returns a :class:`~survival_em.pomdp.policy_graph.LayeredPlan`, both exact
values of that plan (:func:`~survival_em.pomdp.policy_graph.evaluate_plan`) and the bracket
``lower ≤ optimum ≤ upper``:

* ``method="alpha"``: the exact plan of :func:`~survival_em.pomdp.alpha.alpha_value_iteration`
  / :func:`~survival_em.pomdp.alpha.alpha_survival_dp` as a policy graph
  (:func:`~survival_em.pomdp.policy_graph.alpha_policy_graph`); lower = upper = the plan's
  value, and ``planner_value`` is the planner's own (equal to 1e-10: Q9 §9);
* ``method="bounds"``: :func:`~survival_em.pomdp.bounds.pomdp_bounds`: lower = the exact value
  of its point-based plan, upper = the fast informed bound tightened by the sawtooth;
* ``method="auto"`` (default): "alpha" with at most ``max_vectors`` vectors per face and
  ``time_limit`` seconds, "bounds" when either is exceeded
  (:class:`~survival_em.pomdp.alpha.AlphaVectorsTooLarge`,
  :class:`~survival_em.pomdp.alpha.AlphaTimeLimit`) or the belief tree of one depth does not
  fit (:class:`~survival_em.pomdp.belief_space.BeliefSpaceTooLarge`).
"""

from __future__ import annotations

from typing import NamedTuple

from survival_em.core.checks import check_horizon
from survival_em.core.model import SurvivalModel
from survival_em.pomdp.alpha import (
    TREE_NODES,
    AlphaVectorsTooLarge,
    alpha_survival_dp,
    alpha_value_iteration,
)
from survival_em.pomdp.belief_space import BeliefSpaceTooLarge
from survival_em.pomdp.bounds import OBJECTIVES, pomdp_bounds
from survival_em.pomdp.policy_graph import (
    LayeredPlan,
    PlanEvaluation,
    alpha_policy_graph,
    evaluate_plan,
)

__all__ = ["PomdpOptimum", "pomdp_optimum", "METHODS", "AUTO_MAX_VECTORS", "AUTO_TIME_LIMIT"]

METHODS = ("auto", "alpha", "bounds")
#: ``method="auto"``: the vectors per face past which the exact planner gives way to the bounds.
AUTO_MAX_VECTORS = 500
#: ``method="auto"``: the seconds the exact planner may take before the bounds take over.
AUTO_TIME_LIMIT = 60.0


class PomdpOptimum(NamedTuple):
    """lower ≤ max over history-dependent policies of ``objective`` ≤ upper, and a policy at lower.

    lower: ``objective`` 's value of ``policy`` (exact, :func:`evaluate_plan`).
    upper: = lower when ``exact``; else the fast informed bound tightened by the sawtooth.
    policy: the plan (run it with :class:`~survival_em.pomdp.policy_graph.GraphAgent`).
    values: both objectives of ``policy`` (:class:`PlanEvaluation`).
    exact: whether ``policy`` is optimal (the alpha vectors ran).
    method: "alpha" or "bounds", what produced it.
    planner_value: the producer's own value of its plan (the alpha planner's optimum, or the
        point-based backups'); equal to ``lower`` up to rounding.
    """

    lower: float
    upper: float
    policy: LayeredPlan
    values: PlanEvaluation
    objective: str
    exact: bool
    method: str
    planner_value: float

    @property
    def gap(self) -> float:
        return self.upper - self.lower


def pomdp_optimum(model: SurvivalModel, horizon: int, objective: str = "log_survival", *,
                  method: str = "auto", max_vectors: int = AUTO_MAX_VECTORS,
                  tree_nodes: int = TREE_NODES, time_limit: float | None = AUTO_TIME_LIMIT,
                  n_beliefs: int = 64, seed: int = 0) -> PomdpOptimum:
    """The optimal (or a certified near-optimal) observation-based policy of a POMDP, and its bracket.

    Parameters
    ----------
    model : SurvivalModel
        A POMDP (or an MDP, read as o = s).
    horizon : int
        T ≥ 1.
    objective : {"log_survival", "expected_log_reward"}
    method : {"auto", "alpha", "bounds"}
        Module docstring.
    max_vectors, tree_nodes : int
        The alpha planner's limit per face and its belief tree's node budget ("alpha", "auto").
    time_limit : float or None
        The alpha planner's seconds ("alpha", "auto"; None: no limit).
    n_beliefs, seed : int
        :func:`~survival_em.pomdp.bounds.pomdp_bounds` 's beliefs per depth and their draw.

    Returns
    -------
    PomdpOptimum
    """
    horizon = check_horizon(horizon)
    if objective not in OBJECTIVES:
        raise ValueError(f"`objective` is {objective!r}: expected one of {OBJECTIVES}")
    if method not in METHODS:
        raise ValueError(f"`method` is {method!r}: expected one of {METHODS}")
    if method != "bounds":
        planner = alpha_survival_dp if objective == "log_survival" else alpha_value_iteration
        try:
            plan = planner(model, horizon, max_vectors=max_vectors, tree_nodes=tree_nodes,
                           time_limit=time_limit)
        except (AlphaVectorsTooLarge, BeliefSpaceTooLarge):
            if method == "alpha":
                raise
        else:
            graph = alpha_policy_graph(plan)
            values = evaluate_plan(model, graph)
            value = getattr(values, objective)
            return PomdpOptimum(value, value, graph, values, objective, True, "alpha", plan.value)
    bounds = pomdp_bounds(model, horizon, objective, n_beliefs=n_beliefs, seed=seed)
    values = evaluate_plan(model, bounds.policy)
    return PomdpOptimum(bounds.lower, bounds.upper, bounds.policy, values, objective, False, "bounds",
                        bounds.backup_value)
