"""The Gymnasium door's edges that mutation testing showed untested (tests/MUTATION.md): state 0
as a death state, an integer verdict 0 from a ``death`` callable, the ``death`` entry of the
metadata, the last (state, action) without outcomes, and a sure-death row with the caller's atol."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from survival_em.formats import FormatError
from survival_em.formats.gymnasium import from_transition_table


def _table(p_stay: float = 0.5):
    """Two states, one action: from 0 stay with p_stay else go to 1; 1 stays."""
    return {0: {0: [(p_stay, 0, 0.0, False), (1.0 - p_stay, 1, 0.0, False)]},
            1: {0: [(1.0, 1, 0.0, False)]}}


def test_state_zero_can_be_the_death_state():
    """Entering state 0 is death: from 0 the survival is 1 − 0.25 (the move to 1), the next
    state conditioned on survival is 1; from 1 (never entering 0) it is 1."""
    model = from_transition_table(_table(0.25), 2, 1, death=[0])
    np.testing.assert_allclose(model.survival.reshape(2, -1)[:, 0], [0.75, 1.0], rtol=1e-15)
    np.testing.assert_allclose(model.dense_transitions()[0, 0], [0.0, 1.0], rtol=1e-15)


def test_an_integer_verdict_zero_spares_the_transition():
    """A death callable may answer with the integers 0 and 1: 0 spares, 1 kills."""
    spare = from_transition_table(_table(), 2, 1, death=lambda s, a, s2, r, done: 0)
    np.testing.assert_array_equal(spare.survival.reshape(2, -1)[:, 0], [1.0, 1.0])
    kill = from_transition_table(_table(), 2, 1, death=lambda s, a, s2, r, done: int(s2 == 1))
    np.testing.assert_allclose(kill.survival.reshape(2, -1)[:, 0], [0.5, 0.0], rtol=1e-15)


def test_the_metadata_says_how_death_was_read():
    model = from_transition_table(_table(), 2, 1, death=[1])
    assert "death" in model.metadata and "survival" in model.metadata["death"]


def test_the_metadata_says_it_in_these_words():
    model = from_transition_table(_table(), 2, 1, death=[1])
    assert model.metadata["death"] == ("transitions named by `death` have survival 0; next states are "
                                       "conditioned on survival")


def test_the_last_state_action_with_no_outcome_is_named():
    """The row sums cover every (s, a), the last one too (an empty list sums to 0)."""
    with pytest.raises(FormatError, match=r"^from_transition_table: `P\[1\]\[0\]` has no entries"):
        from_transition_table({0: {0: [(1.0, 0, 0.0, False)]}, 1: {0: []}}, 2, 1, death=[])


def test_a_sure_death_row_divides_nothing_and_keeps_the_callers_atol():
    """Every outcome of (0, 0) is death (p = 0): its row is the table's own, read with the atol
    given (1 + 5e-7 within 1e-6), and no 0/0 is computed on the way (no numpy warning)."""
    table = {0: {0: [(1.0 + 5e-7, 1, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, False)]}}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = from_transition_table(table, 2, 1, death=[1], atol=1e-6)
    np.testing.assert_array_equal(model.survival.reshape(2, -1)[:, 0], [0.0, 0.0])
    with pytest.raises(FormatError, match=r"`P\[0\]\[0\]` sums to 1.0000005"):
        from_transition_table(table, 2, 1, death=[1])


def test_from_gymnasium_hands_the_atol_on():
    from types import SimpleNamespace

    from survival_em.formats.gymnasium import from_gymnasium

    table = {0: {0: [(1.0 + 5e-7, 1, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, False)]}}
    raw = SimpleNamespace(P=table, observation_space=SimpleNamespace(n=2), action_space=SimpleNamespace(n=1))
    env = SimpleNamespace(unwrapped=raw)
    assert from_gymnasium(env, death=[1], atol=1e-6).n_states == 2
    with pytest.raises(FormatError, match=r"`P\[0\]\[0\]` sums to 1.0000005"):
        from_gymnasium(env, death=[1])
