"""Cassandra .POMDP files: the six public files load, and their values are the file's own."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from survival_em.formats import FormatError, load
from survival_em.formats.cassandra import from_cassandra, parse_cassandra, read_cassandra
from survival_em.mdp.planning import value_iteration
from survival_em.pomdp.belief_planning import belief_value_iteration

DATA = Path(__file__).resolve().parents[1] / "data"
FILES = ["tiger.95", "4x3.95", "hallway", "mini-hall2", "parr95.95", "1d.noisy"]
ROUNDED = {"1d.noisy"}  # 6-digit probabilities, rows off by 1e-6


def _read(name):
    return read_cassandra(DATA / f"{name}.POMDP", renormalize=name in ROUNDED)


@pytest.mark.parametrize("name", FILES)
def test_public_files_load(name):
    model = _read(name)
    raw = parse_cassandra((DATA / f"{name}.POMDP").read_text(), source=name)
    meta = model.metadata
    assert meta["format"] == "cassandra" and meta["file_states"] == list(raw.states)
    assert model.n_actions == len(raw.actions)
    assert model.n_observations == len(raw.observations) + 1     # + the start marker
    labels = model.state_labels
    # Start pairs carry b₀, are observed as "start"; every other pair is observed as its k.
    start = labels["observation"] == -1
    np.testing.assert_allclose(model.initial[start].sum(), 1.0, rtol=0, atol=1e-12)
    assert np.all(model.initial[~start] == 0)
    obs = model.observations.toarray()
    k = np.where(start, len(raw.observations), labels["observation"])
    assert np.all(obs[np.arange(model.n_states), k] == 1)


def _independent_optimum(raw, horizon):
    """max E[Σ_{t<T} R] by backward induction on the file's states, R and T (plain loops)."""
    trans, omat, rewards = raw.dense_transitions(), raw.dense_observations(), raw.rewards.dense()
    trans = trans / trans.sum(axis=2, keepdims=True)   # the same rescaling as renormalize=True
    omat = omat / omat.sum(axis=2, keepdims=True)
    start = raw.start / raw.start.sum()
    n_a, n_s, n_o = omat.shape
    r = np.zeros((n_s, n_a))
    for a in range(n_a):
        for s in range(n_s):
            r[s, a] = sum(trans[a, s, s2] * omat[a, s2, o] * rewards[a, s, s2, o]
                          for s2 in range(n_s) for o in range(n_o))
    v = np.zeros(n_s)
    for _ in range(horizon):
        v = np.max(r + np.einsum("asx,x->sa", trans, v), axis=1)
    return float(start @ v)


@pytest.mark.parametrize("name", FILES)
def test_fully_observed_optimum_plus_offset_is_the_files_total_reward(name):
    horizon = 12
    model = _read(name)
    raw = parse_cassandra((DATA / f"{name}.POMDP").read_text())
    ours = (value_iteration(model.fully_observed(), horizon).value
            + horizon * model.metadata["reward_offset"])
    expected = _independent_optimum(raw, horizon)
    assert ours == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_tiger_horizon_3_belief_optimum_is_pomdp_solves_2_72():
    # From the uniform belief: listen, listen (−2), then open the door the two agreeing
    # listens point away from (they agree with P 0.85² + 0.15² = 0.745, when the tiger
    # is behind the indicated door with P 0.85²/0.745) or listen (−1) when they disagree:
    # −2 + (0.85²·10 − 0.15²·100) − 0.255 = −2 + 7.225 − 2.25 − 0.255 = 2.72.
    model = read_cassandra(DATA / "tiger.95.POMDP")
    offset = model.metadata["reward_offset"]
    assert offset == 10.0
    for horizon, expected in ((1, -1.0), (2, -2.0), (3, 2.72)):
        value = belief_value_iteration(model, horizon).value + horizon * offset
        assert value == pytest.approx(expected, rel=1e-12)


def test_tiger_arrays_are_the_files():
    raw = parse_cassandra((DATA / "tiger.95.POMDP").read_text())
    assert raw.states == ("tiger-left", "tiger-right") and raw.discount == 0.95
    listen, left, right = 0, 1, 2
    trans, omat, rewards = raw.dense_transitions(), raw.dense_observations(), raw.rewards.dense()
    np.testing.assert_array_equal(trans[listen], np.eye(2))
    np.testing.assert_array_equal(trans[left], np.full((2, 2), 0.5))
    np.testing.assert_array_equal(omat[listen], [[0.85, 0.15], [0.15, 0.85]])
    assert np.all(rewards[listen] == -1)
    assert np.all(rewards[left, 0] == -100) and np.all(rewards[left, 1] == 10)
    assert np.all(rewards[right, 0] == 10) and np.all(rewards[right, 1] == -100)


