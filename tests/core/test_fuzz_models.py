"""Fuzz: malformed models, policies, horizons and tolerances raise a named error, every time.

Each property throws mutated or arbitrary input at the library under a memory cap and accepts
exactly two outcomes: a named ``ValueError`` subclass (ModelError, PolicyError, HorizonError),
or success, and then the result is checked against an independent reading of the input (a model
accepted from raw CSR arrays must equal the dense sum of those arrays; an accepted policy must
be a distribution; an accepted horizon must give a finite log P(Ā_T) ≤ 0).
"""

import warnings

import numpy as np
import scipy.sparse as sp
from _fuzz import FUZZ, memory_cap
from hypothesis import event, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from survival_em import HorizonError, ModelError, PolicyError, SurvivalModel
from survival_em.core.policy import Policy, as_policy
from survival_em.mdp.em import run_em
from survival_em.mdp.inference import evaluate
from survival_em.mdp.planning import value_iteration
from survival_em.worlds.random_models import random_model

NAMED = (ModelError, PolicyError, HorizonError)
BASE = random_model(11, 3, 2, 2, sparse=True)

HOSTILE_INTS = st.one_of(st.integers(-3, 8), st.sampled_from([-1, 2**31 - 1, 2**31, 10**8, -(2**62)]))
HOSTILE_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.5, 1.0, 0.0]))
DTYPES = st.sampled_from([np.float64, np.float32, np.int64, np.int32, np.uint8, np.int16, bool,
                          np.complex128, object, "U3", np.float16])


def _raw(matrix):
    return [matrix.data.copy(), matrix.indices.copy(), matrix.indptr.copy()]


@st.composite
def mutated_csr(draw):
    """The CSR arrays of BASE's transitions or observations with one to three mutations."""
    which = draw(st.sampled_from(["tm", "obs"]))
    matrix = BASE.transition_matrix if which == "tm" else BASE.observations
    arrays = _raw(matrix)
    for _ in range(draw(st.integers(1, 3))):
        arrays = _mutate(draw, arrays)
    return which, matrix.shape, arrays


def _mutate(draw, arrays):
    with warnings.catch_warnings():  # complex -> real casts warn; the cast is the point
        warnings.simplefilter("ignore")
        k = draw(st.integers(0, 2))
        arr = arrays[k]
        op = draw(st.sampled_from(["set", "truncate", "extend", "dtype", "reverse"]))
        if op == "set" and arr.size:
            i = draw(st.integers(0, arr.size - 1))
            value = draw(HOSTILE_FLOATS if k == 0 else HOSTILE_INTS)
            try:
                arr = arr.astype(np.float64 if k == 0 else np.int64)
                arr[i] = value
            except (ValueError, OverflowError, TypeError):
                pass
        elif op == "truncate" and arr.size:
            arr = arr[: draw(st.integers(0, arr.size - 1))]
        elif op == "extend":
            arr = np.concatenate([arr, arr[:1]])
        elif op == "dtype":
            dtype = draw(DTYPES)
            try:
                arr = arr.astype(dtype)
            except (ValueError, OverflowError, TypeError):
                pass
        else:
            arr = arr[::-1].copy()
        arrays[k] = arr
    return arrays


def _dense_reading(shape, data, indices, indptr):
    """The matrix the raw arrays mean, by a plain loop (the independent reference)."""
    out = np.zeros(shape)
    for r in range(shape[0]):
        for k in range(int(indptr[r]), int(indptr[r + 1])):
            out[r, int(indices[k])] += float(data[k])
    return out


@FUZZ
@given(mutated_csr())
def test_mutated_csr_arrays_give_model_error_or_the_right_model(case):
    which, shape, (data, indices, indptr) = case
    holder = sp.csr_array(BASE.transition_matrix if which == "tm" else BASE.observations, copy=True)
    holder.data, holder.indices, holder.indptr = data, indices, indptr  # unchecked by scipy
    with memory_cap():
        try:
            if which == "tm":
                model = SurvivalModel(holder, BASE.survival, BASE.initial, BASE.observations)
                got = model.transition_matrix.toarray()
            else:
                model = SurvivalModel(BASE.transition_matrix, BASE.survival, BASE.initial, holder)
                got = model.observations.toarray()
        except ModelError:
            event("refused")
            return
    event("accepted")
    expected = _dense_reading(shape, data, indices, indptr)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def _any_array(draw):
    dtype = draw(DTYPES)
    shape = draw(hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=3))
    if dtype is object:
        return np.empty(shape, object)
    return draw(hnp.arrays(dtype=dtype, shape=shape))


