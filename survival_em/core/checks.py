"""Argument checks shared where data enters (private): real arrays, tolerances, discounts.

Each check raises the caller's ``ValueError`` subclass naming the argument in backticks and
its value, and returns the value in the form the recursions use (a float64 array, a float).
Accepted dtypes are exactly the real ones: integers (signed or unsigned) and floats, converted
to float64. Booleans, complex numbers, strings, bytes, objects, dates and structured arrays are
refused, never coerced (numpy would drop an imaginary part with a warning and parse "0.5").
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np

from survival_em.core.errors import HorizonError

__all__ = ["real_array", "check_real_dtype", "check_tolerance", "check_discount"]

_REAL_KINDS = "iuf"


def check_real_dtype(name: str, dtype: np.dtype, error: type[ValueError]) -> None:
    """Raise ``error`` unless ``dtype`` is an integer or floating dtype."""
    if dtype.kind not in _REAL_KINDS:
        raise error(f"`{name}` has dtype {dtype}: expected real numbers (an integer or float dtype; "
                    "bool, complex, string and object arrays are refused, not coerced)")


def real_array(name: str, value, error: type[ValueError]) -> np.ndarray:
    """``value`` as a float64 array, after refusing ragged nesting and non-real dtypes."""
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as exc:  # ragged nesting: "inhomogeneous shape"
        raise error(f"`{name}` is not a rectangular array ({exc})") from None
    check_real_dtype(name, arr.dtype, error)
    return arr.astype(np.float64, copy=False)


def _is_real_scalar(value) -> bool:
    return not isinstance(value, bool | np.bool_) and isinstance(value, Real | np.floating | np.integer)


def check_tolerance(name: str, value, error: type[ValueError], *, allow_zero: bool = True) -> float:
    """A finite real tolerance ``>= 0`` (``> 0`` unless ``allow_zero``), as a float.

    NaN is refused: every comparison with NaN is false, so ``atol=nan`` would switch a check off.
    """
    ok = _is_real_scalar(value) and math.isfinite(float(value)) and (
        float(value) >= 0 if allow_zero else float(value) > 0)
    if not ok:
        raise error(f"`{name}` is {value!r}: expected a finite number {'>=' if allow_zero else '>'} 0")
    return float(value)


def check_discount(value, error: type[ValueError], name: str = "discount") -> float:
    """A discount γ with 0 < γ < 1 as a float; any real scalar type (``np.float32(0.9)``) is accepted."""
    if not (_is_real_scalar(value) and 0 < float(value) < 1):
        raise error(f"`{name}` is {value!r}: expected a real number with 0 < γ < 1")
    return float(value)


def check_horizon(horizon) -> int:
    """A horizon T: an integer >= 1 (``bool`` refused), as an int."""
    if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
        raise HorizonError(f"`horizon` is {horizon!r}: expected an integer >= 1")
    return int(horizon)
