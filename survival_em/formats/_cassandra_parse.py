"""The grammar of Cassandra's ``.POMDP`` files (pomdp-solve), parsed into sparse arrays.

Reference: A. R. Cassandra, "POMDP file format", https://pomdp.org/code/pomdp-file-spec.html
(pomdp-solve 5.4). Supported: the preamble ``discount:``, ``values: reward|cost``,
``states:`` / ``actions:`` / ``observations:`` as a count or a list of names, ``start:`` as a
vector, ``uniform``, one state, ``start include:`` / ``start exclude:``; the entries
``T:``/``O:``/``R:`` with ``*`` wildcards, single values, rows, whole matrices and the words
``uniform`` / ``identity``. Later entries overwrite earlier ones, as in pomdp-solve.
Nothing is renormalised here: :mod:`survival_em.formats.cassandra` checks the rows.

Tokens are as pomdp-solve's lexer reads them: a count or an index is ASCII digits, a number
is ASCII decimal (:mod:`survival_em.formats._numbers`), a name an ASCII letter followed by
letters, digits, ``_`` or ``-``. A probability (``T:``, ``O:``, ``start:``) is finite and
``>= 0``; a reward may be −inf (sure death; a cost of +inf) but not +inf or NaN. Every
refusal is a :class:`FormatError` naming the file, the line, the entry, the token and its column.

**Sizes are checked before they are trusted.** The file's declared sizes must fit the memory
budget (``max_bytes``, default the memory available, the ``.npz`` reader's budget) for the
least a valid file of those sizes needs (every T and O row written, a model of at least
(S + 1)·A transitions) before anything of their size is allocated; then the entries are read
as written, each one's extent (the points its wildcards, ``uniform`` and ``identity`` cover)
counted without expanding it, and the total checked again. Only then is each T/O entry
expanded, to its non-zeros only. Which entry wins at a point ("later entries overwrite") is
decided on the points themselves: an entry covers its *footprint* (the points that agree with
its fixed indices; a row or matrix entry covers its whole row or matrix, zeros included), and a
point keeps the value of the last entry whose footprint holds it. R entries are never expanded:
their values are looked up at the points the model reaches (:meth:`CassandraRewards.at`), so
``R: * : * : * : * -1`` costs nothing on a large sparse file. Time and memory are linear in the
file's tokens and the model's non-zeros (times a log for the sorts).
"""

from __future__ import annotations

import bisect
import re
from array import array
from math import prod
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from survival_em.core.resources import BYTES_PER_NONZERO
from survival_em.formats._errors import FileTooLargeError, FormatError
from survival_em.formats._numbers import (
    INTEGER,
    NumberError,
    foreign_hint,
    parse_int,
    parse_probability,
    parse_real,
)
from survival_em.formats._validate import check_budget, estimate

__all__ = ["CassandraPOMDP", "CassandraRewards", "parse_cassandra"]

_TOKEN = re.compile(r"#[^\n]*|:|[^\s:#]+")
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*")
_PREAMBLE = ("discount", "values", "states", "actions", "observations", "start")
_ENTRY = ("T", "O", "R")
#: Peak bytes per T/O non-zero while the entries are expanded and resolved (coordinates,
#: value, entry number, footprint look-ups, the CSR built from the winners; measured ≈ 100).
BYTES_PER_ENTRY = 128
#: Bytes per name held (a Python str and its place in a tuple and a dict).
BYTES_PER_NAME = 128
#: Entry blocks: numbers as written, ``uniform``, ``identity``.
_VALUES, _UNIFORM, _IDENTITY = 0, 1, 2
_WORDS = {"uniform": _UNIFORM, "identity": _IDENTITY}
#: The largest A·S²·O this reader indexes (the flat index of an R point is an int64).
MAX_INDEX_SPACE = 2**62


