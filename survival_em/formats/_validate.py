"""One validation path for every reader and converter of :mod:`survival_em.formats` (private).

Each door (a file reader, ``from_gymnasium``, ``from_mdptoolbox``) checks what it reads with
these functions and builds its model with :func:`survival_model`, which is
:class:`~survival_em.core.model.SurvivalModel` itself: so every door refuses exactly what the
model refuses (non-real dtypes, ragged nesting, NaN, ±inf, negative probabilities, rows off 1
by more than ``atol``), always as a :class:`~survival_em.formats.FormatError` whose message
starts with the door (``where``: a file in backticks, or the converter's name) and names the
entry in the door's own terms (``P[2][1]``, ``T: listen : tiger-left``) and its value. A
check that needs memory in proportion to declared sizes runs :func:`check_budget` first.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from survival_em.core.checks import real_array as _real_array
from survival_em.core.csr import safe_sparse
from survival_em.core.errors import ModelError
from survival_em.core.model import SurvivalModel
from survival_em.core.resources import MemoryEstimate, available_memory, format_bytes
from survival_em.formats._errors import FileTooLargeError, FormatError

__all__ = ["ROUNDING_ATOL", "as_format_error", "real_array", "matrices", "probabilities",
           "stochastic_rows", "check_budget", "survival_model"]

#: The largest |row sum − 1| that ``renormalize=True`` rescales, and below which a refusal
#: suggests it (public files round to 6 digits).
ROUNDING_ATOL = 1e-4


@contextlib.contextmanager
def as_format_error(where: str):
    """Re-raise a :class:`ModelError` from the block as a :class:`FormatError` naming ``where``."""
    try:
        yield
    except FormatError:
        raise
    except ModelError as exc:
        raise FormatError(f"{where}: {exc}") from None


def survival_model(where: str, *args, **kwargs) -> SurvivalModel:
    """:class:`SurvivalModel` ``(*args, **kwargs)``, its refusals as FormatErrors naming ``where``."""
    with as_format_error(where):
        return SurvivalModel(*args, **kwargs)


def real_array(where: str, name: str, value) -> np.ndarray:
    """``value`` as float64 after the model's own dtype checks (no bool, complex, string, object,
    ragged nesting: nothing is coerced)."""
    with as_format_error(where):
        return _real_array(name, value, ModelError)


def _matrix(where: str, name: str, value):
    if sp.issparse(value):
        with as_format_error(where):
            return safe_sparse(name, value)
    arr = real_array(where, name, value)
    if arr.ndim != 2:
        raise FormatError(f"{where}: `{name}` has shape {arr.shape}: expected a matrix")
    return arr


def matrices(where: str, name: str, value) -> list:
    """A stack of matrices: a 3-D array, or a sequence (a list, a tuple, a 1-D object array) of
    2-D matrices, dense or scipy sparse, each real and all of one shape. Dense ones come back as
    float64 arrays, sparse ones as checked CSR (:func:`~survival_em.core.csr.safe_sparse`)."""
    if isinstance(value, str | bytes) or not (
            isinstance(value, np.ndarray | Sequence) or sp.issparse(value)):
        raise FormatError(f"{where}: `{name}` is of type {type(value).__name__}: expected a 3-D array "
                          "or a sequence of matrices")
    if sp.issparse(value):
        raise FormatError(f"{where}: `{name}` is one sparse {value.shape} matrix: expected a "
                          "sequence of them, one per action")
    if isinstance(value, np.ndarray) and not (value.dtype == object and value.ndim == 1):
        arr = real_array(where, name, value)
        if arr.ndim != 3:
            raise FormatError(f"{where}: `{name}` has shape {arr.shape}: expected a 3-D array "
                              "or a sequence of matrices")
        mats = list(arr)
    else:
        mats = [_matrix(where, f"{name}[{k}]", m) for k, m in enumerate(value)]
    if not mats:
        raise FormatError(f"{where}: `{name}` is empty: expected one matrix per action")
    for k, m in enumerate(mats):
        if m.shape != mats[0].shape:
            raise FormatError(f"{where}: `{name}[{k}]` has shape {m.shape}: expected "
                              f"{mats[0].shape}, the shape of `{name}[0]`")
    return mats


def probabilities(where: str, values: np.ndarray, entry: Callable[[int], str]) -> None:
    """Refuse a probability that is not finite or is < 0; ``entry(k)`` names the flat index k."""
    bad = ~np.isfinite(values) | (values < 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        why = "not finite" if not np.isfinite(values.flat[k]) else "< 0"
        raise FormatError(f"{where}: {entry(k)} is {float(values.flat[k])!r}: a probability "
                          f"must be finite and >= 0 ({why})")


def stochastic_rows(where: str, sums: np.ndarray, row: Callable[[int], str], *, atol: float,
                    renormalize: bool | None = None,
                    rounding_atol: float = ROUNDING_ATOL) -> float:
    """Check that each row sums to 1 within ``atol``; ``row(k)`` names the flat row k.

    Returns the largest |sum − 1| that the caller must rescale: 0 unless ``renormalize`` and
    the worst row is off by more than ``atol`` but at most ``rounding_atol``. ``renormalize``
    None means the door has no such option. A refusal names the worst row; only a row within
    ``rounding_atol`` of 1 (rounding, not an error) is told about ``renormalize=True``.
    """
    sums = np.asarray(sums, dtype=np.float64).ravel()
    if not sums.size:
        return 0.0
    err = np.where(np.isfinite(sums), np.abs(sums - 1.0), np.inf)
    k = int(np.argmax(err))
    worst = float(err[k])
    if worst <= atol:
        return 0.0
    rounded = worst <= rounding_atol
    if renormalize and rounded:
        return worst
    what = (f"{where}: {row(k)} has no entries (sums to 0, not 1)" if sums[k] == 0 else
            f"{where}: {row(k)} sums to {float(sums[k])!r}, not 1 (|error| {worst:.3g})")
    if renormalize:
        raise FormatError(f"{what} > {rounding_atol:g}: too far from 1 to be rounding; "
                          "`renormalize=True` does not rescale it")
    if renormalize is False and rounded:
        raise FormatError(f"{what}; the row looks rounded: pass `renormalize=True` "
                          f"(--renormalize) to rescale every row by its sum (|error| <= "
                          f"{rounding_atol:g})")
    raise FormatError(f"{what} > atol {atol:g} (nothing is renormalised)")


def check_budget(where: str, what: str, estimate: MemoryEstimate,
                 max_bytes: float | None) -> None:
    """Raise :class:`FileTooLargeError` when ``estimate`` exceeds ``max_bytes`` (None: the memory
    available, :func:`~survival_em.core.resources.available_memory`, the .npz reader's budget;
    inf: no bound). Run before anything of the estimated size is allocated."""
    limit = available_memory() if max_bytes is None else max_bytes
    if limit is None or math.isinf(limit) or estimate.bytes <= limit:
        return
    parts = ", ".join(f"{k} {format_bytes(v)}" for k, v in estimate.terms.items() if v)
    budget = "of memory available" if max_bytes is None else "allowed by `max_bytes`"
    raise FileTooLargeError(f"{where}: {what}: about {format_bytes(estimate.bytes)} needed "
                            f"({parts}), more than the {format_bytes(limit)} {budget}")


def estimate(**terms: float) -> MemoryEstimate:
    """A :class:`MemoryEstimate` from named byte counts (underscores read as spaces)."""
    clean = {k.replace("_", " "): int(v) for k, v in terms.items()}
    return MemoryEstimate(int(sum(clean.values())), clean)


def expected_reward(where: str, rows: np.ndarray, weights: np.ndarray, values: np.ndarray,
                    n_rows: int, row: Callable[[int], str]) -> np.ndarray:
    """Σ weights·values per row: the expected reward of a step, over its outcomes of positive
    probability ``weights`` (a value where the weight is 0 is never read).

    A value of −inf makes its row −inf (sure death); ``values`` must hold no NaN or +inf (the
    caller refused them, naming the entry). A sum that overflows float64 (to ±inf without a
    −inf value) raises :class:`FormatError` naming ``row(k)``.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        out = np.bincount(rows, weights=weights * values, minlength=n_rows)
    sure_death = np.bincount(rows, weights=np.isneginf(values), minlength=n_rows) > 0
    overflow = np.isnan(out) | np.isposinf(out) | (np.isneginf(out) & ~sure_death)
    if overflow.any():
        k = int(np.flatnonzero(overflow)[0])
        raise FormatError(f"{where}: the expected reward of {row(k)} is {float(out[k])!r}: the sum "
                          "overflows float64; rescale the rewards")
    out[sure_death] = -np.inf
    return out
