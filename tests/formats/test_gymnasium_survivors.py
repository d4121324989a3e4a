"""The Gymnasium door's edges that mutation testing showed untested (tests/MUTATION.md): state 0
as a death state, an integer verdict 0 from a ``death`` callable, and the ``death`` entry of
the metadata."""

from __future__ import annotations

import numpy as np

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
