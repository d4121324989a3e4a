"""Exhaustive checks of the paper grid (docs/paper-grid.md), Taxi-test style.

Two kinds of oracle:

* vectorised checks over every (s, a) and every successor of the built CSR
  matrix, each case's exact probability derived by hand from the spec;
* a straightforward loop-based reference, written here from the spec's text
  (its own state enumeration, its own step), compared entry by entry with the
  built matrix on small grids and on sampled states of the default grid.
"""

from __future__ import annotations

import inspect
import itertools
import math
from collections import defaultdict

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_allclose, assert_array_equal

from survival_em.core.errors import ModelError
from survival_em.worlds.grid import ACTION_LABELS, EAT, GridLayout, paper_grid

DEFAULTS = dict(width=3, height=3, battery_max=100, battery_start=60, decay=1, recharge=5,
                optimum=60, scale=1000, poison_factor=0.5, b_drift=0.01, battery_bins=20,
                decay_reading="units", poison_reading="one-step")
NON_DEFAULT = dict(DEFAULTS, width=4, height=2, battery_bins=7, decay=2, recharge=7,
                   b_drift=0.3, battery_start=33, poison_factor=0.25, optimum=40.5, scale=700)
N_ACTIONS = 5
MOVES = {0: (-1, 0), 1: (1, 0), 2: (0, 1), 3: (0, -1)}  # UP DOWN RIGHT LEFT as (drow, dcol)


# -- the loop-based reference, from the spec's text ---------------------------------------
def ref_states(p: dict) -> list[tuple[int, int, int, int, int]]:
    """All states (x, a, b, E, c) in the documented index order."""
    n = p["width"] * p["height"]
    pairs = [(a, b) for a in range(n) for b in range(n) if a != b]
    return [(x, a, b, e, c) for x in range(n) for a, b in pairs
            for e in range(p["battery_max"] + 1) for c in (1, 2, 3)]


def ref_step(state, u: int, p: dict) -> dict:
    """{next state: probability} of one step, following the spec's steps 1-3 literally."""
    width, height, beta = p["width"], p["height"], p["b_drift"]
    n = width * height
    x, a, b, e, _ = state
    if u == EAT:
        x_next = x
        if x == a:
            step1 = [(cell, b, 2, 1 / (n - 2)) for cell in range(n) if cell not in (a, b)]
        elif x == b:
            step1 = [(a, cell, 3, 1 / (n - 2)) for cell in range(n) if cell not in (a, b)]
        else:
            step1 = [(a, b, 1, 1.0)]
    else:
        row, col = divmod(x, width)
        drow, dcol = MOVES[u]
        row2, col2 = row + drow, col + dcol
        inside = 0 <= row2 < height and 0 <= col2 < width
        x_next = row2 * width + col2 if inside else x
        step1 = [(a, b, 1, 1.0)]
    out: dict = defaultdict(float)
    for a1, b1, c1, p1 in step1:
        gain = p["recharge"] if c1 == 2 else 0
        e1 = min(p["battery_max"], max(0, e - p["decay"] + gain))
        drift = [(b1, 1 - beta)] + [(cell, beta / (n - 2)) for cell in range(n)
                                    if cell not in (a1, b1)]
        for b2, p2 in drift:
            if p1 * p2 > 0:
                out[(x_next, a1, b2, e1, c1)] += p1 * p2
    return out


def ref_matrix(p: dict, states: list) -> sp.csr_array:
    """The (S*A, S) reference matrix, row s*A + u, built by looping over every (s, u)."""
    index = {st: i for i, st in enumerate(states)}
    rows, cols, vals = [], [], []
    for i, st in enumerate(states):
        for u in range(N_ACTIONS):
            for nxt, prob in ref_step(st, u, p).items():
                rows.append(i * N_ACTIONS + u)
                cols.append(index[nxt])
                vals.append(prob)
    m = sp.csr_array((vals, (rows, cols)), shape=(len(states) * N_ACTIONS, len(states)))
    m.sum_duplicates()
    m.sort_indices()
    return m


