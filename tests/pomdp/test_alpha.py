"""Alpha-vector planning and the certified bounds against the belief enumeration and a brute force.

The alpha vectors (survival_em.pomdp.alpha) and the belief tree (belief_planning's
method="enumerate") are independent routes to the same two optima (proofs/Q9_alpha_vectors.md);
with sure death the belief tree's survival process is not defined, and the oracle is a literal
sum over every deterministic history-dependent policy, in the extended reals.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from survival_em.core.errors import HorizonError
from survival_em.core.model import SurvivalModel
from survival_em.formats import load
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.pomdp import _prune
from survival_em.pomdp.alpha import (
    AlphaPlan,
    AlphaVectorsTooLarge,
    alpha_survival_dp,
    alpha_value_iteration,
    planning_form,
)
from survival_em.pomdp.belief_planning import belief_survival_dp, belief_value_iteration
from survival_em.pomdp.bounds import evaluate_plan, pomdp_bounds
from survival_em.worlds.pomdps import tiger_pomdp
from survival_em.worlds.random_models import random_model

DATA = Path(__file__).resolve().parents[1] / "data"
RTOL = 1e-10
ATOL = 1e-12


def _file(name: str) -> SurvivalModel:
    return load(DATA / f"{name}.POMDP", **({"renormalize": True} if name == "1d.noisy" else {}))


def _assert_same(x: float, y: float) -> None:
    if np.isneginf(y):
        assert np.isneginf(x), (x, y)
    else:
        assert_allclose(x, y, rtol=RTOL, atol=ATOL)


def _assert_both_objectives(model: SurvivalModel, horizon: int, **kw) -> None:
    _assert_same(alpha_value_iteration(model, horizon, **kw).value,
                 belief_value_iteration(model, horizon).value)
    _assert_same(alpha_survival_dp(model, horizon, **kw).value,
                 belief_survival_dp(model, horizon).log_survival)


# -- against the belief enumeration -----------------------------------------------------------


@pytest.mark.parametrize("tree_depth", [1, "auto"])
@pytest.mark.parametrize("name, max_horizon", [("tiger.95", 6), ("1d.noisy", 5), ("parr95.95", 5),
                                               ("4x3.95", 4)])
def test_alpha_optima_equal_the_belief_enumeration_on_the_test_files(name, max_horizon, tree_depth):
    model = _file(name)
    for horizon in range(1, max_horizon + 1):
        _assert_both_objectives(model, horizon, tree_depth=tree_depth)


@pytest.mark.parametrize("seed", range(6))
def test_alpha_optima_equal_the_belief_enumeration_on_random_pomdps(seed):
    rng = np.random.default_rng(seed)
    model = random_model(seed, int(rng.integers(2, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 4)),
                         survival_per_action=seed % 2 == 0, sparse=seed % 3 == 0)
    for horizon in range(1, 5):
        _assert_both_objectives(model, horizon, tree_depth=1)


def test_alpha_optima_equal_the_belief_enumeration_on_the_tiger_world():
    model = tiger_pomdp()
    for horizon in (1, 2, 4, 8, 12):
        _assert_both_objectives(model, horizon, tree_depth=1)


def test_tiger_at_horizon_30_by_vectors_alone():
    """Two states: the envelope of lines, no LP; 30 steps of vectors against the tree."""
    model = _file("tiger.95")
    plan = alpha_value_iteration(model, 30, tree_depth=1)
    assert plan.lps == 0 and max(plan.n_vectors) > 20
    _assert_same(plan.value, belief_value_iteration(model, 30).value)
    _assert_same(alpha_survival_dp(model, 30, tree_depth=1).value, belief_survival_dp(model, 30).log_survival)


@pytest.mark.slow
def test_tiger_at_horizon_100_by_vectors_alone():
    model = _file("tiger.95")
    _assert_both_objectives(model, 100, tree_depth=1)


def test_pomdp_solve_tiger_value_at_horizon_3():
    """pomdp-solve's tiger.95, horizon 3, uniform start: 2.72 in the file's own rewards."""
    model = _file("tiger.95")
    offset = model.metadata["reward_offset"]
    assert_allclose(alpha_value_iteration(model, 3, tree_depth=1).value + 3 * offset, 2.72, rtol=1e-12)


def test_hallway_lumps_to_the_file_states_and_matches_the_enumeration():
    model = _file("hallway")
    form = planning_form(model)
    assert model.n_states == 896 and form.n_states == 57  # the file's 60, four goal states alike
    labels = model.state_labels["state"]
    for u in range(form.n_states):  # a class is one file state's pairs, or the goal's
        assert np.unique(labels[form.state_of == u]).size in (1, 4)
    _assert_both_objectives(model, 2, tree_depth=1)
    _assert_both_objectives(model, 3, tree_depth=2)


def test_lumped_and_model_forms_agree():
    for name, horizon in (("tiger.95", 5), ("4x3.95", 3), ("1d.noisy", 4)):
        model = _file(name)
        for planner in (alpha_value_iteration, alpha_survival_dp):
            lumped = planner(model, horizon, tree_depth=1).value
            for form in ("model", "flat"):
                own = planner(model, horizon, tree_depth=1, form=form).value
                assert_allclose(lumped, own, rtol=RTOL, atol=ATOL)
    flat = planning_form(_file("4x3.95"), "flat")
    assert flat.n_states == 20 and len(flat.faces) == 1 and flat.faces[0].size == 20


def test_the_tree_depth_does_not_change_the_optimum():
    model = _file("4x3.95")
    for planner in (alpha_value_iteration, alpha_survival_dp):
        values = [planner(model, 7, tree_depth=k).value for k in (1, 3, 5, 7)]
        assert_allclose(values, values[0], rtol=RTOL, atol=ATOL)


@pytest.mark.slow
def test_4x3_at_horizon_9_vectors_alone_equal_the_tree_and_vectors():
    model = _file("4x3.95")
    for planner in (alpha_value_iteration, alpha_survival_dp):
        assert_allclose(planner(model, 9, tree_depth=1).value, planner(model, 9).value, rtol=RTOL)


def test_lp_backends_agree():
    model = _file("4x3.95")
    for planner in (alpha_value_iteration, alpha_survival_dp):
        highs = planner(model, 6, tree_depth=1, lp="highs")
        scipy = planner(model, 6, tree_depth=1, lp="linprog")
        assert highs.lps > 0 and scipy.lps > 0
        assert_allclose(highs.value, scipy.value, rtol=RTOL, atol=ATOL)


def test_survival_vectors_keep_their_scale_far_below_the_float_range():
    """log P(Ā_6) ≈ −1400: plain survival vectors would be 0 from the third step on."""
    rng = np.random.default_rng(3)
    base = random_model(3, 4, 2, 3)
    survival = 1e-100 * rng.uniform(0.5, 1.0, size=(4, 2))
    model = SurvivalModel(base.dense_transitions(), survival, base.initial, base.observations.toarray())
    plan = alpha_survival_dp(model, 6, tree_depth=1)
    assert plan.value < -1300
    assert_allclose(plan.value, belief_survival_dp(model, 6).log_survival, rtol=RTOL)


# -- sure death: a brute force over every deterministic history-dependent policy ------------


def _ext_dot(x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """x @ r with 0·(−inf) = 0 (x ≥ 0)."""
    dead = np.isneginf(r)
    out = x @ np.where(dead, 0.0, r)
    out[(x > 0).astype(float) @ dead.astype(float) > 0] = -np.inf
    return out


def history_optima_extended(model: SurvivalModel, horizon: int) -> tuple[float, float]:
    """max T·J_T and max log P(Ā_T) over all deterministic history-dependent policies.

    Unnormalised sums over action-observation histories h = (o₀, a₀, …, o_t): α_h(s) =
    P(s_t = s, h) without death, α̃_h with the survival factors; a policy's value is the sum
    of the contributions of the histories it follows (0·(−inf) = 0 throughout).
    """
    n_s, n_a = model.n_states, model.n_actions
    obs = model.observations.toarray()
    n_o = obs.shape[1]
    trans = model.dense_transitions()
    r, p = np.asarray(model.reward), np.exp(np.asarray(model.reward))
    alpha = [model.initial[None, :] * obs.T]
    alpha_t = [model.initial[None, :] * obs.T]
    for _ in range(horizon - 1):
        nxt = np.einsum("hs,ast->hat", alpha[-1], trans)
        alpha.append((nxt[:, :, None, :] * obs.T[None, None]).reshape(-1, n_s))
        nxt_t = np.einsum("hs,sa,ast->hat", alpha_t[-1], p, trans)
        alpha_t.append((nxt_t[:, :, None, :] * obs.T[None, None]).reshape(-1, n_s))
    c_j = [_ext_dot(x, r) for x in alpha]
    c_s = alpha_t[-1] @ p
    seqs = [list(itertools.product(range(n_o), repeat=t + 1)) for t in range(horizon)]
    slot = {seq: i for i, seq in enumerate(s for t in range(horizon) for s in seqs[t])}
    pols = np.array(list(itertools.product(range(n_a), repeat=len(slot))))
    j_val, s_val = np.zeros(len(pols)), np.zeros(len(pols))
    for t in range(horizon):
        for seq in seqs[t]:
            h = np.zeros(len(pols), dtype=np.int64)
            for u in range(t + 1):
                h = h * n_o + seq[u]
                if u < t:
                    h = h * n_a + pols[:, slot[seq[: u + 1]]]
            a_t = pols[:, slot[seq]]
            j_val = j_val + c_j[t][h, a_t]
            if t == horizon - 1:
                s_val = s_val + c_s[h, a_t]
    with np.errstate(divide="ignore"):
        return float(j_val.max()), float(np.log(s_val.max()))


def _sure_death_model(seed: int) -> SurvivalModel:
    rng = np.random.default_rng(seed)
    n_s, n_a, n_o = 3, 2, 2
    base = random_model(seed, n_s, n_a, n_o, survival_per_action=True, sparse=seed % 2 == 1)
    survival = np.array(base.survival)
    survival[rng.random(survival.shape) < 0.35] = 0.0
    if seed % 3 == 0:
        survival[0] = 0.0  # a state where every action is fatal
    return SurvivalModel(base.dense_transitions(), survival, base.initial, base.observations.toarray())


@pytest.mark.parametrize("seed", range(8))
def test_sure_death_is_exact_against_the_history_brute_force(seed):
    model = _sure_death_model(seed)
    for horizon in (1, 2, 3):
        j_best, s_best = history_optima_extended(model, horizon)
        for tree_depth in (1, "auto"):
            _assert_same(alpha_value_iteration(model, horizon, tree_depth=tree_depth).value, j_best)
            _assert_same(alpha_survival_dp(model, horizon, tree_depth=tree_depth).value, s_best)
        _assert_same(belief_value_iteration(model, horizon).value, j_best)
        _assert_same(belief_survival_dp(model, horizon, method="auto").log_survival, s_best)


def test_sure_death_everywhere_gives_minus_infinity():
    base = random_model(1, 3, 2, 2)
    model = SurvivalModel(base.dense_transitions(), np.zeros(3), base.initial, base.observations.toarray())
    for horizon in (1, 3):
        assert alpha_value_iteration(model, horizon, tree_depth=1).value == -np.inf
        assert alpha_survival_dp(model, horizon).value == -np.inf


# -- the pruning kernels ------------------------------------------------------------------------


def _points(rng, d: int, n: int, dead: np.ndarray | None = None) -> np.ndarray:
    """Random beliefs on random faces, and the vertices."""
    pts = rng.dirichlet(np.full(d, 0.5), size=n)
    pts[rng.random((n, d)) < 0.3] = 0.0
    pts[pts.sum(axis=1) == 0, 0] = 1.0
    return np.concatenate([pts / pts.sum(axis=1, keepdims=True), np.eye(d)])


@pytest.mark.parametrize("lp", ["highs", "linprog"])
@pytest.mark.parametrize("d, dead_share", [(2, 0.0), (2, 0.2), (3, 0.0), (5, 0.0), (5, 0.2)])
def test_prune_keeps_the_maximum_at_every_belief(lp, d, dead_share):
    rng = np.random.default_rng(d)
    vectors = rng.normal(size=(60, d))
    vectors[:10] = vectors[10:20] - rng.random((10, d)) * 0.1  # pointwise dominated
    vectors[20:25] = vectors[30:35]                            # duplicates
    vectors[rng.random(vectors.shape) < dead_share] = -np.inf
    res = _prune.prune(vectors, tol=0.0, lp=lp)
    assert res.keep.size < 60
    pts = _points(rng, d, 3000)
    full = _prune.values_at(pts, vectors).max(axis=1)
    kept = _prune.values_at(pts, vectors[res.keep]).max(axis=1)
    assert_array_equal(np.isneginf(kept), np.isneginf(full))
    fin = np.isfinite(full)
    assert_allclose(kept[fin], full[fin], rtol=0, atol=1e-9)


def test_prune_drops_what_no_belief_needs():
    """(1, 0, 0), (0, 1, 0), (0, 0, 1) and one vector below their envelope (0.3, 0.3, 0.3)."""
    vectors = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [0.3, 0.3, 0.3], [0.4, 0.4, 0.4]])
    assert_array_equal(_prune.prune(vectors).keep, [0, 1, 2, 4])
    dead = np.array([[0.0, -np.inf], [-1.0, 0.0], [-0.5, -np.inf]])  # one vertex each
    assert_array_equal(_prune.prune(dead).keep, [0, 1])


def test_pointwise_and_envelope_kernels_agree_with_their_numpy_reference(kernel_backend):
    from survival_em.core import kernels as _core_kernels

    rng = np.random.default_rng(0)
    x = np.round(rng.normal(size=(300, 4)), 1)
    x[rng.random(x.shape) < 0.1] = -np.inf
    lines = rng.normal(size=(400, 2))
    got = _prune.pointwise_dominance(x), _prune._prune_small(lines, 0.0)
    with _core_kernels.use_backend("numpy"):
        want = _prune.pointwise_dominance(x), _prune._prune_small(lines, 0.0)
    assert_array_equal(got[0], want[0])
    assert_array_equal(got[1], want[1])
    # entrywise: no kept vector is ≤ another kept one everywhere (the dropped ones are)
    kept = x[got[0]]
    assert 0 < len(kept) < len(x)
    weakly = np.all(kept[:, None, :] <= kept[None, :, :], axis=2)
    np.fill_diagonal(weakly, False)
    assert not weakly.any()


# -- belief_planning's method keyword -----------------------------------------------------------


def test_belief_planners_plan_by_alpha_vectors_on_request():
    model = _file("4x3.95")
    vi = belief_value_iteration(model, 4, method="alpha")
    dp = belief_survival_dp(model, 4, method="alpha")
    assert vi.node_values is vi.policy is vi.space is None and isinstance(vi.alpha_vectors, AlphaPlan)
    assert dp.node_log_survival is dp.policy is dp.space is None and isinstance(dp.alpha_vectors, AlphaPlan)
    assert_allclose(vi.value, belief_value_iteration(model, 4).value, rtol=RTOL)
    assert_allclose(dp.log_survival, belief_survival_dp(model, 4).log_survival, rtol=RTOL)
    assert "AlphaPlan" in repr(vi) and "AlphaPlan" in repr(dp)


def test_auto_enumerates_when_the_tree_fits_and_plans_by_vectors_past_it():
    model = _file("4x3.95")
    small = belief_value_iteration(model, 4, method="auto")
    assert small.space is not None and small.alpha_vectors is None
    plain = belief_value_iteration(model, 4)
    assert small.value == plain.value and small.space.n_nodes == plain.space.n_nodes
    big = belief_value_iteration(model, 4, method="auto", max_nodes=50)
    assert big.space is None and big.alpha_vectors.space.total_nodes <= 50
    assert_allclose(big.value, small.value, rtol=RTOL)
    past = belief_survival_dp(model, 9, method="auto")  # 4x3.95's tree at T = 9 is past 250 000
    assert past.alpha_vectors is not None
    assert_allclose(past.log_survival, alpha_survival_dp(model, 9, tree_depth=1).value, rtol=RTOL)


def test_the_method_keyword_is_checked():
    model = _file("tiger.95")
    with pytest.raises(ValueError, match="`method` is 'fast'"):
        belief_value_iteration(model, 3, method="fast")
    from survival_em.pomdp.belief_space import belief_space
    with pytest.raises(ValueError, match="`space` is given with method='alpha'"):
        belief_survival_dp(model, 3, space=belief_space(model, 3, process="survival"), method="alpha")


# -- errors -------------------------------------------------------------------------------------


def test_arguments_are_checked():
    model = _file("tiger.95")
    with pytest.raises(HorizonError, match="`horizon`"):
        alpha_value_iteration(model, 0)
    with pytest.raises(ValueError, match="`tree_depth` is 4"):
        alpha_value_iteration(model, 3, tree_depth=4)
    with pytest.raises(ValueError, match="`lp` is 'glpk'"):
        alpha_survival_dp(model, 3, lp="glpk")
    with pytest.raises(ValueError, match="`tol` is 2"):
        alpha_survival_dp(model, 3, tol=2)
    with pytest.raises(ValueError, match="`form` is 'file'"):
        alpha_survival_dp(model, 3, form="file")
    with pytest.raises(AlphaVectorsTooLarge, match="more than `max_vectors` = 2"):
        alpha_value_iteration(model, 5, tree_depth=1, max_vectors=2)
    dead = _sure_death_model(0)
    with pytest.raises(ValueError, match="`tree_depth` is 2: the survival objective"):
        alpha_survival_dp(dead, 3, tree_depth=2)


# -- certified bounds -------------------------------------------------------------------------


PLANNERS = (("log_survival", alpha_survival_dp), ("expected_log_reward", alpha_value_iteration))


def _mdp_optimum(model: SurvivalModel, horizon: int, objective: str) -> float:
    if objective == "log_survival":
        return survival_dp(model.fully_observed(), horizon).log_survival
    return value_iteration(model.fully_observed(), horizon=horizon).value


@pytest.mark.parametrize("objective", ["log_survival", "expected_log_reward"])
@pytest.mark.parametrize("name, horizons", [("tiger.95", (1, 3, 6)), ("4x3.95", (2, 6)), ("1d.noisy", (3, 8)),
                                            ("parr95.95", (4, 8)), ("hallway", (2, 4))])
def test_bounds_bracket_the_exact_optimum(name, horizons, objective):
    model = _file(name)
    planner = alpha_survival_dp if objective == "log_survival" else alpha_value_iteration
    for horizon in horizons:
        res = pomdp_bounds(model, horizon, objective)
        exact = planner(model, horizon).value
        assert res.lower <= exact + 1e-10 * abs(exact)
        assert exact <= res.upper + 1e-10 * abs(exact)
        assert res.upper <= _mdp_optimum(model, horizon, objective) + 1e-10 * abs(exact)
        assert_allclose(res.lower, res.backup_value, rtol=RTOL, atol=ATOL)  # the plan's own value


@pytest.mark.parametrize("seed", range(4))
def test_bounds_bracket_the_optimum_of_random_pomdps_and_the_tiger_world(seed):
    model = tiger_pomdp() if seed == 0 else random_model(seed, 4, 2, 3, survival_per_action=seed % 2 == 0)
    for objective, planner in PLANNERS:
        for horizon in (1, 2, 5, 8):
            res = pomdp_bounds(model, horizon, objective, n_beliefs=16, seed=seed)
            exact = planner(model, horizon).value
            assert res.lower <= exact + 1e-10 * abs(exact) and exact <= res.upper + 1e-10 * abs(exact)
            assert_allclose(res.lower, res.backup_value, rtol=RTOL, atol=ATOL)


def test_the_lower_bound_is_exact_where_the_beliefs_cover_the_tree():
    """With every reachable belief backed up, the point-based plan is an optimal one."""
    model = _file("tiger.95")
    for objective, planner in PLANNERS:
        res = pomdp_bounds(model, 5, objective, n_beliefs=10_000)
        assert_allclose(res.lower, planner(model, 5).value, rtol=RTOL)
        plan = res.policy
        assert len(plan.actions) == 5 and len(plan.successors) == 4
        ev = evaluate_plan(model, plan)
        assert_allclose(getattr(ev, objective), res.lower, rtol=RTOL)


def test_the_sawtooth_upper_bound_is_exact_where_the_beliefs_cover_the_tree():
    """Every reachable belief a point: the sawtooth's backups are the exact DP at each of them."""
    model = _file("tiger.95")
    for objective, planner in PLANNERS:
        res = pomdp_bounds(model, 5, objective, n_beliefs=10_000)
        assert_allclose(res.upper, planner(model, 5).value, rtol=RTOL)
        assert res.upper <= res.informed_upper + 1e-12 * abs(res.upper)