def test_observation_follows_the_action_and_none_at_t0():
    model = read_cassandra(DATA / "tiger.95.POMDP")
    labels, dense = model.state_labels, model.dense_transitions()
    # From (tiger-left, start), listen: (tiger-left, heard left) w.p. 0.85.
    src = np.flatnonzero((labels["state"] == 0) & (labels["observation"] == -1))[0]
    dst = np.flatnonzero((labels["state"] == 0) & (labels["observation"] == 0))[0]
    assert dense[0, src, dst] == pytest.approx(0.85, abs=1e-15)
    assert model.observation_labels[-1] == "start"


SMALL = """
# comment
discount: 0.9
values: cost
states: a b c
actions: 2
observations: x y
start include: a c
T: * : * : a 1.0
T: 1 : b
0 0.5 0.5
O: *
uniform
O: 1 : c : x 1.0
O: 1 : c : y 0
R: * : * : * : * 2
R: 1 : b : c
5 7
"""


def test_grammar_wildcards_rows_costs_and_start_include():
    raw = parse_cassandra(SMALL)
    trans, omat, rewards = raw.dense_transitions(), raw.dense_observations(), raw.rewards.dense()
    np.testing.assert_array_equal(raw.start, [0.5, 0, 0.5])
    np.testing.assert_array_equal(trans[1, 1], [0, 0.5, 0.5])
    np.testing.assert_array_equal(trans[0, 1], [1, 0, 0])
    np.testing.assert_array_equal(omat[1, 2], [1, 0])
    np.testing.assert_array_equal(omat[0, 2], [0.5, 0.5])
    assert rewards[1, 1, 2, 0] == -5 and rewards[1, 1, 2, 1] == -7   # costs negated
    assert rewards[0, 0, 0, 0] == -2
    model = from_cassandra(raw)
    assert model.metadata["values"] == "cost"


@pytest.mark.parametrize(("start", "expected"), [
    ("start: b", [0, 1, 0]), ("start: uniform", [1 / 3] * 3),
    ("start exclude: a", [0, 0.5, 0.5]), ("start: 0.2 0.3 0.5", [0.2, 0.3, 0.5])])
def test_start_forms(start, expected):
    raw = parse_cassandra(SMALL.replace("start include: a c", start))
    np.testing.assert_allclose(raw.start, expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize(("edit", "message"), [
    (("T: 1 : b", "T: 1 : q"),
     r"line 10: unknown state 'q' \(the start state of `T: 1 :`; known: a, b, c\) \(column 8\)"),
    (("0 0.5 0.5", "0 0.5 zero"), r"line 11: `T: 1 : b`, number 3 of 3: 'zero' is not a number"),
    (("states: a b c", ""), r"`states:` must come before"),
    (("values: cost", "values: pain"), r"`values` is 'pain'"),
    (("O: 1 : c : y 0", "O: 1 : c : y 0\nbogus: 1"), r"unexpected 'bogus'"),
])
def test_syntax_errors_name_line_and_token(edit, message):
    with pytest.raises(FormatError, match=message):
        parse_cassandra(SMALL.replace(*edit))


def test_rows_that_do_not_sum_to_one():
    bad = SMALL.replace("0 0.5 0.5", "0 0.5 0.4")
    with pytest.raises(FormatError, match=r"the row `T: 1 : b` sums to 0\.9, not 1 \(\|error\| 0\.1\)"
                                          r" > atol 1e-12 \(nothing is renormalised\)$"):
        from_cassandra(parse_cassandra(bad))     # an error of 0.1 is not rounding: no hint
    with pytest.raises(FormatError, match=r"too far from 1 to be rounding"):
        from_cassandra(parse_cassandra(bad), renormalize=True)


def test_rounded_rows_need_renormalize_and_record_the_correction():
    path = DATA / "1d.noisy.POMDP"
    with pytest.raises(FormatError, match=r"sums to 0\.999999.*`renormalize=True`"):
        read_cassandra(path)
    model = load(path, renormalize=True)
    corrections = model.metadata["renormalized"]
    assert corrections["T"] == pytest.approx(1e-6, rel=1e-6)
    assert corrections["O"] == 0.0
    assert read_cassandra(DATA / "tiger.95.POMDP").metadata["renormalized"] is None