# -- fixtures ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def grid():
    return paper_grid()


@pytest.fixture(scope="module")
def grid_4x2():
    return paper_grid(**NON_DEFAULT)


@pytest.fixture(scope="module", params=["default", "4x2"])
def built(request):
    """(model, params) for the default grid and a non-default one."""
    if request.param == "default":
        return request.getfixturevalue("grid"), DEFAULTS
    return request.getfixturevalue("grid_4x2"), NON_DEFAULT


def entries(model, u: int):
    """Every non-zero of P(· | ·, u): source labels, successor labels, probability."""
    block = model.transitions(u)
    s = np.repeat(np.arange(model.n_states), np.diff(block.indptr))
    labels = model.state_labels
    return labels[s], labels[block.indices], block.data


def cases(src, u: int):
    ate_a = (u == EAT) & (src["x"] == src["a"])
    ate_b = (u == EAT) & (src["x"] == src["b"])
    return ate_a, ate_b


# -- sizes, start, labels ------------------------------------------------------------------
@pytest.mark.slow
def test_default_grid_has_the_specs_counts(grid):
    assert grid.n_states == 9 * 72 * 101 * 3 == 196_344
    assert grid.n_actions == 5
    assert grid.n_observations == 9 * 72 * 3 * 20 == 38_880
    assert grid.transition_matrix.shape == (196_344 * 5, 196_344)
    assert grid.observations.shape == (196_344, 38_880)


def test_start_is_uniform_over_648_states_with_full_battery_and_nothing_eaten(grid):
    support = np.flatnonzero(grid.initial)
    assert support.size == 648
    assert_array_equal(grid.initial[support], np.full(648, 1 / 648))
    start = grid.state_labels[support]
    assert_array_equal(start["E"], 60)
    assert_array_equal(start["c"], 1)
    triples = set(zip(start["x"].tolist(), start["a"].tolist(), start["b"].tolist(),
                      strict=True))
    assert triples == {(x, a, b) for x in range(9) for a in range(9) for b in range(9) if a != b}


def test_state_labels_follow_the_documented_encoding(grid):
    expected = np.array(ref_states(DEFAULTS))
    labels = grid.state_labels
    got = np.stack([labels[f] for f in ("x", "a", "b", "E", "c")], axis=1)
    assert_array_equal(got, expected)


def test_state_index_round_trips_through_decode(built):
    model, p = built
    layout = GridLayout.of(model)
    assert layout == GridLayout(p["width"], p["height"], p["battery_max"], p["battery_bins"])
    s = np.arange(model.n_states)
    lab = layout.decode_state(s)
    assert_array_equal(lab, model.state_labels)
    assert_array_equal(layout.state_index(lab["x"], lab["a"], lab["b"], lab["E"], lab["c"]), s)


def test_observation_index_round_trips_through_decode(built):
    model, _ = built
    layout = GridLayout.of(model)
    o = np.arange(model.n_observations)
    lab = layout.decode_observation(o)
    assert_array_equal(lab, model.observation_labels)
    assert_array_equal(
        layout.observation_index(lab["x"], lab["a"], lab["b"], lab["c"], lab["E_hat"]), o)


def test_scalar_state_index_matches_the_formula():
    layout = GridLayout()
    pair = 4 * 8 + 7 - 1  # (a, b) = (4, 7): b > a
    assert int(layout.state_index(2, 4, 7, 55, 3)) == (((2 * 72 + pair) * 101 + 55) * 3 + 2)
    assert int(layout.pair_index(7, 4)) == 7 * 8 + 4


@pytest.mark.parametrize(
    ("args", "match"),
    [((0, 1, 1, 0, 1), "`a` equals `b`"), ((0, 1, 2, 0, 0), r"`c` is 0"),
     ((9, 1, 2, 0, 1), r"`x` is 9"), ((0, 1, 2, 101, 1), r"`E` is 101"),
     ((0, 1, 2.0, 5, 1), "`b` has dtype float64")],
)
def test_state_index_rejects_invalid_components(args, match):
    with pytest.raises(ModelError, match=match):
        GridLayout().state_index(*args)


