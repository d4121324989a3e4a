"""The Cassandra door: sizes checked before they are trusted, one number syntax, sparse parsing
that agrees with a dense oracle, and messages that point the right way (issue 24, items 1-5)."""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from survival_em.core.resources import MemoryLimitError
from survival_em.formats import FormatError, load
from survival_em.formats._errors import FileTooLargeError
from survival_em.formats.cassandra import (
    expected_rewards,
    from_cassandra,
    parse_cassandra,
    read_cassandra,
)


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


# -- 1. sizes ------------------------------------------------------------------------------------
FIVE_LINES = "states: 200000\nactions: 50\nobservations: 50\nT: * identity\nO: * uniform\n"


def test_a_declared_200000_state_file_is_refused_instantly_without_allocating(tmp_path):
    path = tmp_path / "huge.POMDP"
    path.write_text(FIVE_LINES)
    start = time.process_time()
    with memory_cap(), pytest.raises(FileTooLargeError) as info:
        load(path)
    assert time.process_time() - start < 2.0
    message = str(info.value)
    assert message.startswith(f"`{path}`: ") and "S = 200000, A = 50, O = 50" in message
    assert "needed" in message and "more than the" in message
    # both kinds of refusal: the file is refused, and it is a run too large for the machine
    assert isinstance(info.value, FormatError) and isinstance(info.value, MemoryLimitError)


def test_declared_sizes_are_checked_before_start_allocates_them():
    text = "states: 1000000000000\nactions: 1\nobservations: 1\nstart: uniform\n"
    start = time.process_time()
    with memory_cap(), pytest.raises(FileTooLargeError, match=r"^`big` line|^`big`: its declared "
                                                                r"sizes \(S = 1000000000000"):
        parse_cassandra(text, source="big")
    assert time.process_time() - start < 2.0


def test_a_matrix_entry_longer_than_the_file_is_refused_before_it_is_allocated():
    # 100,000 states: a T matrix of 10¹⁰ numbers (75 GiB) cannot be in a 49-byte file
    text = "states: 100000\nactions: 1\nobservations: 1\nT: 0\n1 0 0\n"
    with memory_cap(), pytest.raises(FormatError, match=r"line 4: `T: 0` needs 10000000000 "
                                                        r"numbers: more than the whole file"):
        parse_cassandra(text)


def test_many_actions_cost_no_python_work_per_action():
    # 100,000 actions over 13 states: the model is 1.3M rows; nothing loops over the actions
    text = ("states: 13\nactions: 100000\nobservations: 1\nT: * identity\nO: * uniform\n"
            "R: 7 : * : * : * -1\n")
    start = time.process_time()
    model = from_cassandra(parse_cassandra(text))
    assert time.process_time() - start < 20.0
    assert model.n_actions == 100_000 and model.transition_matrix.nnz == 26 * 100_000
    assert model.metadata["reward_offset"] == 0.0 and model.survival[0, 7] == np.exp(-1.0)


def test_a_3000_state_uniform_file_is_refused_up_front_not_built_densely():
    # Legitimately dense: 3000 × 3000 × A non-zeros of T, and an augmented model of
    # 9000 states with 6000 non-zeros per row; under a 2 GiB cap the check refuses it at once
    # (the dense reader took 35 s and 5.6 GB, or raised numpy's MemoryError).
    text = "states: 3000\nactions: 2\nobservations: 2\nT: * uniform\nO: * uniform\n"
    start = time.process_time()
    with memory_cap(), pytest.raises(FileTooLargeError, match=r"T entries .*more than the"):
        from_cassandra(parse_cassandra(text))
    assert time.process_time() - start < 2.0


def test_a_dense_uniform_file_within_the_budget_is_built_sparse():
    model = from_cassandra(parse_cassandra("states: 300\nactions: 2\nobservations: 1\n"
                                           "T: * uniform\nO: * uniform\n"))
    assert model.n_states == 600 and model.transition_matrix.nnz == 600 * 2 * 300
    np.testing.assert_array_equal(model.transition_matrix.data, 1 / 300)


