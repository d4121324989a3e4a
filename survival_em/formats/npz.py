"""Saving and loading models: ``.npz`` arrays with a small JSON header.

Layout (format ``survival-em-model``, version 1), every array stored with
``numpy.savez_compressed`` and read back with ``allow_pickle=False``:

=====================  ===================================================
key                    content
=====================  ===================================================
``header``             uint8 bytes of a UTF-8 JSON object: ``format``,
                       ``version``, ``n_states``, ``n_actions``,
                       ``n_observations``, ``fully_observed``, ``metadata``
``tm_data``            CSR data of ``transition_matrix`` (S*A, S), float64
``tm_indices``         CSR column indices
``tm_indptr``          CSR row pointers
``survival``           (S,) or (S, A) float64
``initial``            (S,) float64
``obs_data`` …         CSR arrays of ``observations`` (S, O), if any, and ``obs_shape``
                       ``[S, O]`` (optional when reading): O is not implied by the CSR arrays
``state_labels`` …     label arrays, if any (no object dtypes)
=====================  ===================================================

A model written and read back is identical bit for bit: the CSR arrays are
stored as they are held, and loading validates them again.

Loading trusts nothing in the file. Only the members above are read (others are ignored,
never decompressed); each member's ``.npy`` header is read first and its shape and dtype must
agree with the JSON header (``tm_indptr`` has S·A + 1 entries, ``survival`` S or S·A, ``obs_*``
exactly when ``fully_observed`` is false, index arrays are integers, values float64, labels one
per state/action/observation) and the declared sizes must fit in the memory available, all
before any array is allocated. Then the CSR structure is checked (pointers monotone, indices
in range) before scipy sees it, and the model is validated as any other. Every failure is a
:class:`~survival_em.core.errors.ModelFileError` (or :class:`~survival_em.core.errors.ModelError`
for a well-formed file whose numbers do not form a model).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from survival_em.core.atomic import write_atomic_file
from survival_em.core.csr import check_compressed
from survival_em.core.errors import ModelError, ModelFileError
from survival_em.core.model import SurvivalModel
from survival_em.formats._archive import MemberInfo, NpzReader

__all__ = ["save_model", "load_model", "FORMAT", "FORMAT_VERSION"]

FORMAT = "survival-em-model"
FORMAT_VERSION = 1
_LABELS = ("state_labels", "action_labels", "observation_labels")


def save_model(model: SurvivalModel, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path`` (``.npz``), atomically (a temporary file renamed).

    Returns the path written (numpy's ``.npz`` suffix is not appended). A symlink is followed
    (its target is replaced), an existing file keeps its permission bits, and the data are
    fsync'ed before the rename. Nothing is pickled: what is written, :func:`load_model` reads.
    """
    path = Path(path)
    header = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "n_states": model.n_states,
        "n_actions": model.n_actions,
        "n_observations": model.n_observations,
        "fully_observed": model.is_fully_observed,
        "metadata": model.metadata,
    }
    try:
        header_bytes = json.dumps(header, sort_keys=True).encode("utf-8")
    except (TypeError, ValueError) as exc:  # ValueError: a circular reference
        raise ModelError(f"`metadata` is not JSON-serialisable: {exc}") from None
    tm = model.transition_matrix
    arrays = {
        "header": np.frombuffer(header_bytes, dtype=np.uint8),
        "tm_data": tm.data, "tm_indices": tm.indices, "tm_indptr": tm.indptr,
        "tm_shape": np.array(tm.shape, dtype=np.int64),
        "survival": model.survival, "initial": model.initial,
    }
    if model.observations is not None:
        obs = model.observations
        arrays.update(obs_data=obs.data, obs_indices=obs.indices, obs_indptr=obs.indptr,
                      obs_shape=np.array(obs.shape, dtype=np.int64))
    for name in _LABELS:
        value = getattr(model, name)
        if value is not None:
            arrays[name] = value
    for name, arr in arrays.items():
        if arr.dtype.hasobject:  # the constructor refuses these; never write a pickle
            raise ModelError(f"`{name}` has dtype {arr.dtype} with Python objects: not saved")
    write_atomic_file(path, lambda fh: np.savez_compressed(fh, allow_pickle=False, **arrays),
                      mkdir=False)
    return path


