"""``to_drn`` and ``survival_matrix`` on hand-built models: the DRN text line for line, the
matrix with the dead state entry for entry, and the message when stormpy is missing
(survival_em.formats.drn; issue 24, item 6)."""

import sys

import numpy as np
import pytest

from survival_em import SurvivalModel
from survival_em.formats.drn import import_stormpy, survival_matrix, to_drn


@pytest.fixture
def model():
    transitions = np.zeros((2, 3, 3))
    transitions[0] = [[0.5, 0.5, 0], [0, 1, 0], [1, 0, 0]]
    transitions[1] = [[0, 1, 0], [0, 0.25, 0.75], [1, 0, 0]]
    return SurvivalModel(
        transitions,
        [[1.0, 0.5], [0.75, 1.0], [1.0, 1.0]],
        [0.5, 0.0, 0.5],
        action_labels=np.array([b"go", b"\xff x"]),
    )


DRN = """// survival_em.formats.drn.to_drn: the survival MDP of a SurvivalModel
// state 3 is the absorbing dead state; P(dead | s, a) = 1 - p(s, a)
// action 1 is labelled '\ufffd x', no DRN name: written __NOLABEL__
@type: MDP
@parameters

@nr_states
4
@nr_choices
7
@model
state 0 init
\taction go
\t\t0 : 0.5
\t\t1 : 0.5
\taction __NOLABEL__
\t\t1 : 0.5
\t\t3 : 0.5
state 1
\taction go
\t\t1 : 0.75
\t\t3 : 0.25
\taction __NOLABEL__
\t\t1 : 0.25
\t\t2 : 0.75
state 2 init
\taction go
\t\t0 : 1.0
\taction __NOLABEL__
\t\t0 : 1.0
state 3 dead
\taction __NOLABEL__
\t\t3 : 1.0
"""


def test_the_drn_text_line_for_line(model, tmp_path):
    assert to_drn(model) == DRN
    path = tmp_path / "m.drn"
    assert to_drn(model, path) == DRN
    assert path.read_bytes() == DRN.encode("utf-8")


def test_the_survival_matrix_entry_for_entry(model):
    matrix = survival_matrix(model)
    assert matrix.format == "csr" and matrix.has_sorted_indices and matrix.shape == (7, 4)
    assert matrix.toarray().tolist() == [
        [0.5, 0.5, 0, 0],
        [0, 0.5, 0, 0.5],  # state 0: action 0 (p = 1), action 1 (p = 1/2)
        [0, 0.75, 0, 0.25],
        [0, 0.25, 0.75, 0],  # state 1
        [1, 0, 0, 0],
        [1, 0, 0, 0],  # state 2
        [0, 0, 0, 1],
    ]  # the dead self-loop
    assert matrix.nnz == 11  # no explicit zero towards death when p = 1


def test_a_state_never_entered_and_a_last_row_that_never_dies_keep_the_shapes():
    transitions = np.zeros((1, 2, 2))
    transitions[0, :, 0] = 1.0
    model = SurvivalModel(transitions, [0.5, 1.0], [1.0, 0.0])
    matrix = survival_matrix(model)
    assert matrix.shape == (3, 3)
    assert matrix.toarray().tolist() == [[0.5, 0, 0.5], [1, 0, 0], [0, 0, 1]]
    assert to_drn(model).splitlines()[8:] == [
        "3",
        "@model",
        "state 0 init",
        "\taction 0",
        "\t\t0 : 0.5",
        "\t\t2 : 0.5",
        "state 1",
        "\taction 0",
        "\t\t0 : 1.0",
        "state 2 dead",
        "\taction __NOLABEL__",
        "\t\t2 : 1.0",
    ]


def test_without_stormpy_the_message_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "stormpy", None)
    with pytest.raises(ImportError) as err:
        import_stormpy()
    assert str(err.value) == (
        "reading PRISM/JANI/DRN and the Storm cross-check need stormpy (the Storm "
        "model checker's Python API): `pip install survival-em[storm]` (or `pip "
        "install stormpy`)"
    )