class CassandraRewards:
    """The ``R:`` entries of a file as written, looked up at points (never expanded).

    An entry fixes some of (a, s, s', o) and leaves the others free (``*``, or given by its
    row over o or matrix over (s', o)); its value at a point is its scalar, row[o] or
    matrix[s', o]. The value of R(a, s, s', o) is the last entry's whose footprint holds the
    point, 0 where none does (pomdp-solve's default). Costs are already negated.
    """

    def __init__(self, entries: _Entries):
        self._entries = entries

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(A, S, S, O)."""
        return tuple(self._entries.dims)

    def at(self, a, s, s2, o) -> np.ndarray:
        """R(a, s, s', o) at the points given by four integer arrays of one shape."""
        coords = [np.asarray(x, dtype=np.int64).ravel() for x in (a, s, s2, o)]
        return self._entries.value_at(coords).reshape(np.shape(a))

    def dense(self) -> np.ndarray:
        """The (A, S, S, O) array, for small files only."""
        grid = np.indices(self.shape).reshape(4, -1)
        return self.at(*grid).reshape(self.shape)

    def __repr__(self) -> str:
        return f"CassandraRewards(shape={self.shape}, entries={len(self._entries)})"


class CassandraPOMDP(NamedTuple):
    """A ``.POMDP`` file as written, in sparse arrays (file indices and names).

    discount: the file's γ (None when absent).
    values: ``"reward"`` or ``"cost"`` (as written; ``rewards`` below are rewards either way).
    states, actions, observations: names (``"0" .. "n−1"`` for a count).
    start: b₀(s), shape (S,) (uniform when the file has no ``start:``).
    transitions: T(s' | s, a), one CSR (S, S) per action.
    observation_probs: O(o | s', a), one CSR (S, O) per action: the observation after action a
        lands in s'.
    rewards: R(a, s, s', o) as :class:`CassandraRewards`; a ``values: cost`` file's costs negated.
    """

    discount: float | None
    values: str
    states: tuple
    actions: tuple
    observations: tuple
    start: np.ndarray
    transitions: tuple
    observation_probs: tuple
    rewards: CassandraRewards

    def dense_transitions(self) -> np.ndarray:
        """T as an (A, S, S) array, for small files only."""
        return np.stack([m.toarray() for m in self.transitions])

    def dense_observations(self) -> np.ndarray:
        """O as an (A, S, O) array, for small files only."""
        return np.stack([m.toarray() for m in self.observation_probs])

    def __repr__(self) -> str:
        return (f"CassandraPOMDP(S={len(self.states)}, A={len(self.actions)}, "
                f"O={len(self.observations)}, discount={self.discount}, values={self.values!r})")


class _Entries:
    """The T, O or R entries of a file in file order (entry k is the k-th of its kind).

    Columnar: ``fixed[k]`` holds, per coordinate, the index the entry names or −1 (free: ``*``
    or given by its block); ``given[k]`` how many trailing coordinates its block spans (0 a
    value, 1 a row, 2 a matrix); ``kind[k]`` its block, :data:`_VALUES` (numbers at
    ``offset[k]`` in the pooled values), :data:`_UNIFORM` or :data:`_IDENTITY`.
    """

    def __init__(self, dims: tuple[int, ...]):
        self.dims = tuple(int(d) for d in dims)
        self._fixed: list[int] = []
        self._given: list[int] = []
        self._kind: list[int] = []
        self._offset: list[int] = []
        self._pool = array("d")
        self._arrays = None

    def __len__(self) -> int:
        return len(self._given)

    def add(self, fixed: tuple[int, ...], given: int, kind: int, values=None) -> None:
        """One entry; ``values``: a float (a single value) or an array (a row or a matrix)."""
        self._fixed.extend(fixed)
        self._given.append(given)
        self._kind.append(kind)
        self._offset.append(len(self._pool))
        if isinstance(values, float):
            self._pool.append(values)
        elif values is not None:
            self._pool.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
        self._arrays = None

    def _columns(self):
        """(fixed (n, d), given, kind, offset, pool, free lead coordinates (n, d) bool)."""
        if self._arrays is None:
            d = len(self.dims)
            fixed = np.asarray(self._fixed, dtype=np.int64).reshape(-1, d)
            given = np.asarray(self._given, dtype=np.int64)
            lead = (np.arange(d)[None, :] < (d - given)[:, None])
            self._arrays = (fixed, given, np.asarray(self._kind, dtype=np.int64),
                            np.asarray(self._offset, dtype=np.int64),
                            np.frombuffer(self._pool, dtype=np.float64) if self._pool
                            else np.zeros(0), lead & (fixed < 0), lead & (fixed >= 0))
        return self._arrays

    def _block_sizes(self) -> np.ndarray:
        """How many values each entry's block spans (1 for a single value)."""
        _, given, *_ = self._columns()
        d = len(self.dims)
        sizes = np.ones(len(self), dtype=np.int64)
        sizes[given >= 1] = self.dims[d - 1]
        sizes[given == 2] *= self.dims[d - 2]
        return sizes

    def nonzeros_written(self) -> float:
        """How many non-zeros expanding every entry makes (before any is overwritten), exactly
        (as a float: the product of declared sizes may exceed int64)."""
        if not len(self):
            return 0.0
        _, given, kind, offset, pool, free, _ = self._columns()
        dims = np.asarray(self.dims, dtype=np.float64)
        n_w = np.where(free, dims[None, :], 1.0).prod(axis=1)
        sizes = self._block_sizes()
        csum = np.r_[0, np.cumsum(pool != 0)]
        nnz = np.where(kind == _VALUES, csum[np.minimum(offset + sizes, csum.size - 1)]
                       - csum[np.minimum(offset, csum.size - 1)], 0).astype(np.float64)
        nnz[kind == _UNIFORM] = sizes[kind == _UNIFORM]
        nnz[kind == _IDENTITY] = self.dims[-1]
        return float(n_w @ nnz)

    # -- footprints -----------------------------------------------------------------------
    def _footprints(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per set of fixed coordinates: (the coordinates, sorted footprint keys, the last entry
        of each key)."""
        fixed, *_, named = self._columns()
        bits = named @ (1 << np.arange(len(self.dims)))
        tables = []
        for b in np.unique(bits):
            members = np.flatnonzero(bits == b)
            coords = np.flatnonzero(named[members[0]])
            keys = np.zeros(members.size, dtype=np.int64)
            for c in coords:
                keys = keys * self.dims[c] + fixed[members, c]
            order = np.argsort(keys, kind="stable")
            keys, members = keys[order], members[order]
            last = np.r_[keys[1:] != keys[:-1], True]
            tables.append((coords, keys[last], members[last]))
        return tables

    def covering(self, coords: list[np.ndarray], after: int = -1) -> np.ndarray:
        """For each point, the last entry whose footprint holds it: −1 where none does, and
        ``after`` where no entry after ``after`` does (the points of entry ``after`` itself need
        only the later entries looked up)."""
        n = coords[0].size
        best = np.full(n, after, dtype=np.int64)
        if not len(self):
            return best
        for fixed_coords, keys, seqs in self._footprints():
            if seqs.size and seqs.max() <= after:
                continue
            proj = np.zeros(n, dtype=np.int64)
            for c in fixed_coords:
                proj *= self.dims[c]
                proj += coords[c]
            pos = np.minimum(np.searchsorted(keys, proj), keys.size - 1)
            hit = keys[pos] == proj
            np.maximum(best, np.where(hit, seqs[pos], -1), out=best)
        return best

    # -- T and O: the winning non-zeros ---------------------------------------------------------
    def _expand(self, k: int) -> tuple[list[np.ndarray], np.ndarray]:
        """The non-zeros of entry k, its wildcards and block expanded."""
        fixed, given_all, kind_all, offset, pool, free_all, _ = self._columns()
        dims, given, kind = self.dims, int(given_all[k]), int(kind_all[k])
        lead = len(dims) - given
        gdims = dims[lead:]
        if kind == _UNIFORM:
            local = list(np.unravel_index(np.arange(prod(gdims)), gdims))
            vals = np.full(local[0].size, 1.0 / gdims[-1])
        elif kind == _IDENTITY:
            diagonal = np.arange(gdims[0])
            local, vals = [diagonal, diagonal], np.ones(diagonal.size)
        else:
            block = pool[offset[k]: offset[k] + prod(gdims)]
            nz = np.flatnonzero(block)
            local = list(np.unravel_index(nz, gdims)) if given else []
            vals = block[nz]
        free = np.flatnonzero(free_all[k]).tolist()
        n_w = prod(dims[c] for c in free)
        wild = np.unravel_index(np.arange(n_w), [dims[c] for c in free]) if free else ()
        m = vals.size
        coords = []
        for c in range(len(dims)):
            if c >= lead:
                coords.append(np.tile(local[c - lead].astype(np.int64), n_w))
            elif c in free:
                coords.append(np.repeat(wild[free.index(c)].astype(np.int64), m))
            else:
                coords.append(np.full(n_w * m, fixed[k, c], dtype=np.int64))
        return coords, np.tile(vals, n_w)

    def resolve(self) -> tuple[list[np.ndarray], np.ndarray]:
        """(coordinates, values) of the non-zeros that the last covering entry wrote."""
        d = len(self.dims)
        if not len(self):
            return [np.zeros(0, dtype=np.int64) for _ in range(d)], np.zeros(0)
        fixed, given, kind, offset, pool, free, _ = self._columns()
        # Single values at fixed indices (the bulk of a large file), all at once.
        point = (given == 0) & (kind == _VALUES) & ~free.any(axis=1)
        nonzero = np.flatnonzero(point)
        nonzero = nonzero[pool[offset[nonzero]] != 0]
        coords = [fixed[nonzero, c] for c in range(d)]
        keep = self.covering(coords) == nonzero
        parts = [([c[keep] for c in coords], pool[offset[nonzero[keep]]])]
        for k in np.flatnonzero(~point):
            coords, vals = self._expand(int(k))
            keep = self.covering(coords, after=int(k)) == k
            parts.append(([c[keep] for c in coords], vals[keep]))
        if len(parts) == 1:
            return parts[0]
        return ([np.concatenate([p[0][c] for p in parts]) for c in range(d)],
                np.concatenate([p[1] for p in parts]))

    # -- R: values at points ---------------------------------------------------------------------
    def value_at(self, coords: list[np.ndarray]) -> np.ndarray:
        """The value of the last covering entry at each point (0 where none covers it)."""
        best = self.covering(coords)
        out = np.zeros(best.size)
        hit = best >= 0
        if not hit.any():
            return out
        _, given, _, offset, pool, *_ = self._columns()
        k = best[hit]
        last = coords[-1][hit]
        local = np.where(given[k] == 2, coords[-2][hit] * self.dims[-1] + last,
                         np.where(given[k] == 1, last, 0))
        out[hit] = pool[offset[k] + local]
        return out


class _Names:
    """The names of ``states:``, ``actions:`` or ``observations:``: a count or a list."""

    def __init__(self, count: int, names: list[str] | None = None):
        self.count = count
        self.names = names
        self.lookup = None if names is None else {n: i for i, n in enumerate(names)}

    def __len__(self) -> int:
        return self.count

    def index(self, token: str) -> int | None:
        if self.lookup is not None and token in self.lookup:
            return self.lookup[token]
        if token.isascii() and token.isdigit() and int(token) < self.count:
            return int(token)
        return None

    def known(self) -> str:
        shown = self.names[:8] if self.names is not None else [str(i) for i in range(min(8, self.count))]
        return ", ".join(shown) + (", …" if self.count > 8 else "")

    def all(self) -> tuple[str, ...]:
        return tuple(self.names) if self.names is not None else tuple(map(str, range(self.count)))


class _Tokens:
    """The file's tokens, read a chunk of lines at a time (C-speed ``findall``, no positions
    kept); the line and column of a token are found again only for a message."""

    #: Characters tokenised at once (the chunk ends at the next newline).
    CHUNK = 1 << 20

    def __init__(self, text: str, source: str):
        self.text = text
        self.source = source
        self._toks: list[str] = []
        self._i = 0              # the next token in _toks
        self._base = 0           # the global index of _toks[0]
        self._end = 0            # where the next chunk of text starts
        self._chunks: list[tuple[int, int]] = []   # (global index of its first token, offset)

    @property
    def k(self) -> int:
        """The global index of the next token (the one just read is k − 1)."""
        return self._base + self._i

    def _load(self) -> bool:
        start = self._end
        if start >= len(self.text):
            return False
        stop = self.text.find("\n", start + self.CHUNK)
        stop = len(self.text) if stop < 0 else stop + 1
        new = [tok for tok in _TOKEN.findall(self.text, start, stop) if tok[0] != "#"]
        self._chunks.append((self._base + len(self._toks), start))
        self._toks = self._toks[self._i:] + new
        self._base += self._i
        self._i = 0
        self._end = stop
        return True

    def _offset(self, index: int) -> int:
        """The text offset of the token of global index ``index`` (0 before the first)."""
        if index < 0 or not self._chunks:
            return 0
        c = bisect.bisect_right([g for g, _ in self._chunks], index) - 1
        first, offset = self._chunks[max(c, 0)]
        count = first
        for m in _TOKEN.finditer(self.text, offset):
            if m.group()[0] != "#":
                if count == index:
                    return m.start()
                count += 1
        return len(self.text)

    def error(self, message: str, index: int | None = None, *, at_end: bool = False) -> FormatError:
        """A FormatError at the token ``index`` (default: the one just read), or the file's end."""
        pos = len(self.text) if at_end else self._offset(self.k - 1 if index is None else index)
        line = self.text.count("\n", 0, pos) + 1
        col = pos - (self.text.rfind("\n", 0, pos) + 1) + 1
        return FormatError(f"`{self.source}` line {line}: {message} (column {col})")

    def peek(self, offset: int = 0) -> str | None:
        while self._i + offset >= len(self._toks):
            if not self._load():
                return None
        return self._toks[self._i + offset]

    def next(self, what) -> str:
        """The next token; ``what`` (a str, or a callable giving one) names it if the file ends."""
        if self._i >= len(self._toks) and self.peek() is None:
            raise self.error(f"the file ends where {what if isinstance(what, str) else what()} "
                             "was expected", at_end=True)
        tok = self._toks[self._i]
        self._i += 1
        return tok

    def expect_colon(self, after: str) -> None:
        tok = self.next(f"':' after {after!r}")
        if tok != ":":
            raise self.error(f"expected ':' after {after!r}, found {tok!r}")

    def at_keyword(self) -> bool:
        tok = self.peek()
        if tok in _ENTRY or tok in _PREAMBLE[:-1]:
            return self.peek(1) == ":"
        return tok == "start" and self.peek(1) in (":", "include", "exclude")

    def number(self, entry, parse=parse_real) -> float:
        """One number; ``entry`` (a str or a list of the entry's tokens) names it in messages."""
        tok = self.next(lambda: f"a number for {_label(entry)}")
        try:
            return parse(tok)
        except NumberError as exc:
            raise self.error(f"{_label(entry)}: {exc}") from None

    def numbers(self, n: int, entry, parse) -> np.ndarray:
        out = np.empty(n)
        for i in range(n):
            if self._i < len(self._toks):    # the fast path: the token is loaded
                tok = self._toks[self._i]
                self._i += 1
            else:
                tok = self.next(lambda i=i: f"number {i + 1} of the {n} of {_label(entry)}")
            try:
                out[i] = parse(tok)
            except NumberError as exc:
                raise self.error(f"{_label(entry)}, number {i + 1} of {n}: {exc}") from None
        return out


def _label(entry) -> str:
    """An entry as written, in backticks: ``T: listen : tiger-left``."""
    return entry if isinstance(entry, str) else f"`{' '.join(entry)}`"


def _reward_parser(cost: bool):
    sign = -1.0 if cost else 1.0
    word = "a cost of −inf" if cost else "a reward of +inf"

    def parse(token: str) -> float:
        value = sign * parse_real(token, infinite=True)
        if value == np.inf:
            raise NumberError(f"{token!r}: {word} has no survival probability exp(R − max R) "
                              f"(a reward of −inf is sure death, survival 0)")
        return value

    return parse


class _Parser:
    def __init__(self, text: str, source: str, max_bytes: float | None):
        self.t = _Tokens(text, source)
        self.max_bytes = max_bytes
        self.discount = None
        self.values = "reward"
        self.names: dict[str, _Names] = {}
        self.start = None
        self.entries: dict[str, _Entries] | None = None

    # -- budget ---------------------------------------------------------------------------------
    def _sizes(self) -> tuple[int, int, int]:
        return tuple(len(self.names[k]) if k in self.names else 1
                     for k in ("states", "actions", "observations"))

    def _least(self) -> dict:
        """Bytes the least valid file of the declared sizes needs (every T and O row written)."""
        n_s, n_a, n_o = self._sizes()
        counted = sum(len(v) for v in self.names.values() if v.names is None)
        return {"T and O entries (at least A·S non-zeros of each)": 2 * n_a * n_s * BYTES_PER_ENTRY,
                "the survival model (at least (S + 1)·A transitions)":
                    (n_s + 1) * n_a * BYTES_PER_NONZERO,
                "names": counted * BYTES_PER_NAME}

    def _check_declared(self) -> None:
        n_s, n_a, n_o = self._sizes()
        what = f"its declared sizes (S = {n_s}, A = {n_a}, O = {n_o})"
        check_budget(f"`{self.t.source}`", what, estimate(**self._least()), self.max_bytes)
        if n_a * n_s * n_s * n_o >= MAX_INDEX_SPACE:
            raise FileTooLargeError(f"`{self.t.source}`: its declared sizes (S = {n_s}, A = {n_a}, "
                                    f"O = {n_o}) give A·S²·O = {n_a * n_s * n_s * n_o} points, "
                                    f"beyond the {MAX_INDEX_SPACE} this reader indexes")

    def _check_entries(self) -> None:
        n_t, n_o = (self.entries[k].nonzeros_written() for k in ("T", "O"))
        terms = self._least()
        terms.pop("T and O entries (at least A·S non-zeros of each)")
        n_s, n_a, n_obs = self._sizes()
        check_budget(f"`{self.t.source}`", f"its T: and O: entries ({n_t:.0f} and {n_o:.0f} "
                     f"non-zeros as written, wildcards, uniform and identity expanded; S = {n_s}, "
                     f"A = {n_a}, O = {n_obs})",
                     estimate(**{"T entries": n_t * BYTES_PER_ENTRY,
                                 "O entries": n_o * BYTES_PER_ENTRY}, **terms), self.max_bytes)

    # -- preamble -------------------------------------------------------------------------------
    def _need(self, *keys):
        missing = [k for k in keys if k not in self.names]
        if missing:
            raise self.t.error(f"`{missing[0]}:` must come before the first T:/O:/R: entry")

    def _names(self, key: str) -> _Names:
        t = self.t
        items = []
        while t.peek() is not None and not t.at_keyword():
            items.append((t.next(key), t.k - 1))
        if not items:
            raise t.error(f"`{key}:` lists nothing")
        if len(items) == 1 and not _NAME.fullmatch(items[0][0]):
            try:
                n = parse_int(items[0][0])
            except NumberError as exc:
                raise t.error(f"`{key}:` is neither a count nor a name: {exc}; a name starts with "
                              "an ASCII letter", items[0][1]) from None
            if n < 1:
                raise t.error(f"`{key}` is {n}: expected at least 1", items[0][1])
            return _Names(n)
        seen = set()
        for tok, index in items:
            if not _NAME.fullmatch(tok):
                raise t.error(f"`{key}:` lists {tok!r}: a name is an ASCII letter followed by "
                              f"letters, digits, '_' or '-'{foreign_hint(tok)} (a count is "
                              f"alone: `{key}: 3`)", index)
            if tok in seen:
                raise t.error(f"`{key}:` repeats the name {tok!r}", index)
            seen.add(tok)
        return _Names(len(items), [tok for tok, _ in items])

    def _preamble(self, key: str) -> None:
        t = self.t
        if key == "discount":
            t.expect_colon(key)
            self.discount = t.number("`discount`")
            if not 0 <= self.discount <= 1:
                raise t.error(f"`discount` is {self.discount!r}: expected 0 <= γ <= 1")
        elif key == "values":
            t.expect_colon(key)
            word = t.next("reward or cost")
            if word not in ("reward", "cost"):
                raise t.error(f"`values` is {word!r}: expected reward or cost")
            self.values = word
        elif key == "start":
            self._start()
        else:
            t.expect_colon(key)
            self.names[key] = self._names(key)

    def _index(self, names: _Names, kind: str, entry) -> int:
        """The index of one ``*`` (−1), name or number; its token is appended to ``entry`` (the
        entry's tokens so far, a list) or named with ``entry`` (a str)."""
        t = self.t
        tok = t.next(lambda: f"{kind} in {_label(entry)}")
        if tok == "*":
            i = -1
        else:
            i = names.index(tok)
            if i is None:
                noun = kind.split()[-1]               # "state" of "start state"
                role = f"the {kind} of" if kind != noun else "in"
                raise t.error(f"unknown {noun} {tok!r} ({role} {_label(entry)}; known: "
                              f"{names.known()}){foreign_hint(tok)}")
        if isinstance(entry, list):
            entry.append(tok)
        return i

    def _start(self) -> None:
        t = self.t
        self._need("states")
        self._check_declared()
        states = self.names["states"]
        n = len(states)
        mode = t.next("start")
        if mode in ("include", "exclude"):
            t.expect_colon(f"start {mode}")
            mask = np.zeros(n, bool)
            while t.peek() is not None and not t.at_keyword():
                i = self._index(states, "state", f"`start {mode}:`")
                mask[i if i >= 0 else slice(None)] = True
            if mode == "exclude":
                mask = ~mask
            if not mask.any():
                raise t.error(f"`start {mode}:` leaves no start state")
            self.start = mask / mask.sum()
            return
        if mode != ":":
            raise t.error(f"expected ':' after 'start', found {mode!r}")
        word = t.peek()
        if word == "uniform":
            t.next("uniform")
            self.start = np.full(n, 1.0 / n)
        elif word is not None and (word in (states.lookup or ()) or (
                n > 1 and INTEGER.fullmatch(word) and (
                    t.peek(1) is None or t.peek(1) in _PREAMBLE + _ENTRY))):
            # one state (a name, or an index followed by the next keyword); with S = 1 a lone
            # number is the probability vector
            start = np.zeros(n)
            start[self._index(states, "state", "`start:`")] = 1.0
            self.start = start
        else:
            self.start = t.numbers(n, "`start:`", parse_probability)

    # -- entries ----------------------------------------------------------------------------------
    def _begin_entries(self) -> None:
        self._need("states", "actions", "observations")
        self._check_declared()
        n_s, n_a, n_o = self._sizes()
        self.entries = {"T": _Entries((n_a, n_s, n_s)), "O": _Entries((n_a, n_s, n_o)),
                        "R": _Entries((n_a, n_s, n_s, n_o))}
        self._parsers = {"T": parse_probability, "O": parse_probability,
                         "R": _reward_parser(self.values == "cost")}
        self._words = {"T": ("uniform", "identity"), "O": ("uniform", "identity"), "R": ()}
        states, obs = self.names["states"], self.names["observations"]
        actions = self.names["actions"]
        self._axes = {"T": (actions, states, states), "O": (actions, states, obs),
                      "R": (actions, states, states, obs)}
        self._rest = {"T": ((states, "start state"), (states, "end state")),
                      "O": ((states, "end state"), (obs, "observation")),
                      "R": ((states, "start state"), (states, "end state"), (obs, "observation"))}

    def _more(self, written: list) -> bool:
        """Whether a ':' (another index) follows; it is read."""
        if self.t.peek() != ":":
            return False
        self.t.next(":")
        written.append(":")
        return True

    def _point(self, kind: str) -> bool:
        """The common single-value entry (``T: a : s : s' p``) read straight from the loaded
        tokens; False (nothing read) for anything else, which :meth:`_entry` reads (and
        refuses with its message)."""
        t, entries = self.t, self.entries[kind]
        toks, i, d = t._toks, t._i, len(entries.dims)
        end = i + 2 * d + 1
        if end > len(toks):
            return False
        fixed = []
        for c, names in enumerate(self._axes[kind]):
            if toks[i + 2 * c] != ":":
                return False
            tok = toks[i + 2 * c + 1]
            k = -1 if tok == "*" else names.index(tok)
            if k is None:
                return False
            fixed.append(k)
        if toks[end - 1] == ":":
            return False
        try:
            value = self._parsers[kind](toks[end - 1])
        except NumberError:
            return False
        entries.add(tuple(fixed), 0, _VALUES, value)
        t._i = end
        return True

    def _entry(self, kind: str) -> None:
        """One T:, O: or R: entry: its indices (``*`` free), then a value, a row or a matrix.

        T: a [: s [: s']]  and  O: a [: s' [: o]]  (a matrix, a row, a value);
        R: a : s [: s' [: o]]  (a matrix over (s', o), a row over o, a value).
        """
        t = self.t
        entries, parse = self.entries[kind], self._parsers[kind]
        written = [kind + ":"]
        t.expect_colon(kind)
        index = [self._index(self.names["actions"], "action", written)]
        for k, (names, what) in enumerate(self._rest[kind]):
            if not self._more(written):
                if kind == "R" and k == 0:
                    raise t.error(f"expected ':' and a start state after {_label(written)}")
                break
            index.append(self._index(names, what, written))
        d = len(entries.dims)
        given = d - len(index)
        fixed = tuple(index) + (-1,) * given
        if given == 0:
            entries.add(fixed, 0, _VALUES, t.number(written, parse))
            return
        word = t.peek()
        if word in self._words[kind]:
            t.next(word)
            gdims = entries.dims[d - given:]
            if word == "identity" and (given != 2 or gdims[0] != gdims[1]):
                raise t.error(f"{_label(written)}: `identity` is not a square matrix here "
                              f"({'×'.join(map(str, gdims))})")
            entries.add(fixed, given, _WORDS[word])
            return
        entries.add(fixed, given, _VALUES,
                    t.numbers(prod(entries.dims[d - given:]), written, parse))

    # -- the file ---------------------------------------------------------------------------------
    def parse(self) -> CassandraPOMDP:
        t = self.t
        while t.peek() is not None:
            key = t.next("a keyword")
            if key in _ENTRY and t.peek() == ":":
                if self.entries is None:
                    self._begin_entries()
                if not self._point(key):
                    self._entry(key)
            elif key in _PREAMBLE and self.entries is None:
                self._preamble(key)
            else:
                raise t.error(f"unexpected {key!r} (expected {', '.join(_PREAMBLE + _ENTRY)})"
                              f"{foreign_hint(key)}")
        self._need("states", "actions", "observations")
        if self.entries is None:
            raise t.error("no T:, O: or R: entries", at_end=True)
        self._check_entries()
        n_s, n_a, n_o = self._sizes()
        trans = _per_action(self.entries["T"].resolve(), n_a, n_s, n_s)
        omat = _per_action(self.entries["O"].resolve(), n_a, n_s, n_o)
        start = np.full(n_s, 1.0 / n_s) if self.start is None else self.start
        return CassandraPOMDP(self.discount, self.values, self.names["states"].all(),
                              self.names["actions"].all(), self.names["observations"].all(),
                              start, trans, omat, CassandraRewards(self.entries["R"]))


def _per_action(resolved, n_a: int, n_rows: int, n_cols: int) -> tuple:
    """One canonical CSR (rows, cols) per action from the resolved (a, row, col) non-zeros."""
    (a, r, c), values = resolved
    stacked = sp.csr_array((values, (a * n_rows + r, c)), shape=(n_a * n_rows, n_cols))
    stacked.sum_duplicates()
    return tuple(sp.csr_array(stacked[k * n_rows:(k + 1) * n_rows]) for k in range(n_a))


def parse_cassandra(text: str, *, source: str = "<string>",
                    max_bytes: float | None = None) -> CassandraPOMDP:
    """Parse the text of a ``.POMDP`` file (no check of the row sums: see ``from_cassandra``).

    Parameters
    ----------
    text : str
    source : str
        How messages name the file.
    max_bytes : float, optional
        The memory budget for the declared sizes and the entries (default: the memory
        available, :func:`survival_em.core.resources.available_memory`; inf: none).

    Raises
    ------
    FormatError
        Naming ``source``, the line, the entry, the offending token and its column;
        :class:`~survival_em.formats._errors.FileTooLargeError` (a FormatError and a
        ``MemoryLimitError``) when the declared sizes or the entries do not fit the budget.
    """
    return _Parser(text, source, max_bytes).parse()
