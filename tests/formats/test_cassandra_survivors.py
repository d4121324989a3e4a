"""Cassandra door behaviour the mutation run of survival_em.formats.cassandra found untested
(issue 24, item 6): the size of the joint T·O predicted from the sparse patterns is the size of
the model built; every argument of read_cassandra reaches its stage (max_bytes to the parser
and to the model, rounding_atol); the refusals name the file, the row and the stage; the
expected reward of a row that overflows is named. The expected values come from the dense
arrays of the parsed file or from the model built."""

from __future__ import annotations

import re

import numpy as np
import pytest

from survival_em.core.resources import BYTES_PER_NONZERO, format_bytes
from survival_em.formats import FormatError
from survival_em.formats._errors import FileTooLargeError
from survival_em.formats.cassandra import (
    BYTES_PER_OUTCOME,
    _joint_rows,
    expected_rewards,
    from_cassandra,
    parse_cassandra,
    read_cassandra,
)

#: Three states, two actions with different T and O patterns, three observations.
MIXED = """states: 3
actions: 2
observations: 3
T: 0
0.5 0.5 0
0 0 1
1 0 0
T: 1
0 0 1
0.25 0.25 0.5
0 1 0
O: 0
1 0 0
0 0.5 0.5
0.2 0.3 0.5
O: 1
0 1 0
0 0 1
0.5 0.5 0
R: * : * : * : * 1
"""


#: MIXED with a third action (T identity, O of another pattern).
MIXED3 = MIXED.replace("actions: 2", "actions: 3") + "T: 2 identity\nO: 2\n0.5 0.5 0\n1 0 0\n0 0 1\n"


@pytest.mark.parametrize("text", [MIXED, MIXED3], ids=["A=2", "A=3"])
def test_the_joint_size_predicted_from_the_patterns_is_each_rows_count_of_outcomes(text):
    pomdp = parse_cassandra(text)
    n_a = len(pomdp.actions)
    trans, omat = pomdp.dense_transitions(), pomdp.dense_observations()     # (A, S, S), (A, S, O)
    joint = trans[:, :, :, None] * omat[:, None, :, :]                      # (A, S, S', O)
    expected = np.count_nonzero(joint.reshape(n_a * 3, -1), axis=1)
    got = _joint_rows(pomdp.transitions, pomdp.observation_probs, 3)
    assert got.dtype == np.int64 and got.tolist() == expected.tolist()


def test_the_budget_message_counts_the_transitions_the_model_then_has():
    pomdp = parse_cassandra(MIXED)
    model = from_cassandra(pomdp)
    with pytest.raises(FileTooLargeError, match=rf"^`<pomdp>`: its model \({model.n_states} states "
                                                rf"\(s, k\), {model.transition_matrix.nnz} "
                                                r"transitions\): about "):
        from_cassandra(pomdp, max_bytes=1)


def test_the_model_is_the_dense_joint_on_each_pair():
    pomdp = parse_cassandra(MIXED)
    model = from_cassandra(pomdp)
    trans, omat = pomdp.dense_transitions(), pomdp.dense_observations()
    labels = model.state_labels
    pair = {(int(s), int(o)): x for x, (s, o) in enumerate(labels.tolist())}
    dense = model.dense_transitions()                                      # (A, X, X)
    for x, (s, _) in enumerate(labels.tolist()):
        for a in range(2):
            want = np.zeros(model.n_states)
            for s2 in range(3):
                for o in range(3):
                    if trans[a, s, s2] * omat[a, s2, o] > 0:
                        want[pair[(s2, o)]] = trans[a, s, s2] * omat[a, s2, o]
            np.testing.assert_allclose(dense[a, x], want, rtol=0, atol=1e-15)