def test_action_labels_and_metadata(grid):
    assert list(grid.action_labels) == ["UP", "DOWN", "RIGHT", "LEFT", "EAT"]
    assert ACTION_LABELS == ("UP", "DOWN", "RIGHT", "LEFT", "EAT")
    meta = grid.metadata
    assert meta["name"] == "paper-grid" and meta["builder"] == "paper_grid"
    assert meta["params"] == DEFAULTS
    keywords = {name for name, par in inspect.signature(paper_grid).parameters.items()
                if par.kind is inspect.Parameter.KEYWORD_ONLY}
    assert keywords == set(DEFAULTS)


# -- transitions: every (s, a) --------------------------------------------------------------
def test_every_row_of_the_transition_matrix_sums_to_one(built):
    model, _ = built
    sums = np.asarray(model.transition_matrix.sum(axis=1)).ravel()
    assert_allclose(sums, 1.0, rtol=0, atol=1e-12)


def test_next_state_does_not_depend_on_c(built):
    model, _ = built
    m = model.transition_matrix
    rows = np.arange(m.shape[0]).reshape(-1, 3, N_ACTIONS)  # (x, pair, E) x c x u
    for c in (1, 2):
        diff = m[rows[:, 0].ravel()] - m[rows[:, c].ravel()]
        assert diff.count_nonzero() == 0


@pytest.mark.parametrize("u", range(N_ACTIONS))
def test_agent_moves_to_the_exact_neighbour_or_stays(built, u):
    model, p = built
    width, height = p["width"], p["height"]
    src, dst, _ = entries(model, u)
    assert ((dst["x"] >= 0) & (dst["x"] < width * height)).all()
    row, col = np.divmod(src["x"], width)
    if u == EAT:
        expected = src["x"]
    else:
        drow, dcol = MOVES[u]
        row2, col2 = row + drow, col + dcol
        inside = (row2 >= 0) & (row2 < height) & (col2 >= 0) & (col2 < width)
        expected = np.where(inside, row2 * width + col2, src["x"])
    assert_array_equal(dst["x"], expected)


@pytest.mark.parametrize("u", range(N_ACTIONS))
def test_objects_stay_on_the_grid_and_never_share_a_cell(built, u):
    model, p = built
    n = p["width"] * p["height"]
    _, dst, _ = entries(model, u)
    for f in ("a", "b"):
        assert ((dst[f] >= 0) & (dst[f] < n)).all()
    assert (dst["a"] != dst["b"]).all()


@pytest.mark.parametrize("u", range(N_ACTIONS))
def test_battery_and_c_follow_the_spec(built, u):
    model, p = built
    src, dst, _ = entries(model, u)
    ate_a, ate_b = cases(src, u)
    e_next = np.clip(src["E"] - p["decay"] + p["recharge"] * ate_a, 0, p["battery_max"])
    assert_array_equal(dst["E"], e_next)
    assert_array_equal(dst["c"], np.where(ate_a, 2, np.where(ate_b, 3, 1)))


