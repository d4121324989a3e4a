"""``load_model`` on model files edited member by member: each refusal word for word (the file,
the member, its shape or dtype, the header's sizes), the size limits at their boundaries, and
what a good file gives back (shapes the CSR arrays do not imply; the arrays adopted, not
copied) (survival_em.formats.npz; issue 24, item 6)."""

import json

import numpy as np
import pytest

from survival_em import ModelError, ModelFileError, SurvivalModel
from survival_em.formats import _archive
from survival_em.formats.npz import load_model, save_model
from survival_em.worlds.random_models import random_model


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("models")
    return {
        "pomdp": save_model(random_model(0, 4, 2, 3), folder / "pomdp.npz"),  # S 4, A 2, O 3
        "mdp": save_model(random_model(1, 4, 2), folder / "mdp.npz"),
    }


def _variant(files, tmp_path, kind, header=None, drop=(), **changes):
    """A copy of the ``kind`` file with header fields replaced, members dropped or changed."""
    with np.load(files[kind]) as z:
        arrays = dict(z)
    if header:
        fields = json.loads(arrays["header"].tobytes())
        fields.update(header)
        arrays["header"] = np.frombuffer(json.dumps(fields).encode(), np.uint8)
    for name in drop:
        del arrays[name]
    for name, change in changes.items():
        arrays[name] = change(arrays[name]) if callable(change) else change
    path = tmp_path / "edited.npz"
    np.savez(path, **arrays)
    return path


def _refusal(path, error=ModelFileError):
    with pytest.raises(error) as err:
        load_model(path)
    prefix = f"`path` {str(path)!r}"
    message = str(err.value)
    assert message.startswith(prefix)
    return message.removeprefix(prefix)


POMDP_SIZES = "(S = 4, A = 2, O = 3)"


@pytest.mark.parametrize(
    ("kind", "edit", "message"),
    [
        (
            "pomdp",
            {"obs_indices": lambda x: np.r_[x, x, x, x]},
            f": `obs_indices` has shape (48,), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "pomdp",
            {"obs_data": lambda x: np.r_[x, x[:1]]},
            f": `obs_data` has shape (13,), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "pomdp",
            {"tm_data": lambda x: x.reshape(-1, 2)},
            f": `tm_data` has shape (16, 2), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "pomdp",
            {"tm_indices": lambda x: np.zeros(33, x.dtype)},
            f": `tm_indices` has shape (33,), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "pomdp",
            {"state_labels": np.arange(3)},
            f": `state_labels` has shape (3,), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "pomdp",
            {"action_labels": np.array(["a", "b", "c"])},
            f": `action_labels` has shape (3,), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "pomdp",
            {"observation_labels": np.array(5)},
            f": `observation_labels` has shape (), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "pomdp",
            {"initial": lambda x: x.astype(np.float32)},
            ": `initial` has dtype float32: expected float64",
        ),
        (
            "pomdp",
            {"survival": lambda x: x.astype(np.float32)},
            ": `survival` has dtype float32: expected float64",
        ),
        (
            "pomdp",
            {"obs_indptr": lambda x: x.astype(np.float64)},
            ": `obs_indptr` has dtype float64: expected int32/int64",
        ),
        (
            "pomdp",
            {"obs_indices": lambda x: x.astype(np.int16)},
            ": `obs_indices` has dtype int16: expected int32/int64",
        ),
        (
            "pomdp",
            {"tm_indices": lambda x: x.astype(np.uint8)},
            ": `tm_indices` has dtype uint8: expected int32/int64",
        ),
        (
            "pomdp",
            {"tm_shape": np.array([8, 4, 1])},
            f": `tm_shape` has shape (3,), which disagrees with the header {POMDP_SIZES}",
        ),
        (
            "mdp",
            {"tm_shape": np.array([8, 4, 1])},
            ": `tm_shape` has shape (3,), which disagrees with the header (S = 4, A = 2, O = 4)",
        ),
        ("pomdp", {"tm_shape": np.array([8.0, 4.0])}, ": `tm_shape` has dtype float64: expected int32/int64"),
        (
            "pomdp",
            {"obs_shape": np.array([4.0, 3.0])},
            ": `obs_shape` has dtype float64: expected int32/int64",
        ),
        (
            "pomdp",
            {"tm_shape": np.array([9, 9])},
            f": `tm_shape` is [9, 9] but the header says [8, 4] {POMDP_SIZES}",
        ),
        (
            "mdp",
            {"tm_shape": np.array([9, 9])},
            ": `tm_shape` is [9, 9] but the header says [8, 4] (S = 4, A = 2, O = 4)",
        ),
        (
            "pomdp",
            {"obs_indices": lambda x: np.where(np.arange(x.size) == 1, 7, x)},
            ": `obs` has index 7 at stored entry 1: expected 0 .. 2",
        ),
        (
            "pomdp",
            {"tm_indices": lambda x: np.where(np.arange(x.size) == 1, 7, x)},
            ": `tm` has index 7 at stored entry 1: expected 0 .. 3",
        ),
        ("pomdp", {"obs_indptr": lambda x: x[::-1].copy()}, ": `obs` has `indptr[0]` = 12: expected 0"),
    ],
)
def test_a_member_that_disagrees_with_the_header(files, tmp_path, kind, edit, message):
    assert _refusal(_variant(files, tmp_path, kind, **edit)) == message


