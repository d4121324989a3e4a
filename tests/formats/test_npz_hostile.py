"""Regression tests of issue 10's file bullets: hostile or careless model files give
ModelFileError (never a segfault, a MemoryError or a silently different model), and saving keeps
modes, follows symlinks, fsyncs and cleans up after a killed writer."""

import io
import json
import os
import stat
import subprocess
import sys
import zipfile

import numpy as np
import numpy.lib.format as npy_format
import pytest

from survival_em import ModelError, ModelFileError, SurvivalModel
from survival_em.core import atomic as _atomic
from survival_em.formats import _archive
from survival_em.formats.npz import load_model, save_model
from survival_em.worlds.random_models import random_model


def _npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _rewrite(src, dst, edit):
    """Copy the archive ``src`` to ``dst`` with ``edit(name, bytes) -> (name | None, bytes)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            name, data = edit(info.filename, zin.read(info))
            if name is not None:
                zout.writestr(name, data)
    return dst


def _edit_member(member, fn):
    def edit(name, data):
        if name == member + ".npy":
            return name, fn(npy_format.read_array(io.BytesIO(data)))
        return name, data
    return edit


def _edit_header(change):
    def fn(arr):
        header = json.loads(arr.tobytes())
        change(header)
        return _npy(np.frombuffer(json.dumps(header).encode(), np.uint8))
    return _edit_member("header", fn)


@pytest.fixture
def pomdp_file(tmp_path):
    return save_model(random_model(0, 4, 2, 3), tmp_path / "m.npz")


@pytest.fixture
def mdp_file(tmp_path):
    return save_model(random_model(1, 4, 2), tmp_path / "mdp.npz")


def test_npy_given_as_model(tmp_path):
    np.save(tmp_path / "a.npy", np.arange(3))
    with pytest.raises(ModelFileError, match="single .npy array, not a survival-em model file"):
        load_model(tmp_path / "a.npy")


def test_header_member_that_is_not_npy(pomdp_file, tmp_path):
    bad = _rewrite(pomdp_file, tmp_path / "b.npz",
                   lambda n, d: (n, b"hello" if n == "header.npy" else d))
    with pytest.raises(ModelFileError, match="member `header` is not a .npy array"):
        load_model(bad)


@pytest.mark.parametrize("change, match", [
    (lambda h: h.update(fully_observed=True), "header says `fully_observed`"),
    (lambda h: h.update(fully_observed="no"), "`fully_observed` is 'no'"),
    (lambda h: h.update(n_observations=9), r"`obs_shape` is \[4, 3\] but the header says \[4, 9\]"),
    (lambda h: h.update(n_states=5.9), "`n_states` is 5.9"),
    (lambda h: h.update(n_states=10**30), "`n_states` is 10000"),
    (lambda h: h.update(n_states=True), "`n_states` is True"),
    (lambda h: h.update(n_actions=3), "`tm_indptr` has shape"),
    (lambda h: h.update(metadata=[1, 2]), "`metadata` is a list"),
    (lambda h: h.update(version=True), "`version` is True"),
])
def test_tampered_header_disagrees_with_the_arrays(pomdp_file, tmp_path, change, match):
    bad = _rewrite(pomdp_file, tmp_path / "b.npz", _edit_header(change))
    with pytest.raises(ModelFileError, match=match):
        load_model(bad)


def test_obs_members_on_a_fully_observed_header(mdp_file, pomdp_file, tmp_path):
    with zipfile.ZipFile(pomdp_file) as z:
        extra = {n: z.read(n) for n in z.namelist() if n.startswith("obs_")}
    bad = tmp_path / "b.npz"
    _rewrite(mdp_file, bad, lambda n, d: (n, d))
    with zipfile.ZipFile(bad, "a") as z:
        for n, d in extra.items():
            z.writestr(n, d)
    with pytest.raises(ModelFileError, match="fully_observed"):
        load_model(bad)


@pytest.mark.parametrize("member, fn, match", [
    ("tm_indices", lambda a: _npy(a.astype(float)), "`tm_indices` has dtype float64"),
    ("tm_indptr", lambda a: _npy(a.astype(np.int16)), "expected int32/int64"),
    ("tm_data", lambda a: _npy(a.astype(np.float32)), "`tm_data` has dtype float32"),
    ("tm_indices", lambda a: _npy(np.where(np.arange(a.size) == 3, 10**8, a)), "index 100000000"),
    ("tm_indices", lambda a: _npy(np.where(np.arange(a.size) == 3, -1, a)), "index -1"),
    ("tm_indptr", lambda a: _npy(a[::-1].copy()), r"`indptr\[0\]`"),
    ("survival", lambda a: _npy(a[:2]), "`survival` has shape"),
    ("obs_data", lambda a: _npy(a.astype(complex)), "`obs_data` has dtype complex128"),
    ("initial", lambda a: _npy(a.astype(object)), "Python objects"),
])
def test_tampered_arrays(pomdp_file, tmp_path, member, fn, match):
    if member == "initial":  # np.save refuses objects with allow_pickle=False: write a pickle
        def fn(a):  # noqa: F811
            buf = io.BytesIO()
            np.save(buf, a.astype(object), allow_pickle=True)
            return buf.getvalue()
    bad = _rewrite(pomdp_file, tmp_path / "b.npz", _edit_member(member, fn))
    with pytest.raises(ModelFileError, match=match):
        load_model(bad)


def test_crafted_index_file_does_not_crash_the_cli(pomdp_file, tmp_path):
    """Once signal 11: `verify --model crafted.npz`. Now exit 2, in a separate process."""
    bad = _rewrite(pomdp_file, tmp_path / "crafted.npz",
                   _edit_member("tm_indices", lambda a: _npy(np.full_like(a, 10**8))))
    run = subprocess.run([sys.executable, "-m", "survival_em.verify", "--model", str(bad), "--quiet"],
                         capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, PYTHONPATH=os.getcwd()))
    assert run.returncode == 2, run.stderr
    assert "index 100000000" in run.stderr


def test_member_declaring_46_gib_is_refused_before_allocating(pomdp_file, tmp_path):
    def huge(a):
        buf = io.BytesIO()
        npy_format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False,
                                                "shape": (6_250_000_000,)})
        return buf.getvalue() + a.tobytes()
    bad = _rewrite(pomdp_file, tmp_path / "b.npz", _edit_member("tm_data", huge))
    with pytest.raises(ModelFileError, match=r"declares shape \(6250000000,\).*46.6 GiB"):
        load_model(bad)


def test_unknown_member_is_never_read(pomdp_file, tmp_path, monkeypatch):
    """A 3 GB member of zeros once took 3 GB: now only the format's members are opened."""
    big = tmp_path / "big.npz"
    _rewrite(pomdp_file, big, lambda n, d: (n, d))
    with zipfile.ZipFile(big, "a", zipfile.ZIP_DEFLATED) as z:
        with z.open("junk.npy", "w", force_zip64=True) as fh:
            npy_format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False,
                                                   "shape": (2_000_000,)})
            fh.write(bytes(16_000_000))
    assert os.path.getsize(big) < 200_000
    opened = []
    real_info = _archive.NpzReader.info
    monkeypatch.setattr(_archive.NpzReader, "info",
                        lambda self, name: opened.append(name) or real_info(self, name))
    model = load_model(big)
    assert "junk" not in opened and model.n_states == 4


