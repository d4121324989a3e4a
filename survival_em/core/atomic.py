"""Atomic file writes (private): a crash, Ctrl-C or ``kill -9`` never leaves a half-written file.

``write(tmp)`` fills a temporary file beside the target, which is fsync'ed, given the target's
permission bits (an existing file's, else those of a plain ``open`` under the umask), renamed
over the target, and the folder fsync'ed, so the new content survives a power cut once the call
returns. A symlink is followed: its target is replaced and the link stays a link. Temporary files
are named ``.NAME.PID.XXXX.tmp``; one left by a process that no longer runs (``kill -9``) is
removed by the next write of the same file.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path

__all__ = ["write_atomic", "write_atomic_file", "resolve_target", "output_problem"]


def resolve_target(path: str | os.PathLike) -> Path:
    """The file a write to ``path`` replaces: symlinks followed (dangling ones to their target)."""
    return Path(os.path.realpath(path))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _remove_stale(target: Path) -> None:
    prefix = f".{target.name}."
    try:
        candidates = [p for p in target.parent.iterdir()
                      if p.name.startswith(prefix) and p.name.endswith(".tmp")]
    except OSError:
        return
    for p in candidates:
        pid_text = p.name[len(prefix):].split(".", 1)[0]
        if pid_text.isdigit() and int(pid_text) != os.getpid() and not _pid_alive(int(pid_text)):
            with contextlib.suppress(OSError):
                p.unlink()


def _fsync_path(path: Path, directory: bool = False) -> None:
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:  # pragma: no cover - e.g. folders that cannot be opened on this platform
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - file systems without fsync on folders
        if not directory:
            raise
    finally:
        os.close(fd)


def _mode_for(target: Path) -> int:
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


def write_atomic(path: str | os.PathLike, write: Callable[[Path], object], *,
                 mkdir: bool = True) -> Path:
    """``write(tmp)`` on a temporary file beside ``path``'s target, then rename it over the target.

    The temporary file is removed on any error (``BaseException`` included). Returns ``path``
    as given (a symlink stays the path returned; its target holds the data).
    """
    given = Path(path)
    target = resolve_target(given)
    if mkdir:
        target.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp",
                               dir=target.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        _fsync_path(Path(tmp))
        os.chmod(tmp, _mode_for(target))
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_path(target.parent, directory=True)
    return given


def write_atomic_file(path: str | os.PathLike, write: Callable, *, mode: str = "wb",
                      mkdir: bool = True) -> Path:
    """:func:`write_atomic` with ``write(fh)`` given the open temporary file."""
    def through_handle(tmp: Path) -> None:
        with open(tmp, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())

    return write_atomic(path, through_handle, mkdir=mkdir)


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def output_problem(path: str | os.PathLike, *, folder: bool = False,
                   mkdir: bool = False) -> str | None:
    """Why ``path`` cannot be written (a file, or a folder created as needed), or None.

    For command lines to check every output before any work: the target (symlinks followed) must
    not be a folder (a file) / must be a folder or not exist (a folder); the folder that will
    hold it must exist, or (a folder, or ``mkdir``) be creatable under an existing, writable one.
    """
    target = resolve_target(path)
    if target.exists() and target.is_dir() != folder:
        return (f"{str(path)!r} is a file, not a folder" if folder
                else f"{str(path)!r} is a folder: expected a file name")
    if folder or mkdir:
        base = _nearest_existing(target if folder else target.parent)
        if not base.is_dir():
            return f"{str(path)!r}: {str(base)!r} is a file, so the folder cannot be made"
    else:
        base = target.parent
        if not base.is_dir():
            return f"{str(path)!r}: the folder {str(base)!r} does not exist"
    if not os.access(base, os.W_OK | os.X_OK):
        return f"{str(path)!r}: cannot write in the folder {str(base)!r} (permission denied)"
    if target.exists() and not folder and not os.access(target, os.W_OK):
        return f"{str(path)!r} exists and is read-only"
    return None
