"""Atomic file writes (private): a crash or Ctrl-C never leaves a half-written file."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["write_atomic", "write_atomic_file"]


def write_atomic(path: str | os.PathLike, write: Callable[[Path], object], *,
                 mkdir: bool = True) -> Path:
    """``write(tmp)`` on a temporary file beside ``path``, then rename it over ``path``.

    The temporary file is removed on any error (``BaseException`` included). The
    result gets the permissions of a plain ``open`` (mkstemp's are 0600).
    """
    path = Path(path)
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_atomic_file(path: str | os.PathLike, write: Callable, *, mode: str = "wb",
                      mkdir: bool = True) -> Path:
    """:func:`write_atomic` with ``write(fh)`` given the open temporary file."""
    def through_handle(tmp: Path) -> None:
        with open(tmp, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as fh:
            write(fh)

    return write_atomic(path, through_handle, mkdir=mkdir)
