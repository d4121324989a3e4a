"""Save/load round-trips bit for bit; corrupt files give ModelFileError."""

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from survival_em import ModelFileError, SurvivalModel
from survival_em.formats.npz import load_model, save_model


def _model(observed=True):
    rng = np.random.default_rng(3)
    transitions = rng.dirichlet(np.ones(4), size=(2, 4))
    transitions /= transitions.sum(axis=-1, keepdims=True)
    obs = None if observed else np.array([[1, 0], [0.3, 0.7], [0, 1], [0.5, 0.5]])
    labels = np.zeros(4, dtype=[("x", "i4"), ("E", "i4")])
    labels["x"] = [0, 1, 2, 3]
    return SurvivalModel(transitions, rng.uniform(0.1, 1, size=(4, 2)), [0.25] * 4, obs,
                         state_labels=labels, action_labels=["L", "R"],
                         metadata={"name": "toy", "params": {"k": 1.5}})


def _assert_identical(a: SurvivalModel, b: SurvivalModel):
    for x, y in [(a.transition_matrix.data, b.transition_matrix.data),
                 (a.transition_matrix.indices, b.transition_matrix.indices),
                 (a.transition_matrix.indptr, b.transition_matrix.indptr),
                 (a.survival, b.survival), (a.initial, b.initial)]:
        assert x.dtype == y.dtype
        assert_array_equal(x.view(np.uint8), y.view(np.uint8))
    if a.observations is None:
        assert b.observations is None
    else:
        assert_array_equal(a.observations.data, b.observations.data)
        assert_array_equal(a.observations.indices, b.observations.indices)
    assert a.metadata == b.metadata
    assert_array_equal(a.state_labels, b.state_labels)
    assert_array_equal(a.action_labels, b.action_labels)


@pytest.mark.parametrize("observed", [True, False])
def test_save_load_round_trips_bit_for_bit(tmp_path, observed):
    model = _model(observed)
    path = save_model(model, tmp_path / "m.npz")
    _assert_identical(model, load_model(path))


def test_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        load_model(tmp_path / "nope.npz")


def test_truncated_file(tmp_path):
    path = save_model(_model(), tmp_path / "m.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match="truncated or corrupt"):
        load_model(path)


def test_garbage_file(tmp_path):
    path = tmp_path / "m.npz"
    path.write_bytes(b"this is not a zip file at all")
    with pytest.raises(ModelFileError):
        load_model(path)


def test_other_npz_is_rejected(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.arange(3))
    with pytest.raises(ModelFileError, match="no `header`"):
        load_model(path)


def test_wrong_version_is_rejected(tmp_path):
    path = tmp_path / "v.npz"
    header = b'{"format": "survival-em-model", "version": 99}'
    np.savez(path, header=np.frombuffer(header, dtype=np.uint8))
    with pytest.raises(ModelFileError, match="version"):
        load_model(path)


def test_save_leaves_no_temporary_files(tmp_path):
    save_model(_model(), tmp_path / "m.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]
