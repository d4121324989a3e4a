"""The grammar of Cassandra's ``.POMDP`` files (pomdp-solve), parsed into dense arrays.

Reference: A. R. Cassandra, "POMDP file format", https://pomdp.org/code/pomdp-file-spec.html
(pomdp-solve 5.4). Supported: the preamble ``discount:``, ``values: reward|cost``,
``states:`` / ``actions:`` / ``observations:`` as a count or a list of names, ``start:`` as a
vector, ``uniform``, one state, ``start include:`` / ``start exclude:``; the entries
``T:``/``O:``/``R:`` with ``*`` wildcards, single values, rows, whole matrices and the words
``uniform`` / ``identity``. Later entries overwrite earlier ones, as in pomdp-solve.
Nothing is renormalised here: :mod:`survival_em.formats.cassandra` checks the rows.
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np

from survival_em.formats._errors import FormatError

__all__ = ["CassandraPOMDP", "parse_cassandra"]

_TOKEN = re.compile(r"[^\s:]+|:")
_PREAMBLE = ("discount", "values", "states", "actions", "observations", "start")
_ENTRY = ("T", "O", "R")


class CassandraPOMDP(NamedTuple):
    """A ``.POMDP`` file as written, in dense arrays (file indices and names).

    discount: the file's γ (None when absent).
    values: ``"reward"`` or ``"cost"`` (as written; ``rewards`` below are rewards either way).
    states, actions, observations: names (``"0" .. "n−1"`` for a count).
    start: b₀(s), shape (S,) (uniform when the file has no ``start:``).
    transitions: T(s' | s, a), shape (A, S, S).
    observation_probs: O(o | s', a), shape (A, S, O): the observation after action a lands in s'.
    rewards: R(a, s, s', o), shape (A, S, S, O); a ``values: cost`` file's costs negated.
    """

    discount: float | None
    values: str
    states: tuple
    actions: tuple
    observations: tuple
    start: np.ndarray
    transitions: np.ndarray
    observation_probs: np.ndarray
    rewards: np.ndarray

    def __repr__(self) -> str:
        return (f"CassandraPOMDP(S={len(self.states)}, A={len(self.actions)}, "
                f"O={len(self.observations)}, discount={self.discount}, values={self.values!r})")


class _Tokens:
    def __init__(self, text: str, source: str):
        self.items = []
        for number, line in enumerate(text.splitlines(), start=1):
            for tok in _TOKEN.findall(line.split("#", 1)[0]):
                self.items.append((tok, number))
        self.k = 0
        self.source = source

    def error(self, message: str, line: int | None = None) -> FormatError:
        if line is None:
            # the line of the token just read (the one at fault), or of the first one
            line = self.items[min(max(self.k - 1, 0), len(self.items) - 1)][1] if self.items else 0
        return FormatError(f"`{self.source}` line {line}: {message}")

    def peek(self, offset: int = 0) -> str | None:
        j = self.k + offset
        return self.items[j][0] if j < len(self.items) else None

    def next(self, what: str) -> str:
        if self.k >= len(self.items):
            raise self.error(f"file ends where {what} was expected")
        tok = self.items[self.k][0]
        self.k += 1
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

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise self.error(f"expected a number for {what}, found {tok!r}") from None

    def numbers(self, n: int, what: str) -> np.ndarray:
        return np.array([self.number(what) for _ in range(n)])


def _names(tokens: _Tokens, key: str) -> tuple:
    items = []
    while tokens.peek() is not None and not tokens.at_keyword():
        items.append(tokens.next(key))
    if len(items) == 1 and items[0].isdigit():
        n = int(items[0])
        if n < 1:
            raise tokens.error(f"`{key}` is {n}: expected at least 1")
        return tuple(str(i) for i in range(n))
    if not items:
        raise tokens.error(f"`{key}:` lists nothing")
    if len(set(items)) != len(items):
        raise tokens.error(f"`{key}:` repeats a name: {items}")
    return tuple(items)


def _index(tokens: _Tokens, names: tuple, kind: str, token: str) -> np.ndarray:
    """Indices of one ``*``, name or number."""
    if token == "*":
        return np.arange(len(names))
    if token in names:
        return np.array([names.index(token)])
    if token.isdigit() and int(token) < len(names):
        return np.array([int(token)])
    raise tokens.error(f"unknown {kind} {token!r} (known: {', '.join(names[:8])}"
                       f"{', …' if len(names) > 8 else ''})")


def _matrix(tokens: _Tokens, rows: int, cols: int, what: str, identity_ok: bool) -> np.ndarray:
    word = tokens.peek()
    if word == "uniform":
        tokens.next(what)
        return np.full((rows, cols), 1.0 / cols)
    if word == "identity":
        tokens.next(what)
        if not identity_ok or rows != cols:
            raise tokens.error(f"`identity` is not a {rows}×{cols} matrix for {what}")
        return np.eye(rows)
    return tokens.numbers(rows * cols, what).reshape(rows, cols)


def _row(tokens: _Tokens, cols: int, what: str) -> np.ndarray:
    if tokens.peek() == "uniform":
        tokens.next(what)
        return np.full(cols, 1.0 / cols)
    return tokens.numbers(cols, what)


class _Parser:
    def __init__(self, text: str, source: str):
        self.t = _Tokens(text, source)
        self.discount = None
        self.values = "reward"
        self.names = {}
        self.start = None
        self.arrays = None

    def _need(self, *keys):
        missing = [k for k in keys if k not in self.names]
        if missing:
            raise self.t.error(f"`{missing[0]}:` must come before the first T:/O:/R: entry")

    def _preamble(self, key: str) -> None:
        t = self.t
        if key == "discount":
            t.expect_colon(key)
            self.discount = t.number("discount")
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
            self.names[key] = _names(t, key)

    def _start(self) -> None:
        t = self.t
        self._need("states")
        states = self.names["states"]
        n = len(states)
        mode = t.next("start")
        if mode in ("include", "exclude"):
            t.expect_colon(f"start {mode}")
            chosen = set()
            while t.peek() is not None and not t.at_keyword():
                chosen.update(_index(t, states, "state", t.next("a state")).tolist())
            mask = np.zeros(n, bool)
            mask[list(chosen)] = True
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
        elif word is not None and word != "*" and (word in states or (
                n > 1 and word.isdigit() and (t.peek(1) is None or t.peek(1) in _PREAMBLE + _ENTRY))):
            # one state (a name, or an index followed by the next keyword); with S = 1 a lone
            # number is the probability vector
            start = np.zeros(n)
            start[_index(t, states, "state", t.next("a state"))] = 1.0
            self.start = start
        else:
            self.start = t.numbers(n, "`start`")

    def _entry(self, kind: str) -> None:
        t = self.t
        self._need("states", "actions", "observations")
        states, actions, obs = (self.names[k] for k in ("states", "actions", "observations"))
        n_s, n_o = len(states), len(obs)
        trans, omat, rew = self.arrays
        t.expect_colon(kind)
        a = _index(t, actions, "action", t.next("an action"))
        if kind == "T":
            if t.peek() != ":":
                trans[a] = _matrix(t, n_s, n_s, f"T: {t.items[t.k - 1][0]}", True)
                return
            t.next(":")
            s = _index(t, states, "state", t.next("a start state"))
            if t.peek() != ":":
                trans[np.ix_(a, s)] = _row(t, n_s, "a T: row")
                return
            t.next(":")
            s2 = _index(t, states, "state", t.next("an end state"))
            trans[np.ix_(a, s, s2)] = t.number("a T: probability")
        elif kind == "O":
            if t.peek() != ":":
                omat[a] = _matrix(t, n_s, n_o, "an O: matrix", n_s == n_o)
                return
            t.next(":")
            s2 = _index(t, states, "state", t.next("an end state"))
            if t.peek() != ":":
                omat[np.ix_(a, s2)] = _row(t, n_o, "an O: row")
                return
            t.next(":")
            o = _index(t, obs, "observation", t.next("an observation"))
            omat[np.ix_(a, s2, o)] = t.number("an O: probability")
        else:
            t.expect_colon("R: action")
            s = _index(t, states, "state", t.next("a start state"))
            if t.peek() != ":":
                rew[np.ix_(a, s)] = t.numbers(n_s * n_o, "an R: matrix").reshape(n_s, n_o)
                return
            t.next(":")
            s2 = _index(t, states, "state", t.next("an end state"))
            if t.peek() != ":":
                rew[np.ix_(a, s, s2)] = t.numbers(n_o, "an R: row")
                return
            t.next(":")
            o = _index(t, obs, "observation", t.next("an observation"))
            rew[np.ix_(a, s, s2, o)] = t.number("an R: value")

    def parse(self) -> CassandraPOMDP:
        t = self.t
        while t.peek() is not None:
            key = t.next("a keyword")
            if key in _ENTRY:
                if self.arrays is None:
                    self._need("states", "actions", "observations")
                    n_s, n_a, n_o = (len(self.names[k]) for k in ("states", "actions", "observations"))
                    self.arrays = (np.zeros((n_a, n_s, n_s)), np.zeros((n_a, n_s, n_o)),
                                   np.zeros((n_a, n_s, n_s, n_o)))
                self._entry(key)
            elif key in _PREAMBLE and self.arrays is None:
                self._preamble(key)
            else:
                raise t.error(f"unexpected {key!r} (expected {', '.join(_PREAMBLE + _ENTRY)})",
                              t.items[t.k - 1][1])
        self._need("states", "actions", "observations")
        if self.arrays is None:
            raise t.error("no T:, O: or R: entries")
        n_s = len(self.names["states"])
        start = np.full(n_s, 1.0 / n_s) if self.start is None else self.start
        trans, omat, rew = self.arrays
        if self.values == "cost":
            rew = -rew
        return CassandraPOMDP(self.discount, self.values, self.names["states"],
                              self.names["actions"], self.names["observations"], start,
                              trans, omat, rew)


def parse_cassandra(text: str, *, source: str = "<string>") -> CassandraPOMDP:
    """Parse the text of a ``.POMDP`` file (no check of the row sums: see ``from_cassandra``).

    Raises
    ------
    FormatError
        Naming ``source``, the line and the offending token.
    """
    return _Parser(text, source).parse()
