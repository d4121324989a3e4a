"""The numbers of the text formats (private): one ASCII syntax, one parser.

Python's own conversions read more than a model file means: ``"²".isdigit()`` is true and then
``int("²")`` fails, a full-width ``"２"`` reads as 2, ``float("1_0")`` is 10 and ``float("nan")``
is a number. Here

* an **integer** (a count, an index) is ASCII digits, ``[0-9]+``;
* a **real** is ``[+-]?(d+[.d*] | .d+)([eE][+-]?d+)?`` in ASCII digits, what Cassandra's
  pomdp-solve reads (``1``, ``1.0``, ``.5``, ``1e-3``, ``-2``); a literal that overflows float64
  (``1e999``) is refused, never read as ±inf;
* the words ``inf`` / ``infinity`` (any case, with a sign) are read only where the caller allows
  an infinity (a reward of −inf is sure death); ``nan`` never.

A refusal is a :class:`NumberError` saying why; :class:`Tokens` (the tokens of a text file,
read lazily) re-raises it as a :class:`~survival_em.formats.FormatError` with the file, the
entry, the line and the column.
"""

from __future__ import annotations

import bisect
import math
import re
import unicodedata

import numpy as np

from survival_em.formats._errors import FormatError

__all__ = ["NumberError", "parse_int", "parse_real", "parse_probability", "foreign_hint", "INTEGER",
           "Tokens", "label"]

INTEGER = re.compile(r"[0-9]+")
_REAL = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_INFINITY = re.compile(r"[+-]?inf(?:inity)?", re.IGNORECASE)


class NumberError(ValueError):
    """A token that is not the number expected; the message says why (the reader adds where)."""


def foreign_hint(token: str) -> str:
    """A hint naming the first non-ASCII character of ``token`` ('' when there is none)."""
    for ch in token:
        if ord(ch) > 127:
            name = unicodedata.name(ch, "an unnamed character")
            return f" ({token!r} holds U+{ord(ch):04X} {name}; only ASCII digits 0-9 are read)"
    return ""


def parse_int(token: str) -> int:
    """A count or an index: ASCII digits only."""
    if INTEGER.fullmatch(token) is None:
        raise NumberError(f"{token!r} is not an integer in ASCII digits{foreign_hint(token)}")
    return int(token)


def parse_real(token: str, *, infinite: bool = False) -> float:
    """A real number in the ASCII syntax above; ``infinite`` also reads ``inf`` / ``-inf``."""
    if _REAL.fullmatch(token) is not None:
        value = float(token)
        if math.isinf(value):
            raise NumberError(f"{token!r} overflows float64 (largest ≈ 1.8e308)")
        return value
    if _INFINITY.fullmatch(token) is not None:
        if infinite:
            return float(token)
        raise NumberError(f"{token!r} is not a finite number")
    if token.lower().lstrip("+-") == "nan":
        raise NumberError(f"{token!r} is not a number (nan is refused everywhere)")
    raise NumberError(f"{token!r} is not a number (expected e.g. 1, 0.25, .5, 1e-3, -2)"
                      f"{foreign_hint(token)}")


def parse_probability(token: str) -> float:
    """A finite real ``>= 0`` (its row's sum is checked later)."""
    value = parse_real(token)
    if value < 0:
        raise NumberError(f"{token!r} is < 0: not a probability")
    return value


class Tokens:
    """The tokens of a text file, read a chunk of lines at a time (C-speed ``findall``, no
    positions kept; a token never spans a line); the line and column of a token are found again
    only for a message. ``pattern`` matches a token or a comment (which starts with ``comment``
    and is skipped)."""

    #: Characters tokenised at once (the chunk ends at the next newline).
    CHUNK = 1 << 18

    def __init__(self, text: str, source: str, pattern: re.Pattern, comment: str = "#"):
        self.text = text
        self.source = source
        self._pattern = pattern
        self._comment = comment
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
        new = [tok for tok in self._pattern.findall(self.text, start, stop)
               if not tok.startswith(self._comment)]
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
        for m in self._pattern.finditer(self.text, offset):
            if not m.group().startswith(self._comment):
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

    def loaded(self) -> tuple[list[str], int]:
        """The tokens loaded so far and the position of the next one in that list: a fast
        reader's view, which :meth:`skip_to` moves past what it read."""
        return self._toks, self._i

    def skip_to(self, position: int) -> None:
        """Go on at ``position`` of :meth:`loaded`'s list (at most its length)."""
        self._i = position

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

    def number(self, entry, parse=parse_real) -> float:
        """One number; ``entry`` (a str or a list of the entry's tokens) names it in messages."""
        tok = self.next(lambda: f"a number for {label(entry)}")
        try:
            return parse(tok)
        except NumberError as exc:
            raise self.error(f"{label(entry)}: {exc}") from None

    def numbers(self, n: int, entry, parse) -> np.ndarray:
        """``n`` numbers; refused before anything is allocated when the text cannot hold them
        (each takes a character and a separator)."""
        if n > len(self.text) // 2 + 1:
            raise self.error(f"{label(entry)} needs {n} numbers: more than the whole file holds "
                             f"({len(self.text)} characters)")
        out = np.empty(n)
        for i in range(n):
            if self._i < len(self._toks):    # the fast path: the token is loaded
                tok = self._toks[self._i]
                self._i += 1
            else:
                tok = self.next(lambda i=i: f"number {i + 1} of the {n} of {label(entry)}")
            try:
                out[i] = parse(tok)
            except NumberError as exc:
                raise self.error(f"{label(entry)}, number {i + 1} of {n}: {exc}") from None
        return out


def label(entry) -> str:
    """An entry as written (a str, or the list of its tokens), in backticks."""
    return entry if isinstance(entry, str) else f"`{' '.join(entry)}`"
