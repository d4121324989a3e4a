"""The number parser, the token stream's positions and the shared matrix checks at their edges,
found by mutation testing (issue 24, item 6): the ASCII boundary of the foreign-character hint
(DEL is ASCII, U+0080 is not), the line and column of the first token, of a token after a
comment or a leading newline, of the file's end and of a token in a later chunk, and each
matrix refusal's whole message with the door first."""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.sparse as sp

from survival_em.formats import FormatError, from_mdptoolbox
from survival_em.formats._numbers import NumberError, Tokens, label, parse_int, parse_real

#: The Cassandra reader's token pattern (a comment, a colon, or a run of other characters).
TOKEN = re.compile(r"#[^\n]*|:|[^\s:#]+")
NOT_A_NUMBER = "is not a number (expected e.g. 1, 0.25, .5, 1e-3, -2)"


@pytest.mark.parametrize(("token", "message"), [
    ("1\x7f", r"'1\x7f' is not an integer in ASCII digits"),                  # DEL is ASCII: no hint
    ("1\x80", r"'1\x80' is not an integer in ASCII digits ('1\x80' holds U+0080 an unnamed "
              "character; only ASCII digits 0-9 are read)"),
    ("1²", "'1²' is not an integer in ASCII digits ('1²' holds U+00B2 SUPERSCRIPT TWO; only ASCII "
           "digits 0-9 are read)"),
])
def test_the_foreign_character_hint_starts_past_ascii(token, message):
    with pytest.raises(NumberError) as info:
        parse_int(token)
    assert str(info.value) == message


def test_a_real_past_ascii_names_its_character():
    with pytest.raises(NumberError) as info:
        parse_real("0.\x80")
    assert str(info.value) == (f"'0.\\x80' {NOT_A_NUMBER} ('0.\\x80' holds U+0080 an unnamed character; "
                               "only ASCII digits 0-9 are read)")


def test_an_entry_is_named_as_given_or_as_its_tokens_in_backticks():
    assert label("the count") == "the count"
    assert label(["T:", "a", ":", "b"]) == "`T: a : b`"


@pytest.mark.parametrize(("text", "entry", "where"), [
    ("x", "the count", "line 1: the count: 'x' {} (column 1)"),
    ("  # a comment\n  x 2", "the count", "line 2: the count: 'x' {} (column 3)"),
    ("\nx", ["T:", "a"], "line 2: `T: a`: 'x' {} (column 1)"),
    ("\n\n   1 2 x", "the count", "line 3: the count: '1' is < 0: {}"),
])
def test_a_bad_number_is_placed_at_its_line_and_column(text, entry, where):
    def negative(token):
        raise NumberError(f"{token!r} is < 0: not a probability")
    tokens = Tokens(text, "f", TOKEN)
    with pytest.raises(FormatError) as info:
        if "< 0" in where:
            tokens.number(entry, parse=negative)
        else:
            tokens.number(entry)
    expected = where.format(NOT_A_NUMBER) if "< 0" not in where else \
        "line 3: the count: '1' is < 0: not a probability (column 4)"
    assert str(info.value) == f"`f` {expected}"


def test_positions_before_any_token_after_a_peek_and_of_an_earlier_token():
    assert str(Tokens("", "f", TOKEN).error("m")) == "`f` line 1: m (column 1)"
    tokens = Tokens("  x", "f", TOKEN)
    assert tokens.peek() == "x"
    assert str(tokens.error("m")) == "`f` line 1: m (column 1)"       # nothing read yet
    tokens = Tokens("1 2\n  3", "f", TOKEN)
    for _ in range(3):
        tokens.next("a number")
    assert str(tokens.error("m")) == "`f` line 2: m (column 3)"       # the one just read
    assert str(tokens.error("m", index=0)) == "`f` line 1: m (column 1)"
    assert str(tokens.error("m", index=1)) == "`f` line 1: m (column 3)"


def test_the_end_of_the_file_is_placed_after_its_last_line():
    tokens = Tokens("1\n2\n", "f", TOKEN)
    tokens.next("a"), tokens.next("b")
    with pytest.raises(FormatError) as info:
        tokens.next("the third number")
    assert str(info.value) == "`f` line 3: the file ends where the third number was expected (column 1)"
    tokens = Tokens("1 2 ", "f", TOKEN)          # 4 characters may hold 4 // 2 + 1 = 3 numbers
    with pytest.raises(FormatError) as info:
        tokens.numbers(3, "`T: a`", parse_real)
    assert str(info.value) == ("`f` line 1: the file ends where number 3 of the 3 of `T: a` was expected "
                               "(column 5)")
    with pytest.raises(FormatError) as info:           # 4 cannot: refused before allocating
        Tokens("1 2 ", "f", TOKEN).numbers(4, "`T: a`", parse_real)
    assert str(info.value) == ("`f` line 1: `T: a` needs 4 numbers: more than the whole file holds "
                               "(4 characters) (column 1)")


def test_a_token_of_a_later_chunk_is_placed_on_its_own_line():
    text = "a b\nc d\ne f\ng h x\n"
    whole = Tokens(text, "f", TOKEN)
    chunked = Tokens(text, "f", TOKEN)
    chunked.CHUNK = 2                       # a chunk per line: the error is in the fourth
    for tokens in (whole, chunked):
        for _ in range(8):
            tokens.next("a name")
        with pytest.raises(FormatError) as info:
            tokens.number("the count")
        assert str(info.value) == f"`f` line 4: the count: 'x' {NOT_A_NUMBER} (column 5)"
    assert len(chunked._chunks) == 4 and len(whole._chunks) == 1
    assert str(chunked.error("m", index=2)) == "`f` line 2: m (column 1)"


@pytest.mark.parametrize(("P", "message"), [
    (sp.csr_array(np.eye(2)), "`P` is one sparse (2, 2) matrix: expected a sequence of them, one per action"),
    ([], "`P` is empty: expected one matrix per action"),
    ([np.eye(2), np.ones(2)], "`P[1]` has shape (2,): expected a matrix"),
    ([np.eye(2), sp.csr_array(np.eye(2).astype(complex))],
     "`P[1]` has dtype complex128: expected real numbers (an integer or float dtype; bool, complex, "
     "string and object arrays are refused, not coerced)"),
    ([np.eye(2), np.eye(2).astype(complex)],
     "`P[1]` has dtype complex128: expected real numbers (an integer or float dtype; bool, complex, "
     "string and object arrays are refused, not coerced)"),
    (np.ones(3), "`P` has shape (3,): expected a 3-D array or a sequence of matrices"),
    (np.ones((2, 2)), "`P` has shape (2, 2): expected a 3-D array or a sequence of matrices"),
    (5, "`P` is of type int: expected a 3-D array or a sequence of matrices"),
])
def test_each_matrix_refusal_is_one_message_naming_the_door(P, message):
    with pytest.raises(FormatError) as info:
        from_mdptoolbox(P, np.zeros(2))
    assert str(info.value) == f"from_mdptoolbox: {message}"


def test_a_file_that_ends_before_a_number_names_what_was_expected():
    with pytest.raises(FormatError) as info:
        Tokens("", "f", TOKEN).number("the count")
    assert str(info.value) == "`f` line 1: the file ends where a number for the count was expected (column 1)"
    with pytest.raises(FormatError) as info:
        Tokens("# only a comment\n", "f", TOKEN).number(["T:"])
    assert str(info.value) == "`f` line 2: the file ends where a number for `T:` was expected (column 1)"
