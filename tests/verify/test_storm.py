"""Storm (via stormpy) as an independent checker of the survival DP and value iteration.

Storm's step-bounded model checking and survival_em's log-space recursions
share no code, so agreement to 1e-12 checks both.  The complement route
``1 − Pmin[F≤T dead]`` has an absolute error floor of a few ulp of 1, so it is
compared on the probability scale everywhere and on the log scale where the
survival is not tiny; the direct route ``Pmax[F[T,T] !dead]`` is compared on the
log scale everywhere that float64 does not underflow.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

stormpy = pytest.importorskip("stormpy")

from survival_em import HorizonError, SurvivalModel, survival_dp, value_iteration  # noqa: E402
from survival_em.formats.drn import DEAD_LABEL, INIT_LABEL, to_drn  # noqa: E402
from survival_em.verify import storm as storm_module  # noqa: E402
from survival_em.verify.storm import storm_expected_log_reward, storm_max_survival, storm_model  # noqa: E402
from survival_em.verify.testing import horizons, models, random_model  # noqa: E402

HORIZONS = (1, 2, 5, 20)
ATOL = 1e-12

# (seed, S, A, survival given per (s, a))
CASES = [(0, 1, 1, False), (1, 3, 2, False), (2, 4, 3, True), (3, 6, 2, True), (4, 8, 4, True)]


def _case_id(case):
    seed, n_s, n_a, per_action = case
    return f"seed{seed}-S{n_s}-A{n_a}-{'p(s,a)' if per_action else 'p(s)'}"


@pytest.fixture(params=CASES, ids=_case_id)
def model(request) -> SurvivalModel:
    seed, n_s, n_a, per_action = request.param
    return random_model(seed, n_s, n_a, survival_per_action=per_action, sparse=seed % 2 == 1)


def _entries(mdp) -> list[tuple[int, int, float]]:
    """(row, column, value) of a stormpy MDP's matrix; ``mdp`` must stay alive meanwhile."""
    matrix = mdp.transition_matrix
    return [(r, e.column, e.value) for r in range(matrix.nr_rows) for e in matrix.get_row(r)]


# -- agreement with the survival DP ---------------------------------------------------------------


@pytest.mark.parametrize("horizon", HORIZONS)
def test_storm_complement_survival_equals_survival_dp_on_probability_scale(model, horizon):
    dp = survival_dp(model, horizon)
    storm = storm_max_survival(model, horizon)
    assert_allclose(storm.state_survival, np.exp(dp.state_log_survival), rtol=0, atol=ATOL)
    assert_allclose(np.exp(storm.log_survival), np.exp(dp.log_survival), rtol=0, atol=ATOL)


@pytest.mark.parametrize("horizon", HORIZONS)
def test_storm_complement_log_survival_equals_survival_dp_when_survival_is_not_tiny(horizon):
    # Survival ≥ 0.9 per step keeps W₀ ≥ 0.9^20 ≈ 0.12, above the complement's floor.
    rng = np.random.default_rng(100 + horizon)
    base = random_model(rng, 5, 3, survival_per_action=True)
    model = SurvivalModel([base.transitions(a) for a in range(3)],
                          rng.uniform(0.9, 1.0, size=(5, 3)), base.initial)
    dp = survival_dp(model, horizon)
    storm = storm_max_survival(model, horizon)
    assert_allclose(storm.log_survival, dp.log_survival, rtol=0, atol=ATOL)
    assert_allclose(np.log(storm.state_survival), dp.state_log_survival, rtol=0, atol=ATOL)


@pytest.mark.parametrize("horizon", HORIZONS)
def test_storm_direct_log_survival_equals_survival_dp(model, horizon):
    dp = survival_dp(model, horizon)
    storm = storm_max_survival(model, horizon, method="direct")
    assert_allclose(storm.log_survival, dp.log_survival, rtol=0, atol=ATOL)
    assert_allclose(np.log(storm.state_survival), dp.state_log_survival, rtol=0, atol=ATOL)


