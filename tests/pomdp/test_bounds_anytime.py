"""The anytime search of pomdp_bounds (time_budget / gap / max_trials; pomdp/_search.py, Q9 §8).

The bounds must bracket the exact optimum (alpha vectors, or the belief enumeration with sure
death) to 1e-10, the lower bound must be the exact value of the returned plan, more trials must
never loosen either bound, and the budgets must stop the search.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from test_alpha import _sure_death_model  # the sure-death POMDPs the exact planners are tested on
from test_bounds_search_kernels import made_up_clock

from survival_em.core.model import SurvivalModel
from survival_em.formats import load
from survival_em.pomdp import _search
from survival_em.pomdp.alpha import alpha_survival_dp, alpha_value_iteration
from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
from survival_em.pomdp.bounds import evaluate_plan, pomdp_bounds
from survival_em.worlds.pomdps import tiger_pomdp
from survival_em.worlds.random_models import random_model

DATA = Path(__file__).resolve().parents[1] / "data"
OBJECTIVES = ("expected_log_reward", "log_survival")
PLANNERS = {"expected_log_reward": alpha_value_iteration, "log_survival": alpha_survival_dp}
SLACK = 1e-10


def _model(name: str) -> SurvivalModel:
    if name == "tiger world":
        return tiger_pomdp()
    if name.startswith("random"):
        seed = int(name.split()[1])
        return random_model(seed, 4, 2, 3, survival_per_action=seed % 2 == 0)
    return load(DATA / f"{name}.POMDP", **({"renormalize": True} if name == "1d.noisy" else {}))


def _check(model, res, exact: float) -> None:
    """lower ≤ exact ≤ upper ≤ the fast informed bound, lower = the plan's exact value."""
    slack = SLACK * max(1.0, abs(exact)) if np.isfinite(exact) else 0.0
    assert res.lower <= exact + slack or res.lower == exact, (res.lower, exact)
    assert exact <= res.upper + slack or res.upper == exact, (exact, res.upper)
    assert res.upper <= res.informed_upper or res.upper == res.informed_upper
    value = getattr(evaluate_plan(model, res.policy), res.objective)
    if np.isfinite(value):
        assert_allclose(value, res.lower, rtol=1e-12, atol=1e-12)
        assert_allclose(res.backup_value, res.lower, rtol=1e-10, atol=1e-12)
    else:
        assert res.lower == value == res.backup_value


@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("name, horizons", [
    ("tiger.95", (2, 7)), ("1d.noisy", (5,)), ("4x3.95", (4,)), ("random 1", (3, 6)),
    pytest.param("4x3.95", (7,), marks=pytest.mark.slow),
    pytest.param("tiger world", (6,), marks=pytest.mark.slow),
    pytest.param("random 2", (6,), marks=pytest.mark.slow)])
def test_the_search_brackets_the_exact_optimum(name, horizons, objective):
    model = _model(name)
    for horizon in horizons:
        exact = PLANNERS[objective](model, horizon).value
        res = pomdp_bounds(model, horizon, objective, n_beliefs=4, max_trials=25, progress=False)
        _check(model, res, exact)
        assert res.trials <= 25


@pytest.mark.parametrize("seed", range(6))
def test_the_search_brackets_the_optimum_with_sure_death(seed):
    model = _sure_death_model(seed)
    for horizon in (2, 4):
        exact = {"expected_log_reward": belief_value_iteration(model, horizon).value,
                 "log_survival": belief_survival_dp(model, horizon, method="auto").log_survival}
        for objective in OBJECTIVES:
            res = pomdp_bounds(model, horizon, objective, n_beliefs=2, max_trials=20, progress=False)
            _check(model, res, exact[objective])


