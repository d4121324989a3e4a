"""``SurvivalModel(..., copy=False)``: a canonical stacked CSR is adopted without a copy, any
other input is copied into the same model as ``copy=True`` gives, and the checks refuse a
malformed matrix whichever way it comes."""

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_array_equal

from survival_em import SurvivalModel
from survival_em.core.errors import ModelError
from survival_em.verify.testing import random_model


def _stacked(seed=0, n_s=6, n_a=3):
    model = random_model(seed, n_s, n_a)
    return model, model.transition_matrix.copy()


def _same_model(a: SurvivalModel, b: SurvivalModel) -> None:
    for x, y in ((a.transition_matrix, b.transition_matrix),):
        assert_array_equal(x.indptr, y.indptr)
        assert_array_equal(x.indices, y.indices)
        assert_array_equal(x.data, y.data)


def test_a_canonical_stacked_matrix_is_adopted_not_copied():
    base, m = _stacked()
    model = SurvivalModel(m, base.survival, base.initial, copy=False)
    got = model.transition_matrix
    assert np.shares_memory(got.data, m.data) and np.shares_memory(got.indices, m.indices)
    assert not m.data.flags.writeable  # owned by the model from now on
    _same_model(model, SurvivalModel(base.transition_matrix, base.survival, base.initial))


def test_the_default_copies():
    base, m = _stacked()
    model = SurvivalModel(m, base.survival, base.initial)
    assert not np.shares_memory(model.transition_matrix.data, m.data)
    assert m.data.flags.writeable


def _unsorted(m):
    m = m.copy()
    lo, hi = m.indptr[0], m.indptr[1]
    m.indices[lo:hi] = m.indices[lo:hi][::-1]
    m.data[lo:hi] = m.data[lo:hi][::-1]
    m.has_sorted_indices = False
    return sp.csr_array((m.data, m.indices, m.indptr), shape=m.shape)


def _duplicate(m):
    # split the first entry in two halves at the same column
    coo = m.tocoo()
    row = np.concatenate([[coo.row[0]], coo.row])
    col = np.concatenate([[coo.col[0]], coo.col])
    val = np.concatenate([[coo.data[0] / 2], coo.data])
    val[1] /= 2
    order = np.lexsort((col, row))
    indptr = np.concatenate([[0], np.cumsum(np.bincount(row, minlength=m.shape[0]))])
    return sp.csr_array((val[order], col[order].astype(np.int32), indptr.astype(np.int32)),
                        shape=m.shape)


def _stored_zero(m):
    m = m.copy()  # one entry's mass moved to its neighbour in the row: a stored 0, rows still sum to 1
    m.data[0] += m.data[1]
    m.data[1] = 0.0
    return m


@pytest.mark.parametrize("damage", [_unsorted, _duplicate, _stored_zero,
                                    lambda m: m.astype(np.float32).astype(np.float64).tocsc(),
                                    lambda m: sp.csr_matrix(m)])
def test_a_non_canonical_matrix_is_copied_into_the_same_model(damage):
    base, m = _stacked(seed=3)
    given = damage(m)
    model = SurvivalModel(given, base.survival, base.initial, copy=False, atol=1e-6)
    _same_model(model, SurvivalModel(given, base.survival, base.initial, atol=1e-6))
    got = model.transition_matrix
    assert got.has_canonical_format and np.all(got.data)


@pytest.mark.parametrize("copy", [True, False])
def test_a_malformed_matrix_is_refused_either_way(copy):
    base, m = _stacked(seed=5)
    bad = sp.csr_array((m.data.copy(), m.indices.copy(), m.indptr.copy()), shape=m.shape)
    bad.indices[4] = m.shape[1] + 3  # outside the shape
    with pytest.raises(ModelError, match=r"index 9 at stored entry 4"):
        SurvivalModel(bad, base.survival, base.initial, copy=copy)
    neg = sp.csr_array((m.data.copy(), m.indices.copy(), m.indptr.copy()), shape=m.shape)
    neg.data[7] = -neg.data[7]
    with pytest.raises(ModelError, match=r"probabilities are >= 0"):
        SurvivalModel(neg, base.survival, base.initial, copy=copy)
    short = sp.csr_array((m.data.copy(), m.indices.copy(), m.indptr.copy()), shape=m.shape)
    short.data[0] *= 0.5
    with pytest.raises(ModelError, match=r"sums to"):
        SurvivalModel(short, base.survival, base.initial, copy=copy)