#: The largest JSON header read (bytes).
MAX_HEADER_BYTES = 64 * 2**20


def _read_header(reader: NpzReader, fmt: str, version: int) -> dict:
    error, p = reader.error, reader.quoted_path
    if "header" not in reader.members:
        raise error(f"`path` {p} has no `header`: not a {reader.what}")
    info = reader.info("header")
    if info.dtype != np.uint8 or len(info.shape) != 1 or info.nbytes > MAX_HEADER_BYTES:
        raise error(f"`path` {p}: `header` is {info.dtype} {info.shape}: expected UTF-8 JSON "
                    f"bytes (uint8, at most {MAX_HEADER_BYTES} of them)")
    try:
        header = json.loads(reader.read(info).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise error(f"`path` {p} has a corrupt JSON `header`: {exc}") from None
    if not isinstance(header, dict) or header.get("format") != fmt:
        raise error(f"`path` {p}: header `format` is not {fmt!r}")
    got = header.get("version")
    if type(got) is not int or got != version:
        raise error(f"`path` {p}: header `version` is {got!r}; this survival-em reads version "
                    f"{version}")
    return header


def read_npz_with_header(path: Path, *, error: type[Exception], fmt: str, version: int,
                         what: str, members=None, check=None) -> tuple[dict, dict]:
    """(header, arrays) of an ``.npz`` whose ``header`` array is UTF-8 JSON of format ``fmt``.

    Shared by the model files (here) and the ground-truth files (survival_em.rl.groundtruth_file):
    a missing, unreadable, truncated or corrupt file, a missing or corrupt header, another format
    or another version raise ``error`` naming `path` (``what`` names the kind of file). Only
    ``members`` are read (default: every ``.npy`` member), each after its ``.npy`` header passed
    ``check(info)`` and all of them fit in the memory available.
    """
    with NpzReader(Path(path), error, what) as reader:
        header = _read_header(reader, fmt, version)
        names = sorted(reader.members - {"header"}) if members is None else list(members)
        arrays = reader.read_all(names, None if check is None else lambda i: check(header, i))
    return header, arrays


def _size(header: dict, key: str, p: str) -> int:
    value = header.get(key)
    if type(value) is not int or not 1 <= value <= 2**40:
        raise ModelFileError(f"`path` {p}: header `{key}` is {value!r}: expected an integer "
                             "from 1 to 2**40")
    return value


def _plan(header: dict, present: set[str], p: str) -> tuple[list[str], dict]:
    """The members to read and the shape rule of each, from the header alone."""
    n_s, n_a, n_o = (_size(header, k, p) for k in ("n_states", "n_actions", "n_observations"))
    observed = header.get("fully_observed")
    if type(observed) is not bool:
        raise ModelFileError(f"`path` {p}: header `fully_observed` is {observed!r}: expected "
                             "true or false")
    if "metadata" in header and not isinstance(header["metadata"], dict):
        raise ModelFileError(f"`path` {p}: header `metadata` is a "
                             f"{type(header['metadata']).__name__}: expected a JSON object")
    obs_keys = {"obs_data", "obs_indices", "obs_indptr"}
    if observed and (n_o != n_s or present & obs_keys):
        raise ModelFileError(f"`path` {p}: header says `fully_observed` but has n_observations "
                             f"{n_o} (S = {n_s}) and members {sorted(present & obs_keys)}")
    rules = {"tm_indptr": ((n_s * n_a + 1,), "iu"), "tm_indices": (None, "iu"),
             "tm_data": (None, "f8"), "initial": ((n_s,), "f8"),
             "survival": ([(n_s,), (n_s, n_a)], "f8")}
    if not observed:
        rules.update(obs_indptr=((n_s + 1,), "iu"), obs_indices=(None, "iu"), obs_data=(None, "f8"))
    for name, n in zip(_LABELS, (n_s, n_a, n_o), strict=True):
        if name in present:
            rules[name] = (n, None)
    for name in ("tm_shape", "obs_shape"):
        if name in present and (name == "tm_shape" or not observed):
            rules[name] = ((2,), "iu")
    return list(rules), {"sizes": (n_s, n_a, n_o), "rules": rules}


def _check_member(plan: dict, info: MemberInfo, p: str) -> None:
    shape_rule, kind = plan["rules"][info.name]
    n_s, n_a, n_o = plan["sizes"]
    if kind == "iu" and (info.dtype.kind not in "iu" or info.dtype.itemsize not in (4, 8)):
        raise ModelFileError(f"`path` {p}: `{info.name}` has dtype {info.dtype}: expected int32/int64")
    if kind == "f8" and info.dtype != np.float64:
        raise ModelFileError(f"`path` {p}: `{info.name}` has dtype {info.dtype}: expected float64")
    if shape_rule is None:  # CSR data/indices: one dimension, at most rows·columns entries
        most = n_s * n_a * n_s if info.name.startswith("tm_") else n_s * n_o
        ok = len(info.shape) == 1 and info.shape[0] <= most
    elif isinstance(shape_rule, int):  # labels: one entry per state/action/observation
        ok = len(info.shape) >= 1 and info.shape[0] == shape_rule
    else:
        ok = info.shape in (shape_rule if isinstance(shape_rule, list) else [shape_rule])
    if not ok:
        raise ModelFileError(f"`path` {p}: `{info.name}` has shape {info.shape}, which disagrees "
                             f"with the header (S = {n_s}, A = {n_a}, O = {n_o})")


def load_model(path: str | os.PathLike, *, max_bytes: float | None = None) -> SurvivalModel:
    """Read a model written by :func:`save_model`, validating it again.

    Parameters
    ----------
    path : path-like
    max_bytes : float, optional
        Refuse a file whose arrays declare more bytes than this (default: the memory
        available, :func:`survival_em.core.resources.available_memory`).

    Raises
    ------
    ModelFileError
        The file is missing, unreadable, truncated, corrupt, of another format/version, or its
        header disagrees with its arrays (module docstring).
    ModelError
        The arrays it holds do not form a valid model (the message starts with the file).
    """
    path = Path(path)
    p = repr(str(path))
    with NpzReader(path, ModelFileError, "survival-em model file") as reader:
        header = _read_header(reader, FORMAT, FORMAT_VERSION)
        names, plan = _plan(header, reader.members, p)
        missing = [n for n in names if n not in reader.members]
        if missing:
            raise ModelFileError(f"`path` {p} lacks the arrays {missing}")
        infos = [reader.info(n) for n in names]
        for info in infos:
            _check_member(plan, info, p)
        reader.check_budget(infos, max_bytes)
        arrays = {info.name: reader.read(info) for info in infos}
    n_s, n_a, n_o = plan["sizes"]
    for name, shape in (("tm_shape", (n_s * n_a, n_s)), ("obs_shape", (n_s, n_o))):
        if name in arrays and tuple(int(x) for x in arrays[name]) != shape:
            raise ModelFileError(f"`path` {p}: `{name}` is {arrays[name].tolist()} but the header "
                                 f"says {list(shape)} (S = {n_s}, A = {n_a}, O = {n_o})")
    try:
        check_compressed("tm", arrays["tm_data"], arrays["tm_indices"], arrays["tm_indptr"],
                         n_s * n_a, n_s, error=ModelFileError)
        if not header["fully_observed"]:
            check_compressed("obs", arrays["obs_data"], arrays["obs_indices"],
                             arrays["obs_indptr"], n_s, n_o, error=ModelFileError)
    except ModelFileError as exc:
        raise ModelFileError(f"`path` {p}: {exc}") from None
    tm = sp.csr_array((arrays["tm_data"], arrays["tm_indices"], arrays["tm_indptr"]),
                      shape=(n_s * n_a, n_s))
    obs = None
    if not header["fully_observed"]:
        obs = sp.csr_array((arrays["obs_data"], arrays["obs_indices"], arrays["obs_indptr"]),
                           shape=(n_s, n_o))
    try:  # the arrays were read for this model alone: a canonical matrix is adopted, not copied
        return SurvivalModel(
            tm, arrays["survival"], arrays["initial"], obs,
            **{name: arrays.get(name) for name in _LABELS},
            metadata=header.get("metadata") or {}, copy=False,
        )
    except ModelError as exc:  # the file's arrays, named with the file
        raise type(exc)(f"`path` {p}: {exc}") from None
