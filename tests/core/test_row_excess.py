"""row_excess: the rows' δ = Σ P − 1, correctly rounded, computed a chunk of rows at a time
(the whole matrix's long-double copy was 1.3 times the matrix at the peak of a run)."""

import numpy as np
import pytest

from survival_em import SurvivalModel
from survival_em.core import operands
from survival_em.worlds.random_models import random_model

pytestmark = pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18,
                                reason="needs an 80-bit long double")


def _whole(model) -> np.ndarray:
    """The same reduction over the whole matrix at once (the code before chunking)."""
    m = model.transition_matrix
    rho = np.add.reduceat(m.data.astype(np.longdouble), m.indptr[:-1].astype(np.intp))
    return (rho - 1).astype(np.float64)


@pytest.mark.parametrize("chunk", [1, 7, 64, 1000, 1 << 30])
def test_chunks_of_rows_give_the_whole_matrix_sums_bit_for_bit(monkeypatch, chunk):
    model = random_model(3, 300, 4, sparse=True)
    monkeypatch.setattr(operands, "EXCESS_CHUNK", chunk)
    got = operands._row_excess(model)
    want = _whole(model)
    assert np.any(want != 0)  # float64-normalised rows are off 1 by a few ulps
    np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))


def test_rows_that_sum_to_one_exactly_have_no_excess(monkeypatch):
    t = np.array([[[0.5, 0.25, 0.25], [0.0, 1.0, 0.0], [0.125, 0.375, 0.5]]])
    model = SurvivalModel(t, [0.9, 0.8, 0.7], initial=[1, 0, 0])
    monkeypatch.setattr(operands, "EXCESS_CHUNK", 2)
    assert operands._row_excess(model) is None


def test_the_excess_is_the_rounded_exact_sum_minus_one():
    # one row 0.1 + 0.2 + 0.7 (each rounded to float64): the exact sum of the stored values
    # minus 1, rounded once, computed here with Python's fractions
    from fractions import Fraction

    t = np.array([[[0.1, 0.2, 0.7], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    model = SurvivalModel(t, [0.9, 0.8, 0.7], initial=[1, 0, 0], atol=1e-12)
    exact = sum(Fraction(x) for x in (0.1, 0.2, 0.7)) - 1
    got = operands._row_excess(model)
    assert got is not None and got[0] == float(exact) and got[1] == got[2] == 0.0
