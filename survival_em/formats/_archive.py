"""Reading ``.npz`` archives defensively (private): only named members, sizes checked first.

``numpy.load`` on an ``.npz`` reads whatever members a file holds, as large as they declare: a
2.9 MB file with a 3 GB member of zeros takes 3 GB, and a declared 46 GiB raises a raw
``MemoryError``. Here each member is opened through :mod:`zipfile`, its ``.npy`` header is read
with :mod:`numpy.lib.format` (the header only, not the data), its shape and dtype are given to
the caller's check, its size is compared with the zip entry's declared size and with the memory
budget, and only then is exactly that many bytes read (and the zip CRC checked).
"""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import numpy.lib.format as npy_format

from survival_em.core.resources import available_memory, format_bytes

__all__ = ["NpzReader", "MemberInfo"]

#: The largest ``.npy`` header accepted (numpy's own default limit).
MAX_NPY_HEADER = 10_000


class MemberInfo:
    """A member's ``.npy`` header: ``shape``, ``dtype``, ``fortran_order``, ``nbytes``."""

    __slots__ = ("name", "shape", "dtype", "fortran_order", "nbytes")

    def __init__(self, name, shape, dtype, fortran_order):
        self.name, self.shape, self.dtype, self.fortran_order = name, shape, dtype, fortran_order
        self.nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize


class NpzReader:
    """An open ``.npz`` whose members are read one by one, each after its header is checked.

    Every failure raises ``error`` (a ``ValueError`` subclass) naming `path`: missing file,
    folder, permission denied, not a zip (an ``.npy`` is named as such), a member that is not
    ``.npy``, an object dtype, a size that disagrees with the zip entry, truncation, a CRC error.
    """

    def __init__(self, path: Path, error: type[ValueError], what: str):
        self.path, self.error, self.what = Path(path), error, what
        self.quoted_path = repr(str(path))
        try:
            self._fh = open(self.path, "rb")  # noqa: SIM115 (closed by close / __exit__)
        except FileNotFoundError:
            raise error(f"`path` {self.quoted_path} does not exist") from None
        except IsADirectoryError:
            raise error(f"`path` {self.quoted_path} is a folder, not a {what}") from None
        except PermissionError:
            raise error(f"`path` {self.quoted_path} cannot be read: permission denied") from None
        except OSError as exc:
            raise error(f"`path` {self.quoted_path} cannot be read ({exc.strerror or exc})") from None
        try:
            self._zip = zipfile.ZipFile(self._fh)
            self._entries = {info.filename: info for info in self._zip.infolist()}
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError,
                NotImplementedError) as exc:  # NotImplementedError: an unknown zip version
            self._fh.seek(0)
            start = self._fh.read(6)
            self._fh.close()
            if start == b"\x93NUMPY":
                raise error(f"`path` {self.quoted_path} is a single .npy array, not a {what} "
                            "(.npz)") from None
            raise error(f"`path` {self.quoted_path} is not a readable {what} (truncated or corrupt .npz: "
                        f"{type(exc).__name__}: {exc})") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self._zip.close()
        self._fh.close()

    @property
    def members(self) -> set[str]:
        """The array names the archive holds (``.npy`` entries, suffix dropped)."""
        return {n[:-4] for n in self._entries if n.endswith(".npy")}

    def _corrupt(self, name: str, exc: BaseException) -> ValueError:
        return self.error(f"`path` {self.quoted_path}: member `{name}` is truncated or corrupt "
                          f"({type(exc).__name__}: {exc})")

    def info(self, name: str) -> MemberInfo:
        """The ``.npy`` header of member ``name`` (its data is not read)."""
        entry = self._entries.get(name + ".npy")
        if entry is None:
            raise self.error(f"`path` {self.quoted_path} lacks the array `{name}`")
        try:
            with self._zip.open(entry) as fh:
                version = npy_format.read_magic(fh)
                if version == (1, 0):
                    shape, fortran, dtype = npy_format.read_array_header_1_0(fh, MAX_NPY_HEADER)
                elif version == (2, 0):
                    shape, fortran, dtype = npy_format.read_array_header_2_0(fh, MAX_NPY_HEADER)
                else:
                    raise ValueError(f".npy format version {version} is not read here")
                offset = fh.tell()
        except (ValueError, EOFError) as exc:
            raise self.error(f"`path` {self.quoted_path}: member `{name}` is not a .npy array "
                             f"({type(exc).__name__}: {exc})") from None
        except (zipfile.BadZipFile, zlib.error, OSError, NotImplementedError) as exc:
            raise self._corrupt(name, exc) from None
        if dtype.hasobject:
            raise self.error(f"`path` {self.quoted_path}: member `{name}` has dtype {dtype} with Python "
                             "objects (pickles are never loaded)")
        info = MemberInfo(name, tuple(int(n) for n in shape), dtype, fortran)
        if offset + info.nbytes != entry.file_size:
            raise self.error(
                f"`path` {self.quoted_path}: member `{name}` declares shape {info.shape} of {dtype} "
                f"({format_bytes(info.nbytes)}) but its zip entry holds {entry.file_size - offset} "
                "bytes of data: tampered or corrupt")
        return info

    def check_budget(self, infos: Iterable[MemberInfo], limit: float | None = None) -> None:
        """Raise unless the members' data fits in ``limit`` bytes (default: available memory)."""
        total = sum(i.nbytes for i in infos)
        limit = available_memory() if limit is None else limit
        if limit is not None and total > limit:
            raise self.error(f"`path` {self.quoted_path}: its arrays declare {format_bytes(total)}, more "
                             f"than the {format_bytes(limit)} of memory available")

    def read(self, info: MemberInfo) -> np.ndarray:
        """The data of a member whose header :meth:`info` returned (and the caller accepted)."""
        entry = self._entries[info.name + ".npy"]
        try:
            with self._zip.open(entry) as fh:
                fh.seek(entry.file_size - info.nbytes)
                data = fh.read(info.nbytes)
                if len(data) != info.nbytes or fh.read(1):
                    raise EOFError(f"{len(data)} of {info.nbytes} bytes")
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError,
                NotImplementedError) as exc:
            raise self._corrupt(info.name, exc) from None
        arr = np.frombuffer(data, dtype=info.dtype)
        order = "F" if info.fortran_order else "C"
        return arr.reshape(info.shape, order=order).copy(order=order)

    def read_all(self, names: Iterable[str], check: Callable[[MemberInfo], None] | None = None,
                 limit: float | None = None) -> dict[str, np.ndarray]:
        """Read the named members: every header first (``check`` on each, then the budget)."""
        infos = [self.info(n) for n in names]
        for i in infos:
            if check is not None:
                check(i)
        self.check_budget(infos, limit)
        return {i.name: self.read(i) for i in infos}
