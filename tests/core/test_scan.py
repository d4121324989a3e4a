"""The backward scan's shifted message (survival_em.core.scan) against the unshifted sums."""

import math

import numpy as np
import pytest

from survival_em.core.scan import CompensatedSum, ShiftedMessage, finite_max


def test_the_message_is_the_sum_of_its_steps_to_rounding():
    """xₜ = Σ of the steps' increments, with entries growing like t: kept as z + M."""
    rng = np.random.default_rng(0)
    steps = [-rng.random(5) - 100.0 for _ in range(1000)]
    msg = ShiftedMessage(5)
    for inc in steps:
        msg.take(msg.z + inc)  # the kernel's next message v = xₜ − Mₜ₊₁
    want = [math.fsum(col) for col in np.array(steps).T]
    np.testing.assert_allclose(msg.value(), want, rtol=1e-15)
    # z is the message relative to its top: entries of the size of the spread, not of t·100
    assert np.max(msg.z) == 0.0
    np.testing.assert_allclose(msg.z, np.array(want) - max(want), atol=1e-9)
    assert msg.shift == pytest.approx(max(want), rel=1e-15)


def test_minus_infinity_entries_are_kept_and_never_shifted_by():
    msg = ShiftedMessage(3)
    assert msg.take(np.array([-np.inf, -2.0, -5.0])) == -2.0
    assert np.isneginf(msg.z[0]) and msg.z[1] == 0.0 and msg.z[2] == -3.0
    assert msg.take(np.full(3, -np.inf)) == -2.0  # no finite entry: nothing to shift
    assert np.all(np.isneginf(msg.value()))


@pytest.mark.parametrize(("x", "top"), [([], 0.0), ([-np.inf], 0.0), ([1.0, np.inf], 0.0),
                                        ([-3.0, -1.0], -1.0)])
def test_finite_max(x, top):
    assert finite_max(np.array(x, dtype=float)) == top


def test_compensated_sum_beats_naive_summation():
    terms = [1e16, 1.0, -1e16] * 1000
    s = CompensatedSum()
    for x in terms:
        s.add(x)
    assert s.value == math.fsum(terms) == 1000.0
    s.add(-np.inf)
    assert s.value == -np.inf and s.add(5.0) == -np.inf  # absorbing
