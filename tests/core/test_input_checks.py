"""Regression tests of issue 10's model, policy and argument bullets: each input that once gave
a wrong number, a crash or an unclear error now raises a named error naming argument and value."""

import pickle

import numpy as np
import pytest
import scipy.sparse as sp

from survival_em import HorizonError, ModelError, PolicyError, SurvivalModel
from survival_em.core.policy import Policy, as_policy, markov_policy
from survival_em.mdp.em import run_em, soft_bellman_e_step_discounted
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import value_iteration
from survival_em.worlds.random_models import random_model

P2 = np.array([[0.5, 0.5], [0.25, 0.75]])


def _csr(indices, indptr, data=(0.5, 0.5, 1.0)):
    m = sp.csr_array((np.array(data, float), np.array([0, 1, 1]), np.array([0, 2, 3])), shape=(2, 2))
    m.indices = np.asarray(indices)  # what a careless caller (or a crafted file) can do
    m.indptr = np.asarray(indptr)
    return m


# -- CSR structure: transitions and observations ------------------------------------------------
@pytest.mark.parametrize("bad", [-1, 2, 10**8])
@pytest.mark.parametrize("form", ["stacked", "sequence"])
def test_out_of_range_column_index_is_refused(bad, form):
    m = _csr([0, bad, 1], [0, 2, 3])
    with pytest.raises(ModelError, match=rf"index {bad} at stored entry 1: expected 0 \.\. 1"):
        SurvivalModel(m if form == "stacked" else [m], [1, 1], [1, 0])


@pytest.mark.parametrize("bad", [-1, 3, 10**8])
def test_out_of_range_observation_index_is_refused(bad):
    obs = sp.csr_array((np.ones(2), np.array([0, 1]), np.array([0, 1, 2])), shape=(2, 3))
    obs.indices = np.array([0, bad])
    with pytest.raises(ModelError, match=rf"`observations` has index {bad}"):
        SurvivalModel(P2[None], [1, 1], [1, 0], obs)


@pytest.mark.parametrize("indptr, match", [
    ([0, 3, 2], "must not decrease"),
    ([0, 2], "length 2: expected 3"),
    ([1, 2, 3], r"`indptr\[0\]` = 1"),
    ([0, 2, 2], r"`indptr\[-1\]` = 2, 3 indices"),
])
def test_malformed_indptr_is_refused(indptr, match):
    with pytest.raises(ModelError, match=match):
        SurvivalModel([_csr([0, 1, 1], indptr)], [1, 1], [1, 0])


def test_float_index_arrays_are_refused():
    m = _csr([0, 1, 1], [0, 2, 3])
    m.indices = m.indices.astype(float)
    with pytest.raises(ModelError, match="`indices` of dtype float64: expected integers"):
        SurvivalModel([m], [1, 1], [1, 0])


def test_coo_out_of_range_is_refused():
    m = sp.coo_array((np.ones(2), (np.array([0, 1]), np.array([0, 1]))), shape=(2, 2))
    m.coords = (np.array([0, 1]), np.array([0, 5]))
    with pytest.raises(ModelError, match="column index 5"):
        SurvivalModel([m], [1, 1], [1, 0])


def test_valid_sparse_forms_still_agree_with_dense():
    dense = SurvivalModel(P2[None], [0.9, 0.5], [1, 0])
    for form in (sp.csr_array(P2), sp.csc_array(P2), sp.coo_array(P2), sp.lil_array(P2),
                 sp.bsr_array(P2)):
        model = SurvivalModel([form], [0.9, 0.5], [1, 0])
        assert np.array_equal(model.dense_transitions(), dense.dense_transitions())


