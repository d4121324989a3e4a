"""Shared pieces of the fuzz suite (tests/core/test_fuzz_*.py): settings and the memory cap."""

from __future__ import annotations

import contextlib

from hypothesis import HealthCheck, settings

try:
    import resource
except ImportError:  # pragma: no cover - not POSIX
    resource = None

#: Deterministic (every draw comes from hypothesis' fixed derandomised seed), no example
#: database, no per-example deadline (the machine is shared).
FUZZ = settings(derandomize=True, database=None, deadline=None, max_examples=150,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

#: Address space a fuzzed call may add to the process (far below any "oversized" declaration).
MEMORY_CAP_BYTES = 2 * 2**30


def _vm_size() -> int:
    with open("/proc/self/status", encoding="ascii") as fh:
        return next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmSize:"))


@contextlib.contextmanager
def memory_cap(extra: int = MEMORY_CAP_BYTES):
    """Cap the address space at its current size + ``extra`` (restored after): a fuzzed input
    that makes the library allocate gigabytes fails with MemoryError, which the tests refuse."""
    if resource is None:  # pragma: no cover
        yield
        return
    try:
        limit = _vm_size() + extra
    except (OSError, StopIteration):  # pragma: no cover - no /proc
        yield
        return
    old = resource.getrlimit(resource.RLIMIT_AS)
    if old[1] != resource.RLIM_INFINITY and old[1] < limit:  # pragma: no cover
        limit = old[1]
    resource.setrlimit(resource.RLIMIT_AS, (limit, old[1]))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, old)
