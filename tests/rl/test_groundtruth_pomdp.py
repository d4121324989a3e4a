"""``groundtruth --pomdp``: the optimum over observation-based policies as policy graphs on file.

The file's graphs, read back and validated, score (by the forward pass) the values its header
states and the alpha planners' optima; the bounds method states a bracket; bad usage exits 2
and a corrupt file is refused naming the array.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em.formats import load
from survival_em.formats.npz import save_model
from survival_em.pomdp.alpha import alpha_survival_dp, alpha_value_iteration
from survival_em.pomdp.policy_graph import GraphAgent, evaluate_plan
from survival_em.rl.groundtruth import main
from survival_em.rl.policy_graph_file import PolicyGraphFileError, pomdp_graph_path, read_policy_graphs
from survival_em.worlds.random_models import random_model

TIGER = Path(__file__).resolve().parents[1] / "data" / "tiger.95.POMDP"


def test_pomdp_writes_the_exact_optimum_as_policy_graphs(tmp_path, capsys):
    out = tmp_path / "gt.npz"
    assert main(["--model", str(TIGER), "--horizon", "6", "--out", str(out), "--pomdp"]) == 0
    assert "optimum over observation-based policies" in capsys.readouterr().out
    model = load(TIGER)
    read = read_policy_graphs(pomdp_graph_path(out))
    entries = read["header"]["objectives"]
    optimum = {"expected_log_reward": alpha_value_iteration(model, 6).value,
               "log_survival": alpha_survival_dp(model, 6).value}
    for obj, plan in read["plans"].items():
        values = evaluate_plan(model, plan)
        assert entries[obj]["exact"] and entries[obj]["lower"] == entries[obj]["upper"]
        assert_allclose(getattr(values, obj), optimum[obj], rtol=1e-10)
        assert_allclose(list(values), [entries[obj]["values"][k] for k in values._fields], rtol=1e-12)
        agent = GraphAgent(plan, model.n_observations, model.n_actions)
        assert 0 <= agent.act(int(plan.root_observation[0])) < model.n_actions
    header = json.loads(bytes(np.load(out)["header"]).decode())
    assert read["header"]["model"]["hash"] == header["model"]["hash"]["value"]


def test_pomdp_method_bounds_writes_a_bracket(tmp_path):
    out = tmp_path / "gt.npz"
    assert main(["--model", str(TIGER), "--horizon", "12", "--out", str(out), "--pomdp",
                 "--pomdp-method", "bounds", "--quiet"]) == 0
    read = read_policy_graphs(pomdp_graph_path(out))
    model = load(TIGER)
    for obj, e in read["header"]["objectives"].items():
        assert not e["exact"] and e["method"] == "bounds"
        assert e["lower"] <= e["upper"] + 1e-10 * abs(e["upper"])  # equal here up to rounding
        assert_allclose(getattr(evaluate_plan(model, read["plans"][obj]), obj), e["lower"], rtol=1e-10)


def test_quiet_prints_nothing(tmp_path, capsys):
    assert main(["--model", str(TIGER), "--horizon", "3", "--out", str(tmp_path / "g.npz"),
                 "--pomdp", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""


def test_pomdp_refuses_bad_usage(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--model", str(TIGER), "--horizon", "3", "--out", str(tmp_path / "g.npz"),
              "--pomdp-method", "alpha"])
    assert exc.value.code == 2 and "only applies with `--pomdp`" in capsys.readouterr().err
    mdp = tmp_path / "mdp.npz"
    save_model(random_model(0, 4, 2), mdp)
    with pytest.raises(SystemExit) as exc:
        main(["--model", str(mdp), "--horizon", "3", "--out", str(tmp_path / "g.npz"), "--pomdp"])
    assert exc.value.code == 2 and "fully observed" in capsys.readouterr().err
    assert not (tmp_path / "g.npz").exists()


def test_a_corrupt_policy_graph_file_is_refused_naming_the_entry(tmp_path):
    out = tmp_path / "gt.npz"
    assert main(["--model", str(TIGER), "--horizon", "4", "--out", str(out), "--pomdp", "--quiet"]) == 0
    path = pomdp_graph_path(out)
    arrays = dict(np.load(path))
    succ = arrays["log_survival_successors"].copy()
    succ[0, 0] = 99
    np.savez_compressed(path, **{**arrays, "log_survival_successors": succ})
    with pytest.raises(PolicyGraphFileError, match=r"`plan.successors\[0\]\[0, 0\]` is 99"):
        read_policy_graphs(path)
    del arrays["expected_log_reward_actions"]
    np.savez_compressed(path, **arrays)
    with pytest.raises(PolicyGraphFileError, match="lacks the array `expected_log_reward_actions`"):
        read_policy_graphs(path)
    np.savez_compressed(path, header=np.frombuffer(b'{"format": "other", "version": 1}', dtype=np.uint8))
    with pytest.raises(PolicyGraphFileError, match="format"):
        read_policy_graphs(path)
