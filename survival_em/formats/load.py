"""``survival_em.load``: one entry point for every model file, by suffix, content or ``format=``."""

from __future__ import annotations

import inspect
import os
from pathlib import Path

from survival_em.core.model import SurvivalModel
from survival_em.formats._errors import FormatError

__all__ = ["load", "FORMATS", "detect_format"]

#: The formats :func:`load` reads, with their suffixes (case-insensitive).
FORMATS = {
    "npz": (".npz",),
    "cassandra": (".pomdp",),
    "prism": (".prism", ".nm", ".pm"),
    "jani": (".jani",),
    "drn": (".drn",),
}


def detect_format(path: str | os.PathLike) -> str:
    """The format of ``path``: by suffix, else by the first bytes of the file."""
    path = Path(path)
    suffix = path.suffix.lower()
    for name, suffixes in FORMATS.items():
        if suffix in suffixes:
            return name
    try:
        with path.open("rb") as fh:  # the first bytes only, not a whole large file
            head = fh.read(4096)
    except OSError as err:
        raise FormatError(f"`path` {str(path)!r}: cannot be read ({err.strerror})") from None
    if head.startswith(b"PK"):
        return "npz"
    text = head.decode("utf-8", errors="replace")
    lines = [ln.split("#", 1)[0].split("//", 1)[0].strip() for ln in text.splitlines()]
    words = " ".join(ln for ln in lines if ln)
    if text.lstrip().startswith("{") and '"jani-version"' in text:
        return "jani"
    if "@type:" in text:
        return "drn"
    if any(w.startswith(k) for w in [words] for k in ("discount:", "values:", "states:")) or (
            "observations:" in words and "states:" in words):
        return "cassandra"
    if words.startswith(("mdp", "dtmc", "ctmc", "pomdp")) or " module " in f" {words} ":
        return "prism"
    raise FormatError(f"`path` {str(path)!r}: unknown format (suffix {suffix!r}); pass `format=` "
                      f"one of {', '.join(FORMATS)}")


def load(path: str | os.PathLike, *, format: str | None = None, **options) -> SurvivalModel:
    """Read a model file of any supported format.

    Parameters
    ----------
    path : str or path-like
    format : {"npz", "cassandra", "prism", "jani", "drn"}, optional
        Forces the reader; default: :func:`detect_format` (suffix, else content).
    **options
        Passed to the reader: ``renormalize`` (cassandra, see
        :func:`~survival_em.formats.cassandra.read_cassandra`), ``death_label`` /
        ``survival_reward`` / ``initial`` / ``constants`` (prism, jani, drn: see
        :mod:`survival_em.formats.storm`).

    Raises
    ------
    FormatError
        An unknown format or option, or a file the reader rejects (naming the file and entry).
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"`path` {str(path)!r}: no such file")
    kind = format or detect_format(path)
    if kind not in FORMATS:
        raise FormatError(f"`format` is {kind!r}: expected one of {', '.join(FORMATS)}")
    if kind == "npz":
        from survival_em.formats.npz import load_model

        reader = load_model
    elif kind == "cassandra":
        from survival_em.formats.cassandra import read_cassandra as reader
    else:
        from survival_em.formats.storm import read_drn, read_jani, read_prism

        reader = {"prism": read_prism, "jani": read_jani, "drn": read_drn}[kind]
    accepted = [p for p in inspect.signature(reader).parameters if p != "path"]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise FormatError(f"`{path}` ({kind}): unexpected options {unknown}; the {kind} reader "
                          f"takes {accepted or 'none'}")
    return reader(path, **options)
