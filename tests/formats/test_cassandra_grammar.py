"""The ``.POMDP`` grammar's refusals, word for word (file, line, entry, token, column), its
budget checks at their boundaries, and the counts and forms of the preamble
(survival_em.formats._cassandra_parse; issue 24, item 6: mutation testing)."""

import numpy as np
import pytest

from survival_em.formats import FormatError
from survival_em.formats._cassandra_parse import MAX_INDEX_SPACE, parse_entries
from survival_em.formats._errors import FileTooLargeError
from survival_em.formats.cassandra import parse_cassandra

SIZES = "states: 2\nactions: 1\nobservations: 1\n"


def _refusal(text, max_bytes=float("inf")):
    with pytest.raises(FormatError) as err:
        parse_entries(text, "f", max_bytes)
    return str(err.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("discount 0.9\n", "line 1: expected ':' after 'discount', found '0.9' (column 10)"),
        ("discount", "line 1: the file ends where ':' after 'discount' was expected (column 9)"),
        ("states:\nactions: 1\n", "line 1: `states:` lists nothing (column 7)"),
        ("states: 0\n", "line 1: `states` is 0: expected at least 1 (column 9)"),
        (
            "states: 3x\n",
            "line 1: `states:` is neither a count nor a name: '3x' is not an integer in ASCII "
            "digits; a name starts with an ASCII letter (column 9)",
        ),
        (
            "states: a 3\n",
            "line 1: `states:` lists '3': a name is an ASCII letter followed by letters, "
            "digits, '_' or '-' (a count is alone: `states: 3`) (column 11)",
        ),
        ("states: a b a\n", "line 1: `states:` repeats the name 'a' (column 13)"),
        (
            "states: 3 a\n",
            "line 1: `states:` lists '3': a name is an ASCII letter followed by letters, "
            "digits, '_' or '-' (a count is alone: `states: 3`) (column 9)",
        ),
        (
            "discount: x\n",
            "line 1: `discount`: 'x' is not a number (expected e.g. 1, 0.25, .5, 1e-3, -2) (column 11)",
        ),
        (
            "states: 2\nobservations: 1\n",
            "line 2: `actions:` must come before the first T:/O:/R: entry (column 15)",
        ),
        (
            "states: 2\nactions: 1\n",
            "line 2: `observations:` must come before the first T:/O:/R: entry (column 10)",
        ),
        (
            SIZES + "R: 0 : 0 : z : 0 1\n",
            "line 4: unknown state 'z' (the end state of `R: 0 : 0 :`; known: 0, 1) (column 12)",
        ),
        (
            SIZES + "R: 0 : 0 : 1 : z 1\n",
            "line 4: unknown observation 'z' (in `R: 0 : 0 : 1 :`; known: 0) (column 16)",
        ),
        ("discount: 1.5\n", "line 1: `discount` is 1.5: expected 0 <= γ <= 1 (column 11)"),
        ("discount: -0.25\n", "line 1: `discount` is -0.25: expected 0 <= γ <= 1 (column 11)"),
        ("values: pain\n", "line 1: `values` is 'pain': expected reward or cost (column 9)"),
        ("values:", "line 1: the file ends where reward or cost was expected (column 8)"),
        (SIZES + "T: z identity\n", "line 4: unknown action 'z' (in `T:`; known: 0) (column 4)"),
        (
            "states: 10\nactions: 1\nobservations: 1\nT: 0 : 12 identity\n",
            "line 4: unknown state '12' (the start state of `T: 0 :`; known: 0, 1, 2, 3, 4, 5, 6, 7, …) "
            "(column 8)",
        ),
        (
            "states: a b c d e f g h\nactions: 1\nobservations: 1\nT: 0 : z uniform\n",
            "line 4: unknown state 'z' (the start state of `T: 0 :`; known: a, b, c, d, e, f, g, h) "
            "(column 8)",
        ),
        (
            "states: a b c d e f g h i\nactions: 1\nobservations: 1\nT: 0 : a : z 1\n",
            "line 4: unknown state 'z' (the end state of `T: 0 : a :`; known: a, b, c, d, e, f, g, h, …) "
            "(column 12)",
        ),
        (
            SIZES + "O: 0 : 1 : z 1\n",
            "line 4: unknown observation 'z' (in `O: 0 : 1 :`; known: 0) (column 12)",
        ),
        (
            "states: a b c\nstart include: a z\n",
            "line 2: unknown state 'z' (in `start include:`; known: a, b, c) (column 18)",
        ),
        ("states: a b c\nstart exclude: *\n", "line 2: `start exclude:` leaves no start state (column 16)"),
        ("states: 2\nstart include: \n", "line 2: `start include:` leaves no start state (column 14)"),
        (
            "states: 2\nstart exclude",
            "line 2: the file ends where ':' after 'start exclude' was expected (column 14)",
        ),
        (
            "states: 2\ndiscount: 0.5\nstart 0.5\n",
            "line 3: expected ':' after 'start', found '0.5' (column 7)",
        ),
        (
            "states: 2\nstart: 0.5",
            "line 2: the file ends where number 2 of the 2 of `start:` was expected (column 11)",
        ),
        ("start: uniform\n", "line 1: `states:` must come before the first T:/O:/R: entry (column 1)"),
        (
            "states: 2\nactions: 1\nT: 0 identity\n",
            "line 3: `observations:` must come before the first T:/O:/R: entry (column 1)",
        ),
        (SIZES + "R: 0 5\n", "line 4: expected ':' and a start state after `R: 0` (column 4)"),
        (
            "states: 2\nactions: 1\nobservations: 3\nO: 0 identity\n",
            "line 4: `O: 0`: `identity` is not a square matrix here (2×3) (column 6)",
        ),
        (
            SIZES + "T: 0 : 0 identity\n",
            "line 4: `T: 0 : 0`: `identity` is not a square matrix here (2) (column 10)",
        ),
        (
            SIZES + "T: 0 identity\ndiscount: 0.5\n",
            "line 5: unexpected 'discount' (expected discount, values, states, actions, observations, start, "
            "T, O, R) (column 1)",
        ),
        (SIZES, "line 4: no T:, O: or R: entries (column 1)"),
        (
            SIZES + "T: 0 : 0",
            "line 4: the file ends where number 1 of the 2 of `T: 0 : 0` was expected (column 9)",
        ),
        (
            SIZES + "T: 0 : 0 : 1 :\n",
            "line 4: `T: 0 : 0 : 1`: ':' is not a number (expected e.g. 1, 0.25, .5, 1e-3, -2) (column 14)",
        ),
        (
            SIZES + "R: 0 : 0 : 0 : 0 inf\n",
            "line 4: `R: 0 : 0 : 0 : 0`: 'inf': a reward of +inf has no survival probability exp(R − max R) "
            "(a reward of −inf is sure death, survival 0) (column 18)",
        ),
        (
            "values: cost\n" + SIZES + "R: 0 : 0 : 0 : 0 -inf\n",
            "line 5: `R: 0 : 0 : 0 : 0`: '-inf': a cost of −inf has no survival probability exp(R − max R) "
            "(a reward of −inf is sure death, survival 0) (column 18)",
        ),
    ],
)
def test_each_refusal_names_file_line_entry_token_and_column(text, message):
    assert _refusal(text) == f"`f` {message}"


