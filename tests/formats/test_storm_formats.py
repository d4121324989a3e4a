"""PRISM / JANI / DRN through Storm: survival_dp equals Storm's bounded reachability, state by state."""

from __future__ import annotations

import numpy as np
import pytest

from survival_em.formats import FormatError, load, read_drn, read_jani, read_prism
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