@pytest.mark.parametrize("objective", ["log_survival", "expected_log_reward"])
def test_the_sawtooth_tightens_the_fast_informed_bound(objective):
    """4x3.95 at T = 9 (exact by the vectors): the sawtooth at 256 beliefs per depth is within
    0.01 of the optimum, the fast informed bound alone 0.05 above it."""
    model = _file("4x3.95")
    planner = alpha_survival_dp if objective == "log_survival" else alpha_value_iteration
    exact = planner(model, 9).value
    res = pomdp_bounds(model, 9, objective, n_beliefs=256)
    assert exact <= res.upper + 1e-10 * abs(exact) and res.upper <= res.informed_upper
    assert res.upper - exact < 0.01 < res.informed_upper - exact


@pytest.mark.parametrize("seed", range(6))
def test_bounds_with_sure_death_bracket_the_history_brute_force(seed):
    model = _sure_death_model(seed)
    for horizon in (1, 2, 3):
        j_best, s_best = history_optima_extended(model, horizon)
        for objective, best in (("expected_log_reward", j_best), ("log_survival", s_best)):
            res = pomdp_bounds(model, horizon, objective)
            assert res.lower <= best + 1e-10 or res.lower == best
            assert best <= res.upper + 1e-10 or best == res.upper
            _assert_same(res.lower, res.backup_value)


