"""``NpzReader`` (survival_em.formats._archive) on its own: which members it lists, each refusal
word for word (the path, the member, the reason), the budget at its boundary, and the arrays it
reads back, C and Fortran order, ``.npy`` versions 1 and 2 (issue 24, item 6)."""

import io
import zipfile

import numpy as np
import numpy.lib.format as npy_format
import pytest

from survival_em.core.errors import ModelFileError
from survival_em.formats import _archive
from survival_em.formats._archive import MAX_NPY_HEADER, MemberInfo, NpzReader


class WidgetError(ValueError):
    pass


def _npy_header(descr, shape, version=1, fortran=False):
    buf = io.BytesIO()
    write = npy_format.write_array_header_1_0 if version == 1 else npy_format.write_array_header_2_0
    write(buf, {"descr": descr, "fortran_order": fortran, "shape": shape})
    return buf.getvalue()


@pytest.fixture
def archive(tmp_path):
    path = tmp_path / "w.npz"
    np.savez(path, a=np.arange(6.0).reshape(2, 3), f=np.asfortranarray(np.arange(6).reshape(2, 3)))
    with zipfile.ZipFile(path, "a") as z:
        z.writestr("notes.txt", "not an array")
        z.writestr("v3.npy", b"\x93NUMPY\x03\x00" + bytes(20))
        z.writestr("bad.npy", b"hello world")
        z.writestr("two.npy", _npy_header("<i2", (3,), version=2) + np.arange(3, dtype="<i2").tobytes())
        z.writestr("obj.npy", _npy_header("|O", (3,)) + bytes(24))
        z.writestr("short.npy", _npy_header("<f8", (3,)) + bytes(16))
        z.writestr("trunc.npy", b"\x93NUMPY\x01\x00")
    return path


def _p(path):
    return repr(str(path))


def test_members_are_the_npy_entries_without_their_suffix(archive):
    with NpzReader(archive, WidgetError, "widget file") as reader:
        assert reader.members == {"a", "f", "v3", "bad", "two", "obj", "short", "trunc"}
        assert (reader.path, reader.error, reader.what) == (archive, WidgetError, "widget file")


def test_info_reads_the_npy_header_only(archive):
    with NpzReader(archive, WidgetError, "widget file") as reader:
        a, f, two = reader.info("a"), reader.info("f"), reader.info("two")
    assert (a.name, a.shape, a.dtype, a.fortran_order, a.nbytes) == ("a", (2, 3), np.float64, False, 48)
    assert (f.name, f.shape, f.dtype, f.fortran_order, f.nbytes) == ("f", (2, 3), np.int64, True, 48)
    assert (two.shape, two.dtype, two.nbytes) == ((3,), np.int16, 6)
    assert MemberInfo("x", (), np.dtype(np.float32), False).nbytes == 4
    assert MemberInfo("x", (0, 7), np.dtype(np.float32), False).nbytes == 0
    assert MAX_NPY_HEADER == 10_000


def test_read_gives_the_arrays_in_their_order(archive):
    with NpzReader(archive, WidgetError, "widget file") as reader:
        a = reader.read(reader.info("a"))
        f = reader.read(reader.info("f"))
        two = reader.read(reader.info("two"))
    assert a.tolist() == [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]] and a.flags.c_contiguous
    assert f.tolist() == [[0, 1, 2], [3, 4, 5]] and f.flags.f_contiguous and not f.flags.c_contiguous
    assert two.tolist() == [0, 1, 2] and two.dtype == np.int16
    assert a.flags.writeable and a.flags.owndata


