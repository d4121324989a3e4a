"""verify on the user's own POMDP (Q2, Q3, Q5 about the model) and on a model with a dead state.

Each model row can fail: a test double corrupts one input (an EM history, the belief optimum)
and the row fails. The dead-state model runs every MDP row in the extended reals: no NaN,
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
import survival_em.pomdp.belief_planning as belief_mod
from survival_em.formats.npz import save_model
from survival_em.verify import pomdp_checks as pc
from survival_em.verify.cli import main
from survival_em.worlds.pomdps import tiger_pomdp


def _rows(model, horizon=4, **kw):
    return {r.id: r for r in pc.model_pomdp_checks(model, horizon, iterations=8, **kw)}


def test_the_model_rows_pass_on_the_tiger():
    rows = _rows(tiger_pomdp())
    assert set(rows) == {"Q2", "Q3", "Q5"} and all(r.passed for r in rows.values())
    levels = rows["Q5"].detail["levels"]
    assert levels["history-dependent"][0] <= levels["fully observed"][0]
    assert rows["Q5"].detail["horizon"] == 4


@pytest.mark.parametrize("policy_class", ["fsc:2", "belief"])
def test_the_model_rows_take_the_policy_class(policy_class):
    rows = _rows(tiger_pomdp(), 3, policy_class=policy_class)
    assert all(r.passed for r in rows.values())
    assert policy_class in rows["Q2"].statement


def test_q5_on_the_model_fails_when_the_belief_optimum_is_too_low(monkeypatch):
    real = belief_mod.belief_value_iteration

    def broken(*args, **kwargs):
        res = real(*args, **kwargs)
        return res._replace(value=res.value - 1e-6 - 10.0)  # below the EM policy's level

    monkeypatch.setattr(belief_mod, "belief_value_iteration", broken)
    assert not _rows(tiger_pomdp())["Q5"].passed


def test_q2_on_the_model_fails_when_the_bound_is_not_the_reward(monkeypatch):
    real = algorithm1_mod.run_em

    def broken(*args, **kwargs):
        res = real(*args, **kwargs)
        h = list(res.history)
        h[1] = h[1]._replace(neg_free_energy=h[1].neg_free_energy + 1e-8)
        return res._replace(history=h)

    monkeypatch.setattr(algorithm1_mod, "run_em", broken)
    assert not _rows(tiger_pomdp())["Q2"].passed


def test_the_horizon_is_halved_until_the_belief_planner_fits(monkeypatch):
    from survival_em.pomdp.belief_space import BeliefSpaceTooLarge

    real = belief_mod.belief_value_iteration
    tried = []

    def limited(model, horizon, **kw):
        tried.append(horizon)
        if horizon > 2:
            raise BeliefSpaceTooLarge("too many nodes")
        return real(model, horizon, **kw)

    monkeypatch.setattr(belief_mod, "belief_value_iteration", limited)
    rows = _rows(tiger_pomdp(), 8)
    assert tried[:3] == [8, 4, 2] and rows["Q5"].detail["horizon"] == 2


def test_verify_on_a_pomdp_file_runs_its_pomdp_rows(tmp_path, capsys):
    path = tmp_path / "tiger.npz"
    save_model(tiger_pomdp(), path)
    out = tmp_path / "report.json"
    assert main(["--model", str(path), "--horizon", "4", "--iterations", "2", "--json",
                 str(out)]) == 0
    report = json.loads(out.read_text())
    about = {r["id"]: r["about"] for r in report["checks"]}
    assert {"Q2", "Q3", "Q5"} <= set(about)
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
