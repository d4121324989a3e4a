"""Model validation: every defect raises ModelError naming argument, index and value."""

import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_array_equal

from survival_em import ModelError, SurvivalModel


def _chain(n_states=3, n_actions=2, seed=0):
    rng = np.random.default_rng(seed)
    transitions = rng.dirichlet(np.ones(n_states), size=(n_actions, n_states))
    transitions /= transitions.sum(axis=-1, keepdims=True)
    survival = rng.uniform(0.2, 1.0, size=n_states)
    initial = np.full(n_states, 1.0 / n_states)
    return transitions, survival, initial


def test_dense_and_sparse_transitions_give_the_same_stacked_matrix():
    transitions, survival, initial = _chain()
    dense = SurvivalModel(transitions, survival, initial)
    sparse = SurvivalModel([sp.csr_array(t) for t in transitions], survival, initial)
    assert (dense.transition_matrix != sparse.transition_matrix).nnz == 0
    assert_array_equal(dense.dense_transitions(), transitions)
    for a in range(2):
        assert_array_equal(dense.transitions(a).toarray(), transitions[a])
    # Row s*A + a holds P(.|s, a).
    assert_array_equal(dense.transition_matrix[[1 * 2 + 1]].toarray()[0], transitions[1, 1])


def test_sizes_and_fully_observed_defaults():
    model = SurvivalModel(*_chain(4, 3))
    assert (model.n_states, model.n_actions, model.n_observations) == (4, 3, 4)
    assert model.is_fully_observed and model.observations is None
    assert model.reward.shape == (4, 3)
    assert not model.survival_depends_on_action


def test_arrays_are_read_only():
    model = SurvivalModel(*_chain())
    for arr in (model.survival, model.initial, model.reward, model.transition_matrix.data):
        with pytest.raises(ValueError):
            arr[0] = 0.5


def test_input_arrays_are_copied():
    transitions, survival, initial = _chain()
    model = SurvivalModel(transitions, survival, initial)
    survival[0] = 0.123
    assert model.survival[0] != 0.123


def test_row_not_summing_to_one_names_worst_row_and_sum():
    transitions, survival, initial = _chain()
    transitions[1, 2] *= 0.97
    with pytest.raises(ModelError, match=r"`transitions\[1, 2\]` sums to 0\.97"):
        SurvivalModel(transitions, survival, initial)


def test_row_sum_tolerance_is_1e_12_and_explicit():
    transitions, survival, initial = _chain()
    transitions[0, 0, 0] += 1e-11
    with pytest.raises(ModelError, match="sums to"):
        SurvivalModel(transitions, survival, initial)
    SurvivalModel(transitions, survival, initial, atol=1e-10)


@pytest.mark.parametrize(
    ("value", "match"),
    [(np.nan, r"`transitions\[0, 1, 2\]` is nan: not finite"),
     (np.inf, r"`transitions\[0, 1, 2\]` is inf"),
     (-0.1, r"`transitions\[0, 1, 2\]` is -0\.1: probabilities are >= 0")],
)
def test_bad_transition_entries(value, match):
    transitions, survival, initial = _chain()
    transitions[0, 1, 2] = value
    with pytest.raises(ModelError, match=match):
        SurvivalModel(transitions, survival, initial)


@pytest.mark.parametrize("shape", [(2, 3), (2, 3, 4), (0, 3, 3)])
def test_bad_transition_shapes(shape):
    _, survival, initial = _chain()
    with pytest.raises(ModelError, match="`transitions"):
        SurvivalModel(np.ones(shape) / shape[-1], survival, initial)


def test_sparse_sequence_of_mismatched_shapes():
    transitions, survival, initial = _chain()
    with pytest.raises(ModelError, match=r"`transitions\[1\]` has shape \(2, 2\)"):
        SurvivalModel([sp.csr_array(transitions[0]), sp.eye(2, format="csr")], survival, initial)


@pytest.mark.parametrize(
    ("value", "reason"),
    [(1.5, r"\[0, 1\]"), (-0.2, r"\[0, 1\]"), (-1e-300, r"\[0, 1\]"), (np.nan, "nan")],
)
def test_survival_outside_unit_interval(value, reason):
    transitions, survival, initial = _chain()
    survival[2] = value
    with pytest.raises(ModelError, match=rf"`survival\[2\]` is .*{reason}"):
        SurvivalModel(transitions, survival, initial)


def test_survival_per_state_action_and_bad_shape():
    transitions, _, initial = _chain()
    model = SurvivalModel(transitions, np.full((3, 2), 0.5), initial)
    assert model.survival_depends_on_action
    with pytest.raises(ModelError, match=r"`survival` has shape \(3, 3\)"):
        SurvivalModel(transitions, np.full((3, 3), 0.5), initial)
    bad = np.full((3, 2), 0.5)
    bad[1, 1] = -0.5
    with pytest.raises(ModelError, match=r"`survival\[1, 1\]` is -0\.5"):
        SurvivalModel(transitions, bad, initial)


