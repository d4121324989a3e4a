"""Every POMDP row of verify (Q1–Q8, ``survival_em.verify.pomdp_checks``) can fail: each test
corrupts one input of a row through a test double — a gradient, an EM history, an optimum,
the grid's belief check — and asserts that the row fails (tests/verify/test_rows_can_fail.py
does the same for the MDP rows).

The perturbations are 1e-6 or 1e-8, above the rows' tolerances (1e-8 for Q1, 1e-10 for the
others), so a loosened tolerance is caught too. The ordering rows run the whole ordering (a
few seconds each): ``slow``.
"""

from __future__ import annotations

import pytest

import survival_em.algorithm1 as algorithm1_mod
import survival_em.pomdp.belief_planning as belief_mod
import survival_em.pomdp.gradient as gradient_mod
import survival_em.pomdp.ordering as ordering_mod
import survival_em.worlds.pomdps as pomdps_mod
from survival_em.verify import pomdp_checks as pc


def _row(rows, rid):
    (row,) = [r for r in rows if r.id == rid]
    return row


def test_the_rows_pass_unbroken():
    assert pc._gradient_check().passed
    assert all(r.passed for r in pc._em_rows("memoryless", 6, 80))
    assert pc._belief_planner_row(6).passed


def test_q1_fails_on_a_wrong_gradient(monkeypatch):
    real = gradient_mod.neg_free_energy_and_grad

    def broken(*args, **kwargs):
        res = real(*args, **kwargs)
        return res._replace(grad=res.grad + 1e-6) if res.grad is not None else res

    monkeypatch.setattr(gradient_mod, "neg_free_energy_and_grad", broken)
    assert not pc._gradient_check().passed


def _history_broken(monkeypatch, edit):
    real = algorithm1_mod.run_em

    def broken(*args, **kwargs):
        res = real(*args, **kwargs)
        return res._replace(history=edit(list(res.history)))

    monkeypatch.setattr(algorithm1_mod, "run_em", broken)
    return {r.id: r for r in pc._em_rows("memoryless", 6, 80)}


def test_q2_fails_when_the_bound_is_not_the_expected_reward(monkeypatch):
    def edit(h):
        h[3] = h[3]._replace(neg_free_energy=h[3].neg_free_energy + 1e-8)
        return h

    rows = _history_broken(monkeypatch, edit)
    assert not rows["Q2"].passed


def test_q3_fails_when_the_bound_drops(monkeypatch):
    def edit(h):  # −F and T·J_T lowered together at one iteration: C4 holds, C5 does not
        k = len(h) // 2
        h[k] = h[k]._replace(neg_free_energy=h[k - 1].neg_free_energy - 1e-8,
                             expected_log_reward=h[k - 1].neg_free_energy - 1e-8)
        return h

    rows = _history_broken(monkeypatch, edit)
    assert rows["Q2"].passed and not rows["Q3"].passed


def test_q4_fails_when_em_ends_off_the_optimum(monkeypatch):
    def edit(h):
        h[-1] = h[-1]._replace(neg_free_energy=h[-1].neg_free_energy - 1e-8,
                               expected_log_reward=h[-1].expected_log_reward - 1e-8)
        return h

    rows = _history_broken(monkeypatch, edit)
    assert rows["Q2"].passed and not rows["Q4"].passed


def test_q7_fails_when_the_belief_optimum_differs_from_the_mdp(monkeypatch):
    real = belief_mod.belief_value_iteration
    monkeypatch.setattr(belief_mod, "belief_value_iteration",
                        lambda *a, **k: real(*a, **k)._replace(value=real(*a, **k).value + 1e-8))
    assert not pc._belief_planner_row(6).passed


@pytest.mark.slow
def test_q5_fails_when_the_mdp_optimum_is_below_a_level(monkeypatch):
    # the MDP optimum lowered by 1: below the belief optimum and the levels found
    real = ordering_mod.value_iteration
    monkeypatch.setattr(ordering_mod, "value_iteration",
                        lambda *a, **k: real(*a, **k)._replace(value=real(*a, **k).value - 1.0))
    rows = pc._ordering_rows(6)
    assert not _row(rows, "Q5").passed


@pytest.mark.slow
def test_q8_and_q6_fail_on_a_lost_gap_and_a_wrong_grid_check(monkeypatch):
    # the belief optimum of T·J_T set to the MDP's: the tiger's gap belief < MDP is 0 (Q8);
    # the grid's belief check 1e-8 off (Q6). Q5's inequalities still hold (belief = MDP).
    real_vi, real_grid = ordering_mod.belief_value_iteration, pomdps_mod.grid_beliefs_are_point_masses
    monkeypatch.setattr(ordering_mod, "belief_value_iteration", lambda model, horizon, *a, **k: real_vi(
        model, horizon, *a, **k)._replace(
            value=ordering_mod.value_iteration(model.fully_observed(), horizon).value))
    monkeypatch.setattr(pomdps_mod, "grid_beliefs_are_point_masses", lambda *a, **k: real_grid(
        *a, **k)._replace(value_residual=1e-8))
    rows = pc._ordering_rows(6)
    assert _row(rows, "Q5").passed
    assert not _row(rows, "Q8").passed
    assert not _row(rows, "Q6").passed
