"""The memoryless log P sweep (survival_em/pomdp/memoryless_grad.py) and its optimisers
(survival_em/pomdp/memoryless_opt.py): values and counts against independent recursions,
the gradient against finite differences of ``evaluate``, monotonicity, the KKT certificate
against finite differences along the simplex, a known stochastic optimum, and the safeguard."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from survival_em.core.errors import HorizonError, PolicyError
from survival_em.core.model import SurvivalModel
from survival_em.core.policy import deterministic_policy, observation_policy, uniform_policy
from survival_em.mdp.inference import evaluate
from survival_em.pomdp import memoryless_opt
from survival_em.pomdp._kernels import HAVE_NUMBA
from survival_em.pomdp.memoryless import aliased_memoryless_optimum, aliased_pomdp
from survival_em.pomdp.memoryless_grad import memoryless_log_survival
from survival_em.pomdp.memoryless_opt import METHODS, kkt_residual, optimise_memoryless
from survival_em.pomdp.observation_em import posterior_observation_counts
from survival_em.worlds.random_models import random_model

MODELS = [  # (seed, S, A, O, survival per action)
    (3, 8, 3, 4, True), (4, 8, 3, 4, True), (5, 6, 2, 3, False), (7, 10, 4, 5, True)]


def _model(seed, s, a, o, per_action):
    return random_model(seed, s, a, o, survival_per_action=per_action)


def _random_probs(model, seed):
    return np.random.default_rng(seed).dirichlet(np.ones(model.n_actions), size=model.n_observations)


# -- the sweep --------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["numpy"] + (["numba"] if HAVE_NUMBA else []))
@pytest.mark.parametrize("spec", MODELS)
def test_value_and_counts_match_evaluate_and_the_observation_em_e_step(spec, backend):
    model, horizon = _model(*spec), 9
    probs = _random_probs(model, spec[0])
    res = memoryless_log_survival(model, probs, horizon, backend=backend)
    ev = evaluate(model, observation_policy(model, probs), horizon)
    assert_allclose(res.log_survival, ev.log_survival, rtol=1e-13, atol=1e-13)
    counts = posterior_observation_counts(model, probs, horizon)
    assert_allclose(res.counts, counts, rtol=1e-11, atol=1e-13)
    assert_allclose(res.counts.sum(), horizon, rtol=1e-13)
    assert_allclose(res.visits, counts.sum(axis=1), rtol=1e-11, atol=1e-13)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("spec", MODELS)
def test_numba_and_numpy_sweeps_agree(spec):
    model, horizon = _model(*spec), 12
    probs = _random_probs(model, 1 + spec[0])
    a = memoryless_log_survival(model, probs, horizon, backend="numba")
    b = memoryless_log_survival(model, probs, horizon, backend="numpy")
    assert_allclose(a.log_survival, b.log_survival, rtol=1e-13, atol=0)
    assert_allclose(a.grad, b.grad, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("spec", MODELS)
def test_gradient_matches_central_differences_of_evaluate(spec):
    """g(o,a) − g(o,b) is the derivative along e_a − e_b in row o, which stays on the simplex:
    central differences of the independent ``evaluate`` recursion (error O(h²) ≈ 1e-10 here)."""
    model, horizon = _model(*spec), 7
    probs = _random_probs(model, 2 + spec[0])
    grad = memoryless_log_survival(model, probs, horizon).grad

    def f(x):
        return evaluate(model, observation_policy(model, x), horizon).log_survival

    h = 1e-5
    for o in range(model.n_observations):
        for a in range(1, model.n_actions):
            d = np.zeros_like(probs)
            d[o, a], d[o, 0] = 1.0, -1.0
            num = (f(probs + h * d) - f(probs - h * d)) / (2 * h)
            assert_allclose(grad[o, a] - grad[o, 0], num, rtol=1e-7, atol=1e-9)


def test_sure_death_gives_minus_infinity_without_a_gradient():
    model = random_model(0, 3, 2, 2)
    m = SurvivalModel(model.dense_transitions(), np.zeros(3), model.initial,
                      observations=model.observations.toarray())
    res = memoryless_log_survival(m, np.full((2, 2), 0.5), 3)
    assert res.log_survival == -np.inf and res.grad is None


# -- the optimisers ---------------------------------------------------------------------------


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("spec", MODELS)
def test_every_method_is_monotone_and_reaches_a_kkt_point(spec, method):
    model, horizon = _model(*spec), 10
    res = optimise_memoryless(model, horizon, method, gtol=1e-10, max_iter=5000)
    values = np.array([r.value for r in res.history])
    assert res.monotone
    assert np.all(np.diff(values) >= -1e-12 * np.maximum(1.0, np.abs(values[:-1])))
    assert res.converged and res.kkt_residual <= 1e-10
    assert res.evaluations == res.history[-1].evaluations or method == "lbfgs"
    ev = evaluate(model, res.policy, horizon)
    assert_allclose(res.log_survival, ev.log_survival, rtol=1e-12, atol=1e-12)
    _check_kkt_by_differences(model, horizon, np.asarray(res.probs))


def _check_kkt_by_differences(model, horizon, probs, tol=1e-7):
    """KKT on Δ^O from one-sided differences of ``evaluate`` along e_a − e_b within row o,
    with b the row's largest entry: ≈ 0 for a in the support, ≤ 0 (no ascent) outside."""
    h = 1e-6

    def f(p):
        return evaluate(model, observation_policy(model, p), horizon).log_survival

    for o in range(model.n_observations):
        b = int(np.argmax(probs[o]))
        for a in range(model.n_actions):
            if a == b:
                continue
            d = np.zeros_like(probs)
            d[o, a], d[o, b] = 1.0, -1.0
            up = (f(probs + h * d) - f(probs)) / h  # moving mass from b to a
            if probs[o, a] > 10 * h:
                down = (f(probs) - f(probs - h * d)) / h
                assert abs(up + down) / 2 <= tol, (o, a, up, down)
            else:
                assert up <= tol, (o, a, up)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_finds_the_stochastic_optimum_of_the_aliased_pomdp(method):
    """The aliased POMDP's optimum over stochastic memoryless policies is known (a closed form
    maximised on a grid, :func:`aliased_memoryless_optimum`) and unique in x = π(EAST|o=0)."""
    model, horizon = aliased_pomdp(), 10
    optimum = aliased_memoryless_optimum(horizon)
    res = optimise_memoryless(model, horizon, method, gtol=1e-10, max_iter=5000)
    assert res.converged
    assert_allclose(res.log_survival, optimum.log_survival, rtol=0, atol=1e-10)
    assert_allclose(res.probs[0, 0], optimum.log_survival_east, atol=1e-4)


