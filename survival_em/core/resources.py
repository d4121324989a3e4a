"""Memory a run will need, and memory the machine has: checked before any work starts.

A run of the exact recursions holds a few ``(T, S, A)`` float64 tables (the E-step's output, the
policy it becomes, the posterior's messages) and a few copies of the transition matrix (the
backward and forward operators, the sampling sums). :func:`estimate_run_memory` bounds the peak
from the sizes alone, so a command line can refuse a run that cannot fit (exit 2, with the
estimate) instead of failing to allocate after minutes of work. The coefficients are measured
peaks (``tracemalloc``) of the verify pipeline on random and grid models, rounded up.

:func:`available_memory` is what the process may still allocate: the least of the system's
available memory, what a cgroup (container) limit leaves and what the address-space limit
(``RLIMIT_AS``) leaves.
"""

from __future__ import annotations

import math
import os
import re
import sys
from typing import NamedTuple

from survival_em.core.errors import HorizonError

__all__ = ["MemoryEstimate", "estimate_run_memory", "estimate_dense_build", "available_memory",
           "parse_size", "format_bytes", "MemoryLimitError", "check_memory",
           "BYTES_PER_TABLE_ENTRY", "BYTES_PER_NONZERO", "BASELINE_BYTES",
           "HUGE_PAGES_ENV", "huge_pages_off"]

#: Bytes per (t, s, a) entry at the peak of a run (five float64 ``(T, S, A)`` tables).
BYTES_PER_TABLE_ENTRY = 40
#: Bytes per stored transition or observation probability (about five CSR copies of value + index).
BYTES_PER_NONZERO = 64
#: The interpreter, numpy/scipy and the small fixed checks.
BASELINE_BYTES = 256 * 2**20


class MemoryLimitError(HorizonError):
    """A run would need more memory than the machine has (or than ``--max-memory`` allows)."""


class MemoryEstimate(NamedTuple):
    """bytes: the estimated peak; terms: the named parts it is the sum of (bytes each)."""

    bytes: int
    terms: dict


def estimate_run_memory(n_states: int, n_actions: int, horizon: int, nnz: int,
                        observation_nnz: int = 0) -> MemoryEstimate:
    """An upper estimate of the peak memory of the exact recursions at horizon T.

    ``BYTES_PER_TABLE_ENTRY``·T·S·A + ``BYTES_PER_NONZERO``·(nnz + nnz_obs) + 16·T·S (the
    deterministic policies' action tables and curves) + ``BASELINE_BYTES``.
    """
    terms = {
        "(T, S, A) tables": BYTES_PER_TABLE_ENTRY * horizon * n_states * n_actions,
        "sparse operators": BYTES_PER_NONZERO * (nnz + observation_nnz),
        "(T, S) tables": 16 * horizon * n_states,
        "baseline": BASELINE_BYTES,
    }
    return MemoryEstimate(int(sum(terms.values())), terms)


def estimate_dense_build(n_states: int, n_actions: int, n_observations: int | None = None
                         ) -> MemoryEstimate:
    """Memory to build a dense random model (``random:SEED:S,A[,O]``): the ``(A, S, S)`` draw and
    its CSR copy, before the run itself."""
    terms = {"dense (A, S, S) transitions, twice": 16 * n_actions * n_states * n_states,
             "dense (S, O) observations, twice": 16 * n_states * (n_observations or 0),
             "baseline": BASELINE_BYTES}
    return MemoryEstimate(int(sum(terms.values())), terms)


def _meminfo_available() -> int | None:
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _address_space_left() -> int | None:
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            used = next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmSize:"))
    except (OSError, StopIteration, ValueError):
        used = 0
    return max(0, soft - used)


def _cgroup_left() -> int | None:
    """What a cgroup-v2 memory limit (a container's) leaves, if one is set."""
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as fh:
            limit = fh.read().strip()
        with open("/sys/fs/cgroup/memory.current", encoding="ascii") as fh:
            current = int(fh.read().strip())
    except (OSError, ValueError):
        return None
    return None if limit == "max" else max(0, int(limit) - current)


def available_memory() -> int | None:
    """Bytes this process may still allocate (None when it cannot be told): the least of the
    system's available memory, a container's cgroup limit and the address-space limit."""
    found = [x for x in (_meminfo_available(), _cgroup_left(), _address_space_left())
             if x is not None]
    return min(found) if found else None


_UNITS = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def parse_size(text: str) -> float:
    """``"512M"``, ``"8G"``, ``"1.5T"``, a byte count, or ``"unlimited"`` (inf), as bytes."""
    t = str(text).strip().upper()
    if t in ("UNLIMITED", "INF", "NONE"):
        return math.inf
    t = t.removesuffix("IB").removesuffix("B")
    match = re.fullmatch(r"(\d+(?:\.\d*)?)\s*([KMGT]?)", t)
    if not match:
        raise HorizonError(f"`--max-memory` {text!r}: expected a size like 512M, 8G or 'unlimited'")
    value = float(match.group(1)) * _UNITS[match.group(2)]
    if not value > 0:
        raise HorizonError(f"`--max-memory` {text!r}: expected a size > 0")
    return value


def format_bytes(n: float) -> str:
    if math.isinf(n):
        return "unlimited"
    for unit in ("TiB", "GiB", "MiB", "KiB"):
        scale = _UNITS[unit[0]]
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} B"


def check_memory(estimate: MemoryEstimate, limit: float | None, what: str) -> None:
    """Raise :class:`MemoryLimitError` when ``estimate`` exceeds ``limit`` (None: what the machine
    has now, :func:`available_memory`; inf: no check)."""
    if limit is None:
        limit = available_memory()
        source = "available on this machine"
    else:
        source = "allowed by `--max-memory`"
    if limit is None or math.isinf(limit) or estimate.bytes <= limit:
        return
    parts = ", ".join(f"{k} {format_bytes(v)}" for k, v in estimate.terms.items() if v)
    raise MemoryLimitError(
        f"{what} needs about {format_bytes(estimate.bytes)} ({parts}); {format_bytes(limit)} "
        f"{source}. Reduce the sizes or the horizon, or pass `--max-memory SIZE` "
        "(or `--max-memory unlimited`) to insist")


#: Set to 1 to keep transparent huge pages in the command-line tools (see below).
HUGE_PAGES_ENV = "SURVIVAL_EM_HUGE_PAGES"
_PR_SET_THP_DISABLE = 41  # linux/prctl.h


def huge_pages_off() -> bool:
    """Turn transparent huge pages off for this process (Linux; the command-line tools call it
    first). Returns True when they were turned off.

    numpy asks for huge pages (``madvise``) on every array of 4 MiB or more. Where the system
    compacts memory on a huge page's first touch (``defrag`` set to ``madvise``, common on
    virtual machines), that touch is slow and a run pays it on every byte of its peak memory,
    while the kernels' steps, once the memory is touched, take the same time either way.
    ``prctl(PR_SET_THP_DISABLE)`` applies to this process and the processes it starts only.
    Not called on import: a program that imports the library keeps its own setting.
    ``SURVIVAL_EM_HUGE_PAGES=1`` keeps huge pages in the tools too.
    """
    if os.environ.get(HUGE_PAGES_ENV) == "1" or not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_THP_DISABLE, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):  # no libc, or no prctl in it
        return False
