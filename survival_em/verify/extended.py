"""Residuals in the extended reals: −inf = −inf holds, and no comparison ever gives NaN.

With sure death (survival 0, reward log 0 = −inf) the quantities a verify row compares may be
infinite: T·J_T = −inf when a zero-survival pair is reachable, KL(P_π ‖ posterior) = +inf then.
IEEE arithmetic gives −inf − (−inf) = NaN, and NaN compares false with every tolerance, so a
plain ``abs(a − b) <= tol`` would fail (or, negated, pass) for the wrong reason. Here:

* ``difference(a, b)`` is a − b, with 0 where a = b (both +inf or both −inf included);
* ``relative(a, b)`` is |difference| / max(1, |b|), the scale taken from finite b only: an
  infinite difference stays infinite, a zero one stays zero.
"""

from __future__ import annotations

import numpy as np

__all__ = ["difference", "relative", "scaled"]


def difference(a, b):
    """a − b elementwise, 0 where a == b (equal infinities included): never NaN."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        out = np.where(a == b, 0.0, a - b)
    return float(out) if out.ndim == 0 else out


def scaled(x, reference):
    """x / max(1, |reference|) where the reference is finite, else x itself (0 stays 0)."""
    x, reference = np.asarray(x, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    scale = np.where(np.isfinite(reference), np.maximum(1.0, np.abs(reference)), 1.0)
    out = x / scale
    return float(out) if out.ndim == 0 else out


def relative(a, b):
    """|a − b| / max(1, |b|) in the extended reals (0 for equal infinities, inf for unequal)."""
    return scaled(np.abs(difference(a, b)), b)