@pytest.mark.parametrize("discount", ["0", "1", "0.5"])
def test_a_discount_from_0_to_1_is_read(discount):
    assert parse_entries(f"discount: {discount}\n{SIZES}T: * identity\n", "f", None).discount == float(
        discount
    )


@pytest.mark.parametrize(("values", "reward"), [("reward", -2.5), ("cost", 2.5)])
def test_values_cost_negates_and_reward_keeps(values, reward):
    raw = parse_cassandra(f"values: {values}\n{SIZES}T: * identity\nO: * uniform\nR: 0 : 1 : * : * -2.5\n")
    assert raw.values == values
    assert raw.rewards.dense()[0, :, :, 0].tolist() == [[0.0, 0.0], [reward, reward]]


def test_minus_inf_is_a_reward_and_plus_inf_a_cost():
    assert parse_cassandra(SIZES + "R: 0 : 0 : 0 : 0 -inf\n").rewards.dense()[0, 0, 0, 0] == -np.inf
    raw = parse_cassandra("values: cost\n" + SIZES + "R: 0 : 0 : 0 : 0 inf\n")
    assert raw.rewards.dense()[0, 0, 0, 0] == -np.inf


@pytest.mark.parametrize(
    ("preamble", "start"),
    [
        ("states: 3\nstart: 1\n", [0.0, 1.0, 0.0]),  # an index before the next keyword
        ("states: 1\nstart: 1\n", [1.0]),  # S = 1: a probability vector
        ("states: 3\nstart: 0 1 0\n", [0.0, 1.0, 0.0]),
        ("states: a b c\nstart: c\n", [0.0, 0.0, 1.0]),
        ("states: a b c\nstart include: a c\n", [0.5, 0.0, 0.5]),
        ("states: a b c\nstart exclude: b\n", [0.5, 0.0, 0.5]),
        ("states: a b c\nstart include: *\n", [1 / 3] * 3),
        ("states: 4\nstart: uniform\n", [0.25] * 4),
        ("states: 4\n", [0.25] * 4),
    ],
)
def test_start_forms(preamble, start):
    raw = parse_entries(preamble + "actions: 1\nobservations: 1\nT: * identity\n", "f", None)
    assert raw.start.tolist() == start


