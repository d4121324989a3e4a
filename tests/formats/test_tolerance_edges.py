"""Tolerances at their boundary values (issue 24: "a tolerance's boundary value never tested"):
the shared row check accepts |sum − 1| equal to ``atol`` and refuses the next float above it;
``renormalize`` rescales a row off by exactly ``rounding_atol`` and refuses one beyond; the
memory budget admits an estimate equal to it. Powers of two, so every boundary is exact."""

from __future__ import annotations

import numpy as np
import pytest

from survival_em.formats import FormatError, from_mdptoolbox
from survival_em.formats._errors import FileTooLargeError
from survival_em.formats._validate import check_budget, estimate, stochastic_rows
from survival_em.formats.gymnasium import from_transition_table

ATOL, ROUNDING = 2.0**-10, 2.0**-8


def _rows(sums, renormalize=None):
    return stochastic_rows("w", np.array(sums, dtype=float), lambda k: f"`row {k}`", atol=ATOL,
                           renormalize=renormalize, rounding_atol=ROUNDING)


@pytest.mark.parametrize("renormalize", [None, False, True])
def test_a_row_off_by_exactly_atol_passes_and_needs_no_rescaling(renormalize):
    assert _rows([1.0, 1.0 + ATOL, 1.0 - ATOL], renormalize) == 0.0
    assert _rows([], renormalize) == 0.0


def test_the_next_float_past_atol_is_refused_naming_the_worst_row():
    above = float(np.nextafter(1.0 + ATOL, 2.0))
    with pytest.raises(FormatError) as info:
        _rows([1.0, 1.0 - ATOL, above])
    assert str(info.value) == (f"w: `row 2` sums to {above!r}, not 1 (|error| 0.000977) > atol 0.000976562 "
                               "(nothing is renormalised)")


def test_renormalize_rescales_a_row_off_by_exactly_the_rounding_bound_and_no_more():
    assert _rows([1.0, 1.0 + ROUNDING, 1.0 - ATOL], True) == ROUNDING     # the worst error returned
    with pytest.raises(FormatError) as info:
        _rows([1.0 + ROUNDING], False)
    assert str(info.value) == ("w: `row 0` sums to 1.00390625, not 1 (|error| 0.00391); the row looks "
                               "rounded: pass `renormalize=True` (--renormalize) to rescale every row by "
                               "its sum (|error| <= 0.00390625)")
    with pytest.raises(FormatError) as info:
        _rows([1.0 + 2 * ROUNDING], True)
    assert str(info.value) == ("w: `row 0` sums to 1.0078125, not 1 (|error| 0.00781) > 0.00390625: too far "
                               "from 1 to be rounding; `renormalize=True` does not rescale it")


@pytest.mark.parametrize(("sums", "renormalize", "message"), [
    ([0.0], False, "`row 0` has no entries (sums to 0, not 1) > atol 0.000976562 (nothing is renormalised)"),
    ([1.0, np.nan], True, "`row 1` sums to nan, not 1 (|error| inf) > 0.00390625: too far from 1 to be "
                          "rounding; `renormalize=True` does not rescale it"),
    ([np.inf], False,
     "`row 0` sums to inf, not 1 (|error| inf) > atol 0.000976562 (nothing is renormalised)"),
])
def test_empty_nan_and_infinite_rows_are_never_called_rounded(sums, renormalize, message):
    with pytest.raises(FormatError) as info:
        _rows(sums, renormalize)
    assert str(info.value) == f"w: {message}"


def test_a_door_and_the_model_accept_a_row_off_by_exactly_its_atol():
    P = np.array([[[0.5, 0.5 + ATOL], [0.0, 1.0]]])
    model = from_mdptoolbox(P, np.zeros(2), atol=ATOL)
    np.testing.assert_array_equal(model.dense_transitions(), P)
    with pytest.raises(FormatError, match=r"^from_mdptoolbox: `P\[0\]\[0\]` sums to 1\.001953125, not 1"):
        from_mdptoolbox(np.array([[[0.5, 0.5 + 2 * ATOL], [0.0, 1.0]]]), np.zeros(2), atol=ATOL)


def test_an_estimate_equal_to_the_budget_fits_and_one_byte_more_does_not():
    check_budget("w", "x", estimate(a_b=60, c=40), 100)
    check_budget("w", "x", estimate(a_b=10**30), float("inf"))
    with pytest.raises(FileTooLargeError) as info:
        check_budget("w", "the arrays", estimate(a_b=61, c=40, d=0), 100)
    assert str(info.value) == ("w: the arrays: about 101 B needed (a b 61 B, c 40 B), more than the 100 B "
                               "allowed by `max_bytes`")


@pytest.mark.parametrize("q", [0.0, 1.0, 0.25])
def test_a_survival_of_exactly_0_or_1_is_accepted_from_a_table(q):
    table = {0: {0: [(0.5, 1, 0.0, False), (0.5, 0, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, False)]}}
    model = from_transition_table(table, 2, 1, death=[], survival=lambda s, a, s2, r, d: q)
    np.testing.assert_array_equal(model.survival.ravel(), [q, q])


@pytest.mark.parametrize("q", [1.0 + 2.0**-52, -0.5, float("nan")])
def test_a_survival_outside_0_1_is_refused_naming_the_outcome(q):
    table = {0: {0: [(0.5, 1, 0.0, False), (0.5, 0, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, False)]}}
    with pytest.raises(FormatError) as info:
        from_transition_table(table, 2, 1, death=[], survival=lambda s, a, s2, r, d: q)
    assert str(info.value) == (f"from_transition_table: `survival` of `P[0][0][0]` is {q!r}: expected a real "
                               "number in [0, 1]")