def _sparse_file(n_states: int) -> str:
    lines = [f"states: {n_states}", "actions: 2", "observations: 2", "T: * identity",
             "O: * : * : 0 1.0", "R: * : * : * : * -1", "R: 1 : * : * : 1 -2"]
    for s in range(n_states):
        lines += [f"T: 1 : {s} : {s} 0.5", f"T: 1 : {s} : {(s + 1) % n_states} 0.5",
                  f"O: 1 : {s} : 0 0.25", f"O: 1 : {s} : 1 0.75"]
    return "\n".join(lines) + "\n"


def test_a_large_sparse_file_loads_under_the_memory_cap():
    # 10,000 states: the dense reader needed (A, S, S) and (A, S, S, O) arrays (4.8 GB).
    text = _sparse_file(10_000)
    with memory_cap():
        model = from_cassandra(parse_cassandra(text))
    assert model.n_states == 10_000 + 10_000 + 10_000          # (s, 0), (s, 1), (s, start)
    assert model.transition_matrix.nnz == model.n_states * (1 + 4)
    # (s, k) under action 1: (s, 0) and (s+1, 0) w.p. 0.125, (s, 1) and (s+1, 1) w.p. 0.375
    labels = model.state_labels
    x = int(np.flatnonzero((labels["state"] == 7) & (labels["observation"] == -1))[0])
    row = model.transition_matrix[[x * 2 + 1]].toarray().ravel()
    got = {(int(labels["state"][y]), int(labels["observation"][y])): row[y]
           for y in np.flatnonzero(row)}
    assert got == {(7, 0): 0.125, (8, 0): 0.125, (7, 1): 0.375, (8, 1): 0.375}
    np.testing.assert_allclose(model.reward[x], [0.0, -2.0 * 0.75 - 0.25 - (-1.0)], rtol=0,
                               atol=1e-15)


# -- 2. numbers ----------------------------------------------------------------------------------
BASE = "states: 2\nactions: 1\nobservations: 1\nT: 0 : 0 : 0 {p}\nT: 0 : 0 : 1 0.5\n" \
       "T: 0 : 1 : 1 1.0\nO: * uniform\n"


@pytest.mark.parametrize(("text", "match"), [
    ("states: ²\nactions: 1\nobservations: 1\nT: * identity\n",
     r"line 1: `states:` is neither a count nor a name: '²' is not an integer in ASCII digits "
     r"\('²' holds U\+00B2 SUPERSCRIPT TWO.*\(column 9\)$"),
    ("states: ２\nactions: 1\nobservations: 1\nT: * identity\n",
     r"'２' holds U\+FF12 FULLWIDTH DIGIT TWO"),
    ("states: a.b c\nactions: 1\nobservations: 1\nT: * identity\n",
     r"line 1: `states:` lists 'a.b': a name is an ASCII letter"),
    (BASE.format(p="nan"), r"line 4: `T: 0 : 0 : 0`: 'nan' is not a number \(nan is refused"),
    (BASE.format(p="inf"), r"line 4: `T: 0 : 0 : 0`: 'inf' is not a finite number \(column 14\)"),
    (BASE.format(p="1e999"), r"'1e999' overflows float64"),
    (BASE.format(p="1_0"), r"'1_0' is not a number"),
    (BASE.format(p="0x1"), r"'0x1' is not a number"),
    (BASE.format(p="٠.5"), r"U\+0660 ARABIC-INDIC DIGIT ZERO"),
    (BASE.format(p="-0.5"), r"`T: 0 : 0 : 0`: '-0.5' is < 0: not a probability"),
    ("states: 2\nactions: 1\nobservations: 1\nT: ٠ identity\n",
     r"unknown action '٠' \(in `T:`; known: 0\).*U\+0660"),
    ("states: 2\nactions: 1\nobservations: 1\ndiscount: 0,9\n", r"'0,9' is not a number"),
])
def test_one_ascii_number_syntax_names_the_token_line_and_column(text, match):
    with pytest.raises(FormatError, match=match):
        from_cassandra(parse_cassandra(text))


