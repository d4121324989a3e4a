"""The shortcuts of mdp.inference give the results of the long way: evaluate's two forward
steps (the fused kernel, and the scipy products with log_finish when some (s, a) has no
weight), and free_energy with the prior's backward messages passed in or a stationary pair's
local KL computed once."""

import numpy as np
import pytest

import survival_em.core.forward as forward_mod
import survival_em.mdp.inference as inference
from survival_em.core import kernels as _kernels
from survival_em.core.policy import uniform_policy
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.worlds.grid import paper_grid
from survival_em.worlds.random_models import random_model


@pytest.fixture(scope="module")
def grid():
    return paper_grid(width=3, height=1)


def _kernel_only(model, weights, log_w, top, scaled):
    return _kernels.forward_step(model, weights, log_w, top, scaled)


def _fused_kernel_only(model, pair, log_w, top, low, rows):
    return _kernels.forward_fused(model, pair, log_w, top, False)


@pytest.mark.parametrize("share", [1.0, 0.0])  # the support path; the other one
@pytest.mark.parametrize("which", ["vi", "dp", "uniform"])
def test_sparse_support_paths_equal_the_kernel(monkeypatch, grid, which, share, kernel_backend):
    # numpy: the support path and the scipy products with log_finish; numba: the scatter of
    # the live rows and the fused kernel with its shortcut for rows summing to 0 (zero_dead).
    # Each step against the plain fused kernel (every row's exact walk).
    horizon = 12
    policy = {"vi": lambda: value_iteration(grid.fully_observed(), horizon).policy,
              "dp": lambda: survival_dp(grid.fully_observed(), horizon).policy,
              "uniform": lambda: uniform_policy(grid)}[which]()
    monkeypatch.setattr(forward_mod, "SUPPORT_SHARE", share)
    steps = []
    shape = (grid.n_states, grid.n_actions)

    def compare(out, weights, log_w, top, scaled):
        with _kernels.use_backend("numba" if _kernels.HAVE_NUMBA else "numpy"):
            ref = _kernels.forward_step(grid, weights, log_w, top, scaled)
        steps.append(bool(np.isneginf(log_w).any()))
        np.testing.assert_array_equal(out[0], ref[0])  # the same sums in the same order
        np.testing.assert_allclose(out[1], ref[1], rtol=1e-14, atol=0)
        assert np.array_equal(np.isneginf(out[1]), np.isneginf(ref[1]))

    if kernel_backend == "numpy":
        real, name, plain = forward_mod._forward_step, "_forward_step", _kernel_only

        def spy(model, weights, log_w, top, scaled):
            out = real(model, weights, log_w, top, scaled)
            compare(out, weights, log_w, top, scaled)
            return out
    else:
        real, name, plain = forward_mod._fused_forward, "_fused_forward", _fused_kernel_only

        def spy(model, pair, log_w, top, low, rows):
            out = real(model, pair, log_w, top, low, rows)
            compare(out, pair[:, 0].reshape(shape), log_w.reshape(shape), top,
                    pair[:, 1].reshape(shape))
            return out

    with _kernels.use_backend(kernel_backend):
        monkeypatch.setattr(forward_mod, name, spy)
        ours = inference.evaluate(grid, policy, horizon)
        assert any(steps)  # the grid's starts leave states unreached: a shortcut ran
        monkeypatch.setattr(forward_mod, name, plain)
        kernel = inference.evaluate(grid, policy, horizon)
    np.testing.assert_allclose(ours.log_survival_curve, kernel.log_survival_curve, rtol=1e-13, atol=0)
    assert abs(ours.expected_log_reward - kernel.expected_log_reward) <= 1e-13 * abs(
        kernel.expected_log_reward)


