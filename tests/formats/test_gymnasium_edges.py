"""The Gymnasium door on hand-built tables and stand-in environments (no gymnasium import): each
refusal word for word, the conditioning on survival at exact values, and the labels the toy-text
environments get (survival_em.formats.gymnasium; issue 24, item 6)."""

import re
from types import SimpleNamespace

import numpy as np
import pytest

from survival_em.formats import FormatError
from survival_em.formats.gymnasium import (
    ACTION_NAMES,
    action_labels,
    from_gymnasium,
    from_transition_table,
    state_labels,
)

OK = {0: {0: [(1.0, 1, 0, False)]}, 1: {0: [(1.0, 1, 0, True)]}}
ROW = [(1.0, 0, 0, False)]


def _refusal(table, n_s=2, n_a=1, **kwargs):
    kwargs.setdefault("death", ())
    with pytest.raises(FormatError) as err:
        from_transition_table(table, n_s, n_a, **kwargs)
    message = str(err.value)
    assert message.startswith("from_transition_table: ")
    return message.removeprefix("from_transition_table: ")


@pytest.mark.parametrize(
    ("table", "n_s", "n_a", "kwargs", "message"),
    [
        (
            OK,
            2,
            1,
            {"death": np.array([True, False])},
            "`death` is a boolean array: pass the state indices (np.flatnonzero(mask)), not a mask",
        ),
        (OK, 2, 1, {"death": [1.0]}, "`death` holds 1.0: expected state indices, integers 0 .. 1"),
        (OK, 2, 1, {"death": [True]}, "`death` holds True: expected state indices, integers 0 .. 1"),
        (OK, 2, 1, {"death": [2]}, "`death` holds the state 2: the environment has the states 0 .. 1"),
        (OK, 2, 1, {"death": [-1]}, "`death` holds the state -1: the environment has the states 0 .. 1"),
        (
            OK,
            2,
            1,
            {"death": 5},
            "`death` is 5: expected a collection of states (entering one is death) or a "
            "callable (s, a, next_state, reward, terminated) -> bool",
        ),
        (
            OK,
            2,
            1,
            {"death": "ab"},
            "`death` is 'ab': expected a collection of states (entering one is "
            "death) or a callable (s, a, next_state, reward, terminated) -> bool",
        ),
        (OK, 3, 1, {}, "`P` holds 2 states: expected 3"),
        ({0: {0: ROW}, 5: {0: ROW}}, 2, 1, {}, "`P[1]` is missing (expected 2 states)"),
        ([[ROW], "ab"], 2, 1, {}, "`P[1]` is 'ab': expected the actions' outcomes"),
        ([[ROW], [ROW, ROW]], 2, 1, {}, "`P[1]` holds 2 actions: expected 1"),
        ("P", 2, 1, {}, "`P` is of type str: expected a table P[s][a]"),
        (b"P", 2, 1, {}, "`P` is of type bytes: expected a table P[s][a]"),
        ([[ROW], [5]], 2, 1, {}, "`P[1][0]` is missing or not a list of outcomes (expected 1 actions)"),
        ([[ROW], {1: ROW}], 2, 1, {}, "`P[1][0]` is missing or not a list of outcomes (expected 1 actions)"),
        (
            [[ROW], [[(1.0, 0, 0)]]],
            2,
            1,
            {},
            "`P[1][0][0]` is (1.0, 0, 0): expected (probability, next_state, reward, terminated)",
        ),
        (
            [[ROW], [["abcd"]]],
            2,
            1,
            {},
            "`P[1][0][0]` is 'abcd': expected (probability, next_state, reward, terminated)",
        ),
        (
            [[ROW], [[{1, 2, 3, 4}]]],
            2,
            1,
            {},
            "`P[1][0][0]` is {1, 2, 3, 4}: expected (probability, next_state, reward, terminated)",
        ),
        (
            [[[(True, 0, 0, 0)]], [ROW]],
            2,
            1,
            {},
            "`P[0][0][0]` has the probability True: expected a finite real number >= 0",
        ),
        (
            [[[("1", 0, 0, 0)]], [ROW]],
            2,
            1,
            {},
            "`P[0][0][0]` has the probability '1': expected a finite real number >= 0",
        ),
        (
            [[[(-0.5, 0, 0, 0)]], [ROW]],
            2,
            1,
            {},
            "`P[0][0][0]` has the probability -0.5: expected a finite real number >= 0",
        ),
        (
            [[[(float("nan"), 0, 0, 0)]], [ROW]],
            2,
            1,
            {},
            "`P[0][0][0]` has the probability nan: expected a finite real number >= 0",
        ),
        (
            [[[(1.0, 0.0, 0, 0)]], [ROW]],
            2,
            1,
            {},
            "`P[0][0][0]` has the next state 0.0: expected an integer state index",
        ),
        (
            [[[(1.0, True, 0, 0)]], [ROW]],
            2,
            1,
            {},
            "`P[0][0][0]` has the next state True: expected an integer state index",
        ),
        ([[[(1.0, -1, 0, 0)]], [ROW]], 2, 1, {}, "`P[0][0][0]` goes to state -1: expected 0 .. 1"),
        ([[ROW], [[(1.0, 2, 0, 0)]]], 2, 1, {}, "`P[1][0][0]` goes to state 2: expected 0 .. 1"),
        (OK, 2, 1, {"death": lambda *a: 2}, "`death` of `P[0][0][0]` returned 2: expected True or False"),
        (
            OK,
            2,
            1,
            {"death": lambda *a: None},
            "`death` of `P[0][0][0]` returned None: expected True or False",
        ),
        (
            OK,
            2,
            1,
            {"survival": lambda *a: 1.5},
            "`survival` of `P[0][0][0]` is 1.5: expected a real number in [0, 1]",
        ),
        (
            OK,
            2,
            1,
            {"survival": lambda *a: -0.1},
            "`survival` of `P[0][0][0]` is -0.1: expected a real number in [0, 1]",
        ),
        (
            OK,
            2,
            1,
            {"survival": lambda *a: True},
            "`survival` of `P[0][0][0]` is True: expected a real number in [0, 1]",
        ),
        (OK, 0, 1, {}, "`n_states` is 0: expected an integer >= 1"),
        (OK, 2, 1.0, {}, "`n_actions` is 1.0: expected an integer >= 1"),
        (OK, 2, True, {}, "`n_actions` is True: expected an integer >= 1"),
        (
            {0: {0: [(0.5, 1, 0, False)]}, 1: {0: ROW}},
            2,
            1,
            {},
            "`P[0][0]` sums to 0.5, not 1 (|error| 0.5) > atol 1e-12 (nothing is renormalised)",
        ),
        (
            {0: {0: ROW, 1: ROW}, 1: {0: ROW, 1: [(0.25, 0, 0, 0)]}},
            2,
            2,
            {},
            "`P[1][1]` sums to 0.25, not 1 (|error| 0.75) > atol 1e-12 (nothing is renormalised)",
        ),
    ],
)
def test_each_refusal_names_the_entry_and_its_value(table, n_s, n_a, kwargs, message):
    assert _refusal(table, n_s, n_a, **kwargs) == message


