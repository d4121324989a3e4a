"""``log_matvec``'s exact fallback: rows whose product underflows to 0 in linear space.

log(M @ exp(x)) is computed in linear space after shifting by max(x); a row whose terms all
underflow comes back 0 and must be recomputed exactly in log space — unless every one of its
inputs is −inf (then −inf is exact). Whether a finite input can underflow depends on
min(x) − max(x) *and* on the smallest coefficient of M: 1e-300 · e^(−500) underflows though
e^(−500) alone does not. The expected values are logsumexp sums by hand.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.special import logsumexp

from survival_em.core.sparse import blocked, log_matvec


def _reference(dense: np.ndarray, log_x: np.ndarray) -> np.ndarray:
    out = np.empty(dense.shape[0])
    for i, row in enumerate(dense):
        nz = row > 0
        out[i] = logsumexp(np.log(row[nz]) + log_x[nz]) if nz.any() else -np.inf
    return out


def test_a_tiny_coefficient_times_a_small_input_is_recomputed_not_minus_inf():
    dense = np.array([[1e-300, 0.0, 0.0],
                      [0.0, 1.0, 1.0],
                      [0.0, 0.0, 0.5]])
    log_x = np.array([-500.0, 0.0, -np.inf])  # one -inf input, the finite ones within 700
    out = log_matvec(blocked(sp.csr_array(dense)), log_x)
    assert out[0] == math.log(1e-300) - 500.0  # the exact sum, finite
    assert out[1] == 0.0
    assert out[2] == -np.inf  # only a -inf input: exactly -inf
    np.testing.assert_allclose(out[:2], _reference(dense, log_x)[:2], rtol=1e-15, atol=0)


def test_underflowing_rows_with_all_finite_inputs_are_exact():
    rng = np.random.default_rng(0)
    dense = rng.uniform(0, 1, (6, 5)) * (rng.uniform(size=(6, 5)) < 0.6)
    dense[0] = [1e-200, 0, 0, 0, 0]
    dense[1] = [0, 1e-310, 0, 0, 0]  # subnormal coefficient
    log_x = np.array([-400.0, -100.0, 0.0, -2.0, -1.0])
    out = log_matvec(blocked(sp.csr_array(dense)), log_x)
    np.testing.assert_allclose(out, _reference(dense, log_x), rtol=1e-13, atol=0)
    assert np.isfinite(out[:2]).all()