ANY_ARRAY = st.composite(_any_array)()
NESTED = st.lists(st.lists(st.one_of(st.floats(-1, 2), st.text(max_size=2), st.none()), max_size=3),
                  max_size=3)


@st.composite
def model_arguments(draw):
    args = {"transitions": BASE.dense_transitions(), "survival": BASE.survival,
            "initial": BASE.initial, "observations": BASE.observations.toarray()}
    for name in draw(st.lists(st.sampled_from(sorted(args)), min_size=1, max_size=3, unique=True)):
        args[name] = draw(st.one_of(ANY_ARRAY, NESTED, st.just([[1, 0], [0]]), st.none()))
    atol = draw(st.one_of(st.just(1e-12), HOSTILE_FLOATS, st.booleans(), st.text(max_size=2)))
    return args, atol


@FUZZ
@given(model_arguments())
def test_arbitrary_model_arguments_give_model_error_or_a_valid_model(case):
    args, atol = case
    with memory_cap():
        try:
            model = SurvivalModel(args["transitions"], args["survival"], args["initial"],
                                  args["observations"], atol=atol)
        except ModelError:
            event("refused")
            return
    event("accepted")
    dense = model.dense_transitions()
    assert np.isfinite(dense).all() and (dense >= 0).all()
    assert np.abs(dense.sum(axis=-1) - 1).max() <= atol
    assert ((model.survival > 0) & (model.survival <= 1)).all()
    assert abs(model.initial.sum() - 1) <= atol


@st.composite
def policy_tables(draw):
    kind = draw(st.sampled_from(["probs", "actions", "any"]))
    if kind == "any":
        return draw(ANY_ARRAY)
    if kind == "actions":
        return np.array(draw(st.lists(HOSTILE_INTS, min_size=0, max_size=4)), dtype=np.int64)
    shape = draw(st.sampled_from([(3, 2), (2, 3, 2), (3, 3), (0, 3, 2), (3,)]))
    table = np.full(shape, 0.5)
    if table.size:
        flat = table.reshape(-1)
        flat[draw(st.integers(0, flat.size - 1))] = draw(HOSTILE_FLOATS)
    return table


@FUZZ
@given(policy_tables(), st.sampled_from(["state", "observation", "states", None]),
       st.one_of(st.integers(-1, 3), st.booleans(), st.just(2.0)))
def test_policy_constructor_gives_policy_error_or_a_valid_policy(table, over, n_actions):
    try:
        pol = Policy(table, over, n_actions)
    except PolicyError:
        event("refused")
        return
    event("accepted")
    assert not pol.table.flags.writeable and pol.n_actions >= 1
    if pol.deterministic:
        assert ((pol.table >= 0) & (pol.table < pol.n_actions)).all()
    else:
        assert pol.table.shape[-1] == pol.n_actions and np.isfinite(pol.table).all()
        assert (pol.table >= 0).all() and np.abs(pol.table.sum(axis=-1) - 1).max() <= 1e-12


HORIZONS = st.one_of(st.integers(-5, 6), st.floats(allow_nan=True), st.booleans(), st.none(),
                     st.text(max_size=2), st.just(np.int64(3)), st.just(np.float64(3.0)))


@FUZZ
@given(policy_tables(), HORIZONS)
def test_evaluate_with_hostile_policies_and_horizons(table, horizon):
    with memory_cap():
        try:
            pol = as_policy(BASE, table)
            result = evaluate(BASE, pol, horizon)
        except NAMED:
            event("refused")
            return
    event("accepted")
    assert np.isfinite(result.log_survival) and result.log_survival <= 0


SCALARS = st.one_of(HOSTILE_FLOATS, st.integers(-2, 2), st.booleans(), st.none(), st.text(max_size=2),
                    st.builds(np.float32, st.floats(0, 1, width=32)), st.just(np.complex128(0.5)))


@FUZZ
@given(SCALARS, SCALARS)
def test_discounts_and_tolerances(discount, tol):
    with memory_cap():
        try:
            vi = value_iteration(BASE, discount=discount, tol=tol, max_iterations=200)
        except NAMED:
            vi = None
        try:
            em = run_em(BASE, 3, 1, tol=tol)
        except NAMED:
            em = None
    if vi is not None:
        assert 0 < vi.discount < 1 and np.isfinite(vi.value)
    if em is not None:
        assert len(em.history) == 1 and np.isfinite(em.history[0].log_survival)
