"""The ordering of policy classes (survival_em.pomdp.ordering): tiger, aliased rooms, random POMDPs."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em.core.errors import ModelError
from survival_em.pomdp.fsc import Controller, fsc_evaluate, product_chain
from survival_em.pomdp.memoryless import (
    aliased_memoryless_optimum,
    aliased_pomdp,
    best_deterministic_memoryless,
)
from survival_em.pomdp.ordering import CLASSES, policy_class_ordering
from survival_em.worlds.pomdps import TIGER, tiger_pomdp
from survival_em.worlds.random_models import random_model

TOL = dict(atol=1e-12, rtol=1e-12)


@pytest.fixture(scope="module")
def tiger_order():
    return policy_class_ordering(tiger_pomdp(), 8, seeds=(0,), em_iterations=15)


def _values(order, objective):
    return np.array([getattr(lv, objective) for lv in order.levels])


@pytest.mark.slow
def test_tiger_levels_have_their_closed_forms_where_there_is_one(tiger_order):
    q, listen, tiger = TIGER["accuracy"], TIGER["listen"], TIGER["tiger"]
    det = tiger_order.level("deterministic memoryless")
    # T·J_T: LISTEN whatever the hint, log 0.9 a step (opening on a hint costs
    # (1 − q) log 0.4 = −0.137 > −0.105 a step in expectation)
    assert_allclose(det.expected_log_reward, 8 * math.log(listen), **TOL)
    # log P: open the door the hint names, survive a step with q + (1 − q)·0.4 = 0.91
    assert_allclose(det.log_survival, 8 * math.log(q + (1 - q) * tiger), **TOL)
    # fully observed: always open the food door
    mdp = tiger_order.level("fully observed")
    assert (mdp.expected_log_reward, mdp.log_survival) == (0.0, 0.0)
    assert det.exact == (True, True)
    assert tiger_order.level(f"deterministic controller (N = {tiger_order.n_nodes})").exact == (True, True)


@pytest.mark.parametrize("objective", ["expected_log_reward", "log_survival"])
def test_tiger_memory_matters_for_both_objectives(tiger_order, objective):
    v = dict(zip([lv.policy_class.split(" (")[0] for lv in tiger_order.levels],
                 _values(tiger_order, objective), strict=True))
    # the exact levels are strictly ordered: two hints beat one, the whole history beats two
    assert v["deterministic memoryless"] < v["deterministic controller"] - 0.05
    assert v["deterministic controller"] < v["history-dependent"] - 0.05
    assert v["history-dependent"] < v["fully observed"] - 0.5
    assert tiger_order.residual <= 1e-10
    assert min(tiger_order.memory_gain) > 0.05


def test_levels_are_in_class_order_and_the_checked_inequalities_hold(tiger_order):
    assert [lv.policy_class.split(" (")[0] for lv in tiger_order.levels] == list(CLASSES)
    # The inclusions that are checks (the "best of" levels memoryless and controller are
    # ordered by their construction, so asserting that would test nothing): every level
    # ≤ history-dependent ≤ fully observed, and the two enumerations det. memoryless ≤ det. controller.
    for objective in ("expected_log_reward", "log_survival"):
        v = _values(tiger_order, objective)
        assert np.all(v[:4] <= v[4] + 1e-12) and v[4] <= v[5] + 1e-12
        assert v[0] <= v[2] + 1e-12
    # every raw EM value is the value of a policy of a class below the belief optimum
    belief = tiger_order.level("history-dependent")
    for j, s in tiger_order.em_values.values():
        assert j <= belief.expected_log_reward + 1e-10 and s <= belief.log_survival + 1e-10
    assert "T·J_T" in tiger_order.table() and "history-dependent" in tiger_order.table()


def test_the_product_chain_enumeration_is_every_deterministic_controller():
    """(A·N)^(O·N) literal controllers through fsc_evaluate = best_deterministic_memoryless on the chain."""
    model, horizon, n = tiger_pomdp(), 6, 2
    o, a = model.n_observations, model.n_actions
    best_j = best_s = -np.inf
    for choice in itertools.product(range(a * n), repeat=o * n):
        table = np.zeros((n, o, a, n))
        for k, j in enumerate(choice):
            node, obs = divmod(k, o)
            table[node, obs, j // n, j % n] = 1.0
        ev = fsc_evaluate(model, Controller(table, np.eye(n)[0]), horizon)
        best_j, best_s = max(best_j, ev.expected_log_reward), max(best_s, ev.log_survival)
    chain = best_deterministic_memoryless(product_chain(model, n), horizon)
    assert chain.n_policies == (a * n) ** (o * n) == 1296
    assert_allclose([chain.expected_log_reward, chain.log_survival], [best_j, best_s], **TOL)


@pytest.mark.slow
def test_aliased_rooms_memoryless_level_is_the_stochastic_optimum_and_two_nodes_reach_the_belief():
    horizon = 10
    order = policy_class_ordering(aliased_pomdp(), horizon, seeds=(0,), em_iterations=30)
    opt = aliased_memoryless_optimum(horizon)
    mem = order.level("memoryless")
    det = order.level("deterministic memoryless")
    assert_allclose([mem.expected_log_reward, mem.log_survival],
                    [opt.expected_log_reward, opt.log_survival], atol=1e-7)
    assert mem.expected_log_reward > det.expected_log_reward + 0.3  # stochastic beats deterministic
    # the "clock" controller (WEST at node 0, then EAST) is history-optimal here
    belief = order.level("history-dependent")
    dctl = order.level("deterministic controller (N = 2)")
    assert_allclose([dctl.expected_log_reward, dctl.log_survival],
                    [belief.expected_log_reward, belief.log_survival], **TOL)
    assert order.residual <= 1e-10


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_pomdps_respect_the_ordering(seed):
    order = policy_class_ordering(random_model(seed, 3, 2, 2), 5, seeds=(seed,), em_iterations=8)
    assert order.residual <= 1e-10


@pytest.mark.slow
def test_observations_that_identify_the_state_close_the_belief_gap():
    model = random_model(4, 3, 2)  # o = s
    order = policy_class_ordering(model, 4, seeds=(0,), em_iterations=5)
    belief, mdp = order.level("history-dependent"), order.level("fully observed")
    assert_allclose([belief.expected_log_reward, belief.log_survival],
                    [mdp.expected_log_reward, mdp.log_survival], **TOL)
    assert order.residual <= 1e-10


@pytest.mark.parametrize("bad", [dict(accuracy=0.0), dict(listen=1.5), dict(tiger=True)])
def test_tiger_rejects_parameters_outside_0_1(bad):
    name = next(iter(bad))
    with pytest.raises(ModelError, match=f"`{name}`"):
        tiger_pomdp(**bad)
