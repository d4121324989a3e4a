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
``obs_data`` …         CSR arrays of ``observations`` (S, O), if any
``state_labels`` …     label arrays, if any (no object dtypes)
=====================  ===================================================

A model written and read back is identical bit for bit: the CSR arrays are
stored as they are held, and loading validates them again.
"""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from survival_em.core._atomic import write_atomic_file
from survival_em.core.errors import ModelError, ModelFileError
from survival_em.core.model import SurvivalModel

__all__ = ["save_model", "load_model", "FORMAT", "FORMAT_VERSION"]

FORMAT = "survival-em-model"
FORMAT_VERSION = 1
_LABELS = ("state_labels", "action_labels", "observation_labels")


def save_model(model: SurvivalModel, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path`` (``.npz``), atomically (a temporary file renamed).

    Returns the path written (numpy's ``.npz`` suffix is not appended).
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
    except TypeError as exc:
        raise ModelError(f"`metadata` is not JSON-serialisable: {exc}") from exc
    tm = model.transition_matrix
    arrays = {
        "header": np.frombuffer(header_bytes, dtype=np.uint8),
        "tm_data": tm.data, "tm_indices": tm.indices, "tm_indptr": tm.indptr,
        "survival": model.survival, "initial": model.initial,
    }
    if model.observations is not None:
        obs = model.observations
        arrays.update(obs_data=obs.data, obs_indices=obs.indices, obs_indptr=obs.indptr)
    for name in _LABELS:
        value = getattr(model, name)
        if value is not None:
            arrays[name] = value
    write_atomic_file(path, lambda fh: np.savez_compressed(fh, **arrays), mkdir=False)
    return path


def read_npz_with_header(path: Path, *, error: type[Exception], fmt: str, version: int,
                         what: str) -> tuple[dict, dict]:
    """(header, arrays) of an ``.npz`` whose ``header`` array is UTF-8 JSON of format ``fmt``.

    Shared by the model files (here) and the ground-truth files (survival_em.rl.groundtruth_file):
    a missing, truncated or corrupt file, a missing or corrupt header, another format or
    another version raise ``error`` naming `path` (``what`` names the kind of file).
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    except FileNotFoundError as exc:
        raise error(f"`path` {str(path)!r} does not exist") from exc
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise error(f"`path` {str(path)!r} is not a readable {what} "
                    f"(truncated or corrupt .npz: {type(exc).__name__}: {exc})") from exc
    if "header" not in arrays:
        raise error(f"`path` {str(path)!r} has no `header`: not a {what}")
    try:
        header = json.loads(arrays.pop("header").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"`path` {str(path)!r} has a corrupt JSON `header`: {exc}") from exc
    if not isinstance(header, dict) or header.get("format") != fmt:
        raise error(f"`path` {str(path)!r}: header `format` is not {fmt!r}")
    if header.get("version") != version:
        raise error(f"`path` {str(path)!r}: header `version` is {header.get('version')!r}; this "
                    f"survival-em reads version {version}")
    return header, arrays


def _read(path: Path) -> tuple[dict, dict]:
    return read_npz_with_header(path, error=ModelFileError, fmt=FORMAT, version=FORMAT_VERSION,
                                what="survival-em model file")


def load_model(path: str | os.PathLike) -> SurvivalModel:
    """Read a model written by :func:`save_model`, validating it again.

    Raises
    ------
    ModelFileError
        The file is missing, truncated, corrupt, or of another format/version.
    ModelError
        The arrays it holds do not form a valid model.
    """
    path = Path(path)
    header, arrays = _read(path)
    needed = ["tm_data", "tm_indices", "tm_indptr", "survival", "initial"]
    if not header.get("fully_observed", True):
        needed += ["obs_data", "obs_indices", "obs_indptr"]
    missing = [key for key in needed if key not in arrays]
    if missing:
        raise ModelFileError(f"`path` {str(path)!r} lacks the arrays {missing}")
    try:
        n_s, n_a, n_o = (int(header[k]) for k in ("n_states", "n_actions", "n_observations"))
        tm = sp.csr_array((arrays["tm_data"], arrays["tm_indices"], arrays["tm_indptr"]),
                          shape=(n_s * n_a, n_s))
        obs = None
        if not header["fully_observed"]:
            obs = sp.csr_array((arrays["obs_data"], arrays["obs_indices"], arrays["obs_indptr"]),
                               shape=(n_s, n_o))
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"`path` {str(path)!r}: inconsistent arrays ({exc})") from exc
    model = SurvivalModel(
        tm, arrays["survival"], arrays["initial"], obs,
        **{name: arrays.get(name) for name in _LABELS},
        metadata=header.get("metadata") or {},
    )
    return model
