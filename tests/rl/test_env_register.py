"""``register_envs``: both ids, their entry points and step limit, registered when missing and
left alone when present (it runs at import, where a test sees no call of it; here it is called
with the ids taken out of Gymnasium's registry) (issue 24, item 6)."""

import gymnasium
import pytest

from survival_em.rl import env as env_module
from survival_em.rl.env import MAX_EPISODE_STEPS, PAPER_GRID_ID, SURVIVAL_ID, register_envs

IDS = {
    PAPER_GRID_ID: "survival_em.rl.env:make_paper_grid_env",
    SURVIVAL_ID: "survival_em.rl.env:make_survival_env",
}


def test_the_ids_and_the_step_limit():
    assert (PAPER_GRID_ID, SURVIVAL_ID) == ("survival_em/PaperGrid-v0", "survival_em/Survival-v0")
    assert MAX_EPISODE_STEPS == 10_000


@pytest.mark.parametrize("missing", [[PAPER_GRID_ID], [SURVIVAL_ID], [PAPER_GRID_ID, SURVIVAL_ID]])
def test_missing_ids_are_registered_with_their_entry_points(monkeypatch, missing):
    kept = {env_id: gymnasium.registry[env_id] for env_id in IDS if env_id not in missing}
    for env_id in missing:
        monkeypatch.delitem(gymnasium.registry, env_id)
    register_envs()
    for env_id, entry in IDS.items():
        spec = gymnasium.registry[env_id]
        assert (spec.id, spec.entry_point, spec.max_episode_steps, spec.kwargs) == (
            env_id,
            entry,
            MAX_EPISODE_STEPS,
            {},
        )
        if env_id in kept:
            assert spec is kept[env_id]  # a registered id is not registered again
    assert callable(getattr(env_module, IDS[PAPER_GRID_ID].split(":")[1]))
    assert callable(getattr(env_module, IDS[SURVIVAL_ID].split(":")[1]))


def test_calling_it_again_changes_nothing(recwarn):
    before = {env_id: gymnasium.registry[env_id] for env_id in IDS}
    register_envs()
    assert {env_id: gymnasium.registry[env_id] for env_id in IDS} == before
    assert all(gymnasium.registry[env_id] is spec for env_id, spec in before.items())
    assert not [w for w in recwarn if "already registered" in str(w.message).lower()]


def test_a_registered_id_makes_its_environment(monkeypatch):
    monkeypatch.delitem(gymnasium.registry, PAPER_GRID_ID)
    register_envs()
    env = gymnasium.make(PAPER_GRID_ID)
    try:
        assert env.spec.max_episode_steps == MAX_EPISODE_STEPS
        assert env.unwrapped.spec.id == PAPER_GRID_ID
    finally:
        env.close()