def test_a_probability_beyond_float64_is_refused():
    assert _refusal([[[(10**400, 0, 0, 0)]], [ROW]]).endswith(": expected a finite real number >= 0")


def test_survival_conditions_the_next_state_exactly():
    # from 0: 1/4 to the hole 2, 3/4 to 1 with survival 1/2 -> p = 3/8, P(1 | alive) = 1
    # from 1: 1/2 to 0 (survival 1/2), 1/2 to 1 (survival 1)  -> p = 3/4, P = (1/3, 2/3)
    table = {
        0: {0: [(0.25, 2, 0, False), (0.75, 1, -1, False)]},
        1: {0: [(0.5, 0, -1, False), (0.5, 1, 0, False)]},
        2: {0: [(1.0, 2, 0, True)]},
    }
    seen = []

    def survival(s, a, s2, reward, terminated):
        seen.append((s, a, s2, reward, terminated))
        return 0.5 if reward == -1 else 1

    model = from_transition_table(table, 3, 1, death=[2], survival=survival)
    assert model.survival[:, 0].tolist() == [0.375, 0.75, 0.0]
    assert model.dense_transitions()[0].tolist() == [[0.0, 1.0, 0.0], [1 / 3, 2 / 3, 0.0], [0.0, 0.0, 1.0]]
    assert seen == [(0, 0, 1, -1, False), (1, 0, 0, -1, False), (1, 0, 1, 0, False)]  # never the dead
    assert model.initial.tolist() == [1 / 3] * 3
    assert model.metadata["name"] == "gymnasium" and model.metadata["format"] == "gymnasium"


