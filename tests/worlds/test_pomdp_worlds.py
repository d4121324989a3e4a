"""The paper grid as a POMDP (point-mass beliefs) and the noisy grid (memory matters)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em.core.errors import ModelError
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
from survival_em.pomdp.belief_space import belief_space
from survival_em.pomdp.memoryless import (
    aliased_memoryless_optimum,
    aliased_pomdp,
    best_deterministic_memoryless,
)
from survival_em.pomdp.ordering import policy_class_ordering
from survival_em.worlds.grid import GridLayout, paper_grid
from survival_em.worlds.pomdps import (
    NOISY_GRID,
    grid_beliefs_are_point_masses,
    noisy_grid_pomdp,
    small_paper_grid,
)


@pytest.mark.parametrize("horizon", [1, 3, 6])
def test_small_paper_grid_beliefs_are_point_masses_and_optima_equal_the_mdp(horizon):
    check = grid_beliefs_are_point_masses(small_paper_grid(), horizon)
    assert check.point_masses and check.max_support == 1
    assert check.n_nodes[0] == check.n_nodes[1]
    assert_allclose(check.belief_value, check.mdp_value, atol=1e-12, rtol=1e-12)
    assert_allclose(check.belief_log_survival, check.mdp_log_survival, atol=1e-12, rtol=1e-12)


@pytest.mark.slow
def test_full_paper_grid_beliefs_are_point_masses_at_horizon_4():
    check = grid_beliefs_are_point_masses(paper_grid(), 4)
    assert check.point_masses
    assert check.n_nodes == (9072, 9072)  # 648 starts, then the reachable (x, a, b, E, c)
    assert_allclose(check.belief_value, check.mdp_value, atol=1e-12, rtol=1e-12)
    assert_allclose(check.belief_log_survival, check.mdp_log_survival, atol=1e-12, rtol=1e-12)


def test_a_grid_whose_classes_hide_the_start_has_spread_beliefs():
    """The point masses come from E starting known: start E uniform over a class and they spread."""
    grid = small_paper_grid()
    init = np.zeros(grid.n_states)
    st = grid.state_labels
    start = (st["c"] == 1) & np.isin(st["E"], [4, 5])  # one class (bins of width 10/3: 4, 5, 6)
    init[start] = 1.0 / start.sum()
    from survival_em.core.model import SurvivalModel

    model = SurvivalModel(grid.transition_matrix, grid.survival, init, grid.observations)
    check = grid_beliefs_are_point_masses(model, 3)
    assert not check.point_masses and check.max_support == 2
    assert check.belief_value <= check.mdp_value + 1e-12
    assert check.belief_log_survival <= check.mdp_log_survival + 1e-12


# -- the noisy grid -------------------------------------------------------------------


def test_noisy_grid_observation_matrix_swaps_a_and_b_with_probability_q():
    q = 0.25
    model = noisy_grid_pomdp(q)
    base = paper_grid(**NOISY_GRID)
    assert (model.n_states, model.n_observations) == (1008, 288)
    layout = GridLayout.of(base)
    obs = model.observations
    st = model.state_labels
    assert np.all(np.diff(obs.indptr) == 2)  # a != b always: two distinct reports
    assert_allclose(obs.sum(axis=1), 1.0, atol=1e-15)
    for s in range(0, model.n_states, 37):
        cols, vals = obs.indices[obs.indptr[s]:obs.indptr[s + 1]], obs.data[obs.indptr[s]:obs.indptr[s + 1]]
        rep = layout.decode_observation(cols)
        true = vals == 0.75
        assert rep["a"][true][0] == st["a"][s] and rep["b"][true][0] == st["b"][s]
        assert rep["a"][~true][0] == st["b"][s] and rep["b"][~true][0] == st["a"][s]
        assert_allclose(vals[~true], q)
        assert np.all(rep["x"] == st["x"][s]) and np.all(rep["c"] == st["c"][s])
    # the dynamics, survival and start are the grid's own
    assert (model.transition_matrix != base.transition_matrix).nnz == 0
    assert np.array_equal(model.survival, base.survival)
    # q = 0 is the paper grid
    assert (noisy_grid_pomdp(0.0).observations != base.observations).nnz == 0
    with pytest.raises(ModelError, match="swap_probability"):
        noisy_grid_pomdp(1.5)


@pytest.mark.slow
def test_noisy_grid_ordering_is_strict_for_both_objectives():
    horizon = 6
    # Two sweeps of the deterministic local search: a lower bound either way (the claims below
    # are about the order of the levels, not how far the search climbs).
    order = policy_class_ordering(noisy_grid_pomdp(0.25), horizon, seeds=(0,), em_iterations=5,
                                  max_sweeps=2, progress=False)
    det, mem, ctl, belief, mdp = (order.level(c) for c in (
        "deterministic memoryless", "memoryless", "controller", "history-dependent", "fully observed"))
    assert det.exact == (False, False)  # 5^288 policies: a local optimum, a lower bound
    assert order.residual <= 1e-10
    for i in (1, 2):  # T·J_T, log P: every found level below the belief optimum, with room to spare
        assert ctl[i] < belief[i] - 0.2 and mem[i] <= ctl[i] and det[i] <= mem[i]
    assert belief.expected_log_reward < mdp.expected_log_reward - 0.5
    assert belief.log_survival < mdp.log_survival - 0.1
    assert_allclose([belief.expected_log_reward, mdp.expected_log_reward,
                     belief.log_survival, mdp.log_survival],
                    [-1.3895512702918618, -0.625, -0.8510374597701742, -0.6010231660983096],
                    rtol=1e-10)


def test_noise_free_grid_has_no_gap_between_belief_and_mdp():
    model = noisy_grid_pomdp(0.0)
    for horizon in (2, 5):
        assert_allclose(belief_value_iteration(model, horizon).value,
                        value_iteration(model.fully_observed(), horizon).value, atol=1e-12)
        assert_allclose(belief_survival_dp(model, horizon).log_survival,
                        survival_dp(model.fully_observed(), horizon).log_survival, atol=1e-12)


def test_more_noise_never_helps_the_belief_optimum():
    values = [belief_value_iteration(noisy_grid_pomdp(q), 4).value for q in (0.0, 0.1, 0.25, 0.5)]
    assert np.all(np.diff(values) <= 1e-12)


def test_gradient_levels_fit_the_ordering_in_the_aliased_rooms():
    """The other policy classes (survival_em.pomdp.gradient / fsc) between the exact levels."""
    gradient = pytest.importorskip("survival_em.pomdp.gradient_em")
    model, horizon = aliased_pomdp(), 10
    opt = aliased_memoryless_optimum(horizon)
    belief_j = belief_value_iteration(model, horizon, space=belief_space(model, horizon)).value
    det = best_deterministic_memoryless(model, horizon)
    mem = gradient.gradient_em(model, horizon, 30).history[-1].expected_log_reward
    assert det.expected_log_reward < mem <= opt.expected_log_reward + 1e-10
    assert_allclose(mem, opt.expected_log_reward, atol=1e-6)  # L-BFGS finds the stochastic optimum
    fsc = gradient.gradient_em(model, horizon, 10, policy_class="fsc:2").history[-1].expected_log_reward
    assert fsc <= belief_j + 1e-10
