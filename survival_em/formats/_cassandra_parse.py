"""The grammar of Cassandra's ``.POMDP`` files (pomdp-solve): the preamble and the entries as written.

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
(S + 1)·A transitions) before anything of their size is allocated; then the entries are kept
as written (columns of 8-byte indices, never expanded), each one's extent (the points its
wildcards, ``uniform`` and ``identity`` cover) counted, and the total checked again. An entry
covers its *footprint*, the points that agree with its fixed indices (a row or matrix entry
covers its whole row or matrix, zeros included); :meth:`_Entries.covering` finds, for any
points, the last entry whose footprint holds each: that entry's value is the file's there.
:func:`survival_em.formats.cassandra.parse_cassandra` expands the T and O entries to their
non-zeros only and looks the R entries up at the points the model reaches, so
``R: * : * : * : * -1`` costs nothing on a large sparse file.
"""

from __future__ import annotations

import re
from array import array
from math import prod
from typing import NamedTuple

import numpy as np

from survival_em.core.resources import BYTES_PER_NONZERO
from survival_em.formats._errors import FileTooLargeError
from survival_em.formats._numbers import (
    INTEGER,
    NumberError,
    Tokens,
    foreign_hint,
    label,
    parse_int,
    parse_probability,
    parse_real,
)
from survival_em.formats._validate import check_budget, estimate

__all__ = ["Parsed", "parse_entries", "VALUES", "UNIFORM", "IDENTITY"]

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
VALUES, UNIFORM, IDENTITY = 0, 1, 2
_WORDS = {"uniform": UNIFORM, "identity": IDENTITY}
#: The largest A·S²·O this reader indexes (the flat index of an R point is an int64).
MAX_INDEX_SPACE = 2**62


class Parsed(NamedTuple):
    """A file as written: the preamble, and per kind (``"T"``, ``"O"``, ``"R"``) its entries,
    counted and checked against the memory budget but not expanded."""

    discount: float | None
    values: str
    states: tuple
    actions: tuple
    observations: tuple
    start: np.ndarray
    entries: dict