def test_a_callable_death_sees_each_outcome_and_true_or_1_kills():
    calls = []

    def death(s, a, s2, reward, terminated):
        calls.append((s, a, s2, reward, terminated))
        return np.bool_(terminated) if s == 0 else int(terminated)

    table = {0: {0: [(0.5, 0, 1, False), (0.5, 1, 2, True)]}, 1: {0: [(1.0, 1, 3, True)]}}
    model = from_transition_table(table, 2, 1, death=death, metadata={"extra": 7})
    assert calls == [(0, 0, 0, 1, False), (0, 0, 1, 2, True), (1, 0, 1, 3, True)]
    assert model.survival[:, 0].tolist() == [0.5, 0.0]
    assert model.dense_transitions()[0].tolist() == [[1.0, 0.0], [0.0, 1.0]]  # sure death keeps P
    assert model.metadata["extra"] == 7


def test_outcomes_listed_twice_add_up_and_death_may_be_an_array():
    table = {
        0: {0: [(0.25, 1, 0, False), (0.75, 1, 0, False)], 1: [(1.0, 0, 0, False)]},
        1: {0: [(1.0, 1, 0, True)], 1: [(0.5, 0, 0, False), (0.5, 1, 0, False)]},
    }
    model = from_transition_table(
        table, 2, 2, death=np.array([[1]]), initial=[1.0, 0.0], action_labels=["a", "b"]
    )
    assert model.dense_transitions().tolist() == [[[0.0, 1.0], [0.0, 1.0]], [[1.0, 0.0], [1.0, 0.0]]]
    assert model.survival.tolist() == [[0.0, 1.0], [0.0, 0.5]]
    assert model.initial.tolist() == [1.0, 0.0] and list(model.action_labels) == ["a", "b"]


class _Env:
    """A stand-in environment: ``unwrapped`` is itself, the attributes are the keywords."""

    def __init__(self, **attrs):
        self.__dict__.update(attrs)
        self.unwrapped = self

    def __repr__(self):
        return "<stand-in>"


def _spaces(n_s, n_a):
    return {"observation_space": SimpleNamespace(n=n_s), "action_space": SimpleNamespace(n=n_a)}


def _spec(name, version=1):
    return SimpleNamespace(name=name, id=f"{name}-v{version}")


def test_from_gymnasium_reads_the_table_the_spaces_and_the_initial_distribution():
    env = _Env(P=OK, initial_state_distrib=np.array([0.0, 1.0]), spec=_spec("Toy"), **_spaces(2, 1))
    model = from_gymnasium(env, death=[1])
    assert model.initial.tolist() == [0.0, 1.0] and model.survival[:, 0].tolist() == [0.0, 0.0]
    assert model.metadata["environment"] == "Toy-v1" and model.metadata["name"] == "Toy-v1"
    assert list(model.action_labels) == ["action 0"] and model.state_labels is None
    given = from_gymnasium(env, death=(), initial=[0.5, 0.5])
    assert given.initial.tolist() == [0.5, 0.5]
    plain = from_gymnasium(_Env(P=OK, **_spaces(2, 1)), death=())
    assert plain.initial.tolist() == [0.5, 0.5] and plain.metadata["environment"] == "_Env"


@pytest.mark.parametrize(
    ("env", "message"),
    [
        (
            _Env(P=None, **_spaces(2, 1)),
            "from_gymnasium(_Env): `env` <stand-in> has no `P` table (only toy-text style environments)",
        ),
        (_Env(P=OK), "from_gymnasium(_Env): `env` needs Discrete observation and action spaces"),
        (
            _Env(P=OK, spec=_spec("Toy"), **_spaces(0, 1)),
            "from_gymnasium(Toy-v1): `observation_space.n` is 0: expected an integer >= 1",
        ),
        (
            _Env(P=OK, **_spaces(2, 2.0)),
            "from_gymnasium(_Env): `action_space.n` is 2.0: expected an integer >= 1",
        ),
        (_Env(P=OK, **_spaces(3, 1)), "from_gymnasium(_Env): `P` holds 2 states: expected 3"),
    ],
)
def test_from_gymnasium_refusals_name_the_environment(env, message):
    with pytest.raises(FormatError, match=f"^{re.escape(message)}$"):
        from_gymnasium(env, death=())


