"""PRISM / JANI / DRN through Storm: survival_dp equals Storm's bounded reachability, state by state."""

from __future__ import annotations

import re

import numpy as np
import pytest

from survival_em.core.resources import MemoryLimitError
from survival_em.formats import FormatError, load, read_drn, read_jani, read_prism
from survival_em.formats import storm as storm_module
from survival_em.formats.drn import to_drn
from survival_em.mdp.planning import survival_dp
from survival_em.worlds.random_models import random_model

stormpy = pytest.importorskip("stormpy")
files = pytest.importorskip("stormpy.examples.files")

PRISM = [(files.prism_mdp_maze, "goal"), (files.prism_mdp_slipgrid, "target"),
         (files.prism_mdp_coin_2_2, "finished")]


def _storm_pmin(storm_model, label, horizon, parse=stormpy.parse_properties):
    prop = parse(f'Pmin=? [F<={horizon} "{label}"]')[0]
    result = stormpy.model_checking(storm_model, prop, only_initial_states=False)
    return np.asarray(result.get_value_vector())


@pytest.mark.parametrize(("path", "label"), PRISM, ids=["maze", "slipgrid", "coin2-2"])
@pytest.mark.parametrize("horizon", [1, 7, 25])
def test_survival_dp_is_one_minus_storm_pmin_on_every_state(path, label, horizon):
    model = read_prism(path, death_label=label)
    storm_model = stormpy.build_model(stormpy.parse_prism_program(path))
    expected = 1.0 - _storm_pmin(storm_model, label, horizon)
    ours = np.exp(survival_dp(model, horizon).state_log_survival)
    assert model.n_states == storm_model.nr_states
    np.testing.assert_allclose(ours, expected, rtol=0, atol=1e-12)
    dead = np.asarray(list(storm_model.labeling.get_states(label)))
    assert np.all(model.survival[dead] == 0)          # sure death is exactly 0


def test_padding_copies_choice_zero_and_is_recorded():
    model = read_prism(files.prism_mdp_maze, death_label="goal")
    choices = np.asarray(model.metadata["choices"])
    assert choices.min() < model.n_actions          # maze_2 has states with fewer choices
    dense = model.dense_transitions()
    for s in np.flatnonzero(choices < model.n_actions):
        for a in range(choices[s], model.n_actions):
            np.testing.assert_array_equal(dense[a, s], dense[0, s])
            assert model.survival[s, a] == model.survival[s, 0]


def test_jani_die_with_a_property_label():
    label = "((s = 7) & (d = 6))"
    model = read_jani(files.jani_dtmc_die, death_label=label)
    jani, props = stormpy.parse_jani_model(files.jani_dtmc_die)
    storm_model = stormpy.build_model(jani, props)
    prop = stormpy.parse_properties("P=? [F<=6 (s=7 & d=6)]", jani)[0]
    expected = 1 - np.asarray(stormpy.model_checking(
        storm_model, prop, only_initial_states=False).get_value_vector())
    np.testing.assert_allclose(np.exp(survival_dp(model, 6).state_log_survival), expected,
                               rtol=0, atol=1e-12)
    assert model.n_actions == 1


@pytest.mark.parametrize("seed", [0, 1])
def test_to_drn_and_read_drn_round_trip(tmp_path, seed):
    model = random_model(seed, 6, 3, survival_per_action=seed == 1)
    path = tmp_path / "m.drn"
    to_drn(model, path)
    back = read_drn(path, death_label="dead", drop_death=True, initial=np.r_[model.initial, 0])
    assert (back.n_states, back.n_actions) == (model.n_states, model.n_actions)
    np.testing.assert_allclose(back.dense_transitions(), model.dense_transitions(), rtol=0,
                               atol=1e-15)
    p = np.broadcast_to(model.survival if model.survival.ndim == 2 else model.survival[:, None],
                        (model.n_states, model.n_actions))
    np.testing.assert_allclose(back.survival, p, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back.initial, model.initial)
    assert load(path, death_label="dead").n_states == model.n_states + 1   # dead state kept