def test_survival_zero_is_sure_death_with_reward_minus_inf():
    import warnings

    transitions, survival, initial = _chain()
    survival[2] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # log 0 without a RuntimeWarning
        reward = SurvivalModel(transitions, survival, initial).reward
    assert np.all(reward[2] == -np.inf) and np.all(np.isfinite(reward[:2]))


def test_initial_off_the_simplex():
    transitions, survival, _ = _chain()
    with pytest.raises(ModelError, match=r"`initial` sums to 0\.8999"):
        SurvivalModel(transitions, survival, [0.3, 0.3, 0.3])
    with pytest.raises(ModelError, match=r"`initial\[1\]` is -0\.5"):
        SurvivalModel(transitions, survival, [1.0, -0.5, 0.5])
    with pytest.raises(ModelError, match=r"`initial` has shape \(2,\)"):
        SurvivalModel(transitions, survival, [0.5, 0.5])


def test_observations_validated():
    transitions, survival, initial = _chain()
    obs = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    model = SurvivalModel(transitions, survival, initial, obs)
    assert model.n_observations == 2 and not model.is_fully_observed
    bad = obs.copy()
    bad[1] = [0.5, 0.4]
    with pytest.raises(ModelError, match=r"`observations\[1\]` sums to 0\.9"):
        SurvivalModel(transitions, survival, initial, bad)
    with pytest.raises(ModelError, match=r"`observations` has shape \(2, 2\)"):
        SurvivalModel(transitions, survival, initial, obs[:2])


def test_labels_must_match_sizes():
    transitions, survival, initial = _chain()
    model = SurvivalModel(transitions, survival, initial, action_labels=["stay", "go"],
                          state_labels=["a", "b", "c"])
    assert list(model.action_labels) == ["stay", "go"]
    with pytest.raises(ModelError, match="`action_labels` has"):
        SurvivalModel(transitions, survival, initial, action_labels=["only one"])


def test_model_error_is_a_value_error():
    assert issubclass(ModelError, ValueError)


def test_a_models_own_read_only_arrays_can_build_another_model():
    transitions, survival, initial = _chain()
    obs = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    model = SurvivalModel(transitions, survival, initial, obs)
    again = SurvivalModel(model.transition_matrix, model.survival, model.initial,
                          model.observations)
    assert (again.transition_matrix != model.transition_matrix).nnz == 0
    assert (again.observations != model.observations).nnz == 0


@pytest.mark.parametrize("seed", range(4))
def test_interleaved_rows_equal_scipy_stack_and_permute(seed):
    """_csr.interleave_rows (the stacked matrix built from the arrays) against scipy's vstack
    and row permutation, re-canonicalised: the same indptr, indices and values, bit for bit,
    with empty rows, duplicate entries summed and explicit zeros dropped."""
    from survival_em.core.csr import canonical_csr, interleave_rows

    rng = np.random.default_rng(seed)
    n_s, n_a = int(rng.integers(1, 30)), int(rng.integers(1, 5))
    mats = []
    for _ in range(n_a):
        nnz = int(rng.integers(0, 3 * n_s))
        coo = sp.coo_array((rng.choice([0.0, 0.25, 0.5, 1.0], size=nnz),
                            (rng.integers(0, n_s, nnz), rng.integers(0, n_s, nnz))),
                           shape=(n_s, n_s))
        mats.append(canonical_csr(coo, (n_s, n_s)))
    got = interleave_rows(mats, n_s)
    order = (np.arange(n_s)[:, None] + n_s * np.arange(n_a)[None, :]).ravel()
    want = canonical_csr(sp.vstack(mats, format="csr")[order], (n_s * n_a, n_s))
    assert got.shape == want.shape
    for name in ("indptr", "indices", "data"):
        assert_array_equal(getattr(got, name), getattr(want, name))
        assert getattr(got, name).dtype == getattr(want, name).dtype
    assert got.has_canonical_format


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux's")
@pytest.mark.parametrize(("env", "turned_off"), [(None, True), ("1", False)])
def test_huge_pages_off_sets_the_process_flag(env, turned_off):
    """huge_pages_off() (the command-line tools call it first) sets PR_SET_THP_DISABLE for its
    process only, unless SURVIVAL_EM_HUGE_PAGES=1; read back with PR_GET_THP_DISABLE in a
    fresh interpreter, so this test process keeps its own setting."""
    # the flag is inherited: cleared first (the test run may have set it, tests/conftest.py)
    code = ("import ctypes; from survival_em.core.resources import huge_pages_off; "
            "ctypes.CDLL(None).prctl(41, 0, 0, 0, 0); "
            "before = ctypes.CDLL(None).prctl(42, 0, 0, 0, 0); r = huge_pages_off(); "
            "print(before, r, ctypes.CDLL(None).prctl(42, 0, 0, 0, 0))")
    environ = {k: v for k, v in os.environ.items() if k != "SURVIVAL_EM_HUGE_PAGES"}
    if env is not None:
        environ["SURVIVAL_EM_HUGE_PAGES"] = env
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=environ, check=True).stdout.split()
    assert out == ["0", str(turned_off), "1" if turned_off else "0"]
