"""Shared pieces of the fuzz suite (tests/core/test_fuzz_*.py): settings, the memory cap, and
the strategies that damage valid inputs of each door of survival_em.formats."""

from __future__ import annotations

import contextlib
import re
import warnings

import numpy as np
import scipy.sparse as sp
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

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


# -- the doors of survival_em.formats: strategies that damage valid inputs ------------------------
#: Per fuzzed call: the CPU seconds of this process it may take. CPU time, not wall time, so that
#: the machine's load cannot fail a test; a hang or a quadratic blow-up still exceeds it (a
#: valid tiny model takes milliseconds, the largest declared sizes the fuzz writes about 3 s).
TIME_BUDGET_S = 30.0

#: The default run's examples per door (a few seconds each); the deep run's, behind the ``deep``
#: marker (``pytest -m deep``).
DOOR_EXAMPLES = 100
DOOR_EXAMPLES_DEEP = 2000

#: Tokens a damaged ``.POMDP`` file may gain: keywords out of place, numbers Python reads but
#: the format does not (``²``, full-width and Arabic-indic digits, ``1_0``, ``nan``), sizes
#: that overflow, names that are no names, NUL and comment characters.
CASSANDRA_TOKENS = [
    "*", ":", "uniform", "identity", "T", "O", "R", "T:", "states", "actions", "observations",
    "start", "include", "exclude", "values", "cost", "reward", "discount", "0", "1", "2", "-1",
    "-0", ".5", "1.", "1e-3", "1e999", "-1e999", "nan", "NaN", "inf", "-inf", "Infinity",
    "99999999999999999999", "4294967296", "²", "２", "٣", "1_0", "0x1", "0,5", "é", "\x00",
    "tiger-left", "listen", "a.b", "#", "\n", "", "start:", "1 1 1 1 1 1 1 1",
]

_PIECES = re.compile(r"(\s+|:)")
_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


def _token(draw) -> str:
    return draw(st.one_of(st.sampled_from(CASSANDRA_TOKENS), st.text(max_size=4),
                          st.integers(-10, 10**20).map(str),
                          st.floats(allow_nan=True, allow_infinity=True).map(repr)))


@st.composite
def damaged_cassandra(draw, texts: list[str]) -> bytes:
    """The bytes of a valid ``.POMDP`` text (one of ``texts``) after one to three of: a token
    replaced, deleted or repeated, a number changed, a declared size changed (to 0 .. 10¹⁵), a
    line dropped or repeated, truncation at any byte, bytes flipped or inserted."""
    text = draw(st.sampled_from(texts))
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["token", "number", "size", "line", "truncate", "bytes"]))
        pieces = _PIECES.split(text)
        words = [i for i, p in enumerate(pieces) if p and not p.isspace()]
        if op == "token" and words:
            i = draw(st.sampled_from(words))
            how = draw(st.sampled_from(["replace", "delete", "repeat"]))
            pieces[i] = {"replace": _token(draw), "delete": "",
                         "repeat": pieces[i] + " " + pieces[i]}[how]
        elif op == "number":
            numbers = [i for i in words if _NUMBER.fullmatch(pieces[i])]
            if numbers:
                pieces[draw(st.sampled_from(numbers))] = draw(st.one_of(
                    st.floats(allow_nan=True, allow_infinity=True).map(repr),
                    st.integers(-2, 10**6).map(str), st.sampled_from(["-0", "1e-320", "1e308"])))
        elif op == "size":
            key = draw(st.sampled_from(["states", "actions", "observations"]))
            size = draw(st.one_of(st.integers(0, 12), st.integers(13, 10**15),
                                  st.sampled_from([1000, 3000, 10**5, 10**6, 10**7])))
            text = re.sub(rf"^{key}:[^\n]*", f"{key}: {size}", text, count=1, flags=re.M)
            continue
        elif op == "line":
            lines = text.split("\n")
            i = draw(st.integers(0, len(lines) - 1))
            lines[i:i + 1] = [] if draw(st.booleans()) else [lines[i], lines[i]]
            text = "\n".join(lines)
            continue
        elif op == "truncate":
            text = text[: draw(st.integers(0, len(text)))]
            continue
        elif op == "bytes":
            raw = bytearray(text.encode("utf-8"))
            for _ in range(draw(st.integers(1, 3))):
                i = draw(st.integers(0, max(len(raw) - 1, 0)))
                if raw and draw(st.booleans()):
                    raw[i] ^= 1 << draw(st.integers(0, 7))
                else:
                    raw[i:i] = draw(st.binary(min_size=1, max_size=3))
            return bytes(raw)
        text = "".join(pieces)
    return text.encode("utf-8")


JUNK = st.one_of(st.none(), st.booleans(), st.integers(-3, 10), st.sampled_from([2**63, 10**400]),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=3),
                 st.complex_numbers(max_magnitude=2), st.tuples(st.integers(0, 2)),
                 st.just(np.float64(0.5)), st.just(np.int64(1)), st.just(np.array([1, 0])))


