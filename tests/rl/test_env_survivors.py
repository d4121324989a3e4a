"""SurvivalEnv behaviour the mutation run of survival_em/rl/env.py found untested (issue 24,
item 6): the s₀ stream is sample_initial's batch, redrawn only on a seeded reset or a new
``np_random``; the first step after a seeded reset (the uniforms' slow path) uses the survival
of the action taken; actions given as 0-d arrays or ``__index__`` objects; the refusals' whole
messages. All small and seeded."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils import seeding

import survival_em as se
from survival_em.rl import env as env_module
from survival_em.rl.env import InvalidActionError, SurvivalEnv
from survival_em.rl.simulate import sample_initial


def _model(survival=((0.5, 0.5), (0.5, 0.5), (0.5, 0.5))):
    transitions = np.full((2, 3, 3), 1 / 3)
    return se.SurvivalModel(transitions, np.array(survival), np.array([0.5, 0.25, 0.25]))


def test_unseeded_resets_take_the_next_draws_of_one_sample_initial_batch():
    model = _model()
    env = SurvivalEnv(model)
    starts = [env.reset(seed=3)[1]["state"]] + [env.reset()[1]["state"] for _ in range(29)]
    rng, _ = seeding.np_random(3)
    expected = sample_initial(model, env_module._INITIAL_BATCH, rng)[:30]
    assert starts == expected.tolist()


def test_a_new_np_random_starts_a_new_batch_without_a_seed():
    model = _model()
    env = SurvivalEnv(model)
    env.reset(seed=3)
    env.np_random, _ = seeding.np_random(11)
    starts = [env.reset()[1]["state"] for _ in range(20)]
    rng, _ = seeding.np_random(11)
    assert starts == sample_initial(model, env_module._INITIAL_BATCH, rng)[:20].tolist()


@pytest.mark.parametrize("seed", range(3))
def test_the_first_step_after_a_seeded_reset_uses_the_survival_of_its_action(seed):
    # In state 1, action 0 survives surely and action 1 dies surely (row 1·A + a of survival).
    env = SurvivalEnv(_model(((0.0, 1.0), (1.0, 0.0), (1.0, 1.0))))
    env.reset(seed=seed, options={"state": 1})
    assert env.step(1)[2] is True
    env.reset(seed=seed, options={"state": 1})
    assert env.step(0)[2] is False
    env.reset(seed=seed, options={"state": 0})
    assert env.step(0)[2] is True


class _Index:
    def __init__(self, value):
        self.value = value

    def __index__(self):
        return self.value


@pytest.mark.parametrize("make", [np.array, _Index], ids=["0-d array", "__index__"])
def test_actions_that_are_integers_by_index_are_taken_from_zero(make):
    env = SurvivalEnv(_model())
    env.reset(seed=0, options={"state": 0})
    for a in (0, 1):
        _, reward, *_ = env.step(make(a))
        assert reward == np.log(0.5)
        env.reset(seed=0, options={"state": 0})
    with pytest.raises(InvalidActionError, match=r"expected an integer in 0 \.\. 1"):
        env.step(make(2))
    with pytest.raises(InvalidActionError):
        env.step(make(-1))


def test_the_refusals_say_what_was_given_and_what_is_expected():
    with pytest.raises(TypeError) as err:
        SurvivalEnv(3)
    assert str(err.value) == "`model` is a int: expected a SurvivalModel"
    with pytest.raises(ValueError) as err:
        SurvivalEnv(_model(), observation="tuple")
    assert str(err.value) == ("`observation` is 'tuple' but the model's `observation_labels` is "
                              "None: a tuple observation needs a structured array (as paper_grid "
                              "builds); use 'index'")


def test_render_without_a_mode_warns_how_to_ask_for_one(monkeypatch):
    told = []
    monkeypatch.setattr(gymnasium.logger, "warn", told.append)
    env = SurvivalEnv(_model())
    env.reset(seed=0)
    assert env.render() is None
    assert told == ["render() called without a render_mode: pass render_mode='ansi' at construction"]


def test_tuple_observations_refuse_plain_labels_and_non_integer_fields():
    transitions = np.full((2, 3, 3), 1 / 3)
    survival = np.full((3, 2), 0.5)

    def labelled(labels):
        return se.SurvivalModel(transitions, survival, np.full(3, 1 / 3), observation_labels=labels)

    with pytest.raises(ValueError) as err:
        SurvivalEnv(labelled(["a", "b", "c"]), observation="tuple")
    assert str(err.value) == ("`observation` is 'tuple' but the model's `observation_labels` is "
                              "of dtype <U1: a tuple observation needs a structured array (as "
                              "paper_grid builds); use 'index'")
    fields = np.zeros(3, dtype=[("row", np.int64), ("height", np.float64)])
    with pytest.raises(ValueError) as err:
        SurvivalEnv(labelled(fields), observation="tuple")
    assert str(err.value) == ("`observation` is 'tuple' but the field 'height' of the model's "
                              "`observation_labels` has dtype float64: expected integers")


@pytest.mark.parametrize("n", [10, 64, 100])
def test_vector_autoresets_take_consecutive_slices_of_blocks_of_max_4n_256(monkeypatch, n):
    # Every copy dies on every step, so every other step restarts all n copies.
    from survival_em.rl import vector_env as vector_module

    blocks = []

    def recording(model, size, rng):
        out = sample_initial(model, size, rng)
        blocks.append(out.copy())
        return out

    monkeypatch.setattr(vector_module, "sample_initial", recording)
    model = se.SurvivalModel(np.full((1, 3, 3), 1 / 3), np.zeros((3, 1)), np.full(3, 1 / 3))
    env = vector_module.SurvivalVectorEnv(model, n)
    env.reset(seed=0)
    actions = np.zeros(n, dtype=np.int64)
    starts = []
    for _ in range(9):
        assert env.step(actions)[2].all()                  # all die
        starts.append(env.step(actions)[4]["state"].copy())   # all restart
    size = max(4 * n, 256)
    assert blocks[0].size == n and {b.size for b in blocks[1:]} == {size}
    expected, block, pos = [], -1, size                    # no block before the first restart
    for _ in starts:
        if pos + n > size:
            block, pos = block + 1, 0
        expected.append(blocks[1 + block][pos:pos + n])
        pos += n
    assert len(blocks) == 2 + block
    for got, want in zip(starts, expected, strict=True):
        np.testing.assert_array_equal(got, want)
