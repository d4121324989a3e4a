"""The readings of the paper's ambiguous sentences (docs/paper-grid.md, "Readings"; errata E5).

Each reading is a keyword of ``paper_grid``; the spec's reading is the default. The checks
compare every successor of the built matrix with the reading's rule, derived here from the
spec's text, and the readings with the spec's model where they must agree.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from survival_em.core.errors import ModelError
from survival_em.worlds.grid import EAT, paper_grid

SMALL = dict(width=3, height=1, battery_max=20, battery_start=12, optimum=12, scale=50,
             recharge=3, b_drift=0.2, battery_bins=4)


def _successors(model):
    """(source state, action, successor state) of every non-zero of P(s'|s, a)."""
    tm = model.transition_matrix.tocoo()
    s, a = np.divmod(tm.row, model.n_actions)
    return s, a, tm.col


def test_default_readings_are_the_spec():
    base = paper_grid(**SMALL)
    explicit = paper_grid(**SMALL, decay_reading="units", poison_reading="one-step")
    assert (base.transition_matrix != explicit.transition_matrix).nnz == 0
    assert_array_equal(base.survival, explicit.survival)
    assert base.metadata["params"]["decay_reading"] == "units"
    assert base.metadata["params"]["poison_reading"] == "one-step"


@pytest.mark.parametrize("decay", [1, 10, 25])
def test_percent_decay_loses_decay_percent_of_the_level_rounded(decay):
    model = paper_grid(**SMALL, decay=decay, decay_reading="percent")
    lab = model.state_labels
    s, _, s2 = _successors(model)
    e, e2, c2 = lab["E"][s], lab["E"][s2], lab["c"][s2]
    # decay % of E to the nearest unit, halves up: E·decay/100 + 1/2, floored (exact integers).
    loss = np.floor(e * decay / 100 + 0.5).astype(np.int64)
    expected = np.clip(e - loss + SMALL["recharge"] * (c2 == 2), 0, SMALL["battery_max"])
    assert_array_equal(e2, expected)
    if decay == 10:  # E = 5 loses 1 (0.5 rounds up), E = 4 loses nothing, E = 20 loses 2
        assert {int(x) for x in loss[e == 5]} == {1} and {int(x) for x in loss[e == 4]} == {0}
        assert {int(x) for x in loss[e == 20]} == {2}


def test_sticky_poison_keeps_c3_and_changes_nothing_else():
    one = paper_grid(**SMALL)
    sticky = paper_grid(**SMALL, poison_reading="sticky")
    lab = sticky.state_labels
    s, a, s2 = _successors(sticky)
    poisoned = lab["c"][s] == 3
    assert poisoned.any() and (lab["c"][s2][poisoned] == 3).all()
    # From a poisoned state the successor is the one-step model's with c' replaced by 3.
    t1 = one.transition_matrix.toarray()
    t2 = sticky.transition_matrix.toarray()
    n_a = one.n_actions
    rows_c3 = np.flatnonzero(lab["c"] == 3)
    for s0 in rows_c3[:40]:
        for u in range(n_a):
            p1, p2 = t1[s0 * n_a + u], t2[s0 * n_a + u]
            # move the one-step model's mass from c' to c' = 3 (same x, a, b, E)
            moved = np.zeros_like(p1)
            for j in np.flatnonzero(p1):
                moved[j - (lab["c"][j] - 1) + 2] += p1[j]
            np.testing.assert_allclose(p2, moved, rtol=0, atol=1e-15)
    # Rows with c != 3 are the spec's exactly, and so is survival.
    other = np.flatnonzero(lab["c"] != 3)
    rows = (other[:, None] * n_a + np.arange(n_a)).ravel()
    assert_array_equal(t1[rows], t2[rows])
    assert_array_equal(one.survival, sticky.survival)
    # EAT on A from a poisoned state still recharges the battery.
    eat_a = (a == EAT) & poisoned & (lab["x"][s] == lab["a"][s])
    assert eat_a.any()
    e_exp = np.minimum(SMALL["battery_max"], lab["E"][s][eat_a] - 1 + SMALL["recharge"])
    assert_array_equal(lab["E"][s2][eat_a], e_exp)


@pytest.mark.parametrize("kw, value", [("decay_reading", "percentage"), ("poison_reading", 1)])
def test_unknown_reading_names_the_keyword(kw, value):
    with pytest.raises(ModelError, match=rf"`{kw}` is {value!r}"):
        paper_grid(**SMALL, **{kw: value})
