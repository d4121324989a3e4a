"""Fuzz: model files truncated, bit-flipped, overwritten, with tampered headers, out-of-range
indices or oversized declared members give ModelFileError/ModelError, every time, under a memory
cap; a file that still loads must hold exactly the model that was saved (the zip CRC and the
header checks leave no other way).

The other doors of survival_em.formats likewise: damaged Cassandra ``.POMDP`` files (tokens,
numbers, declared sizes, lines, truncation, bytes), damaged pymdptoolbox arrays (values, dtypes,
shapes, ragged lists, sparse formats) and damaged Gymnasium-style tables (junk fields, outcomes,
rows, sizes, ``death`` and ``survival``) give a named ModelError (a FormatError) with a message
or a valid model, within a time budget and the memory cap, leaving no file behind. The default
run draws ``DOOR_EXAMPLES`` cases per door; the ``deep`` tests (``pytest -m deep``, not in the
default run) ``DOOR_EXAMPLES_DEEP``.
"""

import io
import json
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import numpy.lib.format as npy_format
import pytest
from _fuzz import (
    DOOR_EXAMPLES,
    DOOR_EXAMPLES_DEEP,
    FUZZ,
    TIME_BUDGET_S,
    damaged_arrays,
    damaged_cassandra,
    damaged_tables,
    memory_cap,
)
from hypothesis import event, given, settings
from hypothesis import strategies as st

from survival_em import ModelError, SurvivalModel
from survival_em.formats import from_mdptoolbox, load
from survival_em.formats.gymnasium import from_transition_table
from survival_em.formats.npz import load_model, save_model
from survival_em.worlds.random_models import random_model

MODEL = random_model(5, 3, 2, 2, sparse=True)
MEMBERS = ["header", "tm_data", "tm_indices", "tm_indptr", "tm_shape", "survival", "initial",
           "obs_data", "obs_indices", "obs_indptr", "obs_shape"]


class _Blob(bytes):
    def __repr__(self):  # a failing example prints this, not 2 KB of bytes
        return "<the saved model file>"


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = save_model(MODEL, tmp_path_factory.mktemp("fuzz") / "m.npz")
    return _Blob(path.read_bytes())


def _same_model(model) -> bool:
    a, b = model.transition_matrix, MODEL.transition_matrix
    return (np.array_equal(a.toarray(), b.toarray()) and np.array_equal(model.survival, MODEL.survival)
            and np.array_equal(model.initial, MODEL.initial)
            and np.array_equal(model.observations.toarray(), MODEL.observations.toarray()))


def _load(tmp_path, data: bytes, same: bool = True):
    """Load ``data``: a named error, or a model; the same model where ``same`` (byte damage under
    the zip CRC), else any model that passed validation (a rewritten member may define one)."""
    path = tmp_path / "fuzzed.npz"
    path.write_bytes(data)
    with memory_cap():
        try:
            model = load_model(path)
        except ModelError:  # ModelFileError is a ModelError
            event("refused")
            return
    event("loaded")
    if same:
        assert _same_model(model)
    else:
        dense = model.dense_transitions()
        assert np.abs(dense.sum(axis=-1) - 1).max() <= 1e-12 and (dense >= 0).all()


@FUZZ
@given(data=st.data())
def test_truncated_flipped_and_overwritten_bytes(saved, tmp_path_factory, data):
    raw = bytearray(saved)
    op = data.draw(st.sampled_from(["truncate", "flip", "overwrite", "append"]))
    if op == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif op == "flip":
        for _ in range(data.draw(st.integers(1, 4))):
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] ^= 1 << data.draw(st.integers(0, 7))
    elif op == "overwrite":
        i = data.draw(st.integers(0, len(raw) - 1))
        chunk = data.draw(st.binary(min_size=1, max_size=16))
        raw[i:i + len(chunk)] = chunk
    else:
        raw += data.draw(st.binary(min_size=1, max_size=64))
    _load(tmp_path_factory.mktemp("f"), bytes(raw))