@pytest.mark.parametrize("u", range(N_ACTIONS))
def test_each_case_has_the_specs_exact_probabilities(built, u):
    model, p = built
    n, beta = p["width"] * p["height"], p["b_drift"]
    m = n - 2
    src, dst, prob = entries(model, u)
    ate_a, ate_b = cases(src, u)
    plain = ~(ate_a | ate_b)
    stays = dst["b"] == src["b"]
    # Move or EAT elsewhere: a' = a; b'' = b w.p. 1 - β, each other cell w.p. β/(n - 2).
    assert_array_equal(dst["a"][plain], src["a"][plain])
    assert_allclose(prob[plain & stays], 1 - beta, rtol=1e-15, atol=0)
    assert_allclose(prob[plain & ~stays], beta / m, rtol=1e-15, atol=0)
    # EAT on A: a' ∈ cells ∖ {a, b}; b'' = b w.p. (1 - β)/(n - 2), else β/(n - 2)².
    assert ((dst["a"] != src["a"]) & (dst["a"] != src["b"]))[ate_a].all()
    assert_allclose(prob[ate_a & stays], (1 - beta) / m, rtol=1e-15, atol=0)
    assert_allclose(prob[ate_a & ~stays], beta / m**2, rtol=1e-15, atol=0)
    # EAT on B: a' = a; b'' = b (jumped and drifted back) w.p. β/(n - 2); each other
    # cell w.p. (1 - β)/(n - 2) + (n - 3)β/(n - 2)².
    assert_array_equal(dst["a"][ate_b], src["a"][ate_b])
    assert_allclose(prob[ate_b & stays], beta / m, rtol=1e-15, atol=0)
    assert_allclose(prob[ate_b & ~stays], (1 - beta) / m + (n - 3) * beta / m**2,
                    rtol=1e-14, atol=0)
    # The EAT cases above are not vacuous; the number of successors of every row, per
    # case (β ∉ {0, 1}, so no zero-probability entry is dropped).
    assert ate_a.any() == ate_b.any() == (u == EAT)
    row_ate_a, _ = cases(model.state_labels, u)
    expected = np.where(row_ate_a, m * (n - 1), n - 1)
    assert_array_equal(np.diff(model.transitions(u).indptr), expected)


def test_expected_battery_after_eat_is_recharge_on_a_and_decay_elsewhere(grid):
    eat = grid.transitions(EAT)
    lab = grid.state_labels
    e_next = np.asarray(eat @ lab["E"].astype(float))
    ate_a = lab["x"] == lab["a"]
    e_no = np.clip(lab["E"] - 1, 0, 100)
    e_yes = np.clip(lab["E"] + 4, 0, 100)
    assert_allclose(e_next, np.where(ate_a, e_yes, e_no), rtol=0, atol=1e-12)


# -- transitions: against the loop-based reference -----------------------------------------
SMALL = [
    dict(DEFAULTS, width=2, height=2, battery_max=6, battery_start=3, optimum=3, scale=10,
         battery_bins=3),
    dict(DEFAULTS, width=3, height=1, battery_max=10, battery_start=4, optimum=5, scale=30,
         battery_bins=4, b_drift=0.2, decay=2, recharge=3),
    dict(DEFAULTS, width=1, height=3, battery_max=5, battery_start=5, optimum=5, scale=30,
         battery_bins=5, b_drift=0.0),
    dict(DEFAULTS, width=2, height=2, battery_max=4, battery_start=0, optimum=2, scale=10,
         battery_bins=2, b_drift=1.0, decay=0, recharge=9),
    dict(DEFAULTS, width=4, height=2, battery_max=2, battery_start=1, optimum=1, scale=10,
         battery_bins=2, b_drift=0.37),
]


@pytest.mark.parametrize("p", SMALL, ids=lambda p: f"{p['width']}x{p['height']}-b{p['b_drift']}")
def test_transition_matrix_equals_the_loop_reference_on_small_grids(p):
    model = paper_grid(**p)
    states = ref_states(p)
    assert model.n_states == len(states)
    ref = ref_matrix(p, states)
    got = model.transition_matrix
    assert_array_equal(got.indptr, ref.indptr)
    assert_array_equal(got.indices, ref.indices)
    assert_allclose(got.data, ref.data, rtol=1e-14, atol=0)


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_the_stacked_build_in_small_chunks_equals_the_loop_reference(chunk, monkeypatch):
    """The build writes the (S·A, S) matrix chunk by chunk: chunks of 1 row, of a few rows
    (chunk boundaries inside an action block and a state) give the loop reference's matrix,
    adopted by the model without a copy."""
    from survival_em.worlds import grid as grid_module

    sticky = dict(SMALL[0], poison_reading="sticky")  # no loop reference: the one-chunk build
    whole = paper_grid(**sticky).transition_matrix
    monkeypatch.setattr(grid_module, "_CHUNK_NNZ", chunk)
    for p in (SMALL[1], SMALL[4], sticky):
        model = paper_grid(**p)
        ref = whole if p is sticky else ref_matrix(p, ref_states(p))
        got = model.transition_matrix
        assert_array_equal(got.indptr, ref.indptr)
        assert_array_equal(got.indices, ref.indices)
        assert_allclose(got.data, ref.data, rtol=1e-14, atol=0)
        assert got.indptr.dtype == got.indices.dtype == np.int32
        assert not got.data.flags.writeable  # the model owns the adopted arrays