@pytest.mark.parametrize(
    ("header", "message"),
    [
        ({"n_states": 0}, ": header `n_states` is 0: expected an integer from 1 to 2**40"),
        (
            {"n_actions": 2**40 + 1},
            ": header `n_actions` is 1099511627777: expected an integer from 1 to 2**40",
        ),
        ({"n_observations": "3"}, ": header `n_observations` is '3': expected an integer from 1 to 2**40"),
        (
            {"n_states": 2**40},
            ": `tm_indptr` has shape (9,), which disagrees with the header (S = 1099511627776, A = 2, O = 3)",
        ),
        (
            {"n_states": 81},
            ": `tm_indptr` has shape (9,), which disagrees with the header (S = 81, A = 2, O = 3)",
        ),
        ({"fully_observed": 1}, ": header `fully_observed` is 1: expected true or false"),
        ({"metadata": [1]}, ": header `metadata` is a list: expected a JSON object"),
        (
            {"fully_observed": True},
            ": header says `fully_observed` but has n_observations 3 (S = 4) and members "
            "['obs_data', 'obs_indices', 'obs_indptr']",
        ),
    ],
)
def test_a_header_field_out_of_range(files, tmp_path, header, message):
    assert _refusal(_variant(files, tmp_path, "pomdp", header=header)) == message


@pytest.mark.parametrize("member", ["obs_data", "obs_indices", "obs_indptr"])
def test_any_one_obs_member_on_a_fully_observed_header_is_refused(files, tmp_path, member):
    with np.load(files["pomdp"]) as z:
        extra = z[member]
    path = _variant(files, tmp_path, "mdp", **{member: extra})
    assert _refusal(path) == (
        f": header says `fully_observed` but has n_observations 4 (S = 4) and members ['{member}']"
    )


def test_missing_members_are_listed_together(files, tmp_path):
    path = _variant(files, tmp_path, "pomdp", drop=("initial", "obs_indptr"))
    assert _refusal(path) == " lacks the arrays ['initial', 'obs_indptr']"


def test_the_obs_shape_of_a_fully_observed_file_is_not_read(files, tmp_path):
    model = load_model(_variant(files, tmp_path, "mdp", obs_shape=np.array([1, 2, 3])))
    assert (model.n_states, model.n_observations, model.observations) == (4, 4, None)


def test_a_model_error_of_the_arrays_names_the_file(files, tmp_path):
    path = _variant(files, tmp_path, "pomdp", initial=lambda x: x * 2)
    assert _refusal(path, ModelError) == (
        ": `initial` sums to 2.0, not 1 (|error| 1 > atol 1e-12; nothing is renormalised)"
    )


def test_sizes_the_csr_arrays_do_not_imply_come_from_the_header(tmp_path):
    # no transition enters state 2 and no state emits observation 3: the matrices keep their shapes
    transitions = np.zeros((2, 3, 3))
    transitions[:, :, 0] = 1.0
    observations = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0]])
    model = SurvivalModel(transitions, [0.5, 1.0, 0.25], [1.0, 0, 0], observations)
    back = load_model(save_model(model, tmp_path / "m.npz"))
    assert back.transition_matrix.shape == (6, 3) and back.observations.shape == (3, 4)
    assert np.array_equal(back.dense_transitions(), model.dense_transitions())
    assert np.array_equal(back.observations.toarray(), observations)


def test_the_arrays_read_are_adopted_not_copied(files, monkeypatch):
    read = {}
    real = _archive.NpzReader.read

    def recording(self, info):
        read[info.name] = real(self, info)
        return read[info.name]

    monkeypatch.setattr(_archive.NpzReader, "read", recording)
    model = load_model(files["pomdp"])
    assert np.shares_memory(model.transition_matrix.data, read["tm_data"])
    assert np.shares_memory(model.transition_matrix.indices, read["tm_indices"])


def test_save_writes_the_members_of_the_layout_and_a_sorted_header(tmp_path):
    path = save_model(random_model(0, 4, 2, 3), tmp_path / "m.npz")
    with np.load(path) as z:
        names = sorted(z.files)
        raw = z["header"].tobytes().decode("utf-8")
    assert names == [
        "header",
        "initial",
        "obs_data",
        "obs_indices",
        "obs_indptr",
        "obs_shape",
        "survival",
        "tm_data",
        "tm_indices",
        "tm_indptr",
        "tm_shape",
    ]
    fields = json.loads(raw)
    assert list(fields) == sorted(fields) and raw == json.dumps(fields, sort_keys=True)


def test_save_does_not_create_a_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        save_model(random_model(0, 3, 2), tmp_path / "absent" / "m.npz")
    assert list(tmp_path.iterdir()) == []