@pytest.mark.parametrize("objective", OBJECTIVES)
@pytest.mark.parametrize("name, horizon", [("tiger.95", 5), ("4x3.95", 6), ("random 3", 6)])
def test_the_search_closes_the_gap_where_the_problem_is_small(name, horizon, objective):
    model = _model(name)
    exact = PLANNERS[objective](model, horizon).value
    res = pomdp_bounds(model, horizon, objective, n_beliefs=1, gap=1e-9, max_trials=3000, progress=False)
    _check(model, res, exact)
    assert res.trials < 3000 and res.upper - res.lower <= 1e-9 + 1e-12 * abs(exact)
    assert_allclose(res.lower, exact, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("objective", OBJECTIVES)
def test_more_trials_never_loosen_the_bounds(objective):
    model = _model("4x3.95")
    exact = PLANNERS[objective](model, 8).value
    runs = [pomdp_bounds(model, 8, objective, n_beliefs=2, max_trials=k, progress=False)
            for k in (0, 3, 10, 20)]
    for res in runs:
        _check(model, res, exact)
    for a, b in zip(runs, runs[1:], strict=False):
        assert b.lower >= a.lower - 1e-12 * abs(a.lower) and b.upper <= a.upper
    assert runs[-1].upper - runs[-1].lower < runs[0].upper - runs[0].lower


def test_a_gap_and_a_time_budget_stop_the_search(monkeypatch):
    model = _model("4x3.95")
    wide = pomdp_bounds(model, 8, "log_survival", n_beliefs=2, gap=100.0, progress=False)
    assert wide.trials == 0
    start = pomdp_bounds(model, 8, "log_survival", n_beliefs=2, max_trials=0, progress=False)
    half = (start.upper - start.lower) / 2
    res = pomdp_bounds(model, 8, "log_survival", n_beliefs=2, gap=half, max_trials=5000, progress=False)
    assert 0 < res.trials < 5000 and res.upper - res.backup_value <= half
    clock = made_up_clock(monkeypatch)  # 1 ms each look: 50 looks in 0.05 s, a few of them set-up
    res = pomdp_bounds(model, 40, "expected_log_reward", n_beliefs=2, time_budget=0.05, progress=False)
    assert 0 < res.trials < 50 and clock.now < 0.06  # fewer: the estimated evaluation is kept aside
    assert np.isfinite(res.lower) and res.lower <= res.upper


@pytest.mark.parametrize("mixed", [False, True])
def test_survival_far_below_the_float_range_stays_exact(mixed):
    """log P(Ā_6) ≈ −1400 (every p ~ 1e-100), or p from 1e-150 to 1 across the states: plain
    survival vectors would underflow."""
    rng = np.random.default_rng(3)
    base = random_model(3, 4, 2, 3)
    survival = rng.uniform(0.5, 1.0, size=(4, 2)) * (np.array([[1e-150], [1.0], [1e-40], [0.3]]) if mixed
                                                      else 1e-100)
    model = SurvivalModel(base.dense_transitions(), survival, base.initial, base.observations.toarray())
    exact = alpha_survival_dp(model, 6, tree_depth=1).value
    assert exact < (-10 if mixed else -1300)
    res = pomdp_bounds(model, 6, "log_survival", n_beliefs=2, max_trials=50, progress=False)
    _check(model, res, exact)
    assert res.upper - res.lower < 1e-3 * abs(exact)


def test_one_step_and_progress_give_the_same_bounds():
    model = _model("tiger.95")
    one = pomdp_bounds(model, 1, "log_survival", max_trials=5, progress=False)
    assert one.trials == 0 and one.lower == one.upper
    a = pomdp_bounds(model, 6, "expected_log_reward", n_beliefs=2, max_trials=8, progress=False)
    b = pomdp_bounds(model, 6, "expected_log_reward", n_beliefs=2, max_trials=8, progress=True)
    assert (a.lower, a.upper, a.trials) == (b.lower, b.upper, b.trials)


def test_a_wrong_bound_is_caught(monkeypatch):
    """The checks above fail on an upper point set too low, and on a plan not the vectors'."""
    model = _model("4x3.95")
    exact = alpha_survival_dp(model, 6).value
    add = _search.Search._add_point
    monkeypatch.setattr(_search.Search, "_add_point", lambda self, t, b, v: add(self, t, b, v - 0.5))
    res = pomdp_bounds(model, 6, "log_survival", n_beliefs=2, max_trials=5, progress=False)
    with pytest.raises(AssertionError):
        _check(model, res, exact)
    monkeypatch.setattr(_search.Search, "_add_point", add)
    plan = _search.Search.plan

    def wrong(self):
        node, actions, succ = plan(self)
        return node, tuple((a + 1) % 4 for a in actions), succ

    monkeypatch.setattr(_search.Search, "plan", wrong)
    res = pomdp_bounds(model, 6, "log_survival", n_beliefs=2, max_trials=5, progress=False)
    with pytest.raises(AssertionError):
        _check(model, res, exact)


@pytest.mark.parametrize("kw, match", [
    ({"time_budget": 0}, "`time_budget` is 0"), ({"time_budget": -1.0}, "`time_budget` is -1.0"),
    ({"time_budget": float("nan")}, "`time_budget` is nan"), ({"time_budget": True}, "`time_budget` is True"),
    ({"time_budget": "1"}, "`time_budget` is '1'"), ({"gap": -0.1}, "`gap` is -0.1"),
    ({"gap": float("inf")}, "`gap` is inf"), ({"max_trials": -1}, "`max_trials` is -1"),
    ({"max_trials": 2.0}, "`max_trials` is 2.0"), ({"max_trials": True}, "`max_trials` is True")])
def test_the_search_arguments_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        pomdp_bounds(_model("tiger.95"), 3, **kw)
