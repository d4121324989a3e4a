"""The environments at their edges, found by mutation testing (issue 24, item 6): sure death
(p = 0, reward −inf) in the single and the vector environment, the first and last valid
action, state and copy count, a one-step time limit, and the vector environment's copies
against the single environment's rules. All seeded and small (well under a second)."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from numpy.testing import assert_array_equal

import survival_em as se
from survival_em.rl.env import InvalidActionError, SurvivalEnv
from survival_em.rl.vector_env import SurvivalVectorEnv


def sure_death_model(observed: bool):
    """3 states, 2 actions: action 0 in state 0 is sure death (p = 0), action 1 there is sure
    survival (p = 1); every other (s, a) survives with 1/2. Partially observed: 2 observations."""
    transitions = np.full((2, 3, 3), 1 / 3)
    survival = np.array([[0.0, 1.0], [0.5, 0.5], [0.5, 0.5]])
    observations = None if observed else np.array([[1.0, 0.0], [0.25, 0.75], [0.5, 0.5]])
    return se.SurvivalModel(transitions, survival, np.array([0.5, 0.25, 0.25]), observations)


@pytest.mark.parametrize("observed", [True, False])
def test_sure_death_ends_every_copy_with_reward_minus_inf_then_autoresets(observed):
    model = sure_death_model(observed)
    n = 50
    env = SurvivalVectorEnv(model, n)
    obs0, info = env.reset(seed=0, options={"state": 0})
    assert_array_equal(info["state"], np.zeros(n))
    obs, rew, term, trunc, info = env.step(np.zeros(n, dtype=np.int64))
    assert np.isneginf(rew).all() and term.all() and not trunc.any()
    assert not info["alive"].any()
    assert_array_equal(info["state"], np.zeros(n))      # death keeps s and o
    assert_array_equal(obs, obs0)
    # the next step resets every copy: reward 0, nothing ended, s₀ ~ initial (not all state 0)
    obs, rew, term, trunc, info = env.step(np.zeros(n, dtype=np.int64))
    assert_array_equal(rew, np.zeros(n))
    assert not term.any() and not trunc.any() and info["alive"].all()
    assert set(info["state"].tolist()) == {0, 1, 2}
    if observed:
        assert_array_equal(obs, info["state"])


@pytest.mark.parametrize("observed", [True, False])
def test_sure_survival_and_sure_death_side_by_side(observed):
    # copies in state 0: action 1 never dies (p = 1, reward 0), action 0 always dies
    model = sure_death_model(observed)
    env = SurvivalVectorEnv(model, 40)
    env.reset(seed=1, options={"state": 0})
    acts = np.tile([0, 1], 20)
    obs, rew, term, _, info = env.step(acts)
    assert_array_equal(term, acts == 0)
    assert_array_equal(info["alive"], acts == 1)
    assert_array_equal(rew, np.where(acts == 0, -np.inf, 0.0))
    # the survivors moved by the uniform row: all three states are reached
    assert set(info["state"][acts == 1].tolist()) == {0, 1, 2}
    assert_array_equal(info["state"][acts == 0], 0)


def test_sure_death_of_a_state_in_the_single_and_the_vector_environment():
    # state-only survival: state 2 is sure death whatever the action; state 0, 1 immortal
    model = se.SurvivalModel(np.full((2, 3, 3), 1 / 3), np.array([1.0, 1.0, 0.0]),
                             np.array([0.0, 0.0, 1.0]))
    single = SurvivalEnv(model)
    obs, info = single.reset(seed=3)
    assert info["state"] == 2
    for a in (0, 1):
        single.reset(seed=3)
        obs2, reward, terminated, truncated, info = single.step(a)
        assert reward == -np.inf == info["log_survival_probability"]
        assert terminated and not truncated and info["alive"] is False
        assert obs2 == obs == info["state"] == 2
    vector = SurvivalVectorEnv(model, 4)
    obs, info = vector.reset(seed=3)
    assert_array_equal(info["state"], [2, 2, 2, 2])
    _, rew, term, _, info = vector.step(np.array([0, 1, 0, 1]))
    assert np.isneginf(rew).all() and term.all() and not info["alive"].any()


@pytest.mark.parametrize("observed", [True, False])
def test_the_single_environment_survives_p_1_forever_and_dies_at_p_0_at_once(observed):
    # fully observed, the first step after a seeded reset starts a block of uniforms (the
    # step's slower path); partially observed, o₀ started it (the inlined path)
    model = sure_death_model(observed)
    env = SurvivalEnv(model)
    env.reset(seed=2, options={"state": 0})
    _, reward, terminated, _, info = env.step(1)
    assert reward == 0.0 and not terminated and info["alive"] is True
    env.reset(seed=2, options={"state": 0})
    obs, reward, terminated, _, info = env.step(0)
    assert reward == -np.inf and terminated and info["state"] == 0
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(1)


def test_first_and_last_valid_action_and_state_and_one_copy():
    model = sure_death_model(observed=True)
    env = SurvivalEnv(model)
    for s in (0, 2):                                   # 0 and S − 1 are valid starts
        assert env.reset(seed=0, options={"state": s})[1]["state"] == s
        env.step(1)                                    # A − 1 is a valid action
        env.reset(seed=0, options={"state": s})
        env.step(np.int64(0))
    bad_state = r"`options\['state'\]` is (np.int64\()?3\)?: expected an integer in 0 .. 2$"
    for bad in (3, np.int64(3)):
        with pytest.raises(ValueError, match=bad_state):
            env.reset(seed=0, options={"state": bad})
    env.reset(seed=0, options={"state": 1})
    for bad in (2, -1, np.int8(2), np.array(2), np.array(-1)):
        with pytest.raises(InvalidActionError, match=r"expected an integer in 0 .. 1$"):
            env.step(bad)
    env.step(np.array(1))                              # a 0-d array of A − 1
    env.reset(seed=0, options={"state": 1})
    env.step(np.array(0))                              # and of 0 (the checked path)
    vector = SurvivalVectorEnv(model, 1)               # N = 1 is valid
    obs, info = vector.reset(seed=0, options={"state": 2})
    assert obs.shape == (1,) and info["state"].tolist() == [2]
    vector.step(np.array([1]))
    for bad, i in (([2], 0), ([-1], 0)):
        with pytest.raises(InvalidActionError, match=rf"`actions\[{i}\]` is {bad[0]}: expected an "
                                                     r"integer in 0 .. 1$"):
            vector.step(np.array(bad))
    with pytest.raises(ValueError, match=r"`options\['state'\]\[0\]` is -1: expected an integer in 0 .. 2$"):
        vector.reset(options={"state": np.array([-1])})
    with pytest.raises(ValueError, match=r"`options\['state'\]\[0\]` is 3"):
        vector.reset(options={"state": 3})


@pytest.mark.parametrize("bad", [np.array([True, False]), np.array([0.0, 1.0]), np.array([[0, 1]]),
                                 [0, 1, 0]])
def test_the_vector_environment_refuses_actions_of_another_dtype_or_shape(bad):
    vector = SurvivalVectorEnv(sure_death_model(observed=True), 2)
    vector.reset(seed=0)
    with pytest.raises(InvalidActionError,
                       match=r"`actions` has shape .* expected integers of shape \(2,\)$"):
        vector.step(bad)


@pytest.mark.parametrize("bad", [np.array([True, False]), np.array([0.0, 1.0]), np.array([0, 1, 2]), True])
def test_the_vector_environment_refuses_start_states_of_another_dtype_or_shape(bad):
    vector = SurvivalVectorEnv(sure_death_model(observed=True), 2)
    with pytest.raises(ValueError, match=r"`options\['state'\]` is .*expected an integer or integers of "
                                         r"shape \(2,\)$"):
        vector.reset(seed=0, options={"state": bad})


@pytest.mark.parametrize("value", [1, np.int64(1), 2])
def test_counts_of_one_are_valid_and_a_one_step_limit_truncates_every_step(value):
    model = se.SurvivalModel(np.array([[[1.0]]]), np.array([1.0]), np.array([1.0]))  # immortal
    env = SurvivalVectorEnv(model, value, max_episode_steps=1)
    assert env.num_envs == int(value) and env.max_episode_steps == 1 and env.render_mode is None
    env.reset(seed=0)
    flags = [env.step(np.zeros(int(value), dtype=np.int64))[3].all() for _ in range(4)]
    assert flags == [True, False, True, False]          # step, autoreset, step, autoreset


@pytest.mark.parametrize("kwargs, message", [
    ({"num_envs": True}, "`num_envs` is True"), ({"num_envs": 2.0}, "`num_envs` is 2.0"),
    ({"num_envs": -1}, "`num_envs` is -1"),
    ({"num_envs": 2, "max_episode_steps": True}, "`max_episode_steps` is True"),
    ({"num_envs": 2, "max_episode_steps": 1.5}, "`max_episode_steps` is 1.5"),
    ({"num_envs": 2, "max_episode_steps": -3}, "`max_episode_steps` is -3"),
])
def test_the_vector_environment_refuses_bad_counts(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SurvivalVectorEnv(sure_death_model(observed=True), **kwargs)
    with pytest.raises(TypeError, match="`model` is a ndarray"):
        SurvivalVectorEnv(np.eye(2), 2)


def test_many_autoresets_draw_initial_states_by_the_initial_distribution():
    # more resets than one block of 256 s₀: every restart's state follows `initial` (state 1
    # has mass 0, so a block read out of range or a stale state would show)
    model = se.SurvivalModel(np.full((1, 3, 3), 1 / 3), np.array([0.0, 0.0, 0.0]),
                             np.array([0.75, 0.0, 0.25]))
    n = 100
    env = SurvivalVectorEnv(model, n)
    _, info = env.reset(seed=5)
    starts = [info["state"]]
    for _ in range(20):                      # die, reset, die, reset, ...: 10 resets of 100
        _, rew, term, _, info = env.step(np.zeros(n, dtype=np.int64))
        if not term.any():
            starts.append(info["state"])
    # each reset draws afresh: no two resets of 100 copies start in the same states
    assert len({tuple(s) for s in starts}) == len(starts) == 11
    starts = np.concatenate(starts)
    assert starts.size == 1100
    counts = np.bincount(starts, minlength=3)
    assert counts[1] == 0
    assert abs(counts[0] / starts.size - 0.75) < 5 * np.sqrt(0.75 * 0.25 / starts.size)


def test_the_vector_info_holds_boolean_masks_and_alive_flags_after_reset_and_step():
    model = sure_death_model(observed=False)
    env = SurvivalVectorEnv(model, 6)
    with pytest.raises(gymnasium.error.ResetNeeded, match=r"^step\(\) called before reset\(\)$"):
        env.step(np.zeros(6, dtype=np.int64))
    _, info = env.reset(seed=4)
    assert set(info) == {"state", "_state", "alive", "_alive"}
    for key in ("_state", "alive", "_alive"):
        assert info[key].dtype == np.bool_ and info[key].shape == (6,) and info[key].all()
    assert len(set(info["state"].tolist())) > 1                  # six draws of s₀, not one
    _, _, term, _, info = env.step(np.array([0, 1, 0, 1, 0, 1]))
    assert set(info) == {"state", "_state", "alive", "_alive"}
    for key in ("_state", "alive", "_alive"):
        assert info[key].dtype == np.bool_ and info[key].shape == (6,)
    assert info["_state"].all() and info["_alive"].all()
    assert_array_equal(info["alive"], ~term)


def test_a_single_copy_restarts_where_the_initial_distribution_puts_it():
    # initial mass on state 2 only; every step is fatal: each autoreset of the one copy is in 2
    model = se.SurvivalModel(np.full((1, 3, 3), 1 / 3), np.zeros(3), np.array([0.0, 0.0, 1.0]))
    env = SurvivalVectorEnv(model, 1)
    _, info = env.reset(seed=0)
    for _ in range(6):
        _, rew, term, _, info = env.step(np.zeros(1, dtype=np.int64))
        assert info["state"].tolist() == [2]
        assert (rew.tolist(), term.tolist()) in (([-np.inf], [True]), ([0.0], [False]))


#: The ANSI pictures of three states of a 3 × 2 paper grid, written out by hand from their
#: labels (x, a, b, E, c): '@' the agent, 'A' and 'B' the food, E the battery, c what it ate.
PICTURES = {
    0: ("+---------+\n|@A B  .  |\n|.  .  .  |\n+---------+\nE = 0, ate nothing\n"
        "observation 0 (0, 0, 1, 1, 0); last action -; alive\n"),
    7: ("+---------+\n|@A B  .  |\n|.  .  .  |\n+---------+\nE = 2, ate A\n"
        "observation 24 (0, 0, 1, 2, 4); last action -; alive\n"),
    5939: ("+---------+\n|.  .  .  |\n|.  B  @A |\n+---------+\nE = 10, ate B\n"
           "observation 10799 (5, 5, 4, 3, 19); last action -; alive\n"),
}


def test_the_ansi_picture_of_a_small_grid_is_exactly_its_state():
    env = gymnasium.make("survival_em/PaperGrid-v0", render_mode="ansi", width=3, height=2, battery_max=10,
                         battery_start=5, optimum=5, scale=50).unwrapped
    for s, picture in PICTURES.items():
        assert tuple(int(v) for v in env.model.state_labels[s]) == {
            0: (0, 0, 1, 0, 1), 7: (0, 0, 1, 2, 2), 5939: (5, 5, 4, 10, 3)}[s]
        env.reset(seed=0, options={"state": s})
        assert env.render() == picture


def test_the_ansi_text_of_a_model_without_labels_names_state_observation_action_and_life():
    model = sure_death_model(observed=False)
    env = SurvivalEnv(model, render_mode="ansi")
    assert env.render() == "(no episode: call reset())\n"
    env.reset(seed=0, options={"state": 0})
    obs = env._obs
    assert env.render() == f"state 0\nobservation {obs}; last action -; alive\n"
    env.step(0)                                              # sure death
    assert env.render() == f"state 0\nobservation {obs}; last action 0; dead\n"


def test_a_labelled_model_that_is_no_grid_is_told_by_its_labels():
    model = se.SurvivalModel(np.full((2, 3, 3), 1 / 3), np.ones(3), np.array([1.0, 0.0, 0.0]),
                             state_labels=np.array(["left", "mid", "right"]),
                             action_labels=np.array(["stay", "go"]))
    env = SurvivalEnv(model, render_mode="ansi")
    env.reset(seed=0)
    assert env.render() == "state 0 left\nobservation 0; last action -; alive\n"
    _, _, _, _, info = env.step(1)
    s = info["state"]
    name = ["left", "mid", "right"][s]
    assert env.render() == f"state {s} {name}\nobservation {s}; last action go; alive\n"
    with pytest.warns(UserWarning, match=r"render\(\) called without a render_mode: pass render_mode='ansi'"):
        assert SurvivalEnv(model).render() is None


def test_stepping_with_no_episode_running_says_to_reset():
    env = SurvivalEnv(sure_death_model(observed=True))
    message = r"^step\(\) called with no episode running: call reset\(\) first \(after a termination too\)$"
    with pytest.raises(gymnasium.error.ResetNeeded, match=message):
        env.step(0)
    env.reset(seed=0, options={"state": 0})
    env.step(0)                                              # sure death
    with pytest.raises(gymnasium.error.ResetNeeded, match=message):
        env.step(np.int64(1))


def test_unseeded_resets_draw_fresh_start_states_and_report_them_alive():
    # initial (1/2, 1/4, 1/4): 60 resets in a row do not all start alike, each info is the same dict
    env = SurvivalEnv(sure_death_model(observed=True))
    starts = []
    for k in range(60):
        obs, info = env.reset(seed=0 if k == 0 else None)
        assert info == {"state": info["state"], "alive": True} and obs == info["state"]
        starts.append(info["state"])
    assert set(starts) == {0, 1, 2}
    counts = np.bincount(starts, minlength=3)
    assert counts[0] > 10 and counts[1] > 3 and counts[2] > 3


def test_the_registered_survival_id_hands_over_the_observation_and_render_modes():
    env = gymnasium.make("survival_em/Survival-v0", model=sure_death_model(observed=True),
                         render_mode="ansi").unwrapped
    assert env.render_mode == "ansi" and env.observation_mode == "index" and env.observation_fields is None
    grid = gymnasium.make("survival_em/PaperGrid-v0", observation="tuple", width=3, height=1, battery_max=10,
                          battery_start=5, optimum=5, scale=50).unwrapped
    env = gymnasium.make("survival_em/Survival-v0", model=grid.model, observation="tuple").unwrapped
    assert env.observation_mode == "tuple" and env.render_mode is None
    assert env.observation_fields == grid.observation_fields and len(env.observation_fields) == 5


def test_the_single_environment_refuses_what_it_cannot_observe_in_one_message():
    with pytest.raises(TypeError) as info:
        SurvivalEnv(np.eye(2))
    assert str(info.value) == "`model` is a ndarray: expected a SurvivalModel"
    with pytest.raises(ValueError) as info:
        SurvivalEnv(sure_death_model(observed=True), observation="tuple")
    assert str(info.value) == (
        "`observation` is 'tuple' but the model's `observation_labels` is None: a tuple observation needs "
        "a structured array (as paper_grid builds); use 'index'")