def test_transition_rows_equal_the_loop_reference_on_sampled_default_states(grid):
    states = ref_states(DEFAULTS)
    index = {st: i for i, st in enumerate(states)}
    rng = np.random.default_rng(20240607)
    on_a = [i for i, st in enumerate(states) if st[0] == st[1]]
    on_b = [i for i, st in enumerate(states) if st[0] == st[2]]
    sample = np.concatenate([rng.choice(len(states), 200, replace=False),
                             rng.choice(on_a, 100, replace=False),
                             rng.choice(on_b, 100, replace=False)])
    m = grid.transition_matrix
    for i in sample:
        for u in range(N_ACTIONS):
            ref = ref_step(states[i], u, DEFAULTS)
            cols = np.array(sorted(index[nxt] for nxt in ref))
            vals = np.array([ref[states[j]] for j in cols])
            r = int(i) * N_ACTIONS + u
            lo, hi = m.indptr[r], m.indptr[r + 1]
            assert_array_equal(m.indices[lo:hi], cols)
            assert_allclose(m.data[lo:hi], vals, rtol=1e-14, atol=0)


# -- survival ------------------------------------------------------------------------------
def test_survival_is_f_of_battery_times_g_of_c(built):
    model, p = built
    lab = model.state_labels
    f = {e: math.exp(-((e - p["optimum"]) ** 2) / p["scale"])
         for e in range(p["battery_max"] + 1)}
    g = {1: 1.0, 2: 1.0, 3: p["poison_factor"]}
    expected = np.array([f[e] * g[c] for e, c in zip(lab["E"].tolist(), lab["c"].tolist(),
                                                     strict=True)])
    assert model.survival.shape == (model.n_states,)
    assert_allclose(model.survival, expected, rtol=1e-15, atol=0)
    assert ((model.survival > 0) & (model.survival <= 1)).all()


def test_survival_at_every_start_state_is_exactly_one(grid):
    # S(1) = 1: f(60) = 1 and nothing has been eaten yet.
    assert (grid.survival[grid.initial > 0] == 1.0).all()
    assert float(grid.initial @ grid.survival) == 1.0