def test_an_expected_reward_that_overflows_names_its_row():
    # expected_rewards does not check the rows: T(·|0, 0) sums to 2, so 2 × 1e308 overflows.
    pomdp = parse_cassandra("states: 2\nactions: 1\nobservations: 1\nT: 0 : 0 : 0 1\n"
                            "T: 0 : 0 : 1 1\nT: 0 : 1 : 1 1\nO: * uniform\n"
                            "R: * : * : * : * 1e308\n")
    with pytest.raises(FormatError) as err:
        expected_rewards(pomdp)
    assert str(err.value) == ("`<pomdp>`: the expected reward of `R: 0 : 0` is inf: the sum "
                              "overflows float64; rescale the rewards")


def test_read_cassandra_names_a_file_it_cannot_read(tmp_path):
    for path in (tmp_path / "missing.POMDP", tmp_path):
        with pytest.raises(FormatError, match=rf"^`path` {re.escape(repr(str(path)))}: cannot be "
                                              r"read as text \("):
            read_cassandra(path)
    binary = tmp_path / "latin.POMDP"
    binary.write_bytes(b"states: 2 \xe9\n")
    with pytest.raises(FormatError, match=rf"^`path` {re.escape(repr(str(binary)))}: cannot be "
                                          r"read as text \(.*utf-8"):
        read_cassandra(binary)


def test_the_text_budget_names_the_file_and_what_it_holds(tmp_path):
    path = tmp_path / "t.POMDP"
    path.write_text(MIXED)
    with pytest.raises(FileTooLargeError, match=rf"^`{re.escape(str(path))}`: its text: about .* "
                                                r"needed \(the text and the entries read from it "):
        read_cassandra(path, max_bytes=10)


def _uniform(n_s, n_o):
    return (f"states: {n_s}\nactions: 2\nobservations: {n_o}\nT: * uniform\nO: * uniform\n"
            "R: * : * : * : * 1\n")


def test_read_cassandra_hands_max_bytes_to_the_parser_and_to_the_model(tmp_path):
    big = tmp_path / "big.POMDP"
    big.write_text("states: 3000000\nactions: 1\nobservations: 1\nT: * identity\n")
    with pytest.raises(FileTooLargeError, match=rf"^`{re.escape(str(big))}`: .*allowed by "
                                                r"`max_bytes`"):
        read_cassandra(big, max_bytes=1e6)          # the declared sizes, not the 60-byte text
    wide = tmp_path / "wide.POMDP"
    wide.write_text(_uniform(12, 12))    # 144 pairs and 12 start pairs, 144 outcomes a row
    n_pairs = 12 * 12 + 12
    with pytest.raises(FileTooLargeError, match=rf": its model \({n_pairs} states \(s, k\), "
                                                rf"{n_pairs * 2 * 144} transitions\)"):
        read_cassandra(wide, max_bytes=1e6)
    assert read_cassandra(wide, max_bytes=float("inf")).transition_matrix.nnz == n_pairs * 2 * 144


def test_read_cassandra_hands_rounding_atol_to_renormalize(tmp_path):
    path = tmp_path / "r.POMDP"
    path.write_text("states: 2\nactions: 1\nobservations: 1\nT: 0 : 0 : 0 0.5\n"
                    "T: 0 : 0 : 1 0.5005\nT: 0 : 1 : 1 1\nO: * uniform\n")   # off by 5e-4
    with pytest.raises(FormatError, match=r"sum"):
        read_cassandra(path, renormalize=True)      # beyond the default rounding_atol 1e-4
    model = read_cassandra(path, renormalize=True, rounding_atol=1e-3)
    assert model.metadata["renormalized"]["T"] == pytest.approx(5e-4, rel=1e-9)


TWO = "states: 2\nactions: 2\nobservations: 2\n"