@pytest.mark.parametrize(
    ("member", "why"),
    [
        ("v3", ": member `v3` is not a .npy array (ValueError: .npy format version (3, 0) is not read here)"),
        (
            "bad",
            ": member `bad` is not a .npy array (ValueError: the magic string is not correct; expected "
            "b'\\x93NUMPY', got b'hello ')",
        ),
        (
            "trunc",
            ": member `trunc` is not a .npy array (ValueError: EOF: reading array header length, "
            "expected 2 bytes got 0)",
        ),
        ("obj", ": member `obj` has dtype object with Python objects (pickles are never loaded)"),
        (
            "short",
            ": member `short` declares shape (3,) of float64 (24 B) but its zip entry holds 16 bytes "
            "of data: tampered or corrupt",
        ),
        ("missing", " lacks the array `missing`"),
    ],
)
def test_info_refusals_name_the_member(archive, member, why):
    with NpzReader(archive, WidgetError, "widget file") as reader, pytest.raises(WidgetError) as err:
        reader.info(member)
    assert str(err.value) == f"`path` {_p(archive)}{why}"


def test_a_header_past_the_npy_limit_is_not_read(tmp_path):
    path = tmp_path / "w.npz"
    header = _npy_header("<f8", (1,))
    long = header[:8] + (MAX_NPY_HEADER + 64).to_bytes(2, "little") + b" " * (MAX_NPY_HEADER + 64)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("big.npy", long)
    with NpzReader(path, WidgetError, "widget file") as reader, pytest.raises(WidgetError) as err:
        reader.info("big")
    assert str(err.value).startswith(f"`path` {_p(path)}: member `big` is not a .npy array (ValueError: ")


def test_a_corrupt_member_fails_its_crc(tmp_path):
    path = tmp_path / "c.npz"
    np.savez(path, a=np.arange(100.0))
    raw = bytearray(path.read_bytes())
    raw[raw.find(b"\x93NUMPY") + 200] ^= 0xFF
    path.write_bytes(bytes(raw))
    with NpzReader(path, WidgetError, "widget file") as reader, pytest.raises(WidgetError) as err:
        reader.read(reader.info("a"))
    assert str(err.value) == (
        f"`path` {_p(path)}: member `a` is truncated or corrupt (BadZipFile: Bad CRC-32 for file 'a.npy')"
    )


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (
            b"hello",
            " is not a readable widget file (truncated or corrupt .npz: BadZipFile: File is not a zip file)",
        ),
        (
            b"",
            " is not a readable widget file (truncated or corrupt .npz: BadZipFile: File is not a zip file)",
        ),
    ],
)
def test_a_file_that_is_not_a_zip(tmp_path, content, why):
    path = tmp_path / "x.npz"
    path.write_bytes(content)
    with pytest.raises(WidgetError) as err:
        NpzReader(path, WidgetError, "widget file")
    assert str(err.value) == f"`path` {_p(path)}{why}"


def test_a_single_npy_is_named_as_such(tmp_path):
    path = tmp_path / "x.npy"
    np.save(path, np.arange(2))
    with pytest.raises(WidgetError) as err:
        NpzReader(path, WidgetError, "widget file")
    assert str(err.value) == f"`path` {_p(path)} is a single .npy array, not a widget file (.npz)"


def test_missing_and_folder(tmp_path):
    with pytest.raises(WidgetError) as err:
        NpzReader(tmp_path / "no.npz", WidgetError, "widget file")
    assert str(err.value) == f"`path` {_p(tmp_path / 'no.npz')} does not exist"
    with pytest.raises(WidgetError) as err:
        NpzReader(tmp_path, WidgetError, "widget file")
    assert str(err.value) == f"`path` {_p(tmp_path)} is a folder, not a widget file"


@pytest.mark.parametrize(
    ("exc", "why"),
    [
        (PermissionError(13, "Permission denied"), "cannot be read: permission denied"),
        (OSError(5, "Input/output error"), "cannot be read (Input/output error)"),
        (OSError("no strerror"), "cannot be read (no strerror)"),
    ],
)
def test_open_errors(tmp_path, monkeypatch, exc, why):
    def failing(*args, **kwargs):
        raise exc

    monkeypatch.setattr(_archive, "open", failing, raising=False)
    with pytest.raises(WidgetError) as err:
        NpzReader(tmp_path / "w.npz", WidgetError, "widget file")
    assert str(err.value) == f"`path` {_p(tmp_path / 'w.npz')} {why}"


