"""The Gymnasium door: every table entry checked as SurvivalModel checks its arrays (a
FormatError naming ``P[s][a][k]``), tables read sparse, and the toy-text actions and states
labelled."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from survival_em.formats import FormatError, from_gymnasium
from survival_em.formats.gymnasium import ACTION_NAMES, action_labels, from_transition_table


def _fuzz_helpers():
    """tests/core/_fuzz.py (the fuzz suite's memory cap), whichever test folder runs first."""
    if "_fuzz" not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "core" / "_fuzz.py"
        spec = importlib.util.spec_from_file_location("_fuzz", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules["_fuzz"] = module
    return sys.modules["_fuzz"]


memory_cap = _fuzz_helpers().memory_cap

GOOD = {0: {0: [(0.5, 0, 0.0, False), (0.5, 1, 0.0, False)]}, 1: {0: [(1.0, 1, -1.0, True)]}}


def _with(s, a, k, item):
    table = {s_: {a_: list(v) for a_, v in row.items()} for s_, row in GOOD.items()}
    table[s][a][k] = item
    return table


@pytest.mark.parametrize(("table", "death", "match"), [
    (_with(0, 0, 0, ("a", 0, 0.0, False)), (),
     r"^from_transition_table: `P\[0\]\[0\]\[0\]` has the probability 'a': expected a finite real"),
    (_with(0, 0, 0, (True, 0, 0.0, False)), (), r"`P\[0\]\[0\]\[0\]` has the probability True"),
    (_with(0, 0, 0, (float("nan"), 0, 0.0, False)), (), r"has the probability nan"),
    (_with(0, 0, 0, (1j, 0, 0.0, False)), (), r"has the probability 1j"),
    (_with(0, 0, 0, (10**400, 0, 0.0, False)), (), r"has the probability 1000"),
    (_with(0, 0, 1, (0.5, 0.5, 0.0, False)), (),
     r"`P\[0\]\[0\]\[1\]` has the next state 0\.5: expected an integer state index"),
    (_with(0, 0, 1, (0.5, "1", 0.0, False)), (), r"has the next state '1'"),
    (_with(0, 0, 1, (0.5, True, 0.0, False)), (), r"has the next state True"),
    (_with(0, 0, 1, (0.5, 2, 0.0, False)), (), r"`P\[0\]\[0\]\[1\]` goes to state 2: expected 0 \.\. 1"),
    (_with(0, 0, 1, (0.5, 1, 0.0)), (), r"`P\[0\]\[0\]\[1\]` is \(0\.5, 1, 0\.0\): expected \(prob"),
    (_with(0, 0, 1, "0.5 1"), (), r"`P\[0\]\[0\]\[1\]` is '0\.5 1'"),
    (_with(0, 0, 1, (0.25, 1, 0.0, False)), (), r"`P\[0\]\[0\]` sums to 0\.75, not 1"),
    ({0: GOOD[0]}, (), r"`P` holds 1 states: expected 2"),
    ({0: GOOD[0], 1: {}}, (), r"`P\[1\]` holds 0 actions: expected 1"),
    ({0: GOOD[0], 2: GOOD[1]}, (), r"`P\[1\]` is missing"),
    (GOOD, [7], r"`death` holds the state 7: the environment has the states 0 \.\. 1"),
    (GOOD, [0.5], r"`death` holds 0\.5: expected state indices"),
    (GOOD, [True], r"`death` holds True"),
    (GOOD, np.array([True, False]), r"`death` is a boolean array: pass the state indices"),
    (GOOD, lambda s, a, s2, r, t: np.array([1, 0]), r"`death` of `P\[0\]\[0\]\[0\]` returned"),
    (GOOD, "holes", r"`death` is 'holes'"),
])
def test_table_entries_are_refused_as_format_errors_naming_them(table, death, match):
    with pytest.raises(FormatError, match=match):
        from_transition_table(table, 2, 1, death=death)


@pytest.mark.parametrize("value", ["0.5", np.nan, 1.5, True, None])
def test_a_survival_value_that_is_no_probability_is_refused(value):
    with pytest.raises(FormatError, match=r"`survival` of `P\[0\]\[0\]\[0\]` is"):
        from_transition_table(GOOD, 2, 1, death=(), survival=lambda *_: value)


def test_sizes_and_the_models_own_checks_are_format_errors():
    with pytest.raises(FormatError, match=r"`n_states` is True"):
        from_transition_table(GOOD, True, 1, death=())
    with pytest.raises(FormatError, match=r"^from_transition_table: `initial` sums to 0\.5"):
        from_transition_table(GOOD, 2, 1, death=(), initial=[0.5, 0.0])


def test_a_large_table_is_read_sparse_under_the_memory_cap():
    # a ring of 20,000 states: the dense reader allocated (A, S, S) twice (6.4 GB)
    n = 20_000
    table = [{0: [(0.5, s, 0.0, False), (0.5, (s + 1) % n, 0.0, False)]} for s in range(n)]
    with memory_cap():
        model = from_transition_table(table, n, 1, death=[n - 1])
    assert model.transition_matrix.nnz == 2 * n - 2   # the two rows into death keep one entry
    assert model.survival[n - 2, 0] == 0.5 and model.survival[n - 1, 0] == 0.5


gym = pytest.importorskip("gymnasium")


@pytest.mark.parametrize(("env_id", "module"), [
    ("FrozenLake-v1", "frozen_lake"), ("FrozenLake8x8-v1", "frozen_lake"),
    ("CliffWalking-v1", "cliffwalking")])
def test_action_labels_agree_with_the_toy_text_modules_constants(env_id, module):
    constants = __import__(f"gymnasium.envs.toy_text.{module}", fromlist=["LEFT"])
    env = gym.make(env_id)
    model = from_gymnasium(env, death=())
    labels = list(model.action_labels)
    for name in ("LEFT", "DOWN", "RIGHT", "UP"):
        assert labels[getattr(constants, name)] == name


def test_taxi_actions_and_states_are_labelled():
    env = gym.make("Taxi-v4")
    model = from_gymnasium(env, death=lambda s, a, s2, r, t: r == -10)
    assert list(model.action_labels) == list(ACTION_NAMES["Taxi"])
    for s in (0, 123, 499):
        assert tuple(model.state_labels[s]) == tuple(env.unwrapped.decode(s))


def test_frozenlake_states_are_row_col_and_the_maps_letter():
    env = gym.make("FrozenLake-v1", map_name="4x4")
    model = from_gymnasium(env, death=np.flatnonzero(env.unwrapped.desc.ravel() == b"H"))
    labels = model.state_labels
    assert tuple(labels[5]) == (1, 1, "H") and tuple(labels[15]) == (3, 3, "G")
    assert "".join(labels["tile"]) == b"".join(env.unwrapped.desc.ravel()).decode()


class _OwnNames:
    """An environment that names its actions; no spec."""

    def __init__(self, names):
        self.unwrapped = self
        self.P = GOOD
        self.observation_space = type("S", (), {"n": 2})()
        self.action_space = type("A", (), {"n": 1})()
        self.action_labels = names


def test_an_environments_own_action_names_come_first_else_numbered():
    assert list(from_gymnasium(_OwnNames(["jump"]), death=()).action_labels) == ["jump"]
    assert action_labels(_OwnNames(None), 1) == ["action 0"]
    assert from_gymnasium(_OwnNames(None), death=()).state_labels is None