def test_a_start_index_at_the_end_of_the_file_is_one_state():
    text = "states: 3\nactions: 1\nobservations: 1\nT: * identity\n"
    # the lone index is read as a state when nothing follows it (the file then lacks entries)
    with pytest.raises(FormatError, match=r"line 4: unknown state '3'"):
        parse_entries("states: 3\nactions: 1\nobservations: 1\nstart: 3", "f", None)
    assert parse_entries(text.replace("T: *", "start: 2\nT: *"), "f", None).start.tolist() == [0, 0, 1]


def test_names_and_counts_are_the_files():
    raw = parse_entries("states: a b-2 c_3\nactions: 2\nobservations: yes no\nT: 1 : 2 : b-2 1\n", "f", None)
    assert (raw.states, raw.actions, raw.observations) == (("a", "b-2", "c_3"), ("0", "1"), ("yes", "no"))
    # a named state is also its index
    assert parse_cassandra(
        "states: a b c\nactions: 1\nobservations: 1\nT: 0 : 2 : 1 1\n"
    ).dense_transitions()[0, 2].tolist() == [0.0, 1.0, 0.0]


# -- the budget: declared sizes, then the entries as written -------------------------------------
BUDGET_FILE = SIZES + "T: 0 identity\nO: 0 uniform\n"


def test_declared_sizes_within_the_budget_at_its_boundary():
    # T and O 2·A·S·128 = 512, survival model (S + 1)·A·64 = 192, names 4 counted · 128 = 512
    assert len(parse_entries(BUDGET_FILE, "f", 1216).states) == 2
    with pytest.raises(FileTooLargeError) as err:
        parse_entries(BUDGET_FILE, "f", 1215)
    assert str(err.value) == (
        "`f`: its declared sizes (S = 2, A = 1, O = 1): about 1.2 KiB needed (T and O entries "
        "(at least A·S non-zeros of each) 512 B, the survival model (at least (S + 1)·A transitions) "
        "192 B, names 512 B), more than the 1.2 KiB allowed by `max_bytes`"
    )


def test_entries_within_the_budget_at_its_boundary():
    # named sizes cost no name bytes: declared 704; entries T 4·128 + O 2·128 + 192 = 960
    text = "states: a b\nactions: x\nobservations: y\nT: 0 identity\nT: 0 identity\nO: 0 uniform\n"
    assert parse_entries(text, "f", 960).entries["T"].nonzeros_written() == 4.0
    with pytest.raises(FileTooLargeError) as err:
        parse_entries(text, "f", 959)
    assert str(err.value) == (
        "`f`: its T: and O: entries (4 and 2 non-zeros as written, wildcards, uniform and identity "
        "expanded; S = 2, A = 1, O = 1): about 960 B needed (T entries 512 B, O entries 256 B, the "
        "survival model (at least (S + 1)·A transitions) 192 B), more than the 959 B allowed by "
        "`max_bytes`"
    )


def test_the_index_space_limit_is_2_to_the_62_points():
    assert MAX_INDEX_SPACE == 2**62
    sizes = "states: 2\nactions: {a}\nobservations: 1\nstart: uniform\n"
    # A·S²·O = 2**62 - 4 passes the declared sizes (`start:` checks them; the file then lacks entries)
    with pytest.raises(FormatError, match=r"^`f` line 5: no T:, O: or R: entries \(column 1\)$"):
        parse_entries(sizes.format(a=2**60 - 1), "f", float("inf"))
    with pytest.raises(FileTooLargeError) as err:  # 2**62
        parse_entries(sizes.format(a=2**60), "f", float("inf"))
    assert str(err.value) == (
        "`f`: its declared sizes (S = 2, A = 1152921504606846976, O = 1) give A·S²·O "
        "= 4611686018427387904 points, beyond the 4611686018427387904 this "
        "reader indexes"
    )


def test_non_zeros_written_counts_every_form_of_entry():
    text = """states: 3\nactions: 2\nobservations: 2
T: 0 : 0 : 1 0.5
T: 0 : 0 : 2 0
T: * : 1 : 2 1
T: 1 : 2
0 0.5 0.5
T: * identity
T: 1 uniform
T: * : * : 0 0.25
T: 0
1 0 0
0 1 0
0 0 1
O: * : * uniform
O: 0 : 1 : 1 1
O: 1 : 2
0 0
"""
    entries = parse_entries(text, "f", None).entries
    # T: 1 + 0 + 2 (a free) + 2 (a row) + 3·2 (identity, a free) + 9 (uniform) + 2·3 (a, s free) + 3
    assert entries["T"].nonzeros_written() == 29.0
    # O: 2·3 free rows of 2 uniform + 1 + a row of zeros
    assert entries["O"].nonzeros_written() == 13.0
    assert entries["R"].nonzeros_written() == 0.0
    assert (len(entries["T"]), len(entries["O"]), len(entries["R"])) == (8, 3, 0)


def test_values_are_rewards_unless_the_file_says_cost():
    assert parse_entries(SIZES + "T: * identity\n", "f", None).values == "reward"
