"""The one kernel selector of the package (re-exported by :mod:`survival_em.core.kernels`).

The backend, one selector for every kernel of the package (:mod:`survival_em.core.kernels`,
:mod:`survival_em.core.forward` and :mod:`survival_em.pomdp._kernels`):
``SURVIVAL_EM_KERNELS=auto|numba|numpy`` in the environment (read at import; default
``auto``), or :func:`use_backend` (a context manager, process-wide and not thread-safe: for
tests and benchmarks). The public calls that take ``backend="auto"|"numba"|"numpy"`` set the
same selector for their own duration and thread (:func:`call_backend`). ``numba`` and
``numpy`` force one path for every model; ``auto`` takes numba for a model whose (S·A, S)
matrix has at least :data:`AUTO_MIN_NNZ` non-zeros and numpy below (and numpy for every
model when numba is not installed). Why: numba compiles a kernel
on its first call after an install (seconds per kernel, cached on disk after), while below
that size a step of either path is mostly fixed per-call overhead and numpy's costs a
fraction of a millisecond more (``benchmarks/bench_coldstart.py --crossover`` measures
where numpy's time starts to grow with the matrix), so a small model (a quick start, the
brute-force checks, ``verify --model random:3``) never waits for a compile. While numba
compiles one of the package's kernels, the progress displays say :data:`COMPILING`. The choice
depends on the model alone, never on timing or on what is compiled, so a run's numbers
are the same run to run. :func:`backend` says which path a model gets. The numpy path is
the reference; tests/core/test_kernels.py checks that the two agree (bitwise for the
sums, ~1e-15 relative for exp/log), forcing each, and tests/core/test_kernel_interface.py
runs every operation on each backend against dense arithmetic.
"""

from __future__ import annotations

import contextlib
import os
import threading

__all__ = ["backend", "mode", "use_backend", "call_backend", "AUTO_MIN_NNZ", "MODES", "COMPILING",
           "HAVE_NUMBA", "BackendError"]


class BackendError(ValueError):
    """``SURVIVAL_EM_KERNELS`` (or :func:`use_backend`) names no available backend."""


try:  # numba is optional (the ``fast`` extra)
    import numba  # noqa: F401
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    HAVE_NUMBA = False


#: The settings of the selector (module docstring).
MODES = ("auto", "numba", "numpy")
#: ``auto`` takes numba for a model with at least this many transition non-zeros.
AUTO_MIN_NNZ = 4096


def _check(name) -> str:
    if name not in MODES:
        raise BackendError(f"`SURVIVAL_EM_KERNELS` is {name!r}: expected 'auto', 'numba' or "
                           "'numpy'")
    if name == "numba" and not HAVE_NUMBA:
        raise BackendError("`SURVIVAL_EM_KERNELS` is 'numba' but numba is not installed "
                           "(pip install survival-em[fast])")
    return name


_MODE = _check(os.environ.get("SURVIVAL_EM_KERNELS", "auto"))


def mode() -> str:
    """The selector's setting: ``"auto"``, ``"numba"`` or ``"numpy"``."""
    return _MODE


def backend(model=None) -> str:
    """The kernels a call on ``model`` runs: ``"numba"`` or ``"numpy"``.

    Under ``auto`` it is numba when numba is installed and the model's matrix has at least
    :data:`AUTO_MIN_NNZ` non-zeros; without a model, the path of a large model.
    """
    chosen = getattr(_CALL, "mode", None) or _MODE
    if chosen != "auto":
        return chosen
    if not HAVE_NUMBA:
        return "numpy"
    if model is None:
        return "numba"
    return "numba" if model.transition_matrix.nnz >= AUTO_MIN_NNZ else "numpy"


def _numpy(model) -> bool:
    """Whether calls on ``model`` take the numpy path."""
    return backend(model) == "numpy"


@contextlib.contextmanager
def use_backend(name: str):
    """Run a block with the selector set to ``name`` (one of :data:`MODES`; process-wide,
    not thread-safe)."""
    global _MODE
    old, _MODE = _MODE, _check(name)
    try:
        yield
    finally:
        _MODE = old


_CALL = threading.local()  # a call's own setting (call_backend), over the process's


@contextlib.contextmanager
def call_backend(name: str, argument: str = "backend"):
    """Run one public call with its ``backend`` argument: ``"auto"`` leaves the selector as it
    is, ``"numba"`` or ``"numpy"`` force that path in this thread until the call returns.

    Raises :class:`BackendError` (a ``ValueError``) naming ``argument`` for any other value,
    or ``"numba"`` without numba."""
    if name not in MODES:
        raise BackendError(f"`{argument}` is {name!r}: expected one of "
                           f"{', '.join(map(repr, MODES))}")
    if name == "numba" and not HAVE_NUMBA:
        raise BackendError(f"`{argument}` is 'numba' but numba is not installed: use 'auto' or "
                           "'numpy'")
    if name == "auto":
        yield
        return
    old, _CALL.mode = getattr(_CALL, "mode", None), name
    try:
        yield
    finally:
        _CALL.mode = old


#: What the progress displays say while numba compiles one of the package's kernels.
COMPILING = "compiling kernels, once per install"


def _watch_compiles() -> None:
    """Tell the progress displays (:func:`survival_em.core.progress.notice`) while numba
    compiles a kernel of this package: the first run after an install compiles each kernel
    it calls (numba's cache keeps them on disk after), and without a word the display would
    sit at its first count meanwhile."""
    import threading

    from numba.core import event

    from survival_em.core import progress as _progress

    depth = {"n": 0}
    lock = threading.Lock()

    def ours(ev) -> bool:  # a kernel of this package (numba compiles other code too)
        disp = ev.data.get("dispatcher")
        return getattr(getattr(disp, "py_func", None), "__module__", "").startswith("survival_em")

    def count(ev, step: int) -> None:
        """Nested compiles (a kernel and its inlined helpers) count once: the notice goes up
        at the first start and down at the last end."""
        if not ours(ev):
            return
        with lock:
            depth["n"] += step
            edge = depth["n"] == (1 if step > 0 else 0)
        if edge:
            _progress.notice(COMPILING if step > 0 else None)

    class _Compiles(event.Listener):
        def on_start(self, ev):
            count(ev, +1)

        def on_end(self, ev):
            count(ev, -1)

    event.register("numba:compile", _Compiles())


if HAVE_NUMBA:
    _watch_compiles()
