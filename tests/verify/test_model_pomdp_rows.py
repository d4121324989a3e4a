"""verify on the user's own POMDP (Q2, Q3, Q5, Q9, Q10, Q11 about it) and on a model with a dead state.

Each model row can fail: a test double corrupts one input (an EM history, the optimum, its
policy graph, the FSC evaluator) by more than the row's tolerance, and the row fails. The
dead-state model runs every MDP row in the extended reals: no NaN,
no warning, exit 0, and the C13 finding says the RL objective is degenerate there.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

import survival_em as se
import survival_em.algorithm1 as algorithm1_mod
from survival_em.formats.npz import save_model
from survival_em.verify import pomdp_checks as pc
from survival_em.verify.cli import main
from survival_em.worlds.pomdps import tiger_pomdp


def _rows(model, horizon=4, **kw):
    return {r.id: r for r in pc.model_pomdp_checks(model, horizon, iterations=8, **kw)}


def test_the_model_rows_pass_on_the_tiger():
    rows = _rows(tiger_pomdp())
    assert set(rows) == {"Q2", "Q3", "Q5", "Q9", "Q10", "Q11"} and all(r.passed for r in rows.values())
    levels = rows["Q5"].detail["levels"]
    assert set(levels) == {"memoryless EM", "fsc:2 EM", "history-dependent lower",
                           "history-dependent upper", "fully observed"}
    assert levels["history-dependent upper"][0] <= levels["fully observed"][0]
    assert rows["Q5"].detail["horizon"] == 4 and "exact" in rows["Q5"].statement
    assert rows["Q9"].detail["log_survival"]["exact"]
    fraction = rows["Q10"].detail["survival_fraction"]
    assert 0 < fraction[0] == fraction[1] <= 1
    assert rows["Q11"].detail["log_survival_lost"] >= 0


@pytest.mark.parametrize("policy_class", ["fsc:2", "belief"])
def test_the_model_rows_take_the_policy_class(policy_class):
    rows = _rows(tiger_pomdp(), 3, policy_class=policy_class)
    assert all(r.passed for r in rows.values())
    assert policy_class in rows["Q2"].statement


def _optimum_broken(monkeypatch, edit):
    """pomdp_optimum's results passed through ``edit(objective, result)``."""
    import survival_em.pomdp.optimum as optimum_mod

    real = optimum_mod.pomdp_optimum

    def broken(model, horizon, objective="log_survival", **kw):
        return edit(objective, real(model, horizon, objective, **kw))

    monkeypatch.setattr(optimum_mod, "pomdp_optimum", broken)
    return _rows(tiger_pomdp())


def test_q5_and_q10_on_the_model_fail_when_the_optimum_is_too_low(monkeypatch):
    rows = _optimum_broken(monkeypatch, lambda o, r: r._replace(lower=r.lower - 10.0,
                                                                upper=r.upper - 10.0))
    assert not rows["Q5"].passed and not rows["Q10"].passed


def test_q5_on_the_model_fails_when_the_optimum_exceeds_the_mdp(monkeypatch):
    rows = _optimum_broken(monkeypatch, lambda o, r: r._replace(upper=r.upper + 1.0))
    assert not rows["Q5"].passed and rows["Q10"].passed


def test_q5_on_the_model_fails_when_the_bracket_is_inverted(monkeypatch):
    rows = _optimum_broken(monkeypatch, lambda o, r: r._replace(lower=r.upper + 1e-8))
    assert not rows["Q5"].passed


def test_q9_on_the_model_fails_when_the_planner_value_is_not_the_graphs(monkeypatch):
    rows = _optimum_broken(monkeypatch, lambda o, r: r._replace(planner_value=r.planner_value + 1e-8))
    assert not rows["Q9"].passed


def test_q9_on_the_model_fails_when_the_graph_is_not_the_planners_policy(monkeypatch):
    """One action of the graph changed: the forward pass no longer scores the planner's value."""
    import survival_em.pomdp.optimum as optimum_mod

    real = optimum_mod.alpha_policy_graph

    def broken(plan):
        graph = real(plan)
        acts = list(graph.actions)
        acts[-1] = (acts[-1] + 1) % 3
        return graph._replace(actions=tuple(acts))

    monkeypatch.setattr(optimum_mod, "alpha_policy_graph", broken)
    assert not _rows(tiger_pomdp())["Q9"].passed


def test_q9_on_the_model_fails_when_the_fsc_evaluator_disagrees(monkeypatch):
    import survival_em.pomdp.fsc as fsc_mod

    real = fsc_mod.fsc_evaluate

    def broken(*args, **kwargs):
        res = real(*args, **kwargs)
        return res._replace(log_survival=res.log_survival + 1e-8)

    monkeypatch.setattr(fsc_mod, "fsc_evaluate", broken)
    assert not _rows(tiger_pomdp())["Q9"].passed