@pytest.mark.parametrize("token", ["1", "1.0", "1.", ".5", "5e-1", "0.5e0", "+.5", "0.50"])
def test_the_numbers_cassandra_files_use_are_read(token):
    value = 0.5 if token not in ("1", "1.0", "1.") else 1.0
    raw = parse_cassandra("states: 1\nactions: 1\nobservations: 1\n"
                          f"T: 0 : 0 : 0 {token}\nR: 0 : 0 : 0 : 0 -2\nR: 0 : 0 : * : * 1e-3\n")
    assert raw.dense_transitions()[0, 0, 0] == value
    assert raw.rewards.dense()[0, 0, 0, 0] == 1e-3


# -- 4. messages -----------------------------------------------------------------------------------
def test_a_nan_row_of_a_hand_built_pomdp_names_the_file_row_not_an_augmented_index():
    raw = parse_cassandra(BASE.format(p="0.5"))
    bad = raw.transitions.copy()
    bad.data[0] = np.nan
    with pytest.raises(FormatError, match=r"^`x.POMDP`: the row `T: 0 : 0` at column 0 is nan"):
        from_cassandra(raw._replace(transitions=bad), source="x.POMDP")


@pytest.mark.parametrize(("p", "hint"), [("0.499999", True), ("0.4", False), ("1e308", False)])
def test_the_renormalize_hint_only_for_rows_within_rounding_of_one(p, hint):
    # 1e308 + 1e308 overflows: a row summing to inf is no rounding either
    text = BASE.format(p=p) + ("T: 0 : 0 : 1 1e308\n" if p == "1e308" else "")
    with pytest.raises(FormatError) as info:
        from_cassandra(parse_cassandra(text), source="r.POMDP")
    message = str(info.value)
    assert message.startswith("`r.POMDP`: the row `T: 0 : ")
    assert ("pass `renormalize=True`" in message) is hint
    if not hint:
        assert "nothing is renormalised" in message


def test_renormalize_refuses_rows_too_far_from_one():
    with pytest.raises(FormatError, match=r"too far from 1 to be rounding"):
        from_cassandra(parse_cassandra(BASE.format(p="0.4")), renormalize=True)
    model = from_cassandra(parse_cassandra(BASE.format(p="0.499999")), renormalize=True)
    assert model.metadata["renormalized"]["T"] == pytest.approx(1e-6, rel=1e-6)


REWARDS = "states: 2\nactions: 2\nobservations: 1\nT: 0 identity\nT: 1 : * : 1 1.0\n" \
          "O: * uniform\n"


def test_a_reward_of_minus_inf_is_sure_death_survival_exactly_zero():
    raw = parse_cassandra(REWARDS + "R: 1 : 0 : 1 : * -inf\nR: 0 : * : * : * 2\n"
                                    "R: 1 : 1 : 0 : * -inf\n")   # T = 0 there: never read
    model = from_cassandra(raw)
    r = expected_rewards(raw)
    np.testing.assert_array_equal(r, [[2.0, -np.inf], [2.0, 0.0]])
    assert model.metadata["reward_offset"] == 2.0
    labels = model.state_labels
    for x in range(model.n_states):
        s = labels["state"][x]
        assert model.survival[x, 1] == (0.0 if s == 0 else np.exp(-2.0))
        assert model.survival[x, 0] == 1.0


def test_a_reward_of_plus_inf_is_named_at_its_line_not_as_another_entrys_underflow():
    text = REWARDS + "R: 0 : * : * : * 1\nR: 1 : 1 : * : * inf\n"
    with pytest.raises(FormatError, match=r"^`<string>` line 8: `R: 1 : 1 : \* : \*`: 'inf': "
                                          r"a reward of \+inf has no survival probability"):
        parse_cassandra(text)


def test_costs_are_negated_and_a_cost_of_inf_is_sure_death():
    raw = parse_cassandra("values: cost\n" + REWARDS + "R: 1 : 0 : * : * inf\nR: 0 : * : * : * 3\n")
    model = from_cassandra(raw)
    assert model.metadata["reward_offset"] == 0.0                 # max R = −(smallest cost)
    assert set(np.unique(model.survival).tolist()) == {0.0, np.exp(-3.0), 1.0}
    with pytest.raises(FormatError, match=r"'-inf': a cost of −inf has no survival"):
        parse_cassandra("values: cost\n" + REWARDS + "R: 1 : 0 : * : * -inf\n")