def test_declared_sizes_beyond_the_budget_are_refused(pomdp_file):
    with pytest.raises(ModelFileError, match="more than the 100 B of memory available"):
        load_model(pomdp_file, max_bytes=100)


def test_declared_size_disagreeing_with_the_zip_entry(pomdp_file, tmp_path):
    def lie(a):  # header says 2 entries, 4 follow
        buf = io.BytesIO()
        npy_format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False,
                                                "shape": (2,)})
        return buf.getvalue() + a.tobytes()
    bad = _rewrite(pomdp_file, tmp_path / "b.npz", _edit_member("initial", lie))
    with pytest.raises(ModelFileError, match="tampered or corrupt"):
        load_model(bad)


def test_permission_denied_is_not_called_corrupt(pomdp_file, monkeypatch):
    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")
    monkeypatch.setattr(_archive, "open", denied, raising=False)
    with pytest.raises(ModelFileError, match="cannot be read: permission denied"):
        load_model(pomdp_file)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_permission_denied_for_real(pomdp_file):  # pragma: no cover - CI runs as a user
    os.chmod(pomdp_file, 0)
    with pytest.raises(ModelFileError, match="permission denied"):
        load_model(pomdp_file)


def test_folder_given_as_model(tmp_path):
    with pytest.raises(ModelFileError, match="is a folder"):
        load_model(tmp_path)