def test_q10_on_the_model_fails_when_em_beats_the_optimum(monkeypatch):
    real = algorithm1_mod.run_em

    def broken(model, horizon, iterations, **kw):
        res = real(model, horizon, iterations, **kw)
        if kw.get("policy_class") != "memoryless":
            return res
        h = list(res.history)
        h[-1] = h[-1]._replace(log_survival=0.0)
        return res._replace(history=h)

    monkeypatch.setattr(algorithm1_mod, "run_em", broken)
    rows = _rows(tiger_pomdp())
    assert not rows["Q10"].passed


def test_q11_on_the_model_fails_when_the_reward_optimum_outlives_the_survival_optimum(monkeypatch):
    def edit(objective, r):
        if objective != "expected_log_reward":
            return r
        return r._replace(values=r.values._replace(log_survival=r.values.log_survival + 1.0))

    rows = _optimum_broken(monkeypatch, edit)
    assert not rows["Q11"].passed and rows["Q9"].passed


def test_q11_on_the_model_fails_when_the_survival_optimum_earns_more_reward(monkeypatch):
    def edit(objective, r):
        if objective != "log_survival":
            return r
        return r._replace(values=r.values._replace(expected_log_reward=r.values.expected_log_reward + 1.0))

    assert not _optimum_broken(monkeypatch, edit)["Q11"].passed


def test_past_the_vectors_the_rows_use_the_certified_bracket(monkeypatch):
    import survival_em.pomdp.optimum as optimum_mod

    real = optimum_mod.pomdp_optimum
    monkeypatch.setattr(optimum_mod, "pomdp_optimum",
                        lambda model, horizon, objective, **kw: real(model, horizon, objective,
                                                                     method="bounds", n_beliefs=4))
    rows = _rows(tiger_pomdp())
    assert all(r.passed for r in rows.values())
    assert rows["Q5"].detail["history_methods"] == {"expected_log_reward": "bounds",
                                                    "log_survival": "bounds"}
    assert "[lower, upper]" in rows["Q5"].statement


def test_q2_on_the_model_fails_when_the_bound_is_not_the_reward(monkeypatch):
    real = algorithm1_mod.run_em

    def broken(*args, **kwargs):
        res = real(*args, **kwargs)
        h = list(res.history)
        h[1] = h[1]._replace(neg_free_energy=h[1].neg_free_energy + 1e-8)
        return res._replace(history=h)

    monkeypatch.setattr(algorithm1_mod, "run_em", broken)
    assert not _rows(tiger_pomdp())["Q2"].passed


def test_verify_on_a_pomdp_file_runs_its_pomdp_rows(tmp_path, capsys):
    path = tmp_path / "tiger.npz"
    save_model(tiger_pomdp(), path)
    out = tmp_path / "report.json"
    assert main(["--model", str(path), "--horizon", "4", "--iterations", "2", "--json",
                 str(out)]) == 0
    report = json.loads(out.read_text())
    about = {r["id"]: r["about"] for r in report["checks"]}
    assert {"Q2", "Q3", "Q5", "Q9", "Q10", "Q11"} <= set(about)
    assert about["P1"].endswith("(hidden state)") and not about["Q5"].endswith("(hidden state)")


def _dead_state_model() -> se.SurvivalModel:
    """Six states, the last an absorbing dead state every action reaches from every state."""
    rng = np.random.default_rng(0)
    trans = rng.dirichlet(np.ones(6), size=(2, 6))
    trans[:, 5, :] = 0.0
    trans[:, 5, 5] = 1.0
    return se.SurvivalModel(trans, [0.99, 0.95, 0.9, 0.97, 0.93, 0.0],
                            [0.2, 0.2, 0.2, 0.2, 0.2, 0.0])


def test_verify_on_a_dead_state_model_has_no_nan_no_warning_and_says_degenerate(tmp_path):
    path = tmp_path / "six.npz"
    save_model(_dead_state_model(), path)
    out = tmp_path / "report.json"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        code = main(["--model", str(path), "--horizon", "20", "--json", str(out), "--quiet"])
    assert code == 0
    report = json.loads(out.read_text())
    assert not any(math.isnan(r["residual"]) for r in report["checks"])
    rows = {r["id"]: r for r in report["checks"]}
    assert rows["P1"]["passed"] and rows["P5"]["passed"]
    assert rows["C13"]["finding"] and rows["C13"]["detail"]["model_degenerate"]
    assert rows["C13"]["detail"]["model_unavoidable_starts"] == [0, 1, 2, 3, 4]


def test_p1_still_fails_on_a_dead_state_model_when_vi_is_wrong(monkeypatch):
    """−inf = −inf passes, but a finite value against −inf fails (no NaN to hide behind)."""
    from survival_em.verify import checks

    model = _dead_state_model()
    run = checks.run_model(model, 10)
    broken = run._replace(vi=run.vi._replace(value=-123.0))
    rows = {r.id: r for r in checks.model_checks(broken)}
    assert run.vi.value == -np.inf and rows["P1"].residual == np.inf and not rows["P1"].passed