@pytest.mark.skipif(not _kernels.HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize("gap", [0.0, 30.0, 800.0])
def test_the_zero_row_shortcut_only_when_nothing_underflows(monkeypatch, gap):
    """Inputs `gap` apart: at 800 a finite input's e^{log w − top} underflows to 0, so the
    fused forward step must walk the rows summing to 0 exactly (zero_dead off); below, the
    shortcut is on. Both give the plain kernel's values; a shortcut that ignored the
    underflow would make the successors reached only by the low input −inf."""
    model = random_model(6, 8, 2, sparse=True)
    n_s, n_a = model.n_states, model.n_actions
    log_w = np.full(n_s * n_a, -np.inf)
    log_w[0], log_w[3] = 0.0, -gap
    pair = np.empty((n_s * n_a, 2))
    pair[:, 0] = np.isfinite(log_w)
    calls = []
    real = _kernels.forward_fused

    def spy(model, pair, log_w, top, zero_dead):
        calls.append(zero_dead)
        return real(model, pair, log_w, top, zero_dead)

    with _kernels.use_backend("numba"):
        total, low = _kernels.evaluate_scale(model, log_w, 0.0, pair)
        assert total == np.sum(np.exp(log_w)) and (low == 0.0) == (gap == 800.0)
        monkeypatch.setattr(_kernels, "forward_fused", spy)
        d, log_d = forward_mod._fused_forward(model, pair, log_w, 0.0, low, None)  # no support path
        monkeypatch.undo()
        ref_d, ref_log = _kernels.forward_fused(model, pair, log_w, 0.0, False)
    assert calls == [gap != 800.0]
    np.testing.assert_array_equal(d, ref_d)
    np.testing.assert_allclose(log_d, ref_log, rtol=1e-14, atol=0)
    assert np.array_equal(np.isneginf(log_d), np.isneginf(ref_log))
    if gap == 800.0:  # the successors only the underflowing input reaches: finite, exact
        dense = model.dense_transitions()
        only_low = (dense[1, 1] > 0) & (dense[0, 0] == 0)
        assert only_low.any() and np.all(np.isfinite(log_d[only_low]))


def test_support_path_recomputes_underflowing_rows_exactly(kernel_backend):
    """Weights 1e-300 apart: rows below EXACT_BELOW that a finite input reaches are exact
    (numpy: the support path; numba: the scatter of the live rows)."""
    model = random_model(6, 8, 2, sparse=True)  # successors that only one (s, a) reaches
    n_s, n_a = model.n_states, model.n_actions
    log_w = np.full((n_s, n_a), -np.inf)
    log_w[0, 0], log_w[1, 1] = 0.0, -800.0  # e^{-800} underflows: only the exact rule sees it
    weights = np.where(np.isfinite(log_w), 1.0, 0.0)
    top = 0.0
    scaled = np.exp(log_w - top)
    if kernel_backend == "numba":
        pair = np.stack([weights.reshape(-1), scaled.reshape(-1)], axis=1)
        rows = np.flatnonzero(np.isfinite(log_w))
        with _kernels.use_backend("numba"):
            d, log_d = forward_mod._fused_forward(model, pair, log_w.reshape(-1), top, 0.0, rows)
    else:
        old = forward_mod.SUPPORT_SHARE
        try:
            forward_mod.SUPPORT_SHARE = 1.0
            d, log_d = forward_mod._forward_step(model, weights, log_w, top, scaled)
        finally:
            forward_mod.SUPPORT_SHARE = old
    ref_d, ref_log = _kernels.forward_step(model, weights, log_w, top, scaled)
    np.testing.assert_array_equal(d, ref_d)
    np.testing.assert_allclose(log_d, ref_log, rtol=1e-14, atol=0)
    dense = model.dense_transitions()  # (S, A, S')
    only_b = (dense[1, 1] > 0) & (dense[0, 0] == 0)
    assert only_b.any()  # some successor only the underflowing weight reaches: exact, finite
    assert np.all(np.isfinite(log_d[only_b]))
    np.testing.assert_allclose(log_d[only_b], np.log(dense[1, 1, only_b]) - 800.0, rtol=1e-14)


def test_full_support_takes_the_kernel(monkeypatch, kernel_backend):
    model = random_model(2, 6, 3)  # every initial weight and transition positive
    calls = []
    name = "forward_fused" if kernel_backend == "numba" else "forward_step"
    real = getattr(_kernels, name)
    monkeypatch.setattr(_kernels, name, lambda *a: calls.append(1) or real(*a))
    with _kernels.use_backend(kernel_backend):
        inference.evaluate(model, uniform_policy(model), 4)
    assert calls


def test_free_energy_with_given_backward_messages_is_the_same(grid):
    from survival_em.core.errors import HorizonError
    from survival_em.mdp.em import run_em
    from survival_em.mdp.inference import backward_messages, free_energy

    horizon = 9
    u = uniform_policy(grid)
    q = run_em(grid.fully_observed(), horizon, 2, progress=False).policy  # time-varying
    beta = backward_messages(grid, u, horizon)
    for q_pol in (u, q):
        assert free_energy(grid, q_pol, u, horizon, log_beta=beta) == free_energy(grid, q_pol, u, horizon)
    with pytest.raises(HorizonError, match="`log_beta` has shape"):
        free_energy(grid, u, u, horizon, log_beta=beta[1:])


def test_stationary_pair_local_kl_once_equals_every_step(monkeypatch):
    """Two stationary policies: kₜ computed once gives the sums of kₜ computed every step."""
    from survival_em.mdp.inference import free_energy
    from survival_em.worlds.random_models import random_policy

    model = random_model(4, 5, 3)
    rng = np.random.default_rng(4)
    q, p = (random_policy(rng, model, None) for _ in range(2))
    assert not (q.time_varying or p.time_varying)
    once = free_energy(model, q, p, 6)
    calls = []
    real = inference._local_kl
    monkeypatch.setattr(inference, "_local_kl", lambda *a: calls.append(1) or real(*a))
    assert free_energy(model, q, p, 6) == once
    assert len(calls) == 1


@pytest.mark.parametrize("which", ["dp", "uniform"])
def test_forward_messages_support_path_equals_the_full_product(monkeypatch, grid, which, kernel_backend):
    # evaluate's loop on either backend: numpy, the support path or the scipy product; numba,
    # the scatter of the live rows or the fused kernel
    from survival_em.mdp.inference import forward_messages

    horizon = 12
    policy = (survival_dp(grid.fully_observed(), horizon).policy if which == "dp"
              else uniform_policy(grid))
    with _kernels.use_backend(kernel_backend):
        ours = forward_messages(grid, policy, horizon)
        monkeypatch.setattr(forward_mod, "SUPPORT_SHARE", 0.0)  # always the full product
        full = forward_messages(grid, policy, horizon)
    with _kernels.use_backend("numpy"):
        reference = forward_messages(grid, policy, horizon)
    for other in (full, reference):
        # log S(t) sums t logs of cₜ ≈ 1, each rounded to ~ulp(1) = 2.2e-16 differently on the
        # two backends' paths (log Σ e^{x − top} + top, and logsumexp): absolute, 12 steps
        np.testing.assert_allclose(ours.log_survival_curve, other.log_survival_curve, rtol=1e-14,
                                   atol=12 * 2.3e-16)
        assert np.array_equal(np.isneginf(ours.log_filtered), np.isneginf(other.log_filtered))
        np.testing.assert_allclose(ours.log_filtered, other.log_filtered, rtol=1e-13, atol=1e-13)


def test_deterministic_policy_log_probs_are_the_log_of_its_one_hot_rows(grid):
    from survival_em.core.backups import log_of

    policy = value_iteration(grid.fully_observed(), 5).policy
    steps = list(inference._steps(grid, policy, 5))
    assert len(steps) == 5
    for _t, probs, log_probs in steps:
        assert set(np.unique(probs)) <= {0.0, 1.0}
        np.testing.assert_array_equal(log_probs, log_of(probs))  # bitwise, −inf included
