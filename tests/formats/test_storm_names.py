"""PRISM / JANI / DRN through Storm keep their names (issue 23, item 3): choice labels, state
valuations and labels; to_drn writes the action labels and read_drn reads them back."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from survival_em.core.model import SurvivalModel
from survival_em.formats import load, read_drn, read_jani, read_prism
from survival_em.formats import storm as storm_module
from survival_em.formats.drn import NO_LABEL, to_drn
from survival_em.formats.npz import load_model, save_model

stormpy = pytest.importorskip("stormpy")
files = pytest.importorskip("stormpy.examples.files")

LEADER = files.testfile_dir + "/dtmc/leader-3-5.pm"
DOCS = Path(__file__).resolve().parents[2] / "docs" / "storm.md"


def _storm_full(path):
    return stormpy.build_model(stormpy.parse_prism_program(path),
                               options=storm_module._options(stormpy))


def _storm_choice_labels(storm_model, s):
    start = storm_model.nondeterministic_choice_indices[s] if storm_model.is_nondeterministic_model else s
    k = storm_model.get_nr_available_actions(s) if storm_model.is_nondeterministic_model else 1
    return [",".join(sorted(storm_model.choice_labeling.get_labels_of_choice(start + c)))
            for c in range(k)]


def _drn(tmp_path, body: str, name="m.drn"):
    """A DRN file with the header filled in from the ``state`` and ``action`` lines of body."""
    n_states = len(re.findall(r"^state ", body, flags=re.M))
    n_choices = len(re.findall(r"^\s*action ", body, flags=re.M))
    path = tmp_path / name
    path.write_text(f"@type: MDP\n@parameters\n\n@nr_states\n{n_states}\n@nr_choices\n"
                    f"{n_choices}\n@model\n{body}", encoding="utf-8")
    return path


# -- PRISM and JANI: Storm's names on stormpy's shipped examples ------------------------------------


def test_maze_keeps_storm_choice_labels_per_state_and_the_agreeing_ones_as_action_labels():
    model = read_prism(files.prism_mdp_maze, death_label="goal")
    storm_model = _storm_full(files.prism_mdp_maze)
    per_state = model.metadata["choice_labels"]
    assert len(per_state) == model.n_states
    for s in range(model.n_states):
        assert per_state[s] == _storm_choice_labels(storm_model, s)
    # choice 0 is unlabelled at the start state and "done" at the goal: no common label
    assert list(model.action_labels) == ["choice 0", "west", "north", "south"]
    for j in (1, 2, 3):
        assert {labels[j] for labels in per_state if len(labels) > j} == {model.action_labels[j]}


def test_maze_state_labels_hold_the_valuation_and_storm_labels():
    model = read_prism(files.prism_mdp_maze, death_label="goal")
    storm_model = _storm_full(files.prism_mdp_maze)
    labels = model.state_labels
    assert labels.dtype.names == ("s", "deadlock", "goal", "init")
    valuations = storm_model.state_valuations
    (var,) = valuations.get_all_variables()
    np.testing.assert_array_equal(labels["s"], [valuations.get_value(s, var) for s in range(15)])
    for name in ("goal", "init", "deadlock"):
        np.testing.assert_array_equal(np.flatnonzero(labels[name]),
                                      sorted(storm_model.labeling.get_states(name)))
    assert model.metadata["state_fields"] == {
        "variables": ["s"], "labels": {"deadlock": "deadlock", "goal": "goal", "init": "init"}}


def test_leader_dtmc_names_every_variable_and_its_merged_commands():
    model = read_prism(LEADER, death_label="elected")
    storm_model = _storm_full(LEADER)
    labels = model.state_labels
    variables = ["u1", "u2", "u3", "c", "s1", "v1", "p1", "s2", "v2", "p2", "s3", "v3", "p3"]
    assert list(labels.dtype.names) == [*variables, "deadlock", "elected", "init"]
    assert labels["u1"].dtype == bool and labels["c"].dtype == np.int64
    valuations = storm_model.state_valuations
    by_name = {v.name: v for v in valuations.get_all_variables()}
    for name in variables:
        np.testing.assert_array_equal(
            labels[name], [valuations.get_value(s, by_name[name]) for s in range(model.n_states)])
    assert list(model.action_labels) == ["choice 0"]           # pick, read, done, ... differ
    assert model.metadata["choice_labels"] == [_storm_choice_labels(storm_model, s)
                                               for s in range(model.n_states)]
    start = int(np.flatnonzero(labels["init"])[0])
    assert model.metadata["choice_labels"][start] == ["pick"]


def test_jani_die_keeps_its_variables_location_and_property_labels():
    label = "((s = 7) & (d = 6))"
    model = read_jani(files.jani_dtmc_die, death_label=label)
    labels = model.state_labels
    assert labels.dtype.names[:3] == ("s", "d", "_loc_die")
    np.testing.assert_array_equal(labels[label], (labels["s"] == 7) & (labels["d"] == 6))
    np.testing.assert_array_equal(model.survival[:, 0] == 0, labels[label])
    assert list(model.action_labels) == ["choice 0"]           # die.jani's edges are unnamed
    assert "choice_labels" not in model.metadata                # all "" agree: nothing to add


def test_a_label_named_like_a_variable_gets_its_own_field(tmp_path):
    path = tmp_path / "clash.nm"
    path.write_text("mdp\nmodule m\n  x : [0..1] init 0;\n  [go] x=0 -> (x'=1);\n"
                    "  [stay] true -> true;\nendmodule\nlabel \"x\" = x=1;\n")
    model = read_prism(path, death_label="x")
    assert model.state_labels.dtype.names == ("x", "deadlock", "init", "label:x")
    np.testing.assert_array_equal(model.state_labels["label:x"], model.state_labels["x"] == 1)
    assert model.metadata["state_fields"]["labels"]["x"] == "label:x"


def test_names_survive_save_and_load(tmp_path):
    model = read_jani(files.jani_dtmc_die, death_label="((s = 7) & (d = 6))")
    save_model(model, tmp_path / "die.npz")
    back = load_model(tmp_path / "die.npz")
    assert back.state_labels.dtype == model.state_labels.dtype
    np.testing.assert_array_equal(back.state_labels, model.state_labels)
    assert list(back.action_labels) == list(model.action_labels)


# -- the action-label rule and the metadata bound, on small DRN files ------------------------------


def test_agreeing_labels_name_actions_and_padding_is_recorded(tmp_path):
    path = _drn(tmp_path, "state 0 init\n\taction go\n\t\t1 : 1\n\taction stay\n\t\t0 : 1\n"
                          "state 1\n\taction go\n\t\t2 : 1\nstate 2 goal\n\taction go\n\t\t2 : 1\n")
    model = read_drn(path, death_label="goal")
    assert list(model.action_labels) == ["go", "stay"]
    assert "choice_labels" not in model.metadata
    assert model.metadata["choices"] == [2, 1, 1]
    assert "copy of its choice 0" in model.metadata["padding"]
    np.testing.assert_array_equal(model.dense_transitions()[1, 1], model.dense_transitions()[0, 1])


def test_disagreeing_labels_become_choice_j_and_per_state_lists(tmp_path):
    path = _drn(tmp_path, "state 0 init\n\taction left\n\t\t1 : 1\n\taction right\n\t\t0 : 1\n"
                          "state 1\n\taction right\n\t\t0 : 0.5\n\t\t2 : 0.5\n"
                          "\taction __NOLABEL__\n\t\t1 : 1\nstate 2 goal\n\taction loop\n\t\t2 : 1\n")
    model = read_drn(path, death_label="goal")
    assert list(model.action_labels) == ["choice 0", "choice 1"]
    assert model.metadata["choice_labels"] == [["left", "right"], ["right", ""], ["loop"]]
    np.testing.assert_array_equal(model.survival[1], [0.5, 1.0])


def test_per_state_choice_labels_are_not_kept_above_the_bound(tmp_path, monkeypatch):
    monkeypatch.setattr(storm_module, "MAX_METADATA_STATES", 10)
    model = read_prism(files.prism_mdp_maze, death_label="goal")
    assert "choice_labels" not in model.metadata
    assert "15 states > MAX_METADATA_STATES 10" in model.metadata["choice_labels_omitted"]
    assert list(model.action_labels) == ["choice 0", "west", "north", "south"]


def test_a_drn_file_without_nr_choices_still_loads_without_choice_labels(tmp_path):
    path = tmp_path / "old.drn"
    path.write_text("@type: MDP\n@parameters\n\n@nr_states\n2\n@model\nstate 0 init\n"
                    "\taction a\n\t\t1 : 1\nstate 1 goal\n\taction b\n\t\t1 : 1\n")
    with pytest.warns(UserWarning, match=r"old\.drn`: Storm printed: WARN"):
        model = read_drn(path, death_label="goal")
    assert "@nr_choices" in model.metadata["choice_labels_unread"]
    assert list(model.action_labels) == ["choice 0"]


# -- to_drn writes the action labels, read_drn reads them back --------------------------------------


def _labelled(labels):
    transitions = np.array([[[0.5, 0.5], [0.0, 1.0]], [[1.0, 0.0], [0.25, 0.75]]])
    return SurvivalModel(transitions, np.array([[0.9, 0.5], [1.0, 0.8]]), np.array([1.0, 0.0]),
                         action_labels=labels)


@pytest.mark.parametrize("labels", [["stay", "go"], np.array([b"L", b"R"]), ["east[1]", "x:y"]])
def test_drn_round_trip_keeps_action_labels(tmp_path, labels):
    model = _labelled(labels)
    text = to_drn(model, tmp_path / "m.drn")
    names = [x.decode() if isinstance(x, bytes) else str(x) for x in labels]
    assert [ln.strip() for ln in text.splitlines() if ln.strip().startswith("action")][:2] == [
        f"action {n}" for n in names]
    back = read_drn(tmp_path / "m.drn", death_label="dead", drop_death=True,
                    initial=np.r_[model.initial, 0])
    assert list(back.action_labels) == names
    np.testing.assert_allclose(back.dense_transitions(), model.dense_transitions(), rtol=0,
                               atol=1e-15)
    np.testing.assert_allclose(back.survival, model.survival, rtol=0, atol=1e-15)


def test_a_label_drn_cannot_hold_is_written_unlabelled_with_a_comment(tmp_path):
    model = _labelled(["go left", "right"])
    text = to_drn(model, tmp_path / "m.drn")
    assert f"// action 0 is labelled 'go left', no DRN name: written {NO_LABEL}" in text
    back = read_drn(tmp_path / "m.drn", death_label="dead", drop_death=True,
                    initial=np.r_[model.initial, 0])
    assert list(back.action_labels) == ["choice 0", "right"]


def test_a_model_without_action_labels_writes_indices():
    model = _labelled(None)
    assert "\taction 0\n" in to_drn(model) and "\taction 1\n" in to_drn(model)


def test_prism_maze_through_drn_keeps_its_action_labels(tmp_path):
    maze = read_prism(files.prism_mdp_maze, death_label="goal")
    to_drn(maze, tmp_path / "maze.drn")
    back = load(tmp_path / "maze.drn", death_label="dead", drop_death=True,
                initial=np.r_[maze.initial, 0])
    assert list(back.action_labels) == list(maze.action_labels)
    live = maze.survival > 0                        # a p = 0 row carries no information
    np.testing.assert_allclose(back.dense_transitions().transpose(1, 0, 2)[live],
                               maze.dense_transitions().transpose(1, 0, 2)[live], rtol=0, atol=1e-15)
    np.testing.assert_allclose(back.survival, maze.survival, rtol=0, atol=1e-15)


# -- docs/storm.md ------------------------------------------------------------------------------


BLOCKS = re.findall(r"^```python\n(.*?)^```", DOCS.read_text(encoding="utf-8"), flags=re.S | re.M)


def test_docs_storm_has_python_blocks():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("code", BLOCKS, ids=[f"block{k}" for k in range(len(BLOCKS))])
def test_docs_storm_block_runs_on_its_own_from_any_directory(code, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(DOCS), "exec"), {"__name__": "__docs__"})  # noqa: S102