def test_circular_metadata_never_reaches_save():
    circular = {}
    circular["x"] = [circular]
    with pytest.raises(ModelError, match="Circular"):
        SurvivalModel(np.eye(2)[None], [1, 1], [1, 0], metadata=circular)


def test_everything_save_writes_load_reads(tmp_path):
    labels = np.zeros(4, dtype=[("x", "i4"), ("tag", "U3")])
    model = SurvivalModel(random_model(2, 4, 2).dense_transitions(), [0.5] * 4, [0.25] * 4,
                          state_labels=labels, action_labels=np.array([b"L", b"R"]),
                          metadata={"a": [1, 2.5, None, "x"], "nan": float("nan")})
    back = load_model(save_model(model, tmp_path / "m.npz"))
    assert back.state_labels.dtype == labels.dtype and back.action_labels.tolist() == [b"L", b"R"]
    assert np.isnan(back.metadata["nan"]) and back.metadata["a"] == [1, 2.5, None, "x"]
    with zipfile.ZipFile(tmp_path / "m.npz") as z:  # nothing pickled: numpy reads it strictly
        for name in z.namelist():
            npy_format.read_array(io.BytesIO(z.read(name)), allow_pickle=False)


def test_files_without_shape_members_still_load(pomdp_file, tmp_path):
    """Files written before tm_shape/obs_shape existed read as before."""
    old = _rewrite(pomdp_file, tmp_path / "old.npz",
                   lambda n, d: (None if n.endswith("_shape.npy") else n, d))
    assert load_model(old).n_observations == 3


# -- atomic saves --------------------------------------------------------------------------------
def test_overwrite_keeps_the_mode(tmp_path):
    path = tmp_path / "m.npz"
    path.write_bytes(b"old")
    os.chmod(path, 0o600)
    save_model(random_model(0, 3, 2), path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert load_model(path).n_states == 3


def test_save_through_a_symlink_writes_the_target(tmp_path):
    target = tmp_path / "real" / "m.npz"
    target.parent.mkdir()
    target.write_bytes(b"old")
    link = tmp_path / "link.npz"
    link.symlink_to(target)
    save_model(random_model(0, 3, 2), link)
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert load_model(target).n_states == 3


def test_stale_temporary_of_a_killed_writer_is_removed(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    stale = tmp_path / f".m.npz.{pid}.abcd.tmp"
    stale.write_bytes(b"half")
    live = tmp_path / f".m.npz.{os.getppid()}.efgh.tmp"  # a running process: left alone
    live.write_bytes(b"busy")
    save_model(random_model(0, 3, 2), tmp_path / "m.npz")
    assert not stale.exists() and live.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["m.npz", live.name])


def test_save_fsyncs_the_file_and_the_folder(tmp_path, monkeypatch):
    calls = []
    real = os.fsync
    monkeypatch.setattr(_atomic.os, "fsync", lambda fd: calls.append(fd) or real(fd))
    save_model(random_model(0, 3, 2), tmp_path / "m.npz")
    assert len(calls) >= 2


def test_a_failed_write_leaves_no_temporary(tmp_path):
    def boom(fh):
        fh.write(b"partial")
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        _atomic.write_atomic_file(tmp_path / "x.bin", boom)
    assert list(tmp_path.iterdir()) == []