def test_rows_within_atol_whose_joint_is_not_are_refused_as_the_joint_row():
    # T(·|1, 1) and O(·|1, 1) each sum to 1 + e, e = 0.9e-12 (within atol 1e-12); the joint row
    # sums to 0.5·O(·|0, 1) + (0.5 + e)·O(·|1, 1) = 0.5 + (0.5 + e)(1 + e) = 1 + 1.5e + e².
    e = repr(0.5 + 0.9e-12)
    text = (TWO + f"T: * : 0 : 0 1\nT: 0 : 1 : 1 1\nT: 1 : 1 : 0 0.5\nT: 1 : 1 : 1 {e}\n"
            f"O: * : 0 : 0 1\nO: 0 : 1 : 1 1\nO: 1 : 1 : 0 0.5\nO: 1 : 1 : 1 {e}\n")
    with pytest.raises(FormatError) as err:
        from_cassandra(parse_cassandra(text))
    assert str(err.value) == ("`<pomdp>`: the joint row T(·|1, 1)·O(·|·, 1) sums to "
                              "1.00000000000135, not 1 (|error| 1.35e-12); the row looks rounded: "
                              "pass `renormalize=True` (--renormalize) to rescale every row by its "
                              "sum (|error| <= 0.0001)")


def test_an_observation_row_off_one_is_refused_naming_the_file_and_renormalized_on_request():
    text = TWO + "T: * identity\nO: * : * : 0 0.5\nO: * : * : 1 0.50005\n"
    with pytest.raises(FormatError, match=r"^`<pomdp>`: the row `O: 0 : 0` sums to 1\.0000499"):
        from_cassandra(parse_cassandra(text))
    model = from_cassandra(parse_cassandra(text), renormalize=True)
    assert model.metadata["renormalized"]["O"] == pytest.approx(5e-5, rel=1e-6)
    assert model.metadata["renormalized"]["T"] == 0.0


def test_renormalized_transitions_keep_every_state_when_none_enters_the_last():
    # No row moves to state 2 (only the start does): the rescaled T keeps its 3 columns.
    text = ("states: 3\nactions: 1\nobservations: 1\nstart: 0 0 1\nT: 0 : 0 : 0 1.00005\n"
            "T: 0 : 1 : 0 1\nT: 0 : 2 : 1 1\nO: * uniform\n")
    model = from_cassandra(parse_cassandra(text), renormalize=True)
    assert model.metadata["renormalized"]["T"] == pytest.approx(5e-5, rel=1e-6)
    # the pairs (s', o0) of every s' (O is given for each) and the start pair (2, start)
    assert model.state_labels.tolist() == [(0, 0), (1, 0), (2, 0), (2, -1)]
    np.testing.assert_array_equal(model.dense_transitions()[0],
                                  [[1, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 1, 0, 0]])


def test_only_states_of_positive_start_probability_get_a_start_pair():
    model = from_cassandra(parse_cassandra(MIXED.replace("observations: 3\n",
                                                         "observations: 3\nstart: 0 1 0\n")))
    labels = model.state_labels
    assert labels[labels["observation"] == -1].tolist() == [(1, -1)]
    assert model.initial[labels["observation"] == -1].tolist() == [1.0]


@pytest.mark.parametrize(("start", "message"), [
    ([1.5, -0.5], "`<pomdp>`: `start:` entry 1 is -0.5: a probability must be finite and >= 0 (< 0)"),
    ([0.5, np.nan], "`<pomdp>`: `start:` entry 1 is nan: a probability must be finite and >= 0 "
                    "(not finite)"),
    ([0.5, 0.6], "`<pomdp>`: `start:` sums to 1.1, not 1 (|error| 0.1) > atol 1e-12 (nothing is "
                 "renormalised)"),
])
def test_a_hand_built_start_is_checked_by_entry_and_sum(start, message):
    pomdp = parse_cassandra(TWO + "T: * identity\nO: * uniform\n")
    with pytest.raises(FormatError) as err:
        from_cassandra(pomdp._replace(start=np.array(start)))
    assert str(err.value) == message


def test_a_rounded_start_is_rescaled_within_the_rounding_atol_given():
    text = TWO + "start: 0.5 0.5005\nT: * identity\nO: * uniform\n"
    with pytest.raises(FormatError, match=r"too far from 1 to be rounding"):
        from_cassandra(parse_cassandra(text), renormalize=True)
    model = from_cassandra(parse_cassandra(text), renormalize=True, rounding_atol=1e-3)
    assert model.metadata["renormalized"]["start"] == pytest.approx(5e-4, rel=1e-9)
    start = model.state_labels["observation"] == -1
    np.testing.assert_allclose(model.initial[start], [0.5 / 1.0005, 0.5005 / 1.0005], rtol=1e-15)


