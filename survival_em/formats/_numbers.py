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

A refusal is a :class:`NumberError` saying why; each reader re-raises it as its
:class:`~survival_em.formats.FormatError` with the file, the entry, the line and the column.
"""

from __future__ import annotations

import math
import re
import unicodedata

__all__ = ["NumberError", "parse_int", "parse_real", "parse_probability", "foreign_hint", "INTEGER"]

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