def test_reader_errors():
    with pytest.raises(FormatError, match=r"name the death"):
        read_prism(files.prism_mdp_maze)
    with pytest.raises(FormatError, match=r"`death_label` 'nope'.*'goal'"):
        read_prism(files.prism_mdp_maze, death_label="nope")
    with pytest.raises(FormatError, match=r"`survival_reward` 'x'"):
        read_prism(files.prism_mdp_maze, survival_reward="x")
    with pytest.raises(FormatError, match=r"undefined constants"):
        read_prism(files.prism_mdp_firewire, death_label="deadlock")


# -- reader edges (issue 23, item 5) ------------------------------------------------------------

LEADER = files.testfile_dir + "/dtmc/leader-3-5.pm"


@pytest.mark.parametrize("horizon", [1, 4, 10, 40])
def test_leader_dtmc_loads_and_survival_dp_is_one_minus_storm_p_on_every_state(horizon):
    # Its rows of five 1/5 sum to 1 + 7e-16 in floats: once refused as `survival[0, 0]` > 1.
    model = load(LEADER, death_label="elected")
    storm_model = stormpy.build_model(stormpy.parse_prism_program(LEADER))
    prop = stormpy.parse_properties(f'P=? [F<={horizon} "elected"]')[0]
    elected = np.asarray(stormpy.model_checking(storm_model, prop, only_initial_states=False)
                         .get_value_vector())
    ours = np.exp(survival_dp(model, horizon).state_log_survival)
    np.testing.assert_allclose(ours, 1.0 - elected, rtol=0, atol=1e-12)
    assert model.survival.max() == 1.0


def test_a_row_without_a_dead_successor_survives_exactly():
    # maze_2's start state moves to 13 states with 1/13 each: a float sum of 0.9999999999999998.
    model = read_prism(files.prism_mdp_maze, death_label="goal")
    assert np.all(model.survival[0] == 1.0)


def _excess_prism(tmp_path, second):
    path = tmp_path / "excess.pm"
    path.write_text("dtmc\nmodule m\n  x : [0..2] init 0;\n"
                    f"  [] x=0 -> 0.5:(x'=1) + {second}:(x'=2);\n  [] x>0 -> true;\nendmodule\n"
                    'label "two" = x=2;\n')
    return path


def test_a_planted_excess_of_1e_6_is_refused_naming_the_file_and_the_storm_state(tmp_path):
    path = _excess_prism(tmp_path, "0.500001")
    with pytest.raises(FormatError, match=rf"`{re.escape(str(path))}`: Storm state 0 \[x=0\], "
                                          r"choice 0: the successor probabilities sum to 1\.000001"):
        read_prism(path, death_label="two")


def _one_row_drn(tmp_path, second):
    path = tmp_path / "row.drn"
    path.write_text("@type: MDP\n@parameters\n\n@nr_states\n2\n@nr_choices\n2\n@model\n"
                    f"state 0 init\n\taction a\n\t\t0 : 0.5\n\t\t1 : {second}\n"
                    "state 1 goal\n\taction b\n\t\t1 : 1\n")
    return path


@pytest.mark.parametrize(("second", "total"), [("0.500001", r"1\.000001"),
                                               ("0.499999", r"0\.99999"), ("0.6", r"1\.1,")])
def test_drn_rows_off_one_are_refused_naming_the_state_and_its_labels(tmp_path, second, total):
    path = _one_row_drn(tmp_path, second)      # Storm's DRN parser itself checks nothing
    with pytest.raises(FormatError, match=r"row\.drn`: Storm state 0 \{init\}, choice 0: the "
                                          rf"successor probabilities sum to {total}"):
        read_drn(path, death_label="goal")


def test_drn_rows_within_tolerance_are_accepted_and_p_above_one_is_one(tmp_path):
    model = read_drn(_one_row_drn(tmp_path, repr(0.5 + 4e-13)), death_label="init")
    assert model.survival.shape == (2, 1) and model.survival[0, 0] == 0.0   # init is death here
    model = read_drn(_one_row_drn(tmp_path, repr(0.5 + 4e-13)), death_label="goal")
    np.testing.assert_array_equal(model.survival[:, 0], [0.5, 0.0])
    path = tmp_path / "over.drn"
    path.write_text("@type: MDP\n@parameters\n\n@nr_states\n3\n@nr_choices\n3\n@model\n"
                    "state 0 init\n\taction a\n\t\t0 : 0.6\n\t\t1 : 0.4000000000004\n\t\t2 : 1e-13\n"
                    "state 1\n\taction b\n\t\t1 : 1\nstate 2 goal\n\taction c\n\t\t2 : 1\n")
    model = read_drn(path, death_label="goal")            # alive sum 1 + 4e-13 > 1: p = 1
    assert model.survival[0, 0] == 1.0
    np.testing.assert_allclose(model.dense_transitions()[0, 0], [0.6 / 1.0000000000004,
                               0.4000000000004 / 1.0000000000004, 0.0], rtol=0, atol=1e-16)