@given(model=models(max_states=4, max_actions=3, extreme_survival=False), horizon=horizons(5))
def test_storm_survival_equals_survival_dp_on_drawn_models(model, horizon):
    model = model.fully_observed()  # Storm checks the MDP: the hidden state is seen
    dp = survival_dp(model, horizon)
    storm = storm_max_survival(model, horizon, method="direct")
    assert_allclose(storm.log_survival, dp.log_survival, rtol=0, atol=ATOL)
    complement = storm_max_survival(model, horizon)
    assert_allclose(complement.state_survival, np.exp(dp.state_log_survival), rtol=0, atol=ATOL)


@given(seed=st.integers(0, 2**32 - 1), horizon=horizons(5))
def test_storm_complement_keeps_exact_zero_and_one_survival(seed, horizon):
    # Survival exactly 1 and tiny (1e-300): W₀ = 1 states stay 1, tiny ones ~0.
    model = random_model(seed, 3, 2, survival_per_action=True, extreme_survival=True)
    dp = survival_dp(model, horizon)
    storm = storm_max_survival(model, horizon)
    assert_allclose(storm.state_survival, np.exp(dp.state_log_survival), rtol=0, atol=ATOL)


# -- agreement with value iteration ---------------------------------------------------------------


@pytest.mark.parametrize("horizon", HORIZONS)
def test_storm_cumulative_reward_equals_value_iteration(model, horizon):
    vi = value_iteration(model, horizon=horizon)
    storm = storm_expected_log_reward(model, horizon)
    assert_allclose(storm.state_values, vi.state_values, rtol=0, atol=ATOL)
    assert_allclose(storm.value, vi.value, rtol=0, atol=ATOL)


# -- the DRN exporter -----------------------------------------------------------------------------


def test_drn_parses_with_states_choices_and_labels(model, tmp_path):
    path = tmp_path / "model.drn"
    to_drn(model, path)
    mdp = stormpy.build_model_from_drn(str(path))
    n_s, n_a = model.n_states, model.n_actions
    assert mdp.nr_states == n_s + 1
    assert mdp.nr_choices == n_s * n_a + 1
    assert mdp.labeling.get_labels() == {INIT_LABEL, DEAD_LABEL}
    assert list(mdp.labeling.get_states(DEAD_LABEL)) == [n_s]
    assert_array_equal(sorted(mdp.initial_states), np.flatnonzero(model.initial > 0))
    assert_array_equal(mdp.nondeterministic_choice_indices,
                       np.r_[np.arange(n_s + 1) * n_a, n_s * n_a + 1])


def test_drn_round_trips_every_probability_exactly(model, tmp_path):
    path = tmp_path / "model.drn"
    to_drn(model, path)
    parsed = stormpy.build_model_from_drn(str(path))
    built = storm_model(model)
    assert _entries(parsed) == _entries(built)


def test_drn_round_trips_survival_one_tiny_and_near_one(tmp_path):
    # p = 1 rows have no dead entry; 1e-300 and 1 − 1e-9 must survive the text.
    model = random_model(7, 5, 3, survival_per_action=True, extreme_survival=True,
                         near_deterministic=True, sparse=True)
    assert np.any(model.survival == 1.0) and np.any(model.survival < 1e-29)
    path = tmp_path / "model.drn"
    to_drn(model, path)
    parsed = stormpy.build_model_from_drn(str(path))
    built = storm_model(model)
    assert _entries(parsed) == _entries(built)
    dead_entries = [r for r, c, _ in _entries(built) if c == model.n_states]
    assert len(dead_entries) == np.count_nonzero(_row_survival(model) < 1) + 1