def test_with_renormalize_a_joint_row_off_one_is_refused_without_the_hint():
    # T and O are within atol (nothing to rescale), so renormalize=True cannot mend the joint.
    e = repr(0.5 + 0.9e-12)
    text = (TWO + f"T: * : 0 : 0 1\nT: 0 : 1 : 1 1\nT: 1 : 1 : 0 0.5\nT: 1 : 1 : 1 {e}\n"
            f"O: * : 0 : 0 1\nO: 0 : 1 : 1 1\nO: 1 : 1 : 0 0.5\nO: 1 : 1 : 1 {e}\n")
    with pytest.raises(FormatError) as err:
        from_cassandra(parse_cassandra(text), renormalize=True)
    assert str(err.value) == ("`<pomdp>`: the joint row T(·|1, 1)·O(·|·, 1) sums to "
                              "1.00000000000135, not 1 (|error| 1.35e-12) > atol 1e-12 (nothing is "
                              "renormalised)")


def test_the_model_budget_counts_transitions_outcomes_and_per_state_tables():
    pomdp = parse_cassandra(MIXED)
    model = from_cassandra(pomdp)
    trans, omat = pomdp.dense_transitions(), pomdp.dense_observations()
    outcomes = np.count_nonzero(trans[:, :, :, None] * omat[:, None, :, :])   # (a, s, s', o) > 0
    terms = {"transitions": model.transition_matrix.nnz * BYTES_PER_NONZERO,
             "rewards on reachable outcomes": outcomes * BYTES_PER_OUTCOME,
             "per state tables": model.n_states * (40 * 2 + 64)}   # 40 bytes an action + 64
    total = sum(terms.values())
    parts = ", ".join(f"{k} {format_bytes(v)}" for k, v in terms.items())
    with pytest.raises(FileTooLargeError) as err:
        from_cassandra(pomdp, max_bytes=total - 1)
    assert str(err.value) == (f"`<pomdp>`: its model ({model.n_states} states (s, k), "
                              f"{model.transition_matrix.nnz} transitions): about "
                              f"{format_bytes(total)} needed ({parts}), more than the "
                              f"{format_bytes(total - 1)} allowed by `max_bytes`")
    assert from_cassandra(pomdp, max_bytes=total).n_states == model.n_states


def test_the_metadata_names_the_file_and_the_mapping(tmp_path):
    path = tmp_path / "m.POMDP"
    path.write_text("discount: 0.9\nvalues: reward\n" + MIXED)
    model = read_cassandra(path)
    meta = model.metadata
    assert list(model.action_labels) == ["0", "1"]
    assert list(model.observation_labels) == ["0", "1", "2", "start"]
    expected = {"name": "m.POMDP", "format": "cassandra", "source": str(path), "discount": 0.9,
                "values": "reward", "file_states": ["0", "1", "2"], "file_actions": ["0", "1"],
                "file_observations": ["0", "1", "2"], "renormalized": None, "reward_offset": 1.0,
                "mapping": "state (s, k): the file's state s and the observation k received on "
                           "entering it (-1: start, t = 0); survival exp(R(s,a) - reward_offset)"}
    assert {k: meta[k] for k in expected} == expected


def test_an_underflowing_survival_names_its_action_then_its_state():
    text = ("states: s0 s1 s2\nactions: go\nobservations: 1\nT: * identity\nO: * uniform\n"
            "R: go : s2 : * : * -800\n")
    with pytest.raises(FormatError, match=r"^`<pomdp>`: the expected reward of `go` in `s2` "
                                          r"\(Σ T·O·R\) is -800\.0"):
        from_cassandra(parse_cassandra(text))


