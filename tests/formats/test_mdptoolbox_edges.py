"""from_mdptoolbox and mdptoolbox_rewards at their edges, found by mutation testing (issue 24,
item 6): each refusal's whole message (the door's name first, the entry, the cause), one action,
one state, non-square and empty P, ``atol`` handed through, and the expected reward of every
mix of dense and sparse P and R against a dense einsum over P's support."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_allclose

from survival_em.formats import FormatError, from_mdptoolbox
from survival_em.formats.mdptoolbox import mdptoolbox_rewards

P3 = np.array([[[0.5, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
               [[1.0, 0.0, 0.0], [0.25, 0.25, 0.5], [0.0, 1.0, 0.0]]])
R3 = np.array([[1.0, 0.0], [2.0, -1.0], [0.5, 3.0]])
INF_WHY = "a reward of +inf has no survival probability exp(R − max R); −inf is sure death (survival 0)"


def _oracle(P, R):
    """R(s, a) = Σ_{s' : P > 0} P(s'|s,a) R[a][s, s'], dense."""
    P, R = np.asarray(P, dtype=float), np.asarray(R, dtype=float)
    return np.where(P > 0, P * np.where(P > 0, R, 0.0), 0.0).sum(axis=2).T


def _r_sparse_inf():
    r1 = np.zeros((3, 3))
    r1[0, 0], r1[1, 2], r1[2, 1] = 1.0, 2.0, np.inf
    return [sp.csr_array(np.eye(3)), sp.csr_array(r1)]


@pytest.mark.parametrize(("R", "message"), [
    (np.array([0.0, np.nan, 1.0]), "`R[1]` is nan: not a number"),
    (np.where(R3 == 2.0, np.inf, R3), f"`R[1, 0]` is inf: {INF_WHY}"),
    (np.where(R3 == 3.0, np.nan, R3), "`R[2, 1]` is nan: not a number"),
    (_r_sparse_inf(), f"`R[1][2, 1]` is inf: {INF_WHY}"),
    ([np.zeros((3, 3)), np.where(np.eye(3) > 0, np.nan, 0.0)], "`R[1][0, 0]` is nan: not a number"),
    ([np.zeros((3, 3)), np.pad([[np.nan]], ((2, 0), (1, 1)))], "`R[1][2, 1]` is nan: not a number"),
    ([np.zeros((3, 3))], "`R` holds 1 matrices of shape (3, 3): expected 2 of (3, 3), or an array of "
                         "shape (3,) or (3, 2)"),
    ([np.zeros((3, 3)), np.zeros((2, 2))], "`R[1]` has shape (2, 2): expected (3, 3), the shape of `R[0]`"),
    (np.zeros((2, 3)), "`R` has shape (2, 3): expected (3,), (3, 2) or (2, 3, 3)"),
    ("R", "`R` is of type str: expected a 3-D array or a sequence of matrices"),
])
def test_each_reward_refusal_is_one_message_naming_the_door_and_the_entry(R, message):
    with pytest.raises(FormatError) as info:
        from_mdptoolbox(P3, R)
    assert str(info.value) == f"from_mdptoolbox: {message}"


@pytest.mark.parametrize(("R", "entry", "value", "offset"), [
    (np.array([0.0, -800.0, 1.0]), "`R[1]`", "-800.0", "-801 < -708.396 (max R = 1.0)"),
    (np.array([[0.0, 0.0], [0.0, -800.0], [0.0, 0.0]]), "`R[1, 1]`", "-800.0",
     "-800 < -708.396 (max R = 0.0)"),
    (np.stack([np.zeros((3, 3)), np.where(np.arange(3)[:, None] == 2, -800.0, np.zeros((3, 3)))]),
     "the expected reward R(s=2, a=1) = Σ_s' P R", "-800.0", "-800 < -708.396 (max R = 0.0)"),
])
def test_an_underflowing_survival_names_the_entry_in_the_callers_terms(R, entry, value, offset):
    with pytest.raises(FormatError) as info:
        from_mdptoolbox(P3, R)
    assert str(info.value).startswith(f"from_mdptoolbox: {entry} is {value}: R − max R = {offset}, ")


@pytest.mark.parametrize(("P", "shape"), [(np.ones((2, 2, 3)) / 3, "(2, 3)"), (np.ones((2, 0, 0)), "(0, 0)"),
                                          ([np.ones((1, 2)) / 2], "(1, 2)")])
def test_transitions_must_be_square_and_nonempty(P, shape):
    with pytest.raises(FormatError) as info:
        from_mdptoolbox(P, np.zeros(2))
    assert str(info.value) == f"from_mdptoolbox: `P[0]` has shape {shape}: expected (S, S), S >= 1"


@pytest.mark.parametrize("bad, message", [
    (np.where(P3 == 0.5, 0.4, P3), "`P[0][0]` sums to 0.8, not 1 (|error| 0.2) > atol 1e-12 "
                                   "(nothing is renormalised)"),
    (np.where(P3 == 0.25, -0.25, P3), "`P[1][1, 0]` is -0.25: a probability must be finite and >= 0 (< 0)"),
    ([sp.csr_array(P3[0]), sp.csr_array(np.where(P3[1] == 0.5, np.nan, P3[1]))],
     "`P[1][1, 2]` is nan: a probability must be finite and >= 0 (not finite)"),
])
def test_transition_refusals_name_the_door_the_caller_gave(bad, message):
    for where in ("from_mdptoolbox", "mine"):
        with pytest.raises(FormatError) as info:
            if where == "mine":
                mdptoolbox_rewards(bad, np.zeros((2, 3, 3)), where=where)
            else:
                from_mdptoolbox(bad, np.zeros(3))
        assert str(info.value) == f"{where}: {message}"


def test_the_rewards_of_an_array_P_are_checked_and_averaged_as_a_list_P():
    R = np.arange(18.0).reshape(2, 3, 3) - 9.0
    assert_allclose(mdptoolbox_rewards(P3, R), _oracle(P3, R), rtol=0, atol=1e-14)
    assert_allclose(mdptoolbox_rewards(list(P3), R), _oracle(P3, R), rtol=0, atol=1e-14)
    with pytest.raises(FormatError, match=r"^mine: `R\[0\]\[0, 0\]` is nan: not a number$"):
        mdptoolbox_rewards(P3, np.full((2, 3, 3), np.nan), where="mine")
    with pytest.raises(FormatError, match=r"^mine: `R` has shape \(2, 3\): expected \(3,\), \(3, 2\)"):
        mdptoolbox_rewards(P3, np.zeros((2, 3)), where="mine")
    with pytest.raises(FormatError, match=r"^mine: `R` is of type str"):
        mdptoolbox_rewards(P3, "R", where="mine")
    with pytest.raises(FormatError, match=r"^mine: `R` has dtype complex128: expected real numbers"):
        mdptoolbox_rewards(P3, R3.astype(complex), where="mine")


def _mixes():
    rng = np.random.default_rng(24)
    P = rng.random((2, 4, 4)) * (rng.random((2, 4, 4)) < 0.6)
    P[:, :, 3] += 0.1                                   # every row has its last column
    P /= P.sum(axis=2, keepdims=True)
    R = rng.normal(size=(2, 4, 4))
    R_row0 = np.where(np.arange(4)[:, None] == 0, R[0], 0.0)   # stored in row 0 only
    return [
        ("sparse P, dense R", [sp.csr_array(m) for m in P], R, P, R),
        ("dense P, sparse R", P, [sp.csr_array(m) for m in R], P, R),
        ("sparse P and R", [sp.csr_array(m) for m in P], [sp.csr_array(m) for m in R], P, R),
        ("sparse R stored in row 0 only", P, [sp.csr_array(R_row0), sp.csr_array(R_row0)], P,
         np.stack([R_row0, R_row0])),
        ("sparse R with no entries", P, [sp.csr_array((4, 4)), sp.csr_array(R[1])], P,
         np.stack([np.zeros((4, 4)), R[1]])),
    ]


@pytest.mark.parametrize("name, P, R, P_dense, R_dense", _mixes(), ids=[m[0] for m in _mixes()])
def test_expected_rewards_of_dense_and_sparse_mixes_equal_the_dense_einsum(name, P, R, P_dense, R_dense):
    expected = _oracle(P_dense, R_dense)
    model = from_mdptoolbox(P, R)
    assert_allclose(model.reward + model.metadata["reward_offset"], expected, rtol=0, atol=1e-13)
    assert model.metadata["reward_offset"] == expected.max()


def test_one_action_and_one_state():
    P = np.array([[[0.25, 0.75], [1.0, 0.0]]])                   # A = 1
    R = np.array([[[4.0, 0.0], [-1.0, 7.0]]])
    model = from_mdptoolbox(P, R)
    assert model.n_actions == 1 and model.survival.shape == (2, 1)
    assert_allclose(model.reward[:, 0] + model.metadata["reward_offset"], [1.0, -1.0], rtol=0, atol=1e-15)
    model = from_mdptoolbox([sp.csr_array(P[0])], np.array([0.0, -2.0]))
    assert model.survival.shape == (2,)
    assert_allclose(model.survival, [1.0, np.exp(-2.0)], rtol=1e-15)
    model = from_mdptoolbox(np.ones((3, 1, 1)), np.zeros((1, 3)))    # S = 1
    assert model.n_states == 1 and np.all(model.survival == 1.0)


def test_atol_is_handed_to_the_row_check_and_to_the_model():
    P = P3.copy()
    P[0, 0] = [0.5, 0.5 + 1e-9, 0.0]
    with pytest.raises(FormatError, match=r"^from_mdptoolbox: `P\[0\]\[0\]` sums to 1\.000000001, not 1"):
        from_mdptoolbox(P, R3)
    model = from_mdptoolbox(P, R3, atol=1e-8)
    assert_allclose(model.dense_transitions(), P, rtol=0, atol=0)


def test_the_metadata_names_the_format_and_the_mapping():
    meta = from_mdptoolbox(P3, R3).metadata
    assert meta["name"] == "pymdptoolbox" and meta["format"] == "mdptoolbox" and meta["reward_offset"] == 3.0
    assert meta["mapping"] == ("survival exp(R(s,a) - reward_offset), R(s,a) = sum over s' of "
                               "P[a][s, s'] R[a][s, s'] (or R as given, shape (S,) or (S, A))")


def test_an_overflowing_expected_reward_is_one_error_and_no_warning():
    big = np.finfo(np.float64).max
    P = np.array([[[0.5, 0.5 + 2.0**-42], [0.0, 1.0]]])     # within atol of 1, yet Σ P·max > max
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FormatError) as info:
            from_mdptoolbox(P, np.full((1, 2, 2), big))
    assert str(info.value) == ("from_mdptoolbox: the expected reward of `R[0][0]` under `P[0][0]` is inf: "
                               "the sum overflows float64; rescale the rewards")