# -- dtypes ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("arg", ["transitions", "survival", "initial", "observations"])
@pytest.mark.parametrize("kind", ["complex", "bool", "str", "object"])
def test_non_real_dtypes_are_refused_not_coerced(arg, kind):
    good = {"transitions": np.eye(2)[None], "survival": np.ones(2), "initial": np.array([1.0, 0]),
            "observations": np.eye(2)}
    value = good[arg]
    value = {"complex": value + 0j, "bool": value.astype(bool), "str": value.astype(str),
             "object": value.astype(object)}[kind]
    args = dict(good, **{arg: value})
    with pytest.raises(ModelError, match=rf"`{arg}` has dtype .*expected real numbers"):
        SurvivalModel(args["transitions"], args["survival"], args["initial"], args["observations"])


def test_integer_arrays_are_real_numbers():
    model = SurvivalModel(np.eye(2, dtype=np.int64)[None], np.array([1, 1]), np.array([1, 0]))
    assert model.survival.dtype == np.float64 and model.dense_transitions()[0, 1, 1] == 1.0


def test_sparse_complex_is_refused():
    with pytest.raises(ModelError, match="complex"):
        SurvivalModel([sp.csr_array(np.eye(2) + 0j)], [1, 1], [1, 0])


@pytest.mark.parametrize("arg, value", [
    ("transitions", [[[1, 0], [0]]]), ("survival", [1, [1]]), ("initial", [[1], 0]),
])
def test_ragged_lists_are_refused(arg, value):
    args = {"transitions": [np.eye(2)], "survival": [1, 1], "initial": [1, 0]}
    args[arg] = value
    with pytest.raises(ModelError, match="not a rectangular array"):
        SurvivalModel(**args)


# -- atol, metadata, labels --------------------------------------------------------------------------
@pytest.mark.parametrize("atol", [float("nan"), -1.0, float("inf"), "1e-12", True, None])
def test_atol_must_be_finite_nonnegative(atol):
    with pytest.raises(ModelError, match="`atol`"):
        SurvivalModel(np.eye(2)[None], [1, 1], [1, 0], atol=atol)


def test_atol_nan_no_longer_turns_the_row_sum_check_off():
    half = np.full((1, 2, 2), 0.25)
    with pytest.raises(ModelError):
        SurvivalModel(half, [1, 1], [1, 0], atol=float("nan"))


def test_circular_and_unserialisable_metadata_are_refused():
    circular = {}
    circular["self"] = circular
    for meta, match in ((circular, "Circular"), ({"x": object()}, "not JSON-serialisable"),
                        ([("a", 1)], "expected a mapping")):
        with pytest.raises(ModelError, match=match):
            SurvivalModel(np.eye(2)[None], [1, 1], [1, 0], metadata=meta)


def test_label_with_object_field_is_refused():
    labels = np.zeros(2, dtype=[("x", "i4"), ("name", "O")])
    with pytest.raises(ModelError, match="object field"):
        SurvivalModel(np.eye(2)[None], [1, 1], [1, 0], state_labels=labels)


def test_transitions_action_argument():
    model = SurvivalModel(np.eye(2)[None], [1, 1], [1, 0])
    for bad in (True, 1.0, -1, 1):
        with pytest.raises(ModelError, match="`action`"):
            model.transitions(bad)


# -- Policy ------------------------------------------------------------------------------------------
def _model():
    return random_model(7, 4, 3)


def test_policy_constructor_validates_row_sums():
    half = np.full((4, 3), 1 / 6)  # rows sum to 1/2: once a silently wrong log P
    with pytest.raises(PolicyError, match=r"`table\[0\]` sums to 0.5"):
        Policy(half, "state", 3)


def test_policy_constructor_refuses_action_minus_one():
    with pytest.raises(PolicyError, match=r"`table\[2\]` is -1: expected an action in 0 \.\. 2"):
        Policy(np.array([0, 1, -1, 2]), "state", 3)


@pytest.mark.parametrize("table", [np.ones((4, 3), bool), np.full((4, 3), 1 / 3 + 0j),
                                   np.full((4, 3), "0.333"), np.full((4, 3), 1 / 3, dtype=object)])