def test_storm_errors_are_one_format_error_and_nothing_is_printed(tmp_path, capfd):
    bad = tmp_path / "bad.nm"
    bad.write_text("mdp\nmodule m\n x : [0..2] init 0;\n [] x<2 -> (x'=x+1)\nendmodule\n")
    with pytest.raises(FormatError, match=r"bad\.nm`: not a PRISM program Storm can parse: "
                                          r"WrongFormatException: Parsing error at 5:1"):
        read_prism(bad, death_label="x")
    drn = tmp_path / "bad.drn"
    drn.write_text("@type: MDP\n@nr_states\n2\n@nr_choices\n1\n@model\nstate 0\n\taction a\n"
                   "\t\t5 : 1\n")
    with pytest.raises(FormatError, match=r"bad\.drn`: not a DRN file Storm can read: .*target "
                                          r"state 5 is greater than state size 2"):
        read_drn(drn, death_label="x")
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_the_binary_export_and_the_row_by_row_read_give_the_same_model(monkeypatch):
    paths = [files.prism_mdp_maze, files.prism_mdp_coin_2_2, LEADER]
    fast = [read_prism(p, death_label=lab) for p, lab in zip(paths, ["goal", "finished", "elected"],
                                                               strict=True)]
    monkeypatch.setattr(storm_module, "_umb_csr", lambda *args: None)
    for model, path, lab in zip(fast, paths, ["goal", "finished", "elected"], strict=True):
        slow = read_prism(path, death_label=lab)
        for a, b in zip((model.transition_matrix.indptr, model.transition_matrix.indices,
                         model.transition_matrix.data, model.survival),
                        (slow.transition_matrix.indptr, slow.transition_matrix.indices,
                         slow.transition_matrix.data, slow.survival), strict=True):
            np.testing.assert_array_equal(a, b)


def test_the_reader_builds_sparse_transitions_linear_in_the_nonzeros():
    model = read_prism(files.testfile_dir + "/dtmc/brp.pm", death_label="target",
                       constants="N=64,MAX=5")            # 5192 states: dense (S, S) is 216 MB
    storm_model = stormpy.build_model(stormpy.instantiate_constants(
        stormpy.parse_prism_program(files.testfile_dir + "/dtmc/brp.pm"), "N=64,MAX=5")[0])
    assert model.n_states == storm_model.nr_states == 5192
    assert model.transition_matrix.nnz <= storm_model.transition_matrix.nr_entries
    prop = stormpy.parse_properties('P=? [F<=30 "target"]')[0]
    reached = np.asarray(stormpy.model_checking(storm_model, prop, only_initial_states=False)
                         .get_value_vector())
    np.testing.assert_allclose(np.exp(survival_dp(model, 30).state_log_survival), 1 - reached,
                               rtol=0, atol=1e-12)


def test_a_model_too_large_for_the_memory_budget_is_refused_before_building():
    with pytest.raises(MemoryLimitError, match=r"loading `.*maze_2\.nm` \(S = 15, A = 4"):
        read_prism(files.prism_mdp_maze, death_label="goal", max_bytes=1000)
    assert read_prism(files.prism_mdp_maze, death_label="goal", max_bytes=np.inf).n_states == 15


def test_from_storm_model_refuses_continuous_time_and_a_wrong_initial(tmp_path):
    with pytest.raises(FormatError, match=r"dft\.drn`: Storm built a CTMC"), \
            pytest.warns(UserWarning, match=r"Storm printed: WARN"):   # it has no @nr_choices
        read_drn(files.drn_ctmc_dft, death_label="failed")
    with pytest.raises(FormatError, match=r"`initial` has shape \(3,\): .* has 15 states"):
        read_prism(files.prism_mdp_maze, death_label="goal", initial=[1, 0, 0])