def test_kkt_residual_is_zero_at_the_enumerated_deterministic_optimum_only_if_kkt():
    """gap = Σ_o max_a g − ρ ≥ 0 always; at a deterministic policy it is the most that moving
    one row's mass to another action gains to first order, so it vanishes only when no
    such move ascends (checked by the differences of ``evaluate``)."""
    model, horizon = _model(*MODELS[0]), 6
    actions = np.zeros(model.n_observations, dtype=int)
    probs = np.eye(model.n_actions)[actions]
    ev = memoryless_log_survival(model, probs, horizon)
    gap = kkt_residual(ev)
    assert gap >= 0
    best_move = 0.0
    for o in range(model.n_observations):
        for a in range(1, model.n_actions):
            d = np.zeros_like(probs)
            d[o, a], d[o, 0] = 1.0, -1.0
            best_move = max(best_move, ev.grad[o, a] - ev.grad[o, 0])
    per_row = np.max(ev.grad, axis=1) - ev.visits
    assert_allclose(gap, per_row.sum(), rtol=1e-14)
    assert_allclose(per_row.max(), best_move, rtol=1e-12, atol=1e-15)


# -- the safeguard ----------------------------------------------------------------------------

SAFEGUARD_MODEL = MODELS[0]  # an optimum on the boundary: SqS3 overshoots and is refused


def test_squarem_safeguard_refuses_extrapolations_that_lower_log_p():
    model, horizon = _model(*SAFEGUARD_MODEL), 10
    res = optimise_memoryless(model, horizon, "squarem", gtol=1e-10, max_iter=5000)
    assert res.rejected > 0 and res.monotone and res.converged


@pytest.mark.parametrize("method", ["squarem", "mirror"])
def test_a_broken_safeguard_breaks_monotonicity(monkeypatch, method):
    """With the safeguard disabled (every candidate accepted) the recorded log P falls on this
    model: the monotonicity checks above would catch a broken safeguard."""
    model, horizon = _model(*SAFEGUARD_MODEL), 10
    monkeypatch.setattr(memoryless_opt, "_accepts", lambda *args, **kwargs: True)
    res = optimise_memoryless(model, horizon, method, gtol=1e-10, max_iter=300)
    assert not res.monotone


# -- rounding ---------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["numpy"] + (["numba"] if HAVE_NUMBA else []))
@pytest.mark.parametrize("noise_seed", [0, 1, 2])
def test_mirror_ascent_reaches_the_kkt_tolerance_however_the_sweep_rounds(monkeypatch, noise_seed,
                                                                          backend):
    """Near the KKT point a good mirror step raises log P by less than its rounding; the sums of
    another machine (SIMD, the numpy path) round differently. With a few ulp of seeded noise
    added to log P and to g, the ascent must still reach 1e-10 (a test of exact comparisons
    of log P would stall at ≈ 5e-10 on MODELS[0] for most noise seeds), and stay monotone to
    rounding."""
    rng = np.random.default_rng(noise_seed)
    real = memoryless_opt.memoryless_log_survival

    def rounded_elsewhere(model, probs, horizon, backend="auto"):
        ev = real(model, probs, horizon, backend=backend)
        value = ev.log_survival + rng.integers(-4, 5) * np.spacing(ev.log_survival)
        ulps = rng.integers(-4, 5, size=ev.grad.shape) * np.finfo(np.float64).eps
        return ev._replace(log_survival=value, grad=ev.grad * (1.0 + ulps))

    monkeypatch.setattr(memoryless_opt, "memoryless_log_survival", rounded_elsewhere)
    model, horizon = _model(*MODELS[0]), 10
    res = optimise_memoryless(model, horizon, "mirror", gtol=1e-10, max_iter=5000, backend=backend)
    assert res.converged and res.kkt_residual <= 1e-10 and res.monotone, res.message


