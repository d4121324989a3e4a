"""The fused numba kernels of the gradient (survival_em/pomdp/_kernels.py) against the numpy
path: the same −F(φ, θ), gradient and visits on random POMDPs and MDPs, stationary and
time-varying, with zero-probability rows (the kernels skip rows of weight 0)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from survival_em.core import kernels as _core_kernels
from survival_em.core import sparse as _sparse
from survival_em.pomdp import _kernels
from survival_em.pomdp.gradient import neg_free_energy_and_grad
from survival_em.verify.testing import horizons, models, random_model

pytestmark = pytest.mark.skipif(not _kernels.HAVE_NUMBA, reason="numba is not installed")

# Both paths sum the same products in different orders: ~1 ulp per operation, T·nnz operations.
REL = 1e-13


def _compare(model, phi, theta, horizon):
    fast = neg_free_energy_and_grad(model, phi, theta, horizon, backend="numba")
    slow = neg_free_energy_and_grad(model, phi, theta, horizon, backend="numpy")
    scale = max(1.0, abs(slow.value))
    assert abs(fast.value - slow.value) <= REL * scale
    gscale = max(1e-300, float(np.max(np.abs(slow.grad))))
    assert float(np.max(np.abs(fast.grad - slow.grad))) <= REL * max(gscale, scale)
    assert_allclose(fast.visits, slow.visits, rtol=REL, atol=REL * float(np.max(slow.visits)))
    value_only = neg_free_energy_and_grad(model, phi, theta, horizon, want_grad=False,
                                          backend="numba")
    assert value_only.grad is None
    assert abs(value_only.value - slow.value) <= REL * scale


@settings(max_examples=40, deadline=None)
@given(models(max_states=6, max_actions=3, max_observations=4, observed=None),
       st.integers(0, 2**32 - 1), horizons(7), st.booleans())
def test_kernels_equal_the_numpy_path(model, seed, horizon, time_varying):
    rng = np.random.default_rng(seed)
    shape = (model.n_observations, model.n_actions)
    if time_varying:
        shape = (horizon, *shape)
    phi, theta = 3.0 * rng.standard_normal(shape), 3.0 * rng.standard_normal(shape)
    _compare(model, phi, theta, horizon)


@pytest.mark.parametrize("seed", range(3))
def test_kernels_equal_the_numpy_path_on_a_larger_sparse_model(seed):
    # Enough non-zeros (> 200,000) that the matrix is split into row blocks on the thread pool;
    # so many distinct coefficients that the kernels read them as stored (the small models
    # above are read through a codebook: both paths of core.numba_kernels._val are compared).
    model = random_model(seed, 600, 4, 30, sparse=True)
    assert _core_kernels.codebook(model.transition_matrix.data) is None
    if _sparse._n_threads() > 1:
        assert len(model.backward_operator.blocks) > 1
    rng = np.random.default_rng(seed)
    phi = 2.0 * rng.standard_normal((model.n_observations, model.n_actions))
    _compare(model, phi, np.zeros_like(phi), 12)


def test_unknown_backend_is_rejected():
    model = random_model(0, 3, 2, 2)
    phi = np.zeros((2, 2))
    with pytest.raises(ValueError, match="`backend` is 'gpu'"):
        neg_free_energy_and_grad(model, phi, phi, 2, backend="gpu")