class _Entries:
    """The T, O or R entries of a file in file order (entry k is the k-th of its kind).

    Columnar: ``fixed[k]`` holds, per coordinate, the index the entry names or −1 (free: ``*``
    or given by its block); ``given[k]`` how many trailing coordinates its block spans (0 a
    value, 1 a row, 2 a matrix); ``kind[k]`` its block, :data:`VALUES` (numbers at
    ``offset[k]`` in the pooled values), :data:`UNIFORM` or :data:`IDENTITY`.
    """

    def __init__(self, dims: tuple[int, ...]):
        self.dims = tuple(int(d) for d in dims)
        self._fixed = array("q")          # 8 bytes an index: a file of many entries stays small
        self._given = array("q")
        self._kind = array("q")
        self._offset = array("q")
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

    def columns(self):
        """(fixed (n, d), given, kind, offset, pool, free lead coordinates (n, d) bool)."""
        if self._arrays is None:
            d = len(self.dims)
            def column(values, dtype=np.int64):
                return np.frombuffer(values, dtype=dtype).copy() if values else np.zeros(0, dtype)

            fixed = column(self._fixed).reshape(-1, d)
            given = column(self._given)
            lead = (np.arange(d)[None, :] < (d - given)[:, None])
            self._arrays = (fixed, given, column(self._kind), column(self._offset),
                            column(self._pool, np.float64), lead & (fixed < 0), lead & (fixed >= 0))
        return self._arrays

    def _block_sizes(self) -> np.ndarray:
        """How many values each entry's block spans (1 for a single value)."""
        _, given, *_ = self.columns()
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
        _, given, kind, offset, pool, free, _ = self.columns()
        dims = np.asarray(self.dims, dtype=np.float64)
        n_w = np.where(free, dims[None, :], 1.0).prod(axis=1)
        sizes = self._block_sizes()
        csum = np.r_[0, np.cumsum(pool != 0)]
        nnz = np.where(kind == VALUES, csum[np.minimum(offset + sizes, csum.size - 1)]
                       - csum[np.minimum(offset, csum.size - 1)], 0).astype(np.float64)
        nnz[kind == UNIFORM] = sizes[kind == UNIFORM]
        nnz[kind == IDENTITY] = self.dims[-1]
        return float(n_w @ nnz)

    # -- footprints -----------------------------------------------------------------------
    def _footprints(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per set of fixed coordinates: (the coordinates, sorted footprint keys, the last entry
        of each key)."""
        fixed, *_, named = self.columns()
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
        self.t = Tokens(text, source, _TOKEN)
        self.max_bytes = max_bytes
        self.discount = None
        self.values = "reward"
        self.names: dict[str, _Names] = {}
        self.start = None
        self.entries: dict[str, _Entries] | None = None

    def _colon(self, after: str) -> None:
        tok = self.t.next(f"':' after {after!r}")
        if tok != ":":
            raise self.t.error(f"expected ':' after {after!r}, found {tok!r}")

    def _at_keyword(self) -> bool:
        t = self.t
        tok = t.peek()
        if tok in _ENTRY or tok in _PREAMBLE[:-1]:
            return t.peek(1) == ":"
        return tok == "start" and t.peek(1) in (":", "include", "exclude")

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
        while t.peek() is not None and not self._at_keyword():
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
            self._colon(key)
            self.discount = t.number("`discount`")
            if not 0 <= self.discount <= 1:
                raise t.error(f"`discount` is {self.discount!r}: expected 0 <= γ <= 1")
        elif key == "values":
            self._colon(key)
            word = t.next("reward or cost")
            if word not in ("reward", "cost"):
                raise t.error(f"`values` is {word!r}: expected reward or cost")
            self.values = word
        elif key == "start":
            self._start()
        else:
            self._colon(key)
            self.names[key] = self._names(key)

    def _index(self, names: _Names, kind: str, entry) -> int:
        """The index of one ``*`` (−1), name or number; its token is appended to ``entry`` (the
        entry's tokens so far, a list) or named with ``entry`` (a str)."""
        t = self.t
        tok = t.next(lambda: f"{kind} in {label(entry)}")
        if tok == "*":
            i = -1
        else:
            i = names.index(tok)
            if i is None:
                noun = kind.split()[-1]               # "state" of "start state"
                role = f"the {kind} of" if kind != noun else "in"
                raise t.error(f"unknown {noun} {tok!r} ({role} {label(entry)}; known: "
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
            self._colon(f"start {mode}")
            mask = np.zeros(n, bool)
            while t.peek() is not None and not self._at_keyword():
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
        (toks, i), d = t.loaded(), len(entries.dims)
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
        entries.add(tuple(fixed), 0, VALUES, value)
        t.skip_to(end)
        return True

    def _entry(self, kind: str) -> None:
        """One T:, O: or R: entry: its indices (``*`` free), then a value, a row or a matrix.

        T: a [: s [: s']]  and  O: a [: s' [: o]]  (a matrix, a row, a value);
        R: a : s [: s' [: o]]  (a matrix over (s', o), a row over o, a value).
        """
        t = self.t
        entries, parse = self.entries[kind], self._parsers[kind]
        written = [kind + ":"]
        self._colon(kind)
        index = [self._index(self.names["actions"], "action", written)]
        for k, (names, what) in enumerate(self._rest[kind]):
            if not self._more(written):
                if kind == "R" and k == 0:
                    raise t.error(f"expected ':' and a start state after {label(written)}")
                break
            index.append(self._index(names, what, written))
        d = len(entries.dims)
        given = d - len(index)
        fixed = tuple(index) + (-1,) * given
        if given == 0:
            entries.add(fixed, 0, VALUES, t.number(written, parse))
            return
        word = t.peek()
        if word in self._words[kind]:
            t.next(word)
            gdims = entries.dims[d - given:]
            if word == "identity" and (given != 2 or gdims[0] != gdims[1]):
                raise t.error(f"{label(written)}: `identity` is not a square matrix here "
                              f"({'×'.join(map(str, gdims))})")
            entries.add(fixed, given, _WORDS[word])
            return
        entries.add(fixed, given, VALUES,
                    t.numbers(prod(entries.dims[d - given:]), written, parse))

    # -- the file ---------------------------------------------------------------------------------
    def parse(self) -> Parsed:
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
        n_s = len(self.names["states"])
        start = np.full(n_s, 1.0 / n_s) if self.start is None else self.start
        return Parsed(self.discount, self.values, self.names["states"].all(),
                      self.names["actions"].all(), self.names["observations"].all(), start,
                      self.entries)


def parse_entries(text: str, source: str, max_bytes: float | None) -> Parsed:
    """The file as written (:class:`Parsed`), its declared sizes and entries within the budget."""
    return _Parser(text, source, max_bytes).parse()
