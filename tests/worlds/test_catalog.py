"""``--model`` specs: ``gym:ID[:KEY=VALUE,...]`` with its ``--death`` rule, and the errors of every
spec kind, each naming what is wrong."""

from __future__ import annotations

import argparse
import sys

import numpy as np
import pytest

import survival_em as se
from survival_em.worlds import catalog
from survival_em.worlds.catalog import (
    ModelSpecError,
    death_rule_arg,
    load_model_spec,
    parse_death_rule,
    parse_model_spec,
)

gym = pytest.importorskip("gymnasium")


def _gym(spec: str, death: str | None = None) -> se.SurvivalModel:
    return load_model_spec(*parse_model_spec(spec), death=death)


def _frozen_lake(**kwargs):
    env = gym.make("FrozenLake-v1", **kwargs)
    return env, np.flatnonzero(env.unwrapped.desc.ravel() == b"H")


@pytest.mark.parametrize("spec, kwargs", [
    ("gym:FrozenLake-v1", {}),
    ("gym:FrozenLake-v1:map=8x8,slippery=0", {"map_name": "8x8", "is_slippery": False}),
    ("gym:FrozenLake-v1:map=4x4,slippery=true", {"map_name": "4x4", "is_slippery": True}),
    ("gym:FrozenLake-v1:map=SFH/FFF/HFG", {"desc": ["SFH", "FFF", "HFG"]}),
    ("gym:FrozenLake-v1:success_rate=0.5", {"success_rate": 0.5}),
])
def test_gym_specs_parse_to_the_keywords_of_gymnasium_make(spec, kwargs):
    kind, opts = parse_model_spec(spec)
    assert kind == "gym" and opts["id"] == "FrozenLake-v1" and opts["kwargs"] == kwargs


def test_a_module_prefixed_id_keeps_its_colon():
    assert parse_model_spec("gym:my_pkg.envs:Grid-v0")[1]["id"] == "my_pkg.envs:Grid-v0"
    opts = parse_model_spec("gym:my_pkg.envs:Grid-v0:size=3")[1]
    assert opts["id"] == "my_pkg.envs:Grid-v0" and opts["kwargs"] == {"size": 3}


@pytest.mark.parametrize("spec, match", [
    ("gym:", "expected gym:ID"),
    ("gym:FrozenLake-v1:=3", "is not KEY=VALUE"),
    ("gym:FrozenLake-v1:map=4x4,novalue", "is not KEY=VALUE"),
    ("gym:FrozenLake-v1:map=4x4,map_name=8x8", "given twice"),
])
def test_bad_gym_specs_name_the_problem(spec, match):
    with pytest.raises(ModelSpecError, match=match):
        parse_model_spec(spec)


@pytest.mark.parametrize("kwargs, spec", [
    ({}, "gym:FrozenLake-v1"),
    ({"map_name": "8x8", "is_slippery": False}, "gym:FrozenLake-v1:map=8x8,slippery=0"),
])
def test_frozen_lake_defaults_to_holes_and_equals_from_gymnasium(kwargs, spec):
    env, holes = _frozen_lake(**kwargs)
    expected = se.from_gymnasium(env, death=holes)
    model = _gym(spec)
    np.testing.assert_array_equal(model.survival, expected.survival)
    np.testing.assert_array_equal(model.transition_matrix.toarray(),
                                  expected.transition_matrix.toarray())
    np.testing.assert_array_equal(model.initial, env.unwrapped.initial_state_distrib)
    assert np.all(model.survival[holes] == 0) and model.metadata["death_rule"] == "holes"
    assert model.metadata["spec"] == spec and model.metadata["death_transitions"] > 0
    np.testing.assert_allclose(se.survival_dp(model, 30).log_survival,
                               se.survival_dp(expected, 30).log_survival, rtol=0, atol=0)


def test_cliff_walking_defaults_to_the_reward_minus_100_transitions():
    env = gym.make("CliffWalking-v1")
    expected = se.from_gymnasium(env, death=lambda s, a, s2, reward, term: reward == -100)
    model = _gym("gym:CliffWalking-v1")
    np.testing.assert_array_equal(model.survival, expected.survival)
    np.testing.assert_array_equal(model.initial, env.unwrapped.initial_state_distrib)
    table = env.unwrapped.P
    kills = sum(r == -100 for s in table for a in table[s] for (_, _, r, _) in table[s][a])
    assert model.metadata["death_transitions"] == kills == 40
    # state 36 (the start), action 1 (right) steps into the cliff
    assert model.survival[36, 1] == 0 and model.survival[36, 0] == 1


