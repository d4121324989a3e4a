"""The pymdptoolbox door: a SurvivalModel with ``metadata["reward_offset"]``, and every array
refused exactly where SurvivalModel refuses its own, as a FormatError naming the entry."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from survival_em.core.model import SurvivalModel
from survival_em.formats import FormatError, from_mdptoolbox
from survival_em.mdp.planning import value_iteration

example = pytest.importorskip("mdptoolbox.example")

P3 = np.array([[[0.5, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
               [[1.0, 0.0, 0.0], [0.25, 0.25, 0.5], [0.0, 1.0, 0.0]]])
R3 = np.array([[1.0, 0.0], [2.0, -1.0], [0.5, 3.0]])


def test_from_mdptoolbox_returns_a_survival_model_with_the_reward_offset():
    P, R = example.forest(S=4)
    model = from_mdptoolbox(P, R)
    assert isinstance(model, SurvivalModel)           # as load and from_gymnasium
    assert model.metadata["reward_offset"] == R.max() and model.metadata["format"] == "mdptoolbox"
    np.testing.assert_allclose(model.reward, R - R.max(), rtol=0, atol=1e-15)


def test_pymdptoolboxs_own_sparse_lists_give_the_dense_model():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        P, R = example.rand(6, 3, is_sparse=True)
    dense = from_mdptoolbox([m.toarray() for m in P], [m.toarray() for m in R])
    sparse = from_mdptoolbox(P, R)
    np.testing.assert_array_equal(sparse.dense_transitions(), dense.dense_transitions())
    np.testing.assert_allclose(sparse.survival, dense.survival, rtol=1e-14)
    objects = np.empty(len(P), dtype=object)
    objects[:] = P
    np.testing.assert_array_equal(from_mdptoolbox(objects, R).survival, sparse.survival)


def test_rewards_of_shape_s_keep_state_survival():
    model = from_mdptoolbox(P3, np.array([0.0, -1.0, 2.0]))
    assert model.survival.shape == (3,) and model.metadata["reward_offset"] == 2.0


@pytest.mark.parametrize(("P", "match"), [
    (P3.astype(complex), r"^from_mdptoolbox: `P` has dtype complex128: expected real numbers"),
    (P3.astype(str), r"^from_mdptoolbox: `P` has dtype <U\d+"),
    (P3 > 0, r"`P` has dtype bool"),
    ([P3[0], np.eye(2)], r"^from_mdptoolbox: `P\[1\]` has shape \(2, 2\): expected \(3, 3\)"),
    ([P3[0], [[1, 0], [0, 1, 0]]], r"`P\[1\]` is not a rectangular array"),
    ([P3[0], sp.csr_array(P3[1].astype(complex))], r"`P\[1\]` has dtype complex128"),
    ("P", r"`P` is of type str"),
    (P3[0], r"`P` has shape \(3, 3\): expected a 3-D array"),
    (np.where(P3 == 0.5, np.nan, P3), r"`P\[0\]\[0, 0\]` is nan: a probability must be finite"),
    (np.where(P3 == 0.25, -0.25, P3), r"`P\[1\]\[1, 0\]` is -0.25: .*\(< 0\)"),
    (np.where(P3 == 0.5, 0.4, P3), r"`P\[0\]\[0\]` sums to 0\.8, not 1"),
])
def test_bad_transitions_are_format_errors_naming_the_entry(P, match):
    with warnings.catch_warnings():
        warnings.simplefilter("error")      # nothing coerced with a ComplexWarning either
        with pytest.raises(FormatError, match=match):
            from_mdptoolbox(P, R3)


@pytest.mark.parametrize(("R", "match"), [
    (R3.astype(complex), r"`R` has dtype complex128"),
    (R3.astype(str), r"`R` has dtype <U"),
    (np.where(R3 == 2.0, np.nan, R3), r"`R\[1, 0\]` is nan: not a number"),
    (np.where(R3 == 2.0, np.inf, R3), r"`R\[1, 0\]` is inf: a reward of \+inf"),
    (np.zeros((2, 3)), r"`R` has shape \(2, 3\)"),
    (np.zeros((2, 3, 2)), r"`R` holds 2 matrices of shape \(3, 2\)"),
    (np.where(R3 == 2.0, -800.0, R3), r"`R\[1, 0\]` is -800.0: R − max R = -803"),
    ([np.zeros((3, 3)), np.full((3, 3), np.nan)], r"`R\[1\]\[0, 0\]` is nan"),
])
def test_bad_rewards_are_format_errors_naming_the_entry(R, match):
    with pytest.raises(FormatError, match=match):
        from_mdptoolbox(P3, R)


def test_a_reward_of_minus_inf_is_sure_death_where_it_can_happen_only():
    R = np.stack([np.zeros((3, 3)), np.zeros((3, 3))])
    R[0, 0, 2] = -np.inf            # P[0][0, 2] = 0: never read
    R[1, 1, 2] = -np.inf            # P[1][1, 2] = 0.5: R(1, a=1) = −inf, survival 0
    model = from_mdptoolbox(P3, R)
    assert model.survival[1, 1] == 0.0 and model.reward[1, 1] == -np.inf
    assert np.all(np.delete(model.survival.ravel(), 1 * 2 + 1) == 1.0)
    assert np.isfinite(value_iteration(model, 3).value)


def test_the_models_own_refusals_are_format_errors_too():
    with pytest.raises(FormatError, match=r"^from_mdptoolbox: `initial` sums to 0\.5"):
        from_mdptoolbox(P3, R3, initial=[0.5, 0.0, 0.0])