# -- observations --------------------------------------------------------------------------
def test_observations_are_one_hot_on_the_specs_observation(built):
    model, p = built
    obs = model.observations
    assert_array_equal(np.diff(obs.indptr), 1)
    assert_array_equal(obs.data, 1.0)
    n = p["width"] * p["height"]
    bins, e_max = p["battery_bins"], p["battery_max"]
    pair_of = {(a, b): k for k, (a, b) in
               enumerate((a, b) for a in range(n) for b in range(n) if a != b)}
    lab = model.state_labels
    pair = np.array([pair_of[(a, b)] for a, b in zip(lab["a"].tolist(), lab["b"].tolist(),
                                                     strict=True)])
    e_hat = np.minimum(bins - 1, lab["E"] * bins // e_max)
    expected = ((lab["x"] * (n * (n - 1)) + pair) * 3 + lab["c"] - 1) * bins + e_hat
    assert_array_equal(obs.indices, expected)
    olab = model.observation_labels[obs.indices]
    for f in ("x", "a", "b", "c"):
        assert_array_equal(olab[f], lab[f])
    assert_array_equal(olab["E_hat"], e_hat)


def test_battery_classes_have_width_five_and_full_battery_is_in_the_top_bin():
    layout = GridLayout()
    e_hat = layout.battery_class(np.arange(101))
    assert int(layout.battery_class(100)) == 19
    assert int(layout.battery_class(94)) == 18 and int(layout.battery_class(95)) == 19
    assert_array_equal(np.bincount(e_hat), [5] * 19 + [6])
    assert_array_equal(GridLayout(battery_bins=7).battery_class([0, 14, 15, 99, 100]),
                       [0, 0, 1, 6, 6])


def test_every_default_observation_is_emitted_by_its_bins_states(grid):
    per_obs = np.asarray(grid.observations.sum(axis=0)).ravel()
    e_hat = grid.observation_labels["E_hat"]
    assert_array_equal(per_obs, np.where(e_hat == 19, 6, 5))


# -- non-default parameters ----------------------------------------------------------------
def test_non_default_grid_has_the_right_counts_and_start(grid_4x2):
    n, pairs = 8, 56
    assert grid_4x2.n_states == n * pairs * 101 * 3
    assert grid_4x2.n_observations == n * pairs * 3 * 7
    support = np.flatnonzero(grid_4x2.initial)
    assert support.size == n * pairs
    assert_array_equal(grid_4x2.state_labels["E"][support], 33)
    assert_allclose(grid_4x2.survival[support], math.exp(-(7.5**2) / 700), rtol=1e-15)


# -- parameter validation ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(width=1, height=2), r"`width` \* `height` is 1 \* 2 = 2: need >= 3"),
        (dict(width=0), r"`width` is 0"),
        (dict(height=-1), r"`height` is -1"),
        (dict(width=2.5), r"`width` is 2.5: expected an integer"),
        (dict(width=True), r"`width` is True: expected an integer"),
        (dict(battery_max=0), r"`battery_max` is 0"),
        (dict(battery_start=101), r"`battery_start` is 101: expected an integer in 0 \.\. 100"),
        (dict(battery_start=-1), r"`battery_start` is -1"),
        (dict(decay=-1), r"`decay` is -1"),
        (dict(recharge=-2), r"`recharge` is -2"),
        (dict(recharge=1.5), r"`recharge` is 1.5"),
        (dict(battery_bins=0), r"`battery_bins` is 0"),
        (dict(scale=0), r"`scale` is 0: expected > 0"),
        (dict(scale=-5.0), r"`scale` is -5.0"),
        (dict(scale=1e-3), r"`scale` is 0.001: .* underflows to 0 at E = 0"),
        (dict(optimum=float("nan")), r"`optimum` is nan"),
        (dict(optimum="60"), r"`optimum` is '60'"),
        (dict(poison_factor=0), r"`poison_factor` is 0: expected in \(0, 1\]"),
        (dict(poison_factor=1.5), r"`poison_factor` is 1.5"),
        (dict(b_drift=-0.1), r"`b_drift` is -0.1: expected in \[0, 1\]"),
        (dict(b_drift=1.01), r"`b_drift` is 1.01"),
        (dict(b_drift=float("inf")), r"`b_drift` is inf"),
    ],
)
def test_invalid_parameters_raise_model_error_naming_them(kwargs, match):
    with pytest.raises(ModelError, match=match):
        paper_grid(**kwargs)


def test_parameters_are_keyword_only():
    with pytest.raises(TypeError):
        paper_grid(3, 3)  # type: ignore[misc]


def test_all_parameter_combinations_of_a_tiny_grid_are_stochastic():
    for width, height, bins, beta in itertools.product((1, 3), (1, 2), (1, 4), (0.0, 0.5)):
        if width * height < 3:
            continue
        model = paper_grid(width=width, height=height, battery_max=4, battery_start=2,
                           optimum=2, scale=10, battery_bins=bins, b_drift=beta)
        sums = np.asarray(model.transition_matrix.sum(axis=1)).ravel()
        assert_allclose(sums, 1.0, rtol=0, atol=1e-12)
        assert model.n_observations == width * height * (width * height) * (
            width * height - 1) * 3 * bins