@st.composite
def damaged_arrays(draw, P: np.ndarray, R: np.ndarray):
    """pymdptoolbox's (P, R) after one or two of: a value replaced (NaN, ±inf, negative, huge,
    tiny), a dtype changed (complex, string, bool, object, small ints), a shape changed (an
    axis dropped or added, transposed, an action dropped), the matrices made a ragged or
    mixed list or tuple, sparse (any scipy format), or a 1-D object array as pymdptoolbox's own."""
    P, R = P.copy(), R.copy()
    for _ in range(draw(st.integers(1, 2))):
        target = draw(st.sampled_from(["P", "R"]))
        arr = P if target == "P" else R
        op = draw(st.sampled_from(["value", "dtype", "shape", "list", "sparse", "objects"]))
        if op == "value" and isinstance(arr, np.ndarray) and arr.dtype == np.float64 and arr.size:
            arr = arr.copy()
            arr.flat[draw(st.integers(0, arr.size - 1))] = draw(st.one_of(
                st.floats(allow_nan=True, allow_infinity=True),
                st.sampled_from([-np.inf, -1e-300, 1e300, -800.0, 2.0])))
        elif op == "dtype" and isinstance(arr, np.ndarray) and arr.dtype != object:
            dtype = draw(st.sampled_from([np.complex128, "U8", bool, object, np.int8, np.float32,
                                          np.uint16]))
            with np.errstate(invalid="ignore", over="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    arr = arr.astype(dtype)
                except (TypeError, ValueError):                 # "0.1" as an integer
                    pass
        elif op == "shape" and isinstance(arr, np.ndarray) and arr.ndim >= 1:
            how = draw(st.sampled_from(["drop", "add", "transpose", "first"]))
            arr = {"drop": lambda x: x[..., 0], "add": lambda x: x[None],
                   "transpose": lambda x: x.T, "first": lambda x: x[:1]}[how](arr)
        elif op == "list" and isinstance(arr, np.ndarray) and arr.ndim >= 1:
            mats = list(arr)
            if mats and draw(st.booleans()):
                k = draw(st.integers(0, len(mats) - 1))
                if isinstance(mats[k], np.ndarray) and mats[k].ndim:
                    mats[k] = mats[k][..., :-1]                     # ragged
            arr = tuple(mats) if draw(st.booleans()) else mats
        elif op == "sparse" and isinstance(arr, np.ndarray) and arr.ndim == 3 and arr.dtype.kind in "iuf":
            fmt = draw(st.sampled_from(["csr", "csc", "coo", "lil", "dok", "bsr"]))
            arr = [sp.csr_array(m).asformat(fmt) for m in arr]
        elif op == "objects" and isinstance(arr, np.ndarray) and arr.ndim == 3:
            objects = np.empty(arr.shape[0], dtype=object)
            for k, m in enumerate(arr):
                objects[k] = sp.csr_matrix(m) if m.dtype.kind in "iufb" else m
            arr = objects
        if target == "P":
            P = arr
        else:
            R = arr
    return P, R


@st.composite
def damaged_tables(draw):
    """(table, n_states, n_actions, death, survival): a valid Gymnasium-style table of 1-4
    states and 1-3 actions, then an outcome's field, an outcome, a row or the sizes replaced
    by junk; ``death`` a list, an array, a mask or a callable, any of them holding junk."""
    n_s, n_a = draw(st.integers(1, 4)), draw(st.integers(1, 3))
    table = {}
    for s in range(n_s):
        table[s] = {}
        for a in range(n_a):
            k = draw(st.integers(1, 3))
            table[s][a] = [(1.0 / k, draw(st.integers(0, n_s - 1)), float(draw(st.integers(-1, 1))),
                            draw(st.booleans())) for _ in range(k)]
    for _ in range(draw(st.integers(0, 2))):
        s = draw(st.integers(0, len(table) - 1))
        if not table[s]:
            continue
        a = draw(st.sampled_from(sorted(table[s])))
        op = draw(st.sampled_from(["field", "outcome", "row", "drop", "sizes"]))
        if not isinstance(table[s].get(a), list) or not all(
                isinstance(x, tuple) and len(x) == 4 for x in table[s][a]):
            continue                                       # already damaged there
        if op == "field":
            k = draw(st.integers(0, len(table[s][a]) - 1))
            item = list(table[s][a][k])
            item[draw(st.integers(0, 3))] = draw(JUNK)
            table[s][a][k] = tuple(item)
        elif op == "outcome":
            table[s][a].append(draw(JUNK))
        elif op == "row":
            table[s][a] = draw(JUNK)
        elif op == "drop":
            del table[s][a]
        else:
            n_s, n_a = draw(st.one_of(JUNK, st.integers(0, 6))), draw(st.one_of(JUNK, st.integers(0, 4)))
    death = draw(st.one_of(
        st.lists(st.one_of(st.integers(-1, 5), JUNK), max_size=3),
        st.just(np.array([True, False])), st.just(np.array([0])), st.just("holes"), JUNK,
        JUNK.map(lambda value: lambda s, a, s2, r, t: value),
        st.just(lambda s, a, s2, r, t: r < 0)))
    survival = draw(st.one_of(st.none(), JUNK.map(lambda value: lambda *_: value)))
    return table, n_s, n_a, death, survival