def _rewrite(saved: bytes, member: str, payload: bytes | None) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(saved)) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if info.filename == member + ".npy":
                if payload is not None:
                    zout.writestr(info.filename, payload)
            else:
                zout.writestr(info.filename, zin.read(info))
    return out.getvalue()


def _npy(arr) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


JSON = st.recursive(st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.floats()
                    | st.text(max_size=5), lambda inner: st.lists(inner, max_size=3)
                    | st.dictionaries(st.text(max_size=5), inner, max_size=3), max_leaves=8)


@FUZZ
@given(data=st.data())
def test_tampered_headers(saved, tmp_path_factory, data):
    with zipfile.ZipFile(io.BytesIO(saved)) as z:
        header = json.loads(npy_format.read_array(io.BytesIO(z.read("header.npy"))).tobytes())
    keys = sorted(header) + ["extra"]
    for key in data.draw(st.lists(st.sampled_from(keys), min_size=1, max_size=3, unique=True)):
        if data.draw(st.booleans()):
            header[key] = data.draw(JSON)
        else:
            header.pop(key, None)
    text = json.dumps(header).encode()
    blob = _rewrite(saved, "header", _npy(np.frombuffer(text, np.uint8)))
    _load(tmp_path_factory.mktemp("h"), blob)


DTYPE_STRS = st.sampled_from(["<f8", "<f4", "<i4", "<i8", "<u8", "|b1", "<c16", "|u1", "<U4", "|O"])


@FUZZ
@given(data=st.data())
def test_replaced_members(saved, tmp_path_factory, data):
    """A member dropped, or replaced by other values, dtypes, shapes, or a bare .npy header that
    declares up to 2**62 entries (an oversized member: it must be refused before allocating)."""
    member = data.draw(st.sampled_from(MEMBERS))
    with zipfile.ZipFile(io.BytesIO(saved)) as z:
        original = npy_format.read_array(io.BytesIO(z.read(member + ".npy")))
    op = data.draw(st.sampled_from(["drop", "values", "dtype", "declare"]))
    if op == "drop":
        payload = None
    elif op == "values":
        arr = original.astype(np.float64 if original.dtype.kind == "f" else np.int64).copy()
        if arr.size:
            i = data.draw(st.integers(0, arr.size - 1))
            arr.reshape(-1)[i] = data.draw(st.one_of(
                st.integers(-(2**40), 2**40), st.floats(allow_nan=True)).filter(
                lambda v: arr.dtype.kind == "f" or isinstance(v, int)))
        payload = _npy(arr)
    elif op == "dtype":
        dtype = np.dtype(data.draw(DTYPE_STRS))
        if dtype.hasobject:
            buf = io.BytesIO()
            np.save(buf, original.astype(object), allow_pickle=True)
            payload = buf.getvalue()
        else:
            payload = _npy(original.astype(dtype))
    else:
        buf = io.BytesIO()
        shape = tuple(data.draw(st.lists(st.integers(0, 2**62), min_size=0, max_size=3)))
        descr = data.draw(DTYPE_STRS)
        try:
            npy_format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False,
                                                    "shape": shape})
        except ValueError:
            return
        payload = buf.getvalue() + original.tobytes()[: data.draw(st.integers(0, 64))]
    _load(tmp_path_factory.mktemp("m"), _rewrite(saved, member, payload), same=op == "drop")


