"""Storm's reward structures as survival (``survival_reward``), and the binary (UMB) export of
the transition matrix, which must give Storm's own rows or step aside (None): checked on their
own, since the row-by-row read hides a broken export (survival_em.formats.storm; issue 24,
item 6)."""

import functools
import re
from types import SimpleNamespace

import numpy as np
import pytest

from survival_em.formats import FormatError, read_prism
from survival_em.formats import storm as storm_module

stormpy = pytest.importorskip("stormpy")
files = pytest.importorskip("stormpy.examples.files")

REWARDS = """mdp
module m
  s : [0..2] init 0;
  [go] s=0 -> 0.5 : (s'=1) + 0.5 : (s'=2);
  [stay] s=0 -> 1 : (s'=0);
  [] s>0 -> 1 : (s'=s);
endmodule
label "dead" = s=2;
rewards "p"
  [go] s=0 : 0.75;
  [stay] s=0 : 0.5;
  [] s>0 : 1;
endrewards
rewards "sp"
  s=0 : 0.25;
  s>0 : 1;
endrewards
rewards "bad"
  [stay] s=0 : 1.5;
endrewards
rewards "neg"
  s=1 : -0.25;
endrewards
"""


@pytest.fixture(scope="module")
def prism(tmp_path_factory):
    path = tmp_path_factory.mktemp("storm") / "r.nm"
    path.write_text(REWARDS)
    return path


def test_state_action_rewards_are_the_survival_of_each_choice(prism):
    model = read_prism(prism, survival_reward="p")
    assert model.survival.tolist() == [[0.75, 0.5], [1.0, 1.0], [1.0, 1.0]]
    assert model.dense_transitions()[0, 0].tolist() == [0.0, 0.5, 0.5]
    assert model.metadata["survival_reward"] == "p" and model.metadata["death_label"] is None


def test_rewards_multiply_into_the_death_label(prism):
    model = read_prism(prism, survival_reward="p", death_label="dead")
    assert model.survival.tolist() == [[0.375, 0.5], [1.0, 1.0], [0.0, 0.0]]
    assert model.dense_transitions()[0, 0].tolist() == [0.0, 1.0, 0.0]


def test_state_rewards_hold_for_every_choice_of_the_state(prism):
    model = read_prism(prism, survival_reward="sp")
    assert model.survival.tolist() == [[0.25, 0.25], [1.0, 1.0], [1.0, 1.0]]


@pytest.mark.parametrize(
    ("name", "where", "value"),
    [("bad", "Storm state 0 [s=0], choice 1", "1.5"), ("neg", "Storm state 1 [s=1], choice 0", "-0.25")],
)
def test_a_reward_outside_0_1_names_the_state_and_choice(prism, name, where, value):
    pattern = (
        rf"`survival_reward` '{name}' of `{re.escape(str(prism))}`: {re.escape(where)} holds "
        rf"(np\.float64\()?{re.escape(value)}\)?, not a survival probability in \[0, 1\]"
    )
    with pytest.raises(FormatError, match=f"^{pattern}$"):
        read_prism(prism, survival_reward=name)


def test_an_unknown_reward_structure_lists_the_files(prism):
    with pytest.raises(FormatError) as err:
        read_prism(prism, survival_reward="nope")
    assert str(err.value) == (
        f"`survival_reward` 'nope': `{prism}` has the reward structures ['bad', 'neg', 'p', 'sp']"
    )


@functools.cache
def _storm(path):
    return stormpy.build_model(stormpy.parse_prism_program(path))


@pytest.mark.parametrize(
    "path",
    [files.prism_mdp_maze, files.prism_mdp_coin_2_2, files.prism_dtmc_die],
    ids=["maze", "coin", "die"],
)
def test_the_umb_export_gives_storms_rows_exactly(path):
    storm_model = _storm(path)
    fast = storm_module._umb_csr(stormpy, storm_model)
    assert fast is not None
    slow = storm_module._storm_csr(storm_model.transition_matrix)
    for a, b in zip(fast, slow, strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert fast[0].size == storm_model.transition_matrix.nr_rows + 1


def test_without_the_export_api_the_umb_read_steps_aside():
    storm_model = _storm(files.prism_dtmc_die)
    assert storm_module._umb_csr(SimpleNamespace(), storm_model) is None
    assert storm_module._umb_csr(SimpleNamespace(developer=SimpleNamespace()), storm_model) is None


@pytest.mark.parametrize(
    "index",
    [
        {"transition-system": {"branch-probability-type": {"size": 32, "type": "double"}}},
        {"transition-system": {"branch-probability-type": {"size": 64, "type": "rational"}}},
        {"transition-system": {}},
        {},
    ],
)
def test_an_export_that_is_not_64_bit_doubles_is_not_used(monkeypatch, index):
    storm_model = _storm(files.prism_dtmc_die)
    monkeypatch.setattr(storm_module, "json", SimpleNamespace(loads=lambda raw: index))
    assert storm_module._umb_csr(stormpy, storm_model) is None
