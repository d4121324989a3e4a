"""Every verify row can fail: each test feeds a row one broken input — a perturbed value (1e-8,
a hundred times the rows' 1e-10 tolerance, so a loosened tolerance is caught too), a wrong
policy, or a recursion corrupted through a test double — and asserts that the row fails.

A row that compared a value with itself would pass every one of these. Rows that are
identities (``verify.rows.ROWS`` kind ``"identity"``) are asserted to say so; findings never
fail (C9, C11) and are asserted to be findings. The POMDP rows Q1–Q8 (``pomdp_checks``) are
in tests/verify/test_pomdp_rows_can_fail.py.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

import survival_em.mdp.inference as inference_mod
import survival_em.verify.checks as checks_mod
import survival_em.verify.claims as claims_mod
import survival_em.verify.independent as independent_mod
from survival_em.verify.checks import model_checks, random_model_checks, run_model
from survival_em.verify.claims import main_run, tiny_runs
from survival_em.verify.cli import grid_checks
from survival_em.verify.rows import ROWS, label
from survival_em.worlds.random_models import random_model

EPS = 1e-8


@pytest.fixture(scope="module")
def runs():
    model = random_model(3, 6, 3)
    base = run_model(model, 8)
    return base, main_run(base, 3, progress=False), tiny_runs(range(3))


def _row(rows, rid):
    (row,) = [r for r in rows if r.id == rid]
    return row


def _shifted(fn, field, by):
    def wrapper(*args, **kwargs):
        res = fn(*args, **kwargs)
        return res._replace(**{field: getattr(res, field) + by})
    return wrapper


# -- the model checks P1–P5 ---------------------------------------------------------------
@pytest.mark.parametrize("rid, broken", [
    ("P1", lambda b: b._replace(vi=b.vi._replace(value=b.vi.value + EPS))),
    ("P2", lambda b: b._replace(dp=b.dp._replace(log_survival=b.dp.log_survival + EPS))),
    ("P3", lambda b: b._replace(vi_eval=b.vi_eval._replace(log_survival=b.dp.log_survival + 1e-6))),
    ("P4", lambda b: b._replace(uniform=b.uniform._replace(log_survival=b.uniform.log_survival + EPS))),
    # the backward pass run_model shares with P5 and C1 is P4's other side
    ("P4", lambda b: b._replace(uniform_log_beta=b.uniform_log_beta + EPS)),
    ("P5", lambda b: b._replace(uniform=b.uniform._replace(
        expected_log_reward=b.uniform.expected_log_reward + EPS))),
])
def test_model_rows_fail_on_a_perturbed_value(runs, rid, broken):
    base = runs[0]
    assert _row(model_checks(base), rid).passed
    assert not _row(model_checks(broken(base)), rid).passed


# -- the brute-force rows R1–R7 -----------------------------------------------------------
@pytest.mark.parametrize("rids, target, name, field, by", [
    (("R1", "R4", "R6"), checks_mod, "evaluate", "log_survival", EPS),
    (("R3", "R4"), checks_mod, "free_energy", "kl_posterior", EPS),
    (("R3",), checks_mod, "free_energy", "neg_free_energy", EPS),
    (("R5",), checks_mod, "free_energy", "neg_free_energy", 10.0),  # −F above log P
    (("R7",), checks_mod, "value_iteration", "value", EPS),
])
def test_random_model_rows_fail_on_a_corrupted_recursion(monkeypatch, rids, target, name, field, by):
    good = random_model_checks(range(2))
    assert all(_row(good, r).passed for r in rids)
    monkeypatch.setattr(target, name, _shifted(getattr(target, name), field, by))
    bad = random_model_checks(range(2))
    for rid in rids:
        assert not _row(bad, rid).passed, rid


def test_r2_fails_on_corrupted_marginals(monkeypatch):
    real = inference_mod.state_marginals
    monkeypatch.setattr(inference_mod, "state_marginals", lambda *a: real(*a) + EPS)
    assert not _row(random_model_checks(range(2)), "R2").passed


# -- the ledger C1–C12, D1, G1 ------------------------------------------------------------
def test_c1_c2_fail_on_a_corrupted_free_energy(runs, monkeypatch):
    base, main, tiny = runs
    assert all(r.passed for r in claims_mod.check_c1_c2(main, tiny))
    monkeypatch.setattr(claims_mod, "free_energy", _shifted(claims_mod.free_energy, "kl_posterior", EPS))
    assert not _row(claims_mod.check_c1_c2(main, tiny), "C1").passed
    monkeypatch.setattr(claims_mod, "free_energy",
                        _shifted(inference_mod.free_energy, "neg_free_energy", 1.0))
    assert not _row(claims_mod.check_c1_c2(main, tiny), "C2").passed


def test_c3_fails_when_the_bound_is_corrupted_off_the_diagonal(runs, monkeypatch):
    # C3 holds for any Q (argmax_π −F(Q, P_π) ∋ π_Q), so the broken input is the bound
    # itself: a free_energy whose value off the diagonal P_π ≠ Q is 1e-6 too high.
    _, _, tiny = runs
    assert claims_mod.check_c3(tiny, n_perturb=10).passed
    real = inference_mod.free_energy

    def off_diagonal_high(model, q, p, horizon):
        res = real(model, q, p, horizon)
        return res if p is q else res._replace(neg_free_energy=res.neg_free_energy + 1e-6)

    monkeypatch.setattr(claims_mod, "free_energy", off_diagonal_high)
    assert not claims_mod.check_c3(tiny, n_perturb=10).passed


def _history_shift(res, field, by, index=-1):
    hist = list(res.history)
    hist[index] = hist[index]._replace(**{field: getattr(hist[index], field) + by})
    return res._replace(history=hist)


def test_c4_fails_on_a_perturbed_bound_and_monte_carlo_catches_a_shared_error(runs):
    _, main, tiny = runs
    assert claims_mod.check_c4(main, tiny).passed
    bad = main._replace(soft=_history_shift(main.soft, "neg_free_energy", EPS))
    assert not claims_mod.check_c4(bad, tiny).passed
    # Both exact numbers wrong by the same amount: −F = T·J_T still holds, the MC does not.
    both = _history_shift(_history_shift(main.soft, "neg_free_energy", 0.5), "expected_log_reward", 0.5)
    res = claims_mod.check_c4(main._replace(soft=both), tiny)
    assert not res.passed and res.detail["mc_half_width"] < 0.5


def test_c5_fails_when_the_chain_drops(runs):
    _, main, tiny = runs
    assert claims_mod.check_c5(main, tiny).passed
    last = main.soft.history[-1]
    bad = main._replace(soft=_history_shift(main.soft, "neg_free_energy",
                                            last.e_step_value - last.neg_free_energy - EPS))
    assert not claims_mod.check_c5(bad, tiny).passed


def test_c6_fails_on_a_corrupted_convex_solve(runs, monkeypatch):
    import survival_em.mdp.convex as convex_mod

    _, _, tiny = runs
    monkeypatch.setattr(convex_mod, "convex_e_step", _shifted(convex_mod.convex_e_step, "value", 1e-4))
    assert not claims_mod.check_c6(tiny).passed


def test_c7_fails_on_a_corrupted_e_step_and_on_a_slow_run(runs, monkeypatch):
    _, main, tiny = runs
    assert claims_mod.check_c7(main, tiny).passed
    slow = main._replace(soft=_history_shift(main.soft, "expected_log_reward", -50.0, index=0))
    assert not claims_mod.check_c7(slow, tiny).passed
    monkeypatch.setattr(independent_mod, "soft_bellman_e_step",
                        _shifted(independent_mod.soft_bellman_e_step, "value", EPS))
    res = claims_mod.check_c7(main, tiny)
    assert not res.passed and res.detail["star_residual_max"] > 1e-9


def test_c8_fails_on_a_perturbed_kl_and_is_labelled_an_identity(runs):
    _, main, _ = runs
    assert claims_mod.check_c8(main).passed
    bad = main._replace(soft=_history_shift(main.soft, "kl_to_posterior", EPS))
    assert not claims_mod.check_c8(bad).passed
    assert label(claims_mod.check_c8(main)).kind == "identity"


def test_c10_fails_when_posterior_em_beats_the_optimum(runs):
    _, main, tiny = runs
    assert claims_mod.check_c10(main, tiny).passed
    best = main.base.dp.log_survival
    hist = list(main.posterior.history)
    hist[-1] = hist[-1]._replace(log_survival=best + 1e-6)
    assert not claims_mod.check_c10(main._replace(posterior=main.posterior._replace(history=hist)),
                                    tiny).passed


def test_c12_fails_on_a_corrupted_value_iteration(monkeypatch):
    assert claims_mod.check_c12(range(2)).passed
    monkeypatch.setattr(claims_mod, "value_iteration", _shifted(claims_mod.value_iteration, "value", EPS))
    assert not claims_mod.check_c12(range(2)).passed


def test_d1_fails_on_a_corrupted_discounted_value(monkeypatch):
    assert independent_mod.check_d1().passed
    monkeypatch.setattr(independent_mod, "discounted_value",
                        _shifted(independent_mod.discounted_value, "value", 1e-6))
    assert not independent_mod.check_d1().passed


def test_g1_fails_when_the_dp_disagrees(monkeypatch):
    assert independent_mod.check_g1(range(3)).passed
    monkeypatch.setattr(independent_mod, "survival_dp",
                        _shifted(independent_mod.survival_dp, "log_survival", EPS))
    assert not independent_mod.check_g1(range(3)).passed


def test_findings_and_identities_say_so(runs):
    _, main, tiny = runs
    assert label(claims_mod.check_c9(main, tiny)[0]).kind == "finding"
    assert label(claims_mod.check_c11(main)).kind == "finding"
    identities = {rid for rid, (kind, _) in ROWS.items() if kind == "identity"}
    assert identities == {"P5", "R4", "R6", "C8", "Q2"}


# -- the grid facts F1–F3 (on a stand-in of the default grid's shape) ----------------------
def test_grid_facts_fail_on_a_wrong_grid():
    curve = np.ones(51)
    curve[14:] = 0.4  # S(14) ≤ 1/2: median 13
    uni = types.SimpleNamespace(survival_curve=curve, median_lifetime=13)
    run = types.SimpleNamespace(uniform=uni, horizon=50)
    model = types.SimpleNamespace(metadata={"name": "paper-grid"}, n_states=196_344,
                                  n_observations=38_880, initial=np.ones(648))
    assert all(r.passed for r in grid_checks(model, run))
    wrong = {"F1": (types.SimpleNamespace(**{**vars(model), "initial": np.ones(647)}), run),
             "F2": (model, types.SimpleNamespace(uniform=types.SimpleNamespace(
                 survival_curve=np.concatenate([[1.0, 1.0 - 1e-12], curve[2:]]), median_lifetime=13),
                 horizon=50)),
             "F3": (model, types.SimpleNamespace(uniform=types.SimpleNamespace(
                 survival_curve=curve, median_lifetime=14), horizon=50))}
    for rid, (m, r) in wrong.items():
        assert not _row(grid_checks(m, r), rid).passed, rid


def test_storm_row_fails_on_a_corrupted_dp(monkeypatch):
    pytest.importorskip("stormpy")
    from survival_em.mdp import planning
    from survival_em.verify.cli import storm_checks

    assert storm_checks(range(1))[0].passed
    monkeypatch.setattr(planning, "survival_dp", _shifted(planning.survival_dp, "log_survival", EPS))
    assert not storm_checks(range(1))[0].passed