def test_mirror_ascent_with_gtol_zero_ends_at_rounding_without_steps_that_move_nothing():
    """gtol = 0: the ascent ends at a residual of rounding size (or exactly 0), well before the
    iteration limit, and every step it counts changed π (a step below the resolution of log π
    is not counted as one)."""
    model, horizon = _model(*MODELS[0]), 10
    for backend in ["numpy"] + (["numba"] if HAVE_NUMBA else []):
        res = optimise_memoryless(model, horizon, "mirror", gtol=0.0, max_iter=5000, backend=backend)
        assert res.kkt_residual <= 1e-13 and res.iterations < 5000, res.message
        assert res.monotone and len(res.history) == res.iterations + 1


def test_rounding_band_stays_within_the_monotonicity_tolerance():
    """A value kept within the band of the best one never counts as a fall (``monotone``)."""
    eps = np.finfo(np.float64).eps
    for value, horizon in [(0.0, 1), (-25.0, 50), (-1e4, 10_000), (-0.01, 100_000)]:
        band = memoryless_opt.rounding_band(value, horizon)
        assert 0 < band <= memoryless_opt.MONOTONE_RTOL * max(1.0, abs(value)) / 4
        assert band == min(memoryless_opt.ROUNDING_ULPS * eps * (abs(value) + horizon),
                           memoryless_opt.MONOTONE_RTOL * max(1.0, abs(value)) / 4)


# -- arguments --------------------------------------------------------------------------------


def test_bad_arguments_name_themselves():
    model = _model(*MODELS[0])
    with pytest.raises(ValueError, match="`method`"):
        optimise_memoryless(model, 3, "newton")
    with pytest.raises(HorizonError, match="`max_iter`"):
        optimise_memoryless(model, 3, max_iter=0)
    with pytest.raises(HorizonError, match="`gtol`"):
        optimise_memoryless(model, 3, gtol=-1.0)
    with pytest.raises(HorizonError, match="`budget`"):
        optimise_memoryless(model, 3, budget=0)
    with pytest.raises(PolicyError, match=r"`initial\[0, 1\]` is 0.0"):
        optimise_memoryless(model, 3, "lbfgs", initial=np.eye(3)[[0, 0, 0, 0]])
    with pytest.raises(PolicyError, match=r"`initial\[0\]` sums to"):
        optimise_memoryless(model, 3, initial=np.full((4, 3), 0.3))
    with pytest.raises(PolicyError, match="policy over states"):
        optimise_memoryless(model, 3, initial=uniform_policy(model))
    with pytest.raises(PolicyError, match="`probs` has shape"):
        memoryless_log_survival(model, np.ones((2, 3)) / 3, 3)


# -- the paper grid ---------------------------------------------------------------------------


@pytest.mark.slow
def test_mirror_ascent_certifies_a_kkt_point_on_the_paper_grid():
    """Issue 14 item 3: on the full grid at T = 50, a KKT point of log P over memoryless
    policies within the default gtol (≈ 20 evaluations; benchmarks/bench_memoryless.py has
    the timings), below the fully observed optimum that contains the class."""
    from survival_em.mdp.planning import survival_dp
    from survival_em.worlds.grid import paper_grid

    model, horizon = paper_grid(), 50
    res = optimise_memoryless(model, horizon, "mirror", max_iter=200)
    assert res.converged and res.monotone and res.kkt_residual <= memoryless_opt.DEFAULT_GTOL
    ev = evaluate(model, res.policy, horizon)
    assert_allclose(res.log_survival, ev.log_survival, rtol=1e-12, atol=1e-12)
    assert res.log_survival <= survival_dp(model.fully_observed(), horizon).log_survival + 1e-12


def test_a_policy_start_is_used_as_given():
    """A deterministic observation Policy starts EM at its one-hot table, a fixed point of EM
    (n = 0 off the support), so EM stops there unless it is a KKT point — it reports that."""
    model, horizon = _model(*MODELS[0]), 6
    start = deterministic_policy(model, np.zeros(model.n_observations, dtype=int), over="observation")
    res = optimise_memoryless(model, horizon, "em", initial=start, max_iter=3, gtol=0.0)
    assert np.array_equal(res.probs, np.eye(model.n_actions)[np.zeros(model.n_observations, dtype=int)])
    ev = memoryless_log_survival(model, np.asarray(res.probs), horizon)
    assert not res.converged and res.kkt_residual == kkt_residual(ev) > 0
