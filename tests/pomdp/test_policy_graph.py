"""Policies out of the POMDP planners: the policy graph's value, by two code paths, and on the env.

The alpha planners' optimum, the graph's forward pass (evaluate_plan) and the FSC evaluator on
the graph written as a controller (fsc_evaluate) are three independent computations of the same
number (proofs/Q9_alpha_vectors.md §9); with sure death the history brute force of test_alpha is
the oracle. The Gymnasium environment then runs the graph from observations alone, and its
Monte Carlo means agree with the exact values within a seeded CLT bound.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from test_alpha import _assert_same, _file, _sure_death_model, history_optima_extended

from survival_em.core.errors import PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.pomdp.alpha import alpha_survival_dp, alpha_value_iteration
from survival_em.pomdp.bounds import pomdp_bounds
from survival_em.pomdp.fsc import fsc_evaluate
from survival_em.pomdp.optimum import pomdp_optimum
from survival_em.pomdp.policy_graph import (
    GraphAgent,
    LayeredPlan,
    alpha_policy_graph,
    check_plan,
    evaluate_plan,
    plan_controller,
    trim_plan,
)
from survival_em.rl.env import SurvivalEnv
from survival_em.worlds.pomdps import tiger_pomdp
from survival_em.worlds.random_models import random_model

PLANNERS = {"expected_log_reward": alpha_value_iteration, "log_survival": alpha_survival_dp}


def _graph_values(model, horizon, objective, **kw):
    """(planner's optimum, the graph's value by evaluate_plan, by fsc_evaluate, the graph)."""
    plan = PLANNERS[objective](model, horizon, **kw)
    graph = alpha_policy_graph(plan)
    by_pass = getattr(evaluate_plan(model, graph), objective)
    by_fsc = getattr(fsc_evaluate(model, plan_controller(model, graph), horizon), objective)
    return plan.value, by_pass, by_fsc, graph


@pytest.mark.parametrize("objective", list(PLANNERS))
@pytest.mark.parametrize("tree_depth", [1, "auto"])
@pytest.mark.parametrize("name, horizon", [("tiger.95", 6), ("1d.noisy", 5), ("parr95.95", 5),
                                           ("4x3.95", 4)])
def test_the_alpha_policy_graph_scores_the_planners_optimum_by_two_code_paths(name, horizon,
                                                                               tree_depth, objective):
    value, by_pass, by_fsc, _ = _graph_values(_file(name), horizon, objective, tree_depth=tree_depth)
    assert_allclose(by_pass, value, rtol=1e-10, atol=1e-12)
    assert_allclose(by_fsc, value, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_the_graph_is_optimal_on_random_pomdps_at_every_horizon(seed):
    rng = np.random.default_rng(seed)
    model = random_model(seed, int(rng.integers(2, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 4)),
                         survival_per_action=seed % 2 == 0)
    for horizon in (1, 2, 4):
        for objective in PLANNERS:
            value, by_pass, by_fsc, _ = _graph_values(model, horizon, objective, tree_depth=1)
            assert_allclose([by_pass, by_fsc], [value, value], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_with_sure_death_the_graph_reaches_the_history_brute_force(seed):
    model = _sure_death_model(seed)
    for horizon in (1, 2, 3):
        best = dict(zip(("expected_log_reward", "log_survival"),
                        history_optima_extended(model, horizon), strict=True))
        for objective in PLANNERS:
            _, by_pass, by_fsc, _ = _graph_values(model, horizon, objective)
            _assert_same(by_pass, best[objective])
            _assert_same(by_fsc, best[objective])


def test_the_bounds_policy_as_a_controller_scores_the_lower_bound():
    model = _file("4x3.95")
    for objective in PLANNERS:
        b = pomdp_bounds(model, 6, objective, n_beliefs=16)
        by_fsc = getattr(fsc_evaluate(model, plan_controller(model, b.policy), 6), objective)
        assert_allclose(by_fsc, b.lower, rtol=1e-10, atol=1e-12)


def test_pomdp_optimum_is_exact_where_the_vectors_reach_and_a_bracket_past_them():
    model = _file("tiger.95")
    exact = pomdp_optimum(model, 8, "expected_log_reward")
    assert exact.exact and exact.lower == exact.upper
    assert_allclose(exact.lower, alpha_value_iteration(model, 8).value, rtol=1e-10)
    assert_allclose(exact.values.log_survival, evaluate_plan(model, exact.policy).log_survival)
    model = _file("4x3.95")
    past = pomdp_optimum(model, 8, "log_survival", method="auto", max_vectors=1, tree_nodes=1)
    assert not past.exact and past.method == "bounds"
    assert_allclose(past.values.log_survival, past.lower, rtol=1e-12)
    optimum = alpha_survival_dp(model, 8).value
    assert past.lower <= optimum + 1e-12 and optimum <= past.upper + 1e-12


def test_trimming_keeps_the_policy():
    model = _file("4x3.95")
    plan = alpha_value_iteration(model, 5, tree_depth=1)
    graph = alpha_policy_graph(plan)
    assert trim_plan(graph).n_nodes == graph.n_nodes  # already trimmed
    assert max(graph.n_nodes[1:]) < sum(len(v) for v in plan.layers[0].vectors) + 1


# -- the graph on the Gymnasium environment ----------------------------------------------------


def _episodes(model, graph, horizon: int, n: int, seed: int, *, death: bool = True):
    """Per episode of the agent in the env: (survived all T draws, Σ_{t<T} log p(sₜ, aₜ)).

    ``death=False`` runs the env on the model with survival 1 (the process without death,
    whose expected Σ_t log p(sₜ, aₜ) is T·J_T); log p is then read from the original model at
    the env's ``info["state"]`` (for scoring only: the agent sees the observations alone)."""
    run = model if death else SurvivalModel(model.dense_transitions(), np.ones(model.n_states),
                                            model.initial, model.observations.toarray())
    env = SurvivalEnv(run)
    agent = GraphAgent(graph, model.n_observations, model.n_actions)
    reward = np.asarray(model.reward)
    alive, total = np.zeros(n), np.zeros(n)
    obs, info = env.reset(seed=seed)
    for i in range(n):
        if i:
            obs, info = env.reset()
        agent.reset()
        dead = False
        for _ in range(horizon):
            a = agent.act(obs)
            total[i] += reward[info["state"], a]
            obs, _, dead, _, info = env.step(a)
            if dead:
                break
        alive[i] = not dead
    return alive, total


