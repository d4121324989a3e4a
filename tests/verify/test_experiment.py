"""Rows X1–X5 (``verify.experiment``): the exact numbers agree across code paths, the rows
fail on a broken input, the verdicts follow the stated readings, and the CLI carries them."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

import survival_em.verify.experiment as ex
from survival_em.core.policy import uniform_policy
from survival_em.formats.npz import save_model
from survival_em.mdp.inference import evaluate
from survival_em.verify.cli import main
from survival_em.worlds.grid import paper_grid

SMALL = dict(width=3, height=1)


@pytest.fixture(scope="module")
def small_grid():
    return paper_grid(**SMALL)


@pytest.fixture(scope="module")
def run(small_grid):
    return ex.experiment_run(small_grid, checkpoints=(20, 150), chain_all=True, discounted=True,
                             mc_episodes=500)


def _rows(run):
    return {r.id: r for r in ex.experiment_rows(run)}


def test_the_forward_pass_agrees_with_evaluate_and_the_chain(small_grid, run):
    ev = evaluate(small_grid, uniform_policy(small_grid), run.horizon)
    np.testing.assert_allclose(run.random.survival_curve, ev.survival_curve, rtol=1e-12, atol=0)
    assert run.random.median_lifetime == ev.median_lifetime
    for score in (run.random, *run.learned, *run.optimal):
        assert score.chain is not None and score.residual() <= ex.X_TOL, score.name
    rows = _rows(run)
    assert set(rows) == {"X1", "X2", "X3", "X4", "X5"}
    assert all(r.passed and r.kind == "comparison" and r.method for r in rows.values())
    for r in rows.values():
        assert {"values", "verdict", "holds"} <= set(r.detail)


def _broken(run, **fields):
    last = run.learned[-1]
    chain = dict(last.chain)
    for key in list(fields):
        if key in chain:
            chain[key] += fields.pop(key)
    return run._replace(learned=run.learned[:-1] + (last._replace(chain=chain, **fields),))


@pytest.mark.parametrize("broken, failing", [
    (dict(battery_mean=1e-8), {"X3"}),                   # the chain disagrees on the battery
    (dict(expected_a=1e-8), {"X2", "X3", "X4", "X5"}),   # ... on E[N_A]
    (dict(alive=1e-8), {"X2", "X3", "X4", "X5"}),        # ... on S(T)
    (dict(mc_sup=1.0), {"X2", "X3", "X4", "X5"}),        # Monte Carlo outside its band
])
def test_rows_fail_on_a_broken_input(run, broken, failing):
    rows = _rows(_broken(run, **broken))
    assert {rid for rid, r in rows.items() if not r.passed} >= failing


def test_x1_fails_when_the_random_agent_s_numbers_disagree(run):
    bad = run._replace(random=run.random._replace(death_probability=run.random.death_probability + 1e-8))
    assert not _rows(bad)["X1"].passed


def test_verdicts_follow_the_readings(run):
    rows = _rows(run)
    rnd = run.random
    assert rows["X1"].detail["holds"] == (rnd.median_lifetime <= 25)
    slow = run._replace(random=rnd._replace(median_lifetime=26))
    assert not _rows(slow)["X1"].detail["holds"]
    # X4: E[N_A] must increase; reversing the checkpoints reverses the verdict.
    rev = run._replace(learned=run.learned[::-1])
    a = [s.expected_a for s in run.learned]
    assert rows["X4"].detail["holds"] == (a[1] > a[0])
    assert _rows(rev)["X4"].detail["holds"] == (a[0] > a[1])
    # X5: the median of N_B is 0 exactly when P(N_B = 0) ≥ 1/2.
    last = run.learned[-1]
    poisoned = dict(last.chain, p_no_b=0.25)
    bad = run._replace(learned=run.learned[:-1] + (last._replace(chain=poisoned),))
    assert _rows(bad)["X5"].detail["verdict"] == "does not hold"


def test_markov_bound_decides_the_median_without_the_chain(run):
    last = run.learned[-1]._replace(chain=None)
    assert last.median_b_is_zero == (last.expected_b <= 0.5)
    assert last._replace(expected_b=0.6).median_b_is_zero is False


def test_cli_carries_the_rows_with_values(tmp_path, monkeypatch, capsys, small_grid):
    path = save_model(small_grid, tmp_path / "grid.npz")
    monkeypatch.setattr(ex, "experiment_run",
                        functools.partial(ex.experiment_run, checkpoints=(20, 60), mc_episodes=300))
    report = tmp_path / "r.json"
    code = main(["--model", str(path), "--horizon", "30", "--random-models", "2",
                 "--claims", "X1,X2,X3,X4,X5", "--json", str(report), "--quiet"])
    assert code == 0, capsys.readouterr().out
    checks = json.loads(report.read_text())["checks"]
    assert [c["id"] for c in checks] == ["X1", "X2", "X3", "X4", "X5"]
    for c in checks:
        assert c["kind"] == "comparison" and c["method"] and "values" in c["detail"]


def test_the_dp_tail_is_the_shorter_horizons_dp_bitwise(small_grid):
    """verify passes the last X_HORIZON steps of its T = 50 DP policy to experiment_run."""
    from survival_em.core.errors import PolicyError
    from survival_em.mdp.planning import survival_dp

    mdp = small_grid.fully_observed()
    long, short = survival_dp(mdp, 50).policy, survival_dp(mdp, ex.X_HORIZON).policy
    tail = ex.dp_tail(small_grid, long, ex.X_HORIZON)
    assert tail.table.dtype == short.table.dtype
    np.testing.assert_array_equal(tail.table, short.table)
    assert not np.array_equal(long.table[:ex.X_HORIZON], short.table)  # the head is not
    with pytest.raises(PolicyError, match="`horizon` = 31"):
        ex.dp_tail(small_grid, short, 31)
    with pytest.raises(PolicyError):
        ex.dp_tail(small_grid, uniform_policy(small_grid), 3)