@pytest.mark.parametrize("chunk", (1, 3, 7))
def test_storm_model_built_in_small_chunks_equals_one_chunk(model, chunk, monkeypatch):
    whole = storm_model(model)
    monkeypatch.setattr(storm_module, "_CHUNK", chunk)
    chunked = storm_model(model)
    assert _entries(chunked) == _entries(whole)
    assert_array_equal(chunked.nondeterministic_choice_indices,
                       whole.nondeterministic_choice_indices)
    plain = storm_model(model, dead_state=False)
    monkeypatch.setattr(storm_module, "_CHUNK", 1 << 20)
    assert _entries(plain) == _entries(storm_model(model, dead_state=False))


def test_drn_rows_hold_scaled_transitions_then_death(model):
    mdp = storm_model(model)
    n_s, n_a = model.n_states, model.n_actions
    dense = np.zeros((n_s * n_a + 1, n_s + 1))
    for r, c, v in _entries(mdp):
        dense[r, c] = v
    p = np.broadcast_to(np.exp(model.reward), (n_s, n_a)).reshape(-1)
    assert_allclose(dense[:-1, :n_s], p[:, None] * model.transition_matrix.toarray(),
                    rtol=1e-15, atol=0)
    assert_array_equal(dense[:-1, n_s], 1.0 - _row_survival(model))
    assert_array_equal(dense[-1], np.eye(n_s + 1)[n_s])


def _row_survival(model):
    p = model.survival if model.survival.ndim == 2 else model.survival[:, None]
    return np.broadcast_to(p, (model.n_states, model.n_actions)).reshape(-1)


@pytest.mark.parametrize("horizon", (1, 5))
def test_drn_route_equals_components_route(model, horizon):
    a = storm_max_survival(model, horizon, via="drn")
    b = storm_max_survival(model, horizon, via="components")
    assert_array_equal(a.state_survival, b.state_survival)
    assert a.log_survival == b.log_survival


def test_to_drn_with_path_writes_the_returned_text(model, tmp_path):
    path = tmp_path / "out.drn"
    text = to_drn(model, path=path)
    assert path.read_text(encoding="utf-8") == text
    assert to_drn(model) == text
    assert text.splitlines()[-3:] == [f"state {model.n_states} {DEAD_LABEL}",
                                      "\taction __NOLABEL__", f"\t\t{model.n_states} : 1.0"]


# -- the paper grid -------------------------------------------------------------------------------


def test_storm_agrees_with_survival_dp_and_value_iteration_on_small_paper_grid(tmp_path):
    grid = pytest.importorskip("survival_em.worlds.grid")
    model = grid.paper_grid(width=2, height=2, battery_max=10, battery_start=6, optimum=6,
                            scale=30).fully_observed()  # its beliefs are point masses (Q6)
    horizon = 20
    dp = survival_dp(model, horizon)
    storm = storm_max_survival(model, horizon)
    assert_allclose(storm.state_survival, np.exp(dp.state_log_survival), rtol=0, atol=ATOL)
    assert_allclose(storm.log_survival, dp.log_survival, rtol=0, atol=ATOL)
    direct = storm_max_survival(model, horizon, method="direct", via="drn")
    assert_allclose(direct.log_survival, dp.log_survival, rtol=0, atol=ATOL)
    vi = value_iteration(model, horizon=horizon)
    reward = storm_expected_log_reward(model, horizon)
    assert_allclose(reward.state_values, vi.state_values, rtol=0, atol=ATOL)
    text = to_drn(model)
    assert "\taction UP" in text and "\taction EAT" in text


# -- errors ---------------------------------------------------------------------------------------


def test_storm_max_survival_rejects_bad_arguments(model):
    with pytest.raises(HorizonError, match="`horizon`"):
        storm_max_survival(model, 0)
    with pytest.raises(ValueError, match="`method`"):
        storm_max_survival(model, 1, method="exact")
    with pytest.raises(ValueError, match="`via`"):
        storm_max_survival(model, 1, via="prism")


def test_missing_stormpy_raises_import_error_naming_pip_install(model, monkeypatch):
    monkeypatch.setitem(sys.modules, "stormpy", None)
    with pytest.raises(ImportError, match="pip install stormpy"):
        storm_model(model)
