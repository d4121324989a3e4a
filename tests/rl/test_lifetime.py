"""The median of the eaten counts (``rl.lifetime``): the smallest m with P(N ≤ m) ≥ 1/2.

The definition's "≥" matters exactly when the cumulative distribution hits 1/2: a
median defined with "> 1/2" returns the next count. 1/2 and 1/4 are exact in binary, so
these distributions hit 1/2 without rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from survival_em.rl.lifetime import _count_distribution, _median


@pytest.mark.parametrize("pmf, median", [
    ([0.5, 0.5, 0.0], 0),               # P(N ≤ 0) = 1/2 exactly: the median is 0
    ([0.25, 0.25, 0.5, 0.0], 1),        # P(N ≤ 1) = 1/2 exactly
    ([0.25, 0.5, 0.25, 0.0], 1),        # P(N ≤ 0) < 1/2 ≤ P(N ≤ 1)
    ([0.125, 0.125, 0.75], None),       # P(N ≤ 1) < 1/2: the median is in the top bin
])
def test_median_is_the_smallest_m_with_cdf_at_least_half(pmf, median):
    pmf = np.array(pmf)
    assert _median(pmf) == median
    dist = _count_distribution(pmf, expected=float(pmf @ np.arange(pmf.size)))
    assert dist.median == median and dist.mass_at_cap == pmf[-1]
