"""Row templates (survival_em.core._templates): the matrix rebuilt from them is the stored one,
bit for bit; collisions and broken templates are caught; the paper grid reads through them.

The kernels' agreement with the numpy reference through the templates is in
tests/core/test_kernels.py (every test there runs the "templates" reading).
"""

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_array_equal

from survival_em.core import _templates
from survival_em.core import kernels as _kernels
from survival_em.verify.testing import models, random_model
from survival_em.worlds.grid import paper_grid

pytestmark = pytest.mark.skipif(not _kernels.HAVE_NUMBA, reason="numba is not installed")
SMALL = dict(battery_max=20, battery_start=12, optimum=12, scale=50, recharge=3, battery_bins=4)


def _rebuild(t: _templates.RowTemplates, n_rows: int, n_cols: int, anchor_div: int) -> sp.csr_array:
    """The CSR matrix the templates stand for, by the formula the kernels use."""
    lens = np.diff(t.tptr)[t.tid]
    indptr = np.zeros(n_rows + 1, dtype=np.int64)
    np.cumsum(lens, out=indptr[1:])
    entries = np.concatenate([np.arange(t.tptr[i], t.tptr[i + 1]) for i in t.tid]
                             ) if n_rows else np.zeros(0, np.int64)
    anchors = np.repeat(np.arange(n_rows) // anchor_div, lens).astype(np.uint64)
    cols = anchors * np.uint64(t.mul) + t.offsets[entries]  # wrapping, as in the kernels
    return sp.csr_array((t.values[entries], cols.astype(np.int64), indptr), shape=(n_rows, n_cols))


def _assert_same_csr(a: sp.csr_array, b: sp.csr_array) -> None:
    assert_array_equal(a.indptr, b.indptr)
    assert_array_equal(a.indices, b.indices)
    assert_array_equal(a.data.view(np.uint64), b.data.view(np.uint64))


@settings(max_examples=60)
@given(models(max_states=7, max_actions=4, observed=True, zeros=None))
def test_templates_rebuild_the_matrix_bit_for_bit(model):
    n_s, n_a = model.n_states, model.n_actions
    back = model.backward_operator.matrix
    fwd = model.forward_operator.matrix
    for use_numba in (True, False):
        t = _templates.row_templates(back, n_a, 1, use_numba=use_numba)
        _assert_same_csr(_rebuild(t, n_s * n_a, n_s, n_a), back)
        f = _templates.row_templates(fwd, 1, n_a, use_numba=use_numba)
        _assert_same_csr(_rebuild(f, n_s, n_s * n_a, 1), fwd)
    assert len(t.tptr) - 1 <= n_s * n_a


def test_the_paper_grid_reads_through_templates():
    # a small battery: the grid's rows are still shifts of few templates
    model = paper_grid(**SMALL)
    back = model.backward_operator.matrix
    t = _templates.row_templates(back, model.n_actions, 1)
    assert _templates.pays(t, back.nnz)
    _assert_same_csr(_rebuild(t, back.shape[0], back.shape[1], model.n_actions), back)
    assert isinstance(_kernels.matrix_operands(model)[0], np.ndarray)
    assert len(_kernels.matrix_operands(model)) == 5  # the template form
    with _kernels.use_templates(False):
        assert len(_kernels.matrix_operands(model)) == 3  # the CSR form


def test_random_rows_do_not_pay():
    model = random_model(0, 200, 3, sparse=True)
    back = model.backward_operator.matrix
    t = _templates.row_templates(back, model.n_actions, 1)
    assert t is not None and not _templates.pays(t, back.nnz)
    assert len(_kernels.matrix_operands(model)) == 3


def test_a_hash_collision_keeps_the_csr(monkeypatch):
    # every row hashes alike: the exact check after the hash finds the rows differ
    model = random_model(1, 20, 2, sparse=True)
    monkeypatch.setattr(_templates, "_mix", lambda x: np.zeros_like(x))
    assert _templates.row_templates(model.backward_operator.matrix, 2, 1, use_numba=False) is None
    monkeypatch.setattr(_templates, "_nb_hashes", lambda *a: a[-1].fill(7))
    assert _templates.row_templates(model.backward_operator.matrix, 2, 1, use_numba=True) is None


@settings(max_examples=40)
@given(models(max_states=7, max_actions=4, observed=True, zeros=None))
def test_numba_and_numpy_find_the_same_templates(model):
    for matrix, div, mul in ((model.backward_operator.matrix, model.n_actions, 1),
                             (model.forward_operator.matrix, 1, model.n_actions)):
        a = _templates.row_templates(matrix, div, mul, use_numba=True)
        b = _templates.row_templates(matrix, div, mul, use_numba=False)
        for x, y in zip(a, b, strict=True):
            assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("use_numba", [True, False])
def test_too_many_templates_keep_the_csr(monkeypatch, use_numba):
    model = random_model(1, 20, 2, sparse=True)
    monkeypatch.setattr(_templates, "TEMPLATES_MAX", 3)
    assert _templates.row_templates(model.backward_operator.matrix, 2, 1, use_numba=use_numba) is None


@pytest.mark.parametrize("which", ["backward", "forward"])
def test_a_broken_template_is_caught(which):
    # the kernel agreement tests read through the templates: one value one ulp off, or the
    # offsets of each template in reverse order, makes the products differ from scipy's
    model = paper_grid(**SMALL)
    rng = np.random.default_rng(3)
    n = model.n_states if which == "backward" else model.n_states * model.n_actions
    x = rng.random(n)
    ref = model.transition_matrix @ x if which == "backward" else model.transition_matrix.T @ x
    with _kernels.use_backend("numba"):
        assert_array_equal(_kernels.matvec(model, x, which), ref)
        key = "templates-" + which
        good = _kernels._VALUES[model][key]
        reversed_offsets = good.offsets.copy()
        for lo, hi in zip(good.tptr[:-1], good.tptr[1:], strict=True):
            reversed_offsets[lo:hi] = good.offsets[lo:hi][::-1]  # columns stay in the row
        for broken in (good._replace(values=np.nextafter(good.values, 2.0)),
                       good._replace(offsets=reversed_offsets)):
            _kernels._VALUES[model][key] = broken
            try:
                bad = _kernels.matvec(model, x, which)
            finally:
                _kernels._VALUES[model][key] = good
            assert not np.array_equal(bad, ref)


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1))
def test_repeated_rows_share_a_template(seed):
    # a banded matrix whose rows are one stencil, cut at the edges: few templates
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 40))
    stencil = rng.dirichlet(np.ones(3))
    dense = np.zeros((n, n))
    for i in range(n):
        for o, p in zip((-1, 0, 1), stencil, strict=True):
            dense[i, min(max(i + o, 0), n - 1)] += p
    m = sp.csr_array(dense)
    t = _templates.row_templates(m, 1, 1)
    assert len(t.tptr) - 1 <= 3  # the first row, the interior, the last row
    _assert_same_csr(_rebuild(t, n, n, 1), m)
