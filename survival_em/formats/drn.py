"""Storm's explicit DRN format: the survival MDP with death as an absorbing state.

The survival problem of a :class:`~survival_em.core.model.SurvivalModel` is a bounded
reachability problem of an MDP with one extra absorbing state ``dead`` (index ``S``):

    P⁺(s' | s, a)   = p(s, a) · P(s' | s, a)     for s' < S,
    P⁺(dead | s, a) = 1 − p(s, a),               P⁺(dead | dead, ·) = 1.

:func:`to_drn` writes it; Storm itself is used for checking in :mod:`survival_em.verify.storm`.
``stormpy`` is optional and imported inside the functions (:func:`import_stormpy`);
:func:`_storm_output` keeps what Storm's C++ logger prints away from the terminal (the readers of
:mod:`survival_em.formats.storm` turn it into their errors and warnings).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from survival_em.core.model import SurvivalModel

__all__ = [
    "DEAD_LABEL",
    "INIT_LABEL",
    "NO_LABEL",
    "REWARD_MODEL",
    "to_drn",
]


#: Label of the absorbing state ``S`` entered when the agent dies.
DEAD_LABEL = "dead"
#: Label of the states with ``initial[s] > 0``.
INIT_LABEL = "init"
#: Name of the state-action reward model r(s, a) = log p(s, a).
REWARD_MODEL = "reward"

#: The ``action`` name of an unlabelled choice in DRN.
NO_LABEL = "__NOLABEL__"

_DRN_NAME = re.compile(r"\S+\Z")


def import_stormpy():
    """The ``stormpy`` module (with the submodules the readers and the Storm check use), or an
    ImportError that says how to install it."""
    try:
        import stormpy
        import stormpy.datastructures
        import stormpy.models
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "reading PRISM/JANI/DRN and the Storm cross-check need stormpy (the Storm model "
            "checker's Python API): `pip install survival-em[storm]` (or `pip install stormpy`)"
        ) from err
    return stormpy


def _flush_c_streams() -> None:
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def _storm_output():
    """File descriptors 1 and 2 write to a temporary file inside the block; the list yielded
    then holds its text (Storm's C++ logger bypasses ``sys.stdout``). Not thread-safe."""
    printed: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, OSError, ValueError):
            stream.flush()
    _flush_c_streams()
    try:
        saved = (os.dup(1), os.dup(2))
    except OSError:  # pragma: no cover - no descriptors 1 and 2 (a daemon): nothing to capture
        yield printed
        return
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            try:
                yield printed
            finally:
                _flush_c_streams()
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
                sink.seek(0)
                printed.append(sink.read().decode("utf-8", errors="replace"))
    finally:
        os.close(saved[0])
        os.close(saved[1])


def _row_survival(model: SurvivalModel) -> np.ndarray:
    """p(s, a) for row ``s*A + a`` of the transition matrix, shape (S*A,)."""
    p = model.survival if model.survival.ndim == 2 else model.survival[:, None]
    return np.broadcast_to(p, (model.n_states, model.n_actions)).reshape(-1)


def survival_matrix(model: SurvivalModel) -> sp.csr_array:
    """The ``(S*A + 1, S + 1)`` matrix P⁺ with the dead state ``S``, CSR, sorted.

    Row ``s*A + a`` holds p(s,a)·P(·|s,a) in columns ``< S`` and 1 − p(s,a) in
    column ``S`` (absent when p = 1); the last row is the dead self-loop.
    """
    m = model.transition_matrix
    n_s, n_rows = model.n_states, m.shape[0]
    p = _row_survival(model)
    alive = sp.csr_array((m.data * np.repeat(p, np.diff(m.indptr)), m.indices, m.indptr),
                         shape=m.shape)
    die = 1.0 - p
    dying = np.flatnonzero(die > 0)
    to_dead = sp.csr_array((die[dying], (dying, np.zeros_like(dying))), shape=(n_rows, 1))
    loop = sp.csr_array((np.ones(1), (np.zeros(1, int), np.full(1, n_s))), shape=(1, n_s + 1))
    out = sp.vstack([sp.hstack([alive, to_dead], format="csr"), loop], format="csr")
    out.sort_indices()
    return out