def test_atol_reaches_the_model_as_well_as_the_door():
    text = ("states: 2\nactions: 1\nobservations: 1\nT: 0 : 0 : 0 0.5\n"
            f"T: 0 : 0 : 1 {0.5 + 1e-9!r}\nT: 0 : 1 : 1 1\nO: * uniform\n")
    with pytest.raises(FormatError, match=r"sums to 1\.000000001"):
        from_cassandra(parse_cassandra(text))
    model = from_cassandra(parse_cassandra(text), atol=1e-6)
    np.testing.assert_array_equal(model.dense_transitions()[0][0], [0.5, 0.5 + 1e-9, 0.0, 0.0])


def test_parse_cassandra_checks_the_declared_sizes_against_max_bytes():
    text = "states: 3000000\nactions: 1\nobservations: 1\nT: * identity\n"
    with pytest.raises(FileTooLargeError, match=r"allowed by `max_bytes`"):
        parse_cassandra(text, max_bytes=1e6)


def test_rewards_at_points_of_any_shape_are_the_dense_rewards_there():
    pomdp = parse_cassandra(MIXED.replace("R: * : * : * : * 1\n",
                                          "R: * : * : * : * 1\nR: 1 : 2 : * : * 3\n"
                                          "R: 0 : * : 1 : 2 -2\n"))
    dense = pomdp.rewards.dense()
    a, s, s2, o = (np.array(x).reshape(2, 3) for x in
                   ([0, 1, 1, 0, 0, 1], [0, 2, 2, 1, 2, 0], [1, 0, 2, 1, 0, 0], [2, 1, 0, 2, 0, 1]))
    got = pomdp.rewards.at(a, s, s2, o)
    assert got.shape == (2, 3)
    np.testing.assert_array_equal(got, dense[a, s, s2, o])
    assert set(got.ravel().tolist()) == {1.0, 3.0, -2.0}


def test_a_file_without_discount_has_none_and_a_keyword_without_colon_is_named():
    body = "states: 2\nactions: 1\nobservations: 1\nT: * identity\nO: * uniform\n"
    assert parse_cassandra(body).discount is None
    assert parse_cassandra("discount: 0.5\n" + body).discount == 0.5
    with pytest.raises(FormatError, match=r"^`<string>` line 1: expected ':' after 'discount', "
                                          r"found '0\.9' \(column 10\)$"):
        parse_cassandra("discount 0.9\n" + body)


def test_start_with_one_integer_is_a_state_index_from_two_states_on():
    body = "actions: 1\nobservations: 1\nT: * identity\nO: * uniform\n"
    assert parse_cassandra("states: 2\nstart: 1\n" + body).start.tolist() == [0.0, 1.0]
    assert parse_cassandra("states: 3\nstart: 2\n" + body).start.tolist() == [0.0, 0.0, 1.0]
    assert parse_cassandra("states: 1\nstart: 1\n" + body).start.tolist() == [1.0]


def test_an_entry_whose_value_lies_past_the_tokenizers_chunk_is_read():
    # The tokenizer reads CHUNK characters at a time, up to a newline: with the value of
    # `T: 0 : 1 : 0` on the next line just past that newline, the entry is read across chunks.
    from survival_em.formats._numbers import Tokens

    head = "states: 2\nactions: 1\nobservations: 1\nT: 0 : 0 : 0 1\n"
    entry = "T: 0 : 1 : 0\n0.25\nT: 0 : 1 : 1 0.75\nO: * uniform\n"
    pad = Tokens.CHUNK - len(head) - len("T: 0 : 1 : 0") + 1
    lines = "".join(f"# {'x' * 60}\n" for _ in range(pad // 63))
    lines += "#" + "x" * (pad - len(lines) - 2) + "\n"
    text = head + lines + entry
    assert text.index("\n", Tokens.CHUNK) == len(head) + len(lines) + len("T: 0 : 1 : 0")
    pomdp = parse_cassandra(text)
    np.testing.assert_array_equal(pomdp.dense_transitions()[0], [[1.0, 0.0], [0.25, 0.75]])