def test_policy_refuses_non_real_tables(table):
    with pytest.raises(PolicyError, match="expected real numbers"):
        Policy(table, "state", 3)
    with pytest.raises(PolicyError, match="expected real numbers"):
        as_policy(_model(), table)


@pytest.mark.parametrize("over, n_actions, match", [("states", 3, "`over`"), ("state", 0, "`n_actions`"),
                                                    ("state", True, "`n_actions`")])
def test_policy_fields(over, n_actions, match):
    with pytest.raises(PolicyError, match=match):
        Policy(np.full((4, 3), 1 / 3), over, n_actions)


def test_policy_replace_and_make_validate():
    pol = Policy(np.full((4, 3), 1 / 3), "state", 3)
    with pytest.raises(PolicyError):
        pol._replace(table=np.full((4, 3), 0.5))
    with pytest.raises(PolicyError):
        Policy._make([np.array([0, 5, 0, 0]), "state", 3])


def test_valid_policy_gives_the_same_numbers_as_markov_policy():
    model = _model()
    table = np.random.default_rng(0).dirichlet(np.ones(3), size=4)
    a = evaluate(model, Policy(table, "state", 3), 6)
    b = evaluate(model, markov_policy(model, table), 6)
    assert a.log_survival == b.log_survival
    assert not Policy(table, "state", 3).table.flags.writeable


def test_pickle_keeps_a_policy_checked_at_a_looser_atol():
    model = _model()
    table = np.full((4, 3), 1 / 3)
    table[0] = [0.5, 0.5 + 1e-10, 0.0]
    pol = markov_policy(model, table, atol=1e-9)
    back = pickle.loads(pickle.dumps(pol))
    assert isinstance(back, Policy) and np.array_equal(back.table, pol.table)
    assert not back.table.flags.writeable


def test_policy_atol_nan_is_refused():
    with pytest.raises(PolicyError, match="`atol`"):
        markov_policy(_model(), np.full((4, 3), 0.25), atol=float("nan"))


# -- tolerances and discounts --------------------------------------------------------------------
@pytest.mark.parametrize("tol", [float("nan"), -1, float("inf"), "0"])
def test_run_em_tol_is_checked(tol):
    with pytest.raises(HorizonError, match="`tol`"):
        run_em(_model(), 4, 2, tol=tol)


def test_float32_discount_is_a_discount():
    model = _model()
    a = value_iteration(model, discount=np.float32(0.9))
    b = value_iteration(model, discount=float(np.float32(0.9)))
    assert a.value == b.value and a.discount == float(np.float32(0.9))
    from survival_em.core.policy import uniform_policy

    e = soft_bellman_e_step_discounted(model, uniform_policy(model), np.float32(0.5))
    assert np.isfinite(e.value)


@pytest.mark.parametrize("discount", [float("nan"), 1.0, 0.0, True, "0.9", np.complex128(0.5)])
def test_bad_discounts_are_named(discount):
    with pytest.raises(HorizonError, match="`discount`"):
        value_iteration(_model(), discount=discount)


@pytest.mark.parametrize("tol", [float("nan"), -1.0, 0.0])
def test_value_iteration_tol(tol):
    with pytest.raises(HorizonError, match="`tol`"):
        value_iteration(_model(), discount=0.9, tol=tol)


def test_available_memory_respects_the_address_space_limit():
    from _fuzz import memory_cap

    from survival_em.core.resources import available_memory

    with memory_cap(512 * 2**20):
        inside = available_memory()
    assert inside is not None and inside <= 512 * 2**20
    outside = available_memory()
    assert outside is None or outside > 0


def test_metadata_that_save_model_could_not_write_is_refused_up_front():
    with pytest.raises(ModelError, match="not JSON-serialisable"):
        SurvivalModel(np.eye(2)[None], [1, 1], [1, 0], metadata={1: "a", "b": 2})  # unsortable keys
