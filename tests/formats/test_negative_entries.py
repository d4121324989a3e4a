"""Negative entries in every form a file can hold them (issue 24: "negative file entries never
fed"): Cassandra's single entries, rows, matrices and start vector, a Gymnasium table's
probability and next state, and each array of a saved .npz. Each is refused naming the entry;
-0.0 is zero, a probability like any other."""

from __future__ import annotations

import numpy as np
import pytest

import survival_em as se
from survival_em.core.errors import ModelError, ModelFileError
from survival_em.formats import FormatError
from survival_em.formats.cassandra import from_cassandra, parse_cassandra
from survival_em.formats.gymnasium import from_transition_table
from survival_em.formats.npz import load_model, save_model

HEAD = "states: 2\nactions: 1\nobservations: 2\n"
NEGATIVE = "is < 0: not a probability"


@pytest.mark.parametrize(("body", "message"), [
    ("T: 0 : 0\n1.5 -0.5\nT: 0 : 1\n0 1\nO: * uniform\n",
     f"line 5: `T: 0 : 0`, number 2 of 2: '-0.5' {NEGATIVE} (column 5)"),
    ("T: 0\n1 0\n-0.25 1.25\nO: * uniform\n",
     f"line 6: `T: 0`, number 3 of 4: '-0.25' {NEGATIVE} (column 1)"),
    ("T: 0 identity\nO: 0 : 1\n-1 2\nO: 0 : 0\n1 0\n",
     f"line 6: `O: 0 : 1`, number 1 of 2: '-1' {NEGATIVE} (column 1)"),
    ("T: 0 identity\nO: 0\n0.5 0.5\n2 -1\n", f"line 7: `O: 0`, number 4 of 4: '-1' {NEGATIVE} (column 3)"),
    ("T: 0 identity\nO: * uniform\nO: 0 : 1 : 0 -1e-300\n",
     f"line 6: `O: 0 : 1 : 0`: '-1e-300' {NEGATIVE} (column 14)"),
    ("start: -0.5 1.5\nT: 0 identity\nO: * uniform\n",
     f"line 4: `start:`, number 1 of 2: '-0.5' {NEGATIVE} (column 8)"),
])
def test_a_negative_cassandra_entry_is_refused_in_every_form(body, message):
    with pytest.raises(FormatError) as info:
        parse_cassandra(HEAD + body)
    assert str(info.value) == f"`<string>` {message}"


def test_minus_zero_is_a_probability_of_zero():
    raw = parse_cassandra(HEAD + "T: 0\n1 -0.0\n0 1\nO: 0\n1 0\n-0 1\n")
    np.testing.assert_array_equal(raw.dense_transitions(), [np.eye(2)])
    np.testing.assert_array_equal(raw.dense_observations(), [np.eye(2)])
    assert from_cassandra(raw).n_actions == 1


@pytest.mark.parametrize(("table", "death", "message"), [
    ({0: {0: [(1.5, 1, 0.0, False), (-0.5, 0, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, False)]}}, [],
     "`P[0][0][1]` has the probability -0.5: expected a finite real number >= 0"),
    ({0: {0: [(1.0, 1, -1.0, False)]}, 1: {0: [(1.0, -1, 0.0, False)]}}, [],
     "`P[1][0][0]` goes to state -1: expected 0 .. 1"),
    ({0: {0: [(1.0, 1, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, False)]}}, [-1],
     "`death` holds the state -1: the environment has the states 0 .. 1"),
])
def test_a_negative_gymnasium_entry_is_refused(table, death, message):
    with pytest.raises(FormatError) as info:
        from_transition_table(table, 2, 1, death=death)
    assert str(info.value) == f"from_transition_table: {message}"


FILE = r"^`path` '[^']*bad\.npz': "  # a value error of the arrays names the file first


@pytest.mark.parametrize(("key", "index", "value", "error", "message"), [
    ("tm_data", 0, -0.5, ModelError, FILE + r"`transitions\[0, 0, 0\]` is -0.5: probabilities are >= 0$"),
    ("survival", 1, -1.0, ModelError, FILE + r"`survival\[1\]` is -1.0: must lie in \[0, 1\]"),
    ("initial", 0, -1.0, ModelError, FILE + r"`initial\[0\]` is -1.0: probabilities are >= 0$"),
    ("tm_indices", 0, -1, ModelFileError, r": `tm` has index -1 at stored entry 0: expected 0 .. 1$"),
    ("tm_indptr", 1, -1, ModelFileError, r": `tm` has `indptr\[1\]` = -1 < `indptr\[0\]` = 0"),
])
def test_a_negative_npz_entry_is_refused_naming_it(key, index, value, error, message, tmp_path):
    model = se.SurvivalModel(np.array([[[0.5, 0.5], [0.0, 1.0]]]), np.array([0.5, 1.0]), np.array([1.0, 0.0]))
    save_model(model, tmp_path / "m.npz")
    arrays = dict(np.load(tmp_path / "m.npz"))
    arrays[key][index] = value
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(error, match=message):
        load_model(tmp_path / "bad.npz")