def _action_names(model: SurvivalModel) -> tuple[list[str], list[str]]:
    """The ``action`` name of each action and a comment line per label DRN cannot hold."""
    labels = model.action_labels
    if labels is None:
        return [str(a) for a in range(model.n_actions)], []
    names, notes = [], []
    for a, label in enumerate(labels.tolist()):
        text = label.decode("utf-8", errors="replace") if isinstance(label, bytes) else str(label)
        if _DRN_NAME.match(text) and text != NO_LABEL:
            names.append(text)
        else:
            names.append(NO_LABEL)
            notes.append(f"// action {a} is labelled {text!r}, no DRN name: written {NO_LABEL}")
    return names, notes


def to_drn(model: SurvivalModel, path: str | os.PathLike | None = None) -> str:
    """The survival MDP (with the absorbing ``dead`` state) in Storm's DRN format.

    Parameters
    ----------
    model : SurvivalModel
        Its observations, if any, are ignored (the fully observed MDP is written).
    path : str or path-like, optional
        Where to write the text as well (UTF-8); the text is returned either way.

    Returns
    -------
    str
        The DRN text, ``@type: MDP`` with ``@nr_states`` = S + 1 and
        ``@nr_choices`` = S·A + 1: states ``0 .. S−1`` in model order, each with
        its A actions in order, and the dead state ``S`` with one ``__NOLABEL__``
        self-loop. Action a is named ``model.action_labels[a]`` (bytes decoded as
        UTF-8); a label DRN cannot hold (empty, with white space, or
        ``__NOLABEL__`` itself, e.g. the ``"choice j"`` of
        :mod:`survival_em.formats.storm`) is written ``__NOLABEL__`` (unlabelled),
        with a comment line giving it; without ``action_labels`` the actions are
        named ``0 .. A−1``. :func:`~survival_em.formats.storm.read_drn` reads
        the names back as ``action_labels`` (an unlabelled action j as
        ``"choice j"``). The label ``init`` marks the states with
        ``initial[s] > 0`` and ``dead`` the dead state; Storm computes a value
        for every state and :func:`storm_max_survival` weights them by
        ``initial``. There are no reward models.

    Notes
    -----
    Row ``s·A + a`` lists ``s' : p(s,a)·P(s'|s,a)`` for the support of
    P(·|s,a) in increasing ``s'``, then ``S : 1 − p(s,a)`` when p(s,a) < 1.
    Each probability is one float64 (the product is rounded once) written with
    ``repr``, which round-trips exactly through Storm's parser
    (``boost::lexical_cast<double>``), so the DRN route builds the same matrix
    as :func:`storm_model`.
    """
    matrix = survival_matrix(model)
    n_s, n_a = model.n_states, model.n_actions
    names, notes = _action_names(model)
    indptr, cols, vals = matrix.indptr.tolist(), matrix.indices.tolist(), matrix.data.tolist()
    initial = model.initial
    lines = [
        "// survival_em.formats.drn.to_drn: the survival MDP of a SurvivalModel",
        f"// state {n_s} is the absorbing dead state; P(dead | s, a) = 1 - p(s, a)",
        *notes,
        "@type: MDP",
        "@parameters",
        "",
        "@nr_states",
        str(n_s + 1),
        "@nr_choices",
        str(n_s * n_a + 1),
        "@model",
    ]
    append = lines.append
    row = 0
    for s in range(n_s):
        append(f"state {s} {INIT_LABEL}" if initial[s] > 0 else f"state {s}")
        for a in range(n_a):
            append(f"\taction {names[a]}")
            for k in range(indptr[row], indptr[row + 1]):
                append(f"\t\t{cols[k]} : {vals[k]!r}")
            row += 1
    append(f"state {n_s} {DEAD_LABEL}")
    append(f"\taction {NO_LABEL}")
    append(f"\t\t{n_s} : 1.0")
    text = "\n".join(lines) + "\n"
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