def test_terminated_rule_kills_unsuccessful_ends_but_not_an_ended_episode():
    model = _gym("gym:FrozenLake-v1", death="terminated")
    env, holes = _frozen_lake()
    # the same as entering a hole from a live state: the goal (reward 1) and the self-loops
    # of the holes and the goal (every transition a terminated self-loop) do not kill
    live = np.setdiff1d(np.arange(16), np.append(holes, 15))
    np.testing.assert_array_equal(model.survival[live],
                                  se.from_gymnasium(env, death=holes).survival[live])
    assert np.all(model.survival[15] == 1) and np.all(model.survival[holes] == 1)
    assert model.metadata["death_transitions"] == 27
    np.testing.assert_allclose(se.survival_dp(model, 25).log_survival,
                               se.survival_dp(se.from_gymnasium(env, death=holes), 25).log_survival,
                               rtol=0, atol=1e-12)


def test_states_rule_kills_entering_those_states():
    model = _gym("gym:FrozenLake-v1:map=SFH/FFF/HFG", death="states:2,6")
    expected = se.from_gymnasium(gym.make("FrozenLake-v1", desc=["SFH", "FFF", "HFG"]),
                                 death=[2, 6])
    np.testing.assert_array_equal(model.survival, expected.survival)
    assert model.metadata["death_rule"] == "states:2,6"


@pytest.mark.parametrize("spec, death, match", [
    ("gym:Taxi-v4", None, r"say which transitions kill with `--death`"),
    ("gym:CliffWalking-v1", "holes", r"`--death holes` needs a map of 48 letters"),
    ("gym:FrozenLake-v1", "states:3,16", r"state 16 is not in 0 \.\. 15"),
    ("gym:NoSuchEnv-v0", None, "gymnasium cannot make it"),
    ("gym:FrozenLake-v1:map=9x9", None, "gymnasium cannot make it"),
    ("gym:FrozenLake-v1:colour=blue", None, "gymnasium cannot make it"),
    ("gym:CartPole-v1", "terminated", "not a toy-text environment"),
])
def test_bad_gym_models_name_the_problem(spec, death, match):
    with pytest.raises(ModelSpecError, match=match):
        _gym(spec, death)


@pytest.mark.parametrize("text, expected", [
    ("holes", ("holes", ())), ("cliff", ("cliff", ())), ("terminated", ("terminated", ())),
    ("states:1,5,7", ("states", (1, 5, 7))),
])
def test_death_rules_parse(text, expected):
    assert parse_death_rule(text) == expected
    assert death_rule_arg(text) == text


@pytest.mark.parametrize("text", ["fire", "states:", "states:a", "states:-1", "holes,cliff"])
def test_bad_death_rules_are_argument_errors(text):
    with pytest.raises(ModelSpecError, match="`--death`"):
        parse_death_rule(text)
    with pytest.raises(argparse.ArgumentTypeError, match="`--death`"):
        death_rule_arg(text)


def test_death_applies_to_gym_models_only_and_file_options_not_to_gym(tmp_path):
    with pytest.raises(ModelSpecError, match="gym:ID models only"):
        load_model_spec(*parse_model_spec("random:1"), death="holes")
    with pytest.raises(se.ModelError, match="apply to a model file only"):
        load_model_spec(*parse_model_spec("gym:FrozenLake-v1"), renormalize=True)


def test_a_gym_build_past_the_memory_limit_is_refused():
    with pytest.raises(se.HorizonError, match="building gym:FrozenLake-v1"):
        load_model_spec(*parse_model_spec("gym:FrozenLake-v1"), max_memory=1000)


def test_missing_gymnasium_is_one_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # import gymnasium raises ImportError
    with pytest.raises(ModelSpecError, match=r"needs gymnasium: pip install 'survival-em\[env\]'"):
        _gym("gym:FrozenLake-v1")


def test_the_death_option_reaches_every_model_command():
    parser = argparse.ArgumentParser()
    catalog.add_model_file_arguments(parser)
    args = parser.parse_args(["--death", "states:1"])
    assert catalog.model_file_options(args)["death"] == "states:1"
    assert "death" not in catalog.model_file_options(parser.parse_args([]))


def test_verify_runs_on_frozen_lake():
    from survival_em.verify.cli import main

    assert main(["--model", "gym:FrozenLake-v1", "--horizon", "20", "--quiet", "--jobs", "1"]) == 0


def test_verify_and_groundtruth_refuse_a_gym_model_without_a_death_rule(tmp_path, capsys):
    from survival_em.rl.groundtruth import main as groundtruth
    from survival_em.verify.cli import main as verify

    for main, extra in ((verify, []), (groundtruth, ["--out", str(tmp_path / "gt.npz")])):
        with pytest.raises(SystemExit) as exc:
            main(["--model", "gym:Taxi-v4", "--horizon", "5", *extra])
        assert exc.value.code == 2
        assert "say which transitions kill with `--death`" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