@pytest.mark.parametrize("name, horizon", [("tiger.95", 5), ("4x3.95", 4)])
def test_the_env_running_the_graph_from_observations_agrees_with_the_exact_values(name, horizon):
    model = _file(name)
    n = 4000
    for objective, seed in (("log_survival", 1), ("expected_log_reward", 2)):
        graph = alpha_policy_graph(PLANNERS[objective](model, horizon))
        exact = evaluate_plan(model, graph)
        alive, _ = _episodes(model, graph, horizon, n, seed)
        p = np.exp(exact.log_survival)
        assert abs(alive.mean() - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-12
        _, total = _episodes(model, graph, horizon, n, seed + 10, death=False)
        assert abs(total.mean() - exact.expected_log_reward) <= 5 * total.std() / np.sqrt(n) + 1e-12


# -- bad input -----------------------------------------------------------------------------------


def _tiny_plan() -> tuple:
    model = tiger_pomdp()
    return model, alpha_policy_graph(alpha_value_iteration(model, 3))


def test_a_plan_that_does_not_fit_the_model_is_refused_naming_the_entry():
    model, plan = _tiny_plan()
    bad = plan._replace(actions=(plan.actions[0], np.array([0, 7] + [0] * (len(plan.actions[1]) - 2)),
                                 plan.actions[2]))
    with pytest.raises(PolicyError, match=r"`plan.actions\[1\]\[1\]` is 7"):
        evaluate_plan(model, bad)
    succ = plan.successors[0].copy()
    succ[0, 0] = 99
    with pytest.raises(PolicyError, match=r"`plan.successors\[0\]\[0, 0\]` is 99"):
        check_plan(plan._replace(successors=(succ, plan.successors[1])), model.n_observations,
                   model.n_actions)
    with pytest.raises(PolicyError, match="successor layers"):
        check_plan(plan._replace(successors=plan.successors[:1]), model.n_observations, model.n_actions)
    with pytest.raises(PolicyError, match="expected a LayeredPlan"):
        evaluate_plan(model, tuple(plan))
    with pytest.raises(PolicyError, match=r"`plan.root_observation\[0\]` is 5"):
        check_plan(plan._replace(root_observation=plan.root_observation + 5), model.n_observations,
                   model.n_actions)


def test_the_agent_refuses_an_impossible_observation_and_steps_past_the_horizon():
    model, plan = _tiny_plan()
    agent = GraphAgent(plan, model.n_observations, model.n_actions)
    for _ in range(plan.horizon):
        agent.act(int(plan.root_observation[0]) if agent.t == 0 else 0)
    with pytest.raises(PolicyError, match="horizon is 3"):
        agent.act(0)
    single = LayeredPlan(np.array([0]), np.array([0]), (np.array([0]),), ())
    agent = GraphAgent(single, model.n_observations, model.n_actions)
    with pytest.raises(PolicyError, match="`observation` is 1 at depth 0"):
        agent.act(1)


def test_a_controller_too_large_to_build_is_refused(monkeypatch):
    import survival_em.pomdp.policy_graph as pg

    model, plan = _tiny_plan()
    monkeypatch.setattr(pg, "MAX_CONTROLLER_ENTRIES", 10)
    with pytest.raises(PolicyError, match="MAX_CONTROLLER_ENTRIES"):
        plan_controller(model, plan)


def test_pomdp_optimum_checks_its_arguments():
    model = tiger_pomdp()
    with pytest.raises(ValueError, match="`objective` is 'reward'"):
        pomdp_optimum(model, 3, "reward")
    with pytest.raises(ValueError, match="`method` is 'fast'"):
        pomdp_optimum(model, 3, method="fast")


def test_the_alpha_planners_stop_at_their_time_limit():
    from survival_em.pomdp.alpha import AlphaTimeLimit

    model = _file("4x3.95")
    with pytest.raises(AlphaTimeLimit, match="`time_limit`"):
        alpha_value_iteration(model, 10, tree_depth=1, time_limit=1e-9)
    with pytest.raises(ValueError, match="`time_limit` is 0"):
        alpha_survival_dp(model, 3, time_limit=0)
    fallback = pomdp_optimum(model, 10, "expected_log_reward", time_limit=1e-9, tree_nodes=1,
                             n_beliefs=8)
    assert fallback.method == "bounds" and fallback.lower <= fallback.upper


def _per_node_evaluation(model, plan):
    """evaluate_plan's forward pass written node by node and observation by observation (the
    recursion of its docstring, no grouping by action): T·J_T and log P(Ā_T)."""
    obs = np.eye(model.n_states) if model.observations is None else model.observations.toarray()
    r = np.asarray(model.reward)
    mu = np.zeros((len(plan.actions[0]), model.n_states))
    for o, k in zip(plan.root_observation, plan.root_node, strict=True):
        mu[k] += model.initial * obs[:, o]
    mu_t, log_scale, reward = mu.copy(), 0.0, 0.0
    dense = [model.transitions(a).toarray() for a in range(model.n_actions)]
    for t, act in enumerate(plan.actions):
        for k, a in enumerate(act):
            for s in np.flatnonzero(mu[k] > 0):
                reward += mu[k, s] * r[s, a]
        survived = mu_t * np.exp(r[:, act].T)
        if t + 1 == len(plan.actions):
            return reward, np.log(survived.sum()) + log_scale
        nxt = np.zeros((len(plan.actions[t + 1]), model.n_states))
        nxt_t = np.zeros_like(nxt)
        for k, a in enumerate(act):
            for o in range(obs.shape[1]):
                child = plan.successors[t][k, o]
                if child >= 0:
                    nxt[child] += (mu[k] @ dense[a]) * obs[:, o]
                    nxt_t[child] += (survived[k] @ dense[a]) * obs[:, o]
        log_scale += np.log(nxt_t.sum())
        mu, mu_t = nxt, nxt_t / nxt_t.sum()


@pytest.mark.parametrize("seed", range(6))
def test_evaluate_plan_is_the_per_node_forward_pass(seed):
    """Random plans (several actions per depth, nodes shared by many parents, some unreached)
    on random POMDPs: the grouped pass of evaluate_plan against the node-by-node one."""
    rng = np.random.default_rng(seed)
    model = random_model(seed, 5, 3, 3, survival_per_action=True, sparse=seed % 2 == 1)
    widths = rng.integers(1, 6, size=6)
    actions = tuple(rng.integers(0, model.n_actions, size=w) for w in widths)
    successors = tuple(rng.integers(0, widths[t + 1], size=(widths[t], model.n_observations))
                       for t in range(len(widths) - 1))
    roots = np.arange(model.n_observations)
    plan = LayeredPlan(roots, rng.integers(0, widths[0], size=roots.size), actions, successors)
    got = evaluate_plan(model, plan)
    want = _per_node_evaluation(model, plan)
    assert_allclose([got.expected_log_reward, got.log_survival], want, rtol=1e-13, atol=0)