def test_bounds_arguments_are_checked():
    model = _file("tiger.95")
    with pytest.raises(ValueError, match="`objective` is 'reward'"):
        pomdp_bounds(model, 3, "reward")
    with pytest.raises(ValueError, match="`n_beliefs` is 0"):
        pomdp_bounds(model, 3, n_beliefs=0)
    with pytest.raises(HorizonError, match="`horizon`"):
        pomdp_bounds(model, 0)


def test_a_fully_observed_model_gives_the_mdp_optima():
    model = random_model(5, 5, 3, survival_per_action=True)
    for horizon in (1, 4, 10):
        assert_allclose(alpha_value_iteration(model, horizon, tree_depth=1).value,
                        value_iteration(model, horizon=horizon).value, rtol=RTOL, atol=ATOL)
        assert_allclose(alpha_survival_dp(model, horizon, tree_depth=1).value,
                        survival_dp(model, horizon).log_survival, rtol=RTOL, atol=ATOL)


def test_cross_sums_pruned_in_chunks_give_the_same_optimum(monkeypatch):
    import survival_em.pomdp.alpha as alpha

    model = _file("1d.noisy")
    whole = [planner(model, 8, tree_depth=1).value for _, planner in PLANNERS]
    monkeypatch.setattr(alpha, "MAX_CANDIDATES", 7)
    chunked = [planner(model, 8, tree_depth=1).value for _, planner in PLANNERS]
    assert_allclose(chunked, whole, rtol=RTOL, atol=ATOL)
