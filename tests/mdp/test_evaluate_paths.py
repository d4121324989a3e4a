"""evaluate's two forward steps (the fused kernel, and the scipy products with log_finish
when some (s, a) has no weight) give the same results."""

import numpy as np
import pytest

import survival_em.mdp.inference as inference
from survival_em.core import _kernels
from survival_em.core.policy import uniform_policy
from survival_em.mdp.planning import survival_dp, value_iteration
from survival_em.worlds.grid import paper_grid
from survival_em.worlds.random_models import random_model


@pytest.fixture(scope="module")
def grid():
    return paper_grid(width=3, height=1)


def _kernel_only(model, weights, log_w, top, scaled):
    return _kernels.forward_step(model, weights, log_w, top, scaled)


@pytest.mark.parametrize("which", ["vi", "dp", "uniform"])
def test_sparse_support_path_equals_the_kernel(monkeypatch, grid, which):
    horizon = 12
    policy = {"vi": lambda: value_iteration(grid, horizon).policy,
              "dp": lambda: survival_dp(grid, horizon).policy,
              "uniform": lambda: uniform_policy(grid)}[which]()
    used = []
    real = inference._forward_step

    def spy(model, weights, log_w, top, scaled):
        used.append(bool(np.isneginf(log_w).any()))
        return real(model, weights, log_w, top, scaled)

    monkeypatch.setattr(inference, "_forward_step", spy)
    ours = inference.evaluate(grid, policy, horizon)
    assert any(used)  # the grid's starts leave states unreached: the scipy path ran
    monkeypatch.setattr(inference, "_forward_step", _kernel_only)
    kernel = inference.evaluate(grid, policy, horizon)
    np.testing.assert_allclose(ours.log_survival_curve, kernel.log_survival_curve, rtol=1e-13, atol=0)
    assert abs(ours.expected_log_reward - kernel.expected_log_reward) <= 1e-13 * abs(
        kernel.expected_log_reward)


def test_full_support_takes_the_kernel(monkeypatch):
    model = random_model(2, 6, 3)  # every initial weight and transition positive
    calls = []
    monkeypatch.setattr(_kernels, "forward_step",
                        lambda *a: calls.append(1) or _kernels_forward(*a))
    inference.evaluate(model, uniform_policy(model), 4)
    assert calls


_kernels_forward = _kernels.forward_step
