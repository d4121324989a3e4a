"""The Storm doors under damaged files: a DRN text and a PRISM program, each mutated (tokens,
numbers, lines, truncation, bytes) by the strategy of the Cassandra door, then loaded through
``load``. The property of every door (tests/core/_fuzz.py): a named ``ModelError`` with a
message, or a valid model; within the memory cap and the time budget; no file left behind.

``DOOR_EXAMPLES`` cases per door in the default run; ``DOOR_EXAMPLES_DEEP`` under ``-m deep``.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from _fuzz import (
    DOOR_EXAMPLES,
    DOOR_EXAMPLES_DEEP,
    FUZZ,
    TIME_BUDGET_S,
    damaged_cassandra,
    memory_cap,
)
from hypothesis import event, given, settings
from hypothesis import strategies as st

from survival_em.core.errors import ModelError
from survival_em.core.model import SurvivalModel
from survival_em.formats import load
from survival_em.formats.drn import to_drn
from survival_em.worlds.random_models import random_model

pytest.importorskip("stormpy")
files = pytest.importorskip("stormpy.examples.files")

DOOR = settings(FUZZ, max_examples=DOOR_EXAMPLES)
DEEP = settings(FUZZ, max_examples=DOOR_EXAMPLES_DEEP)
DRN_TEXTS = [to_drn(random_model(3, 5, 2, sparse=True)),
             to_drn(random_model(4, 4, 3, survival_per_action=True, extreme_survival=True))]
PRISM_TEXTS = [Path(files.prism_mdp_maze).read_text()]


def _case(tmp_path_factory, data, texts, suffix, fmt, label):
    blob = data.draw(damaged_cassandra(texts), label="file")
    folder = tmp_path_factory.mktemp(fmt)
    path = folder / f"fuzzed.{suffix}"
    path.write_bytes(blob)
    before = sorted(folder.iterdir())
    start = time.process_time()
    with memory_cap(), warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no overflow leaks out
        try:
            model = load(path, format=fmt, death_label=label)
        except ModelError as exc:
            assert str(exc).strip()
            event(f"refused: {type(exc).__name__}")
            model = None
    assert time.process_time() - start < TIME_BUDGET_S
    assert sorted(folder.iterdir()) == before
    if model is not None:
        event("accepted")
        assert isinstance(model, SurvivalModel)
        assert np.all(np.isfinite(model.initial)) and abs(model.initial.sum() - 1.0) < 1e-9


@DOOR
@given(data=st.data())
def test_damaged_drn_files_are_refused_by_name_or_load(tmp_path_factory, data):
    _case(tmp_path_factory, data, DRN_TEXTS, "drn", "drn", "dead")


@DOOR
@given(data=st.data())
def test_damaged_prism_programs_are_refused_by_name_or_load(tmp_path_factory, data):
    _case(tmp_path_factory, data, PRISM_TEXTS, "prism", "prism", "goal")


@pytest.mark.slow
@pytest.mark.deep
@DEEP
@given(data=st.data())
def test_damaged_storm_files_deep(tmp_path_factory, data):
    which = data.draw(st.sampled_from(["drn", "prism"]), label="door")
    if which == "drn":
        _case(tmp_path_factory, data, DRN_TEXTS, "drn", "drn", "dead")
    else:
        _case(tmp_path_factory, data, PRISM_TEXTS, "prism", "prism", "goal")
