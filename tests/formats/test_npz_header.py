"""``read_npz_with_header``: the shared reader of ``.npz`` files with a JSON ``header`` member
(the ground-truth and policy-graph files use it; only tests/rl reached it before). Each test
writes a small archive with :func:`numpy.savez` and checks exactly what is read back, or which
error names the file, the member and the value."""

import json

import numpy as np
import pytest

from survival_em.formats import npz
from survival_em.formats.npz import read_npz_with_header


class WidgetFileError(ValueError):
    """The error class the caller chooses (the readers raise only it)."""


def _header(**fields):
    return np.frombuffer(json.dumps(fields).encode("utf-8"), dtype=np.uint8)


def _write(path, header, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, header=header, **arrays)
    return path


def _read(path, **kwargs):
    opts = {"error": WidgetFileError, "fmt": "widget", "version": 2, "what": "widget file"}
    opts.update(kwargs)
    return read_npz_with_header(path, **opts)


@pytest.fixture
def widget(tmp_path):
    return _write(
        tmp_path / "w.npz",
        _header(format="widget", version=2, size=3),
        b=np.arange(3, dtype=np.int32),
        a=np.array([[1.5, -2.0]]),
    )


def test_reads_the_header_and_every_other_member(widget):
    header, arrays = _read(widget)
    assert header == {"format": "widget", "version": 2, "size": 3}
    assert sorted(arrays) == ["a", "b"]
    assert arrays["a"].dtype == np.float64 and arrays["a"].tolist() == [[1.5, -2.0]]
    assert arrays["b"].dtype == np.int32 and arrays["b"].tolist() == [0, 1, 2]


def test_reads_only_the_members_asked_for(widget):
    header, arrays = _read(widget, members=["b"])
    assert header["size"] == 3
    assert list(arrays) == ["b"] and arrays["b"].tolist() == [0, 1, 2]
    assert _read(widget, members=[])[1] == {}


def test_check_sees_the_header_and_each_npy_header_before_any_data(widget):
    seen = []

    def check(header, info):
        seen.append((header["size"], info.name, info.shape, info.dtype.str, info.nbytes))

    _read(widget, check=check)
    assert seen == [(3, "a", (1, 2), "<f8", 16), (3, "b", (3,), "<i4", 12)]


def test_a_check_that_raises_stops_the_read(widget):
    def check(header, info):
        if info.name == "b":
            raise WidgetFileError(f"`b` has {info.shape[0]} entries, the header says {header['size'] + 1}")

    with pytest.raises(WidgetFileError, match=r"^`b` has 3 entries, the header says 4$"):
        _read(widget, check=check)


def test_a_missing_member_is_named(widget):
    with pytest.raises(WidgetFileError, match=r"w\.npz' lacks the array `c`$"):
        _read(widget, members=["a", "c"])


def test_a_missing_file_names_the_path(tmp_path):
    path = tmp_path / "absent.npz"
    with pytest.raises(WidgetFileError, match=rf"^`path` {str(path)!r} does not exist$"):
        _read(path)


def test_a_file_without_header_names_the_kind_of_file(tmp_path):
    path = tmp_path / "w.npz"
    np.savez(path, a=np.zeros(2))
    with pytest.raises(WidgetFileError, match=rf"^`path` {str(path)!r} has no `header`: not a widget file$"):
        _read(path)


@pytest.mark.parametrize(
    "header", [np.zeros(4, dtype=np.int8), np.zeros((2, 2), dtype=np.uint8)], ids=["int8", "2-d"]
)
def test_a_header_that_is_not_one_row_of_bytes(tmp_path, header):
    path = _write(tmp_path / "w.npz", header)
    with pytest.raises(WidgetFileError) as err:
        _read(path)
    assert str(err.value) == (
        f"`path` {str(path)!r}: `header` is {header.dtype} {header.shape}: "
        f"expected UTF-8 JSON bytes (uint8, at most {npz.MAX_HEADER_BYTES} of them)"
    )


def test_the_header_size_limit_is_64_mib_and_inclusive(tmp_path, monkeypatch):
    assert npz.MAX_HEADER_BYTES == 64 * 1024 * 1024
    fields = _header(format="widget", version=2)
    path = _write(tmp_path / "w.npz", fields)
    monkeypatch.setattr(npz, "MAX_HEADER_BYTES", fields.size)
    assert _read(path)[0] == {"format": "widget", "version": 2}
    monkeypatch.setattr(npz, "MAX_HEADER_BYTES", fields.size - 1)
    with pytest.raises(WidgetFileError, match=rf"at most {fields.size - 1} of them\)$"):
        _read(path)


@pytest.mark.parametrize(
    "raw, why",
    [
        (b"\xff\xfe", "utf-8"),
        (b'{"format": ', "Expecting value"),
        (b"[" * 100_000 + b"]" * 100_000, "recursion"),
    ],
)
def test_a_corrupt_json_header(tmp_path, raw, why):
    path = _write(tmp_path / "w.npz", np.frombuffer(raw, dtype=np.uint8))
    with pytest.raises(WidgetFileError, match=rf"^`path` {str(path)!r} has a corrupt JSON `header`: .*{why}"):
        _read(path)


@pytest.mark.parametrize(
    "header",
    [
        _header(format="gadget", version=2),
        _header(version=2),
        np.frombuffer(b'["widget", 2]', dtype=np.uint8),
    ],
    ids=["other", "none", "list"],
)
def test_another_format_is_refused(tmp_path, header):
    path = _write(tmp_path / "w.npz", header)
    with pytest.raises(WidgetFileError, match=rf"^`path` {str(path)!r}: header `format` is not 'widget'$"):
        _read(path)


@pytest.mark.parametrize("version, shown", [(3, "3"), (1, "1"), ("2", "'2'"), (2.0, "2.0"), (None, "None")])
def test_another_version_is_refused(tmp_path, version, shown):
    path = _write(tmp_path / "w.npz", _header(format="widget", version=version))
    with pytest.raises(WidgetFileError) as err:
        _read(path)
    assert str(err.value) == (
        f"`path` {str(path)!r}: header `version` is {shown}; this survival-em reads version 2"
    )


def test_a_true_version_is_not_version_1(tmp_path):
    path = _write(tmp_path / "w.npz", _header(format="widget", version=True))
    with pytest.raises(WidgetFileError, match=r"header `version` is True; this survival-em reads version 1$"):
        _read(path, version=1)
