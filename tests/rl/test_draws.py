"""The one inverse-CDF draw (survival_em.rl.draws): the batched and the one-row form pick the
same entry as the rule written out directly, at every uniform including the rounding edges."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from survival_em.rl.draws import draw_row, draw_rows
from survival_em.worlds.random_models import random_model


def _rule(indptr, indices, cum, row, u):
    """The rule as stated: the first k in [r0, r1) with cum[k] > u·cum[r1 − 1], else r1 − 1."""
    r0, r1 = int(indptr[row]), int(indptr[row + 1])
    above = [k for k in range(r0, r1) if cum[k] > u * cum[r1 - 1]]
    return int(indices[above[0] if above else r1 - 1])


@pytest.mark.parametrize("seed", range(4))
def test_both_forms_follow_the_rule_on_random_rows(seed):
    model = random_model(seed, 40, 3, 7, sparse=seed % 2 == 0, near_deterministic=seed == 3)
    rng = np.random.default_rng(seed)
    for matrix, cum in ((model.transition_matrix, model.transition_cdf),
                        (model.observations, model.observation_cdf)):
        rows = rng.integers(matrix.shape[0], size=400)
        u = rng.random(rows.size)
        batched = draw_rows(matrix.indptr, matrix.indices, cum, rows, u)
        one = [draw_row(matrix.indptr, matrix.indices, cum, int(r), float(x))
               for r, x in zip(rows, u, strict=True)]
        rule = [_rule(matrix.indptr, matrix.indices, cum, int(r), float(x))
                for r, x in zip(rows, u, strict=True)]
        assert_array_equal(batched, rule)
        assert_array_equal(one, rule)
        assert batched.dtype == np.int64


def test_the_edges_of_each_entry_and_the_rounding_guard():
    # one row with entries 0.25, 0.5, 0.25 at columns 4, 7, 9: cum = 0.25, 0.75, 1.0
    indptr, indices, cum = np.array([0, 3]), np.array([4, 7, 9]), np.array([0.25, 0.75, 1.0])
    cases = {0.0: 4, 0.2499999: 4, 0.25: 7, 0.7499999: 7, 0.75: 9, np.nextafter(1.0, 0): 9,
             1.0: 9,  # u·total can round up to the total: the guard keeps the last entry
             1.5: 9}
    for u, want in cases.items():
        assert draw_row(indptr, indices, cum, 0, u) == want, u
        assert draw_rows(indptr, indices, cum, np.array([0]), np.array([u]))[0] == want, u


def test_draws_read_memoryviews_as_the_environments_pass_them():
    indptr, indices, cum = np.array([0, 1, 3]), np.array([2, 0, 1]), np.array([1.0, 0.5, 1.0])
    views = [memoryview(a) for a in (indptr, indices, cum)]
    assert [draw_row(*views, 1, u) for u in (0.1, 0.6)] == [0, 1]
    assert draw_row(*views, 0, 0.99) == 2


def test_frequencies_match_the_row():
    # 200,000 draws of one row: each entry's share within 5 standard errors of its probability
    model = random_model(7, 12, 2, sparse=False)
    tm, cum = model.transition_matrix, model.transition_cdf
    row = 5
    n = 200_000
    got = draw_rows(tm.indptr, tm.indices, cum, np.full(n, row), np.random.default_rng(0).random(n))
    p = tm[[row]].toarray().ravel()
    share = np.bincount(got, minlength=p.size) / n
    assert np.all(np.abs(share - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-12)
