"""The anytime search's chord kernels and corner points (pomdp/_chords.py, pomdp/_search.py, Q9 §8).

The sawtooth's chords at a block of rows are one kernel with a numpy and a numba path: both
must give the chord formula evaluated pair by pair (T·J_T bitwise, log P to rounding), and the
whole search must give the same bounds on either backend. A point at a corner lowers the upper
corner instead of joining the point set: the bound must then be at least as tight as with the
point stored, and exact at the corner.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from survival_em.core import kernels as _core_kernels
from survival_em.formats import load
from survival_em.pomdp import _chords, _search
from survival_em.pomdp import bounds as _bounds
from survival_em.pomdp._planning_form import planning_form
from survival_em.pomdp.bounds import pomdp_bounds

DATA = Path(__file__).resolve().parents[1] / "data"
NUMBA = pytest.mark.skipif(not _chords.HAVE_NUMBA, reason="numba is not installed")


def _points_and_rows(n: int, seed: int):
    """Points with supports from 1 to n states, rows whose supports contain many of them."""
    rng = np.random.default_rng(seed)
    sup = _chords.Supports(n)
    points = []
    for size in rng.integers(2, n + 1, size=40):
        b = np.zeros(n)
        b[rng.choice(n, size=size, replace=False)] = rng.dirichlet(np.ones(size))
        sup.add(b)
        points.append(b)
    points = np.array(points)
    u = rng.random((60, n)) * (rng.random((60, n)) < 0.7)
    u[:20] = points[rng.integers(0, len(points), 20)] * rng.uniform(0.5, 2.0, (20, 1))
    u[20:30] += points[rng.integers(0, len(points), 10)]
    u[30] = 0.0
    return sup, points, u, rng


def _chords_by_hand(points, u, base, extra, scale):
    out = np.full(len(u), np.inf)
    for q in range(len(u)):
        for i, b in enumerate(points):
            on = b > 0
            if np.any(u[q, on] == 0) or (scale is not None and not np.isfinite(scale[1][q])):
                continue
            kappa = np.min(u[q, on] * (1.0 / b[on]))
            if scale is None:
                saw = base[q] - kappa * extra[i]
            else:
                hat, m = scale
                point = kappa * np.exp(extra[i] - m[q])
                saw = max(base[q] - kappa * (b @ hat[q]) + point, point)
            out[q] = min(out[q], saw)
    return out


@pytest.mark.parametrize("n", [7, 70])  # one and two words of support bits
@pytest.mark.parametrize("survival", [False, True])
def test_the_chord_kernels_compute_the_chords_pair_by_pair(n, survival):
    sup, points, u, rng = _points_and_rows(n, n)
    base = rng.normal(size=len(u)) + 3.0
    extra = rng.normal(size=len(points))
    scale = None
    if survival:
        m = rng.normal(size=len(u))
        m[[3, 25]] = -np.inf
        scale = (rng.random((len(u), n)), m)
    want = _chords_by_hand(points, u, base, extra, scale)
    assert np.isfinite(want).sum() >= 25 and np.isinf(want).sum() >= 2
    got = sup.chords(u, base, extra, scale, numba=False)
    assert_allclose(got, want, rtol=1e-13, atol=0.0)
    if _chords.HAVE_NUMBA:
        fast = sup.chords(u, base, extra, scale, numba=True)
        if survival:
            assert_allclose(fast, got, rtol=1e-13, atol=0.0)
        else:  # the same products and differences, so the same bits
            assert_array_equal(fast, got)


@NUMBA
@pytest.mark.parametrize("objective", ["expected_log_reward", "log_survival"])
def test_the_search_gives_the_same_bounds_on_either_backend(objective):
    model = load(DATA / "4x3.95.POMDP")
    runs = []
    for name in ("numpy", "numba"):
        with _core_kernels.use_backend(name):
            runs.append(pomdp_bounds(model, 12, objective, n_beliefs=2, max_trials=40,
                                     progress=False))
    a, b = runs
    assert a.trials == b.trials == 40
    assert_allclose([b.lower, b.upper], [a.lower, a.upper], rtol=1e-12, atol=1e-12)
    if objective == "expected_log_reward":
        assert (a.lower, a.upper) == (b.lower, b.upper)


def _search_on(name: str, horizon: int, objective: str, trials: int):
    model = load(DATA / f"{name}.POMDP")
    form = planning_form(model)
    _, roots = _bounds._roots(model, form)
    qs = _bounds._informed_vectors(form, horizon, objective, first=0)
    search = _search.Search(form, roots, horizon, objective, qs)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(trials):
            search.trial()
    return search


@pytest.mark.parametrize("objective", ["expected_log_reward", "log_survival"])
def test_a_corner_point_lowers_the_corner_and_tightens_the_bound(objective):
    search = _search_on("4x3.95", 8, objective, 12)
    t, s = 2, 3
    rng = np.random.default_rng(0)
    rows = rng.dirichlet(np.ones(search.n), size=50)
    rows[:10, s] = 0.0
    rows[10:20] = rng.dirichlet(np.full(search.n, 0.2), size=10)
    rows /= rows.sum(axis=1, keepdims=True)
    corner = np.eye(search.n)[s]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        before = search.upper_at(t, rows)
        v = float(search.upper_at(t, corner[None])[0]) - 0.25
        # the same point's chord by the sawtooth formula: b·cup − b(s)(cup(s) − v), in logs
        # b·e^{cup} − b(s)(e^{cup(s)} − e^v) for log P
        cup = search.cup[t]
        if objective == "log_survival":
            top = np.max(cup[np.isfinite(cup)])
            chord = np.log(rows @ np.exp(cup - top) - rows[:, s] * (np.exp(cup[s] - top)
                                                                      - np.exp(v - top))) + top
        else:
            chord = rows @ cup - rows[:, s] * (cup[s] - v)
        n_points = search.points[t].n
        search._add_point(t, corner, v)
        after = search.upper_at(t, rows)
        at_corner = float(search.upper_at(t, corner[None])[0])
    assert search.points[t].n == n_points  # no new point: the corner holds it
    assert_allclose(at_corner, v, rtol=1e-12, atol=1e-12)
    assert np.all(after <= np.minimum(before, chord) + 1e-12 * np.abs(before))
    assert_array_equal(after[:10], before[:10])  # rows off the corner do not see it
    assert np.any(after[10:] < before[10:] - 1e-6)


@pytest.mark.parametrize("objective", ["expected_log_reward", "log_survival"])
def test_pruning_the_compared_vectors_keeps_the_bracket_and_the_plan(objective, monkeypatch):
    """With a sweep and a pruning every 3 trials the compared sets shrink below Γ_t, and the
    bounds still bracket the optimum with lower = the plan's exact value, never falling."""
    from test_bounds_anytime import PLANNERS, _check

    monkeypatch.setattr(_search, "SWEEP_EVERY", 3)
    model = load(DATA / "4x3.95.POMDP")
    exact = PLANNERS[objective](model, 7).value
    runs = [pomdp_bounds(model, 7, objective, n_beliefs=2, max_trials=k, progress=False)
            for k in (3, 12, 40)]
    for res in runs:
        _check(model, res, exact)
    for a, b in zip(runs, runs[1:], strict=False):
        assert b.lower >= a.lower - 1e-12 * abs(a.lower) and b.upper <= a.upper
    search = _search_on("4x3.95", 7, objective, 40)
    assert sum(r.n for r in search.active) < sum(r.n for r in search.gamma[:-1])
    for t in range(1, 6):  # the compared rows are the Γ_t rows they name
        assert_array_equal(search.active[t].view, search.gamma[t].view[search.ids[t].view[:, 0]])