def test_the_budget_at_its_boundary(archive, monkeypatch):
    with NpzReader(archive, WidgetError, "widget file") as reader:
        infos = [reader.info("a"), reader.info("f")]  # 48 + 48 bytes
        reader.check_budget(infos, 96)
        with pytest.raises(WidgetError) as err:
            reader.check_budget(infos, 95)
        assert str(err.value) == (
            f"`path` {_p(archive)}: its arrays declare 96 B, more than the 95 B of memory available"
        )
        monkeypatch.setattr(_archive, "available_memory", lambda: 95)
        with pytest.raises(WidgetError, match="declare 96 B, more than the 95 B"):
            reader.check_budget(infos)
        monkeypatch.setattr(_archive, "available_memory", lambda: 96)
        reader.check_budget(infos)
        monkeypatch.setattr(_archive, "available_memory", lambda: None)  # unknown: no bound
        reader.check_budget(infos)


def test_read_all_checks_every_header_then_the_budget_then_reads(archive, monkeypatch):
    seen, reads = [], []
    with NpzReader(archive, WidgetError, "widget file") as reader:
        real_read = reader.read
        monkeypatch.setattr(reader, "read", lambda info: reads.append(info.name) or real_read(info))
        out = reader.read_all(["f", "a"], lambda info: seen.append((info.name, reads[:])))
        assert seen == [("f", []), ("a", [])] and reads == ["f", "a"]
        assert list(out) == ["f", "a"] and out["a"][1].tolist() == [3.0, 4.0, 5.0]
        assert reader.read_all(["a"]).keys() == {"a"}
        with pytest.raises(WidgetError, match=r"its arrays declare 96 B, more than the 95 B"):
            reader.read_all(["f", "a"], limit=95)
        assert reads == ["f", "a", "a"]


def test_the_file_is_closed_after_the_block(archive):
    with NpzReader(archive, ModelFileError, "widget file") as reader:
        fh = reader._fh
        assert not fh.closed
    assert fh.closed
    reader = NpzReader(archive, ModelFileError, "widget file")
    reader.close()
    assert reader._fh.closed


def test_nbytes_of_a_declared_shape_beyond_int64_is_exact():
    assert MemberInfo("x", (2**32, 2**32, 4), np.dtype(np.float64), False).nbytes == 2**69


def test_a_member_whose_zip_header_is_corrupt(tmp_path):
    path = tmp_path / "w.npz"
    np.savez(path, a=np.arange(3.0), b=np.arange(4.0))
    raw = bytearray(path.read_bytes())
    raw[raw.find(b"PK\x03\x04", 1) + 2] = 0x09  # the local header of the second member
    path.write_bytes(bytes(raw))
    with NpzReader(path, WidgetError, "widget file") as reader, pytest.raises(WidgetError) as err:
        reader.info("b")
    assert str(err.value) == (
        f"`path` {_p(path)}: member `b` is truncated or corrupt (BadZipFile: Bad "
        "magic number for file header)"
    )


class _Stream(io.BytesIO):
    """What a zip entry gives when it holds other bytes than its header declared."""


@pytest.mark.parametrize(
    ("extra", "why"), [(-8, "40 of 48 bytes"), (8, "48 of 48 bytes")], ids=["short", "long"]
)
def test_data_of_another_length_than_declared_is_refused(archive, monkeypatch, extra, why):
    with NpzReader(archive, WidgetError, "widget file") as reader:
        info = reader.info("a")
        size = reader._entries["a.npy"].file_size
        monkeypatch.setattr(reader._zip, "open", lambda entry: _Stream(bytes(size + extra)))
        with pytest.raises(WidgetError) as err:
            reader.read(info)
    assert str(err.value) == f"`path` {_p(archive)}: member `a` is truncated or corrupt (EOFError: {why})"