def test_an_underflowing_reward_names_the_expected_reward_of_its_action_and_state():
    text = REWARDS + "R: 1 : 1 : * : * -800\n"
    with pytest.raises(FormatError, match=r"^`u`: the expected reward of `1` in `1` \(Σ T·O·R\) is "
                                          r"-800.0: R − max R = -800"):
        from_cassandra(parse_cassandra(text), source="u")


def test_a_missing_row_says_it_has_no_entries():
    with pytest.raises(FormatError, match=r"the row `O: 0 : 1` has no entries \(sums to 0"):
        from_cassandra(parse_cassandra("states: 2\nactions: 1\nobservations: 1\nT: 0 identity\n"
                                       "O: 0 : 0 : 0 1\n"))


def test_read_cassandra_checks_the_file_size_against_max_bytes(tmp_path):
    path = tmp_path / "t.POMDP"
    path.write_text(BASE.format(p="0.5"))
    with pytest.raises(FileTooLargeError, match=r"its text: about .* needed .*allowed by `max_bytes`"):
        read_cassandra(path, max_bytes=10)
    assert read_cassandra(path, max_bytes=float("inf")).n_states == 4


# -- the sparse parser against a dense oracle of the file's semantics ------------------------------------
PROBS = [0.0, 0.25, 0.5, 1.0, 0.1, 2.0]
REWARD_VALUES = [-3.0, 0.0, 1.5, 7.0, -np.inf]


@st.composite
def pomdp_files(draw, valid: bool = False):
    """(text, S, A, O, entries): random entries with wildcards, rows, matrices, uniform and
    identity, overwriting each other in file order."""
    n_s, n_a, n_o = (draw(st.integers(1, 4)) for _ in range(3))
    named = draw(st.booleans())
    names = {k: [f"{k[0]}{i}" for i in range(n)] if named else None
             for k, n in (("states", n_s), ("actions", n_a), ("observations", n_o))}
    cost = draw(st.booleans())
    entries = []
    kinds = "TOR"
    if valid:  # every T and O row a distribution: whole matrices first, then R entries
        for kind, cols in (("T", n_s), ("O", n_o)):
            for a in range(n_a):
                form = draw(st.sampled_from(["uniform", "matrix"] + (["identity"] if cols == n_s
                                                                      else [])))
                if form == "matrix":
                    rows = [draw(st.lists(st.integers(0, 4), min_size=cols, max_size=cols)
                                 .filter(lambda r: sum(r) > 0)) for _ in range(n_s)]
                    form = ("matrix", [[x / sum(r) for x in r] for r in rows])
                entries.append((kind, (a,), form))
        kinds = "R"
    for _ in range(draw(st.integers(0 if valid else 1, 8))):
        kind = draw(st.sampled_from(kinds))
        depth = draw(st.integers(1 if kind == "R" else 0, 3 if kind == "R" else 2))
        sizes = {"T": (n_a, n_s, n_s), "O": (n_a, n_s, n_o), "R": (n_a, n_s, n_s, n_o)}[kind]
        idx = tuple(draw(st.one_of(st.none(), st.integers(0, sizes[c] - 1)))
                    for c in range(depth + 1))
        given = len(sizes) - len(idx)
        values = REWARD_VALUES if kind == "R" else PROBS
        words = [] if kind == "R" or given == 0 else ["uniform"] + (
            ["identity"] if given == 2 and sizes[-1] == sizes[-2] else [])
        form = draw(st.sampled_from(words + ["numbers"]))
        if form == "numbers":
            shape = sizes[len(idx):]
            form = ("numbers", draw(st.lists(st.sampled_from(values), min_size=int(np.prod(shape)),
                                             max_size=int(np.prod(shape)))), shape)
        entries.append((kind, idx, form))
    lines = ["values: cost" if cost else "values: reward"]
    for key, n in (("states", n_s), ("actions", n_a), ("observations", n_o)):
        lines.append(f"{key}: {' '.join(names[key]) if names[key] else n}")
    axes = {"T": ("actions", "states", "states"), "O": ("actions", "states", "observations"),
            "R": ("actions", "states", "states", "observations")}
    for kind, idx, form in entries:
        toks = []
        for c, i in enumerate(idx):
            key = axes[kind][c]
            toks.append("*" if i is None else (names[key][i] if names[key] and draw(st.booleans())
                                               else str(i)))
        head = f"{kind}: " + " : ".join(toks)
        if isinstance(form, str):
            lines.append(f"{head} {form}" if draw(st.booleans()) else f"{head}\n{form}")
        else:
            sign = -1.0 if kind == "R" and cost else 1.0
            flat = np.ravel(form[1]) * sign
            text = " ".join("-inf" if v == -np.inf else "inf" if v == np.inf else repr(float(v))
                            for v in flat)
            lines.append(f"{head} {text}")
    return "\n".join(lines) + "\n", (n_s, n_a, n_o), entries