@pytest.mark.parametrize("objective", ["expected_log_reward", "log_survival"])
def test_a_pruned_point_is_still_covered_at_its_own_belief(objective, monkeypatch):
    monkeypatch.setattr(_search, "SWEEP_EVERY", 10_000)  # one sweep, no pruning in the trials
    search = _search_on("4x3.95", 9, objective, 60)
    before = [(search.points[t].view.copy(), search.pvals[t].view[:, 0].copy())
              for t in range(search.T - 1)]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        search.prune_points()
        for t, (pts, v) in enumerate(before):
            if len(pts):
                assert np.all(search.upper_at(t, pts) <= v + 1e-12 * np.maximum(1.0, np.abs(v)))
    assert sum(p.n for p in search.points[:-1]) < sum(len(p) for p, _ in before)


def made_up_clock(monkeypatch, per_look: float = 1e-3):
    """pomdp_bounds' clock replaced by one that advances ``per_look`` seconds each time it is
    read (one trial's or the set-up's time): what the budget stops is then deterministic."""
    from types import SimpleNamespace

    clock = SimpleNamespace(now=0.0)

    def perf_counter():
        clock.now += per_look
        return clock.now

    monkeypatch.setattr(_bounds, "time", SimpleNamespace(perf_counter=perf_counter))
    return clock


def test_the_time_budget_covers_the_plans_evaluation(monkeypatch):
    """On a made-up clock (1 ms a trial, 4 ms per plan node to evaluate), the call still ends
    near its budget: the trials stop early by the evaluation's estimate (without it: the
    evaluation's seconds late). No real timing is involved."""
    clock = made_up_clock(monkeypatch)
    exact = _bounds.evaluate_plan

    def slow(model, plan):
        clock.now += 4e-3 * sum(len(a) for a in plan.actions)
        return exact(model, plan)

    monkeypatch.setattr(_bounds, "evaluate_plan", slow)
    model = load(DATA / "4x3.95.POMDP")
    res = pomdp_bounds(model, 30, "expected_log_reward", n_beliefs=2, time_budget=3.0, progress=False)
    took = clock.now - 1e-3  # from the call's first look at the clock
    nodes = sum(len(a) for a in res.policy.actions)
    assert res.trials > 0 and 4e-3 * nodes > 1.5  # the evaluation alone is long
    assert took < 3.0 + 0.5, (took, nodes)