def test_action_labels_in_their_order_of_preference():
    assert action_labels(_Env(action_labels=("x", 2)), 2) == ["x", "2"]
    assert action_labels(_Env(action_labels="xy", spec=_spec("Taxi", 3)), 6) == list(ACTION_NAMES["Taxi"])
    assert action_labels(_Env(action_labels=["x"]), 2) == ["action 0", "action 1"]
    assert action_labels(_Env(get_action_meanings=lambda: ["N", "S"]), 2) == ["N", "S"]

    def broken():
        raise RuntimeError("no meanings")

    assert action_labels(_Env(get_action_meanings=broken), 1) == ["action 0"]
    assert action_labels(_Env(get_action_meanings="LEFT"), 1) == ["action 0"]
    assert action_labels(_Env(spec=_spec("CliffWalking")), 4) == ["UP", "RIGHT", "DOWN", "LEFT"]
    assert action_labels(_Env(spec=_spec("FrozenLake8x8")), 4) == ["LEFT", "DOWN", "RIGHT", "UP"]
    assert action_labels(_Env(spec=_spec("CliffWalking")), 3) == ["action 0", "action 1", "action 2"]
    assert action_labels(_Env(), 0) == []


def test_the_toy_text_tables_of_action_names():
    assert ACTION_NAMES == {
        "FrozenLake": ("LEFT", "DOWN", "RIGHT", "UP"),
        "FrozenLake8x8": ("LEFT", "DOWN", "RIGHT", "UP"),
        "CliffWalking": ("UP", "RIGHT", "DOWN", "LEFT"),
        "CliffWalkingSlippery": ("UP", "RIGHT", "DOWN", "LEFT"),
        "Taxi": ("SOUTH", "NORTH", "EAST", "WEST", "PICKUP", "DROPOFF"),
    }


@pytest.mark.parametrize("name", ["FrozenLake", "FrozenLake8x8"])
def test_frozenlake_states_are_row_col_tile(name):
    desc = np.array([[b"S", b"F", b"H"], [b"F", b"F", b"G"]])
    labels = state_labels(_Env(spec=_spec(name), desc=desc), 6)
    assert labels.dtype.names == ("row", "col", "tile")
    assert [tuple(x) for x in labels.tolist()] == [
        (0, 0, "S"),
        (0, 1, "F"),
        (0, 2, "H"),
        (1, 0, "F"),
        (1, 1, "F"),
        (1, 2, "G"),
    ]
    as_text = state_labels(_Env(spec=_spec(name), desc=[["S", "G"]]), 2)
    assert as_text["tile"].tolist() == ["S", "G"] and as_text["col"].tolist() == [0, 1]
    assert state_labels(_Env(spec=_spec(name), desc=desc), 5) is None
    assert state_labels(_Env(spec=_spec(name), desc=desc.ravel()), 6) is None
    assert state_labels(_Env(spec=_spec(name)), 6) is None


@pytest.mark.parametrize("name", ["CliffWalking", "CliffWalkingSlippery"])
def test_cliffwalking_states_are_row_col(name):
    labels = state_labels(_Env(spec=_spec(name), shape=(2, 3)), 6)
    assert labels.dtype.names == ("row", "col")
    assert [tuple(x) for x in labels.tolist()] == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)]
    assert state_labels(_Env(spec=_spec(name), shape=(2, 3)), 7) is None
    assert state_labels(_Env(spec=_spec(name), shape=(6,)), 6) is None
    assert state_labels(_Env(spec=_spec(name)), 6) is None


def test_taxi_states_are_what_decode_gives():
    env = _Env(spec=_spec("Taxi", 3), decode=lambda s: iter((s, s + 1, 2 * s, np.int64(9))))
    labels = state_labels(env, 3)
    assert labels.dtype.names == ("taxi_row", "taxi_col", "passenger", "destination")
    assert [tuple(x) for x in labels.tolist()] == [(0, 1, 0, 9), (1, 2, 2, 9), (2, 3, 4, 9)]
    assert state_labels(_Env(spec=_spec("Taxi", 3)), 3) is None


def test_other_environments_have_no_state_labels():
    assert state_labels(_Env(spec=_spec("Blackjack"), shape=(2, 3)), 6) is None
    assert state_labels(_Env(shape=(2, 3)), 6) is None


def test_a_state_no_transition_enters_keeps_the_shape():
    table = {0: {0: [(1.0, 0, 0, False)]}, 1: {0: [(1.0, 0, 0, False)]}}
    model = from_transition_table(table, 2, 1, death=())
    assert model.transition_matrix.shape == (2, 2)
    assert model.dense_transitions()[0].tolist() == [[1.0, 0.0], [1.0, 0.0]]


def test_the_environments_action_labels_come_before_its_meanings():
    env = _Env(action_labels=["a", "b"], get_action_meanings=lambda: ["N", "S"])
    assert action_labels(env, 2) == ["a", "b"]