def _dense_oracle(sizes, entries):
    """T, O, R by numpy assignment in file order (pomdp-solve's semantics, no sparsity)."""
    n_s, n_a, n_o = sizes
    arrays = {"T": np.zeros((n_a, n_s, n_s)), "O": np.zeros((n_a, n_s, n_o)),
              "R": np.zeros((n_a, n_s, n_s, n_o))}
    for kind, idx, form in entries:
        arr = arrays[kind]
        sel = tuple(slice(None) if i is None else i for i in idx)
        rest = arr.shape[len(idx):]
        if form == "uniform":
            arr[sel] = 1.0 / rest[-1]
        elif form == "identity":
            arr[sel] = np.eye(rest[0])
        else:
            arr[sel] = np.reshape(np.asarray(form[1], dtype=float), rest)
    return arrays


@given(pomdp_files())
def test_sparse_entries_overwrite_as_the_dense_oracle_assigns(case):
    text, sizes, entries = case
    raw = parse_cassandra(text)
    oracle = _dense_oracle(sizes, entries)
    np.testing.assert_array_equal(raw.dense_transitions(), oracle["T"])
    np.testing.assert_array_equal(raw.dense_observations(), oracle["O"])
    np.testing.assert_array_equal(raw.rewards.dense(), oracle["R"])


@given(pomdp_files(valid=True))
def test_the_sparse_augmented_model_equals_the_dense_construction(case):
    text, (n_s, n_a, n_o), entries = case
    raw = parse_cassandra(text)
    oracle = _dense_oracle((n_s, n_a, n_o), entries)
    trans, omat, rew = oracle["T"], oracle["O"], oracle["R"]
    weight = trans[:, :, :, None] * omat[:, None, :, :]                      # (A, S, S', O)
    with np.errstate(invalid="ignore"):
        terms = np.where(weight > 0, weight * rew, 0.0)
    reward = terms.sum(axis=(2, 3)).T                                          # (S, A)
    reward[(np.isneginf(rew) & (weight > 0)).any(axis=(2, 3)).T] = -np.inf
    np.testing.assert_allclose(expected_rewards(raw), reward, rtol=1e-12, atol=1e-12)
    finite = np.isfinite(reward)
    model = from_cassandra(raw)
    pair_s, pair_o = np.nonzero((omat > 0).any(axis=0))
    start_s = np.flatnonzero(raw.start > 0)
    aug_s = np.r_[pair_s, start_s]
    dense = np.zeros((n_a, aug_s.size, aug_s.size))
    dense[:, :, :pair_s.size] = weight[:, aug_s][:, :, pair_s, pair_o]
    np.testing.assert_array_equal(model.dense_transitions(), dense)
    np.testing.assert_array_equal(model.state_labels["state"], aug_s)
    np.testing.assert_array_equal(model.state_labels["observation"],
                                  np.r_[pair_o, np.full(start_s.size, -1)])
    offset = reward[finite].max() if finite.any() else 0.0
    assert model.metadata["reward_offset"] == pytest.approx(offset, rel=1e-12, abs=1e-12)
    with np.errstate(divide="ignore"):
        np.testing.assert_allclose(model.reward, (reward - offset)[aug_s], rtol=1e-12, atol=1e-12)
    assert np.all(model.survival[np.isneginf((reward - offset)[aug_s])] == 0.0)
