"""``survival-em solve``: the printed and written numbers are the library's, bad input is one line
and exit 2, and every printed line fits a 100-column terminal."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import survival_em as se
from survival_em.cli import solve
from survival_em.formats.npz import save_model
from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
from survival_em.worlds.random_models import random_model

DATA = Path(__file__).resolve().parents[1] / "data"
TIGER = DATA / "tiger.95.POMDP"


def _run(argv, capsys):
    try:
        code = solve.main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _report(argv, capsys):
    code, out, err = _run([*argv, "--json", "-"], capsys)
    assert code == 0, err
    return json.loads(out)


def _two_state(tmp_path) -> Path:
    """The README's two-state world, saved as .npz."""
    transitions = np.array([[[0.9, 0.1], [0.0, 1.0]], [[1.0, 0.0], [0.8, 0.2]]])
    model = se.SurvivalModel(transitions, [0.99, 0.7], initial=[0.5, 0.5],
                             action_labels=["stay", "leave"], metadata={"name": "two-state"})
    return save_model(model, tmp_path / "two_state.npz")


@pytest.fixture
def small_random(tmp_path) -> Path:
    return save_model(random_model(3, 5, 3), tmp_path / "random5.npz")


@pytest.mark.parametrize("which", ["random", "two-state"])
def test_printed_probability_and_policy_are_the_survival_dps(tmp_path, capsys, small_random, which):
    path = small_random if which == "random" else _two_state(tmp_path)
    model = se.load(path)
    dp = se.survival_dp(model, 30)
    report = _report([path, "--horizon", 30], capsys)
    np.testing.assert_allclose(report["survival"]["probability"], math.exp(dp.log_survival),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(report["survival"]["log_survival"], dp.log_survival, rtol=0, atol=0)
    np.testing.assert_array_equal(np.array(report["survival"]["policy"]), dp.policy.table)
    assert report["survival"]["median_lifetime"] == se.evaluate(model, dp.policy, 30).median_lifetime
    assert report["model"]["kind"] == "MDP" and report["model"]["n_states"] == model.n_states
    assert "reward" not in report


def test_the_text_names_the_model_probability_log_and_actions(tmp_path, capsys):
    path = _two_state(tmp_path)
    code, out, err = _run([path, "--horizon", 50], capsys)
    assert code == 0 and err == ""
    dp = se.survival_dp(se.load(path), 50)
    assert "two-state: S = 2, A = 2, an MDP" in out
    assert f"max P(survive 50) = {math.exp(dp.log_survival):.6g} (log {dp.log_survival:.10g})" in out
    labels = ["stay", "leave"]
    for s in range(2):
        assert f"{s} → {labels[dp.policy.table[0][s]]}" in out
    assert "median" in out and "S(m+1) ≤ 1/2" in out


def test_reward_objective_reports_value_iteration_and_the_mismatch(capsys, small_random):
    model = se.load(small_random)
    vi = se.value_iteration(model, horizon=20)
    dp = se.survival_dp(model, 20)
    ev = se.evaluate(model, vi.policy, 20)
    report = _report([small_random, "--horizon", 20, "--objective", "both"], capsys)
    r = report["reward"]
    np.testing.assert_allclose(r["expected_log_reward"], vi.value, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["policy_log_survival"], ev.log_survival, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["gap_nats"], dp.log_survival - ev.log_survival, rtol=0, atol=1e-12)
    assert r["gap_nats"] >= -1e-12
    np.testing.assert_array_equal(np.array(r["policy"]), vi.policy.table)
    assert "survival" in report and "file_value" not in r
    only = _report([small_random, "--horizon", 20, "--objective", "reward"], capsys)
    assert "survival" not in only and only["reward"]["expected_log_reward"] == r["expected_log_reward"]


def test_a_reward_offset_model_reports_value_plus_t_times_offset(tmp_path, capsys):
    base = random_model(4, 4, 2)
    model = se.SurvivalModel(base.dense_transitions(), base.survival, base.initial,
                             metadata={"name": "offset", "reward_offset": 2.5})
    path = save_model(model, tmp_path / "offset.npz")
    vi = se.value_iteration(model, horizon=7)
    report = _report([path, "--horizon", 7, "--objective", "reward"], capsys)
    assert report["reward"]["reward_offset"] == 2.5
    np.testing.assert_allclose(report["reward"]["file_value"], vi.value + 7 * 2.5, rtol=0, atol=1e-12)
    code, out, _ = _run([path, "--horizon", 7, "--objective", "reward"], capsys)
    assert code == 0
    assert f"in the file's units: {vi.value + 7 * 2.5:.10g} = T·J_T + 7·2.5" in out
    assert out.count("reward offset") == 1  # the offset shown once


def test_tiger_is_solved_over_beliefs_with_the_mdp_bound(capsys):
    model = se.load(TIGER)
    bdp = belief_survival_dp(model, 10)
    bvi = belief_value_iteration(model, 10)
    report = _report([TIGER, "--horizon", 10, "--objective", "both"], capsys)
    s, r = report["survival"], report["reward"]
    assert report["model"]["kind"] == "POMDP"
    np.testing.assert_allclose(s["log_survival"], bdp.log_survival, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["expected_log_reward"], bvi.value, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["file_value"], bvi.value + 10 * model.metadata["reward_offset"],
                               rtol=0, atol=1e-12)
    assert s["first_action"][0]["action"] == int(bdp.policy[0][bdp.space.root_node[0]])
    mdp = model.fully_observed() if hasattr(model, "fully_observed") else model
    np.testing.assert_allclose(s["upper_bound"]["log_survival"], se.survival_dp(mdp, 10).log_survival,
                               rtol=0, atol=1e-12)
    assert s["log_survival"] <= s["upper_bound"]["log_survival"] + 1e-12
    assert r["expected_log_reward"] <= r["upper_bound"]["expected_log_reward"] + 1e-12


def test_tiger_text_names_the_first_action_and_the_bound(capsys):
    code, out, _ = _run([TIGER, "--horizon", 10], capsys)
    assert code == 0
    assert "tiger.95.POMDP: S = 6, A = 3, O = 3, a POMDP" in out
    assert "first action: open-" in out and "fully observed MDP" in out


def test_a_belief_tree_past_the_limit_is_one_line_and_exit_2(tmp_path, capsys):
    path = save_model(random_model(0, 5, 3, 4), tmp_path / "pomdp.npz")
    code, out, err = _run([path, "--horizon", 7], capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert "past the exact belief planner's reach" in err and "smaller `--horizon`" in err


@pytest.mark.parametrize("argv, match", [
    (["nowhere.npz", "--horizon", 5], "an existing model file"),
    (["random:1", "--horizon", "-3"], "`--horizon` -3: expected >= 1"),
    (["random:1", "--horizon", 0], "`--horizon` 0: expected >= 1"),
    (["random:1", "--horizon", "ten"], "expected an integer"),
    (["random:1"], "--horizon"),
    (["random:1", "--horizon", 5, "--objective", "money"], "invalid choice"),
    (["random:1", "--horizon", 5, "--death", "holes"], "gym:ID models only"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, argv, match):
    code, out, err = _run(argv, capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert match in err


def test_an_unreadable_model_file_is_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a model")
    code, out, err = _run([bad, "--horizon", 5], capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and str(bad) in err


def test_an_unwritable_json_path_exits_2_before_work(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(solve, "solve_model", lambda *a, **k: pytest.fail("work started"))
    code, _, err = _run(["random:1", "--horizon", 5, "--json", tmp_path], capsys)
    assert code == 2 and "`--json`" in err and len(err.strip().splitlines()) == 1


def test_json_is_written_atomically_to_a_file_beside_the_text(tmp_path, capsys, small_random):
    target = tmp_path / "out" / "solve.json"
    code, out, _ = _run([small_random, "--horizon", 5, "--json", target], capsys)
    assert code == 0 and "max P(survive 5)" in out
    written = json.loads(target.read_text())
    assert written["horizon"] == 5 and written["model"]["spec"] == str(small_random)
    assert not [p for p in target.parent.iterdir() if p.name.endswith(".tmp")]


def test_quiet_prints_the_optimum_only(capsys, small_random):
    code, out, _ = _run([small_random, "--horizon", 5, "--quiet"], capsys)
    assert code == 0 and len(out.splitlines()) == 1 and out.startswith("survival    max P(survive 5)")


@pytest.mark.parametrize("argv", [
    ["random:2:30,4", "--horizon", 40, "--objective", "both"],
    [TIGER, "--horizon", 10, "--objective", "both"],
    ["random:5:3,2,2", "--horizon", 4, "--objective", "both"],
    ["random:1", "--horizon", 1000, "--objective", "both"],
])
def test_every_line_fits_100_columns(capsys, argv):
    code, out, _ = _run(argv, capsys)
    assert code == 0
    assert max(len(line) for line in out.splitlines()) <= 100, out


def test_a_large_model_lists_ten_states_and_a_count(capsys):
    code, out, _ = _run(["random:2:30,4", "--horizon", 8], capsys)
    assert code == 0
    assert "… and 20 more states (all in --json)" in out
    assert out.count("→") == 1 + 10  # the heading's arrow and ten rows


def test_gym_frozen_lake_end_to_end(capsys):
    pytest.importorskip("gymnasium")
    import gymnasium as gym

    env = gym.make("FrozenLake-v1")
    holes = np.flatnonzero(env.unwrapped.desc.ravel() == b"H")
    lake = se.from_gymnasium(env, death=holes)
    dp = se.survival_dp(lake, 20)
    report = _report(["gym:FrozenLake-v1", "--horizon", 20, "--objective", "both"], capsys)
    np.testing.assert_allclose(report["survival"]["log_survival"], dp.log_survival, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.array(report["survival"]["policy"]), dp.policy.table)
    assert report["model"]["metadata"]["death_rule"] == "holes"
    code, out, _ = _run(["gym:FrozenLake-v1", "--horizon", 20], capsys)
    assert code == 0 and "FrozenLake-v1: S = 16, A = 4, an MDP" in out
    states, actions = report["model"]["state_labels"], report["model"]["action_labels"]
    start = "0" if states is None else states[0]   # the names, when from_gymnasium gives them
    action = dp.policy.table[0][0]
    assert f"{start} → {action if actions is None else actions[action]}" in out
    assert max(len(line) for line in out.splitlines()) <= 100