# -- the doors of survival_em.formats: Cassandra files, pymdptoolbox arrays, Gymnasium tables ------
DOOR = settings(FUZZ, max_examples=DOOR_EXAMPLES)
DEEP = settings(FUZZ, max_examples=DOOR_EXAMPLES_DEEP)
DATA = Path(__file__).resolve().parents[1] / "data"
SMALL_POMDP = """# a small file with every form of the grammar
discount: 0.9
values: cost
states: a b c
actions: 2
observations: x y
start include: a c
T: * : * : a 1.0
T: 1 : b
0 0.5 0.5
O: *
uniform
O: 1 : c : x 1.0
O: 1 : c : y 0
R: * : * : * : * 2
R: 1 : b : c
5 -inf
"""
POMDP_TEXTS = [SMALL_POMDP] + [(DATA / f"{name}.POMDP").read_text() for name in
                               ("tiger.95", "4x3.95", "mini-hall2", "parr95.95", "1d.noisy")]


def _through_door(call, folder: Path | None = None):
    """``call()`` under the memory cap and the time budget: a named ModelError (FormatError is
    one) with a message, or a valid model; no file left behind in ``folder``."""
    before = sorted(folder.iterdir()) if folder is not None else None
    start = time.process_time()
    with memory_cap(), warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)   # nothing coerced
        warnings.simplefilter("error", RuntimeWarning)                 # no overflow leaks out
        try:
            model = call()
        except ModelError as exc:
            assert str(exc).strip()
            event(f"refused: {type(exc).__name__}")
            model = None
    assert time.process_time() - start < TIME_BUDGET_S
    if folder is not None:
        assert sorted(folder.iterdir()) == before
    if model is not None:
        event("accepted")
        assert isinstance(model, SurvivalModel)
        offset = model.metadata.get("reward_offset", 0.0)
        assert np.isfinite(offset)
    return model


def _cassandra_case(tmp_path_factory, data):
    blob = data.draw(damaged_cassandra(POMDP_TEXTS), label="file")
    folder = tmp_path_factory.mktemp("pomdp")
    path = folder / "fuzzed.POMDP"
    path.write_bytes(blob)
    renormalize = data.draw(st.booleans(), label="renormalize")
    _through_door(lambda: load(path, format="cassandra", renormalize=renormalize), folder)


@DOOR
@given(data=st.data())
def test_damaged_cassandra_files_are_refused_by_name_or_load(tmp_path_factory, data):
    _cassandra_case(tmp_path_factory, data)


@pytest.mark.slow
@pytest.mark.deep
@DEEP
@given(data=st.data())
def test_damaged_cassandra_files_deep(tmp_path_factory, data):
    _cassandra_case(tmp_path_factory, data)


FOREST_P, FOREST_R = (np.array([[[0.1, 0.9, 0.0], [0.1, 0.0, 0.9], [0.1, 0.0, 0.9]],
                                [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]]),
                      np.array([[0.0, 0.0], [0.0, 1.0], [4.0, 2.0]]))   # mdptoolbox's forest(S=3)


def _mdptoolbox_case(data):
    R = data.draw(st.sampled_from([FOREST_R, FOREST_R[:, 0],
                                   np.stack([np.repeat(FOREST_R[:, a:a + 1], 3, axis=1)
                                             for a in range(2)])]), label="R form")
    P, R = data.draw(damaged_arrays(FOREST_P, R), label="(P, R)")
    _through_door(lambda: from_mdptoolbox(P, R))


@DOOR
@given(data=st.data())
def test_damaged_mdptoolbox_arrays_are_refused_by_name_or_convert(data):
    _mdptoolbox_case(data)


@pytest.mark.slow
@pytest.mark.deep
@DEEP
@given(data=st.data())
def test_damaged_mdptoolbox_arrays_deep(data):
    _mdptoolbox_case(data)


def _table_case(data):
    table, n_s, n_a, death, survival = data.draw(damaged_tables(), label="table")
    _through_door(lambda: from_transition_table(table, n_s, n_a, death=death, survival=survival))


@DOOR
@given(data=st.data())
def test_damaged_transition_tables_are_refused_by_name_or_convert(data):
    _table_case(data)


@pytest.mark.slow
@pytest.mark.deep
@DEEP
@given(data=st.data())
def test_damaged_transition_tables_deep(data):
    _table_case(data)
